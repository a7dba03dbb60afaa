"""Several arms (`seqrank up --arms K`): K sim + motion pairs under /arm<k>, one policy acting on
all of them, one preference service pooling their segments; with one arm nothing moves."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from tests.ros.suite import Probe, logs, running_nodes

ROOT = Path(__file__).resolve().parents[2]


def test_an_arms_interfaces_live_under_its_namespace() -> None:
    from seqrank_ros import names

    assert names.arm_namespace(0, 1) == "/"
    assert [names.arm_namespace(k, 3) for k in range(3)] == ["/arm0", "/arm1", "/arm2"]
    assert names.in_arm(names.JOINT_STATES, "/arm0") == "/arm0/joint_states"
    assert names.in_arm(names.PUSH_ACTION, "arm1/") == "/arm1/motion/push"
    assert names.in_arm(names.RESET_EPISODE, "/") == names.RESET_EPISODE  # one arm: as named
    assert names.in_arm(names.CLOCK, "/arm2") == "/arm2/clock"
    with pytest.raises(ValueError, match="not an arm's own interface"):
        names.in_arm(names.TRANSITION, "/arm0")  # the policy's topics are shared, not per arm
    for bad in ((0, 0), (2, 2), (-1, 2)):
        with pytest.raises(ValueError):
            names.arm_namespace(*bad)


def test_the_parameters_of_several_arms(tmp_path) -> None:
    """Each arm's sim and motion node get the plain entries under their fully qualified names
    (which a plain `sim` entry does not match), arm k's sim seed + k; the shared nodes run off
    sim time; the tree is plain YAML (rcl refuses aliases)."""
    from seqrank_ros.launcher import build_params

    user = tmp_path / "user.yaml"
    user.write_text(yaml.safe_dump({"/arm1/motion": {"ros__parameters": {"default_distance": 0.04}}}))
    tree = build_params("real", "root", str(user), sim_time=True, arms=2,
                        sets={"sim": {"ros__parameters": {"max_publish_rate": 40.0}}})
    for k in range(2):
        sim = tree[f"/arm{k}/sim"]["ros__parameters"]
        assert sim["profile"] == "real" and sim["max_publish_rate"] == 40.0 and sim["seed"] == k
        assert tree[f"/arm{k}/motion"]["ros__parameters"]["planner.block_half_size"] == pytest.approx(0.0275)
    assert tree["/arm0/motion"]["ros__parameters"]["default_distance"] == pytest.approx(0.07)
    assert tree["/arm1/motion"]["ros__parameters"]["default_distance"] == pytest.approx(0.04)  # its own entry
    assert tree["policy"]["ros__parameters"]["arms"] == 2
    for node in ("policy", "preference", "recorder"):
        assert tree[node]["ros__parameters"]["use_sim_time"] is False
    text = yaml.safe_dump(tree)
    assert "&id" not in text and "*id" not in text
    one = build_params("nominal", "root", None, sim_time=True)
    assert not any(key.startswith("/arm") for key in one) and "arms" not in one.get("policy", {}).get(
        "ros__parameters", {})


def test_the_launcher_starts_the_arm_nodes_once_per_arm(tmp_path) -> None:
    from seqrank_ros.launcher import Launcher

    launcher = Launcher(["sim", "motion", "policy", "preference"], tmp_path / "p.yaml", tmp_path / "logs",
                        env={}, arms=3)
    assert [c.name for c in launcher.children] == [
        "arm0_sim", "arm1_sim", "arm2_sim", "arm0_motion", "arm1_motion", "arm2_motion", "policy", "preference"]
    assert {c.namespace for c in launcher.children if c.node == "motion"} == {"/arm0", "/arm1", "/arm2"}
    assert [c.namespace for c in launcher.children if c.node in ("policy", "preference")] == ["/", "/"]
    with pytest.raises(ValueError, match="arms must be >= 1"):
        Launcher(["sim"], tmp_path / "p.yaml", tmp_path / "logs", env={}, arms=0)
    # One robot PC of several: only its arm's nodes (`seqrank up --arms 3 --local-arms 1`).
    here = Launcher(["sim", "motion"], tmp_path / "p.yaml", tmp_path / "logs", env={}, arms=3, local_arms=[1])
    assert [c.name for c in here.children] == ["arm1_sim", "arm1_motion"]
    with pytest.raises(ValueError, match="among 0..2"):
        Launcher(["sim"], tmp_path / "p.yaml", tmp_path / "logs", env={}, arms=3, local_arms=[3])


def test_the_policy_takes_several_arms_only_with_service_resets() -> None:
    from seqrank_ros.nodes.policy_node import PolicyNodeConfig

    assert PolicyNodeConfig(arms=4).arms == 4
    with pytest.raises(ValueError, match="arms must be >= 1"):
        PolicyNodeConfig(arms=0)
    with pytest.raises(ValueError, match="operator"):
        PolicyNodeConfig(arms=2, reset_mode="operator")


@pytest.mark.parametrize("args, message", [(["--arms", "0"], "--arms must be >= 1"),
                                           (["--arms", "2", "--local-arms", "2"], "arms are 0..1"),
                                           (["--arms", "2", "--local-arms", "a"], "takes arm numbers")])
def test_seqrank_up_refuses_a_bad_arm_count(tmp_path, args, message) -> None:
    out = subprocess.run([sys.executable, "-m", "seqrank_cli.main", "up", *args, "--run-dir",
                          str(tmp_path / "run")], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert out.returncode == 2 and message in out.stderr
    assert not (tmp_path / "run").exists()


def test_two_arms_push_at_once_for_one_policy_and_one_preference_service(ros_env, tmp_path) -> None:
    """`--arms 2` over real DDS: both arms' motion nodes take push goals from the one policy,
    episodes of the two arms interleave on the one /policy/transition, each numbered uniquely
    with its steps in order, and the one preference service builds queries the teacher answers
    from their pooled segments. No arm publishes the un-namespaced driver topics."""
    from action_msgs.msg import GoalStatusArray
    from seqrank_interfaces.msg import Preference, Transition
    from seqrank_interfaces.srv import GetStatus

    from seqrank_ros import names

    params = {
        "sim": {"ros__parameters": {"real_time_factor": 0.0}},
        "preference": {"ros__parameters": {"answers_per_update": 4, "segment.length": 3, "reward.max_epochs": 10}},
        "policy": {"ros__parameters": {"dqn.learning_starts": 8, "dqn.batch_size": 8}},
        "teacher": {"ros__parameters": {"period": 0.05}},
    }
    with running_nodes(["sim", "motion", "policy", "preference", "teacher"], tmp_path, params, arms=2) as launcher:
        probe = Probe("arms_test_probe")
        try:
            seen: dict = {"transitions": [], "answers": [], "goals": {0: set(), 1: set()}}
            probe.node.create_subscription(Transition, names.TRANSITION, seen["transitions"].append, 100)
            probe.node.create_subscription(Preference, names.ANSWERS, seen["answers"].append, 100)
            for k in range(2):
                probe.node.create_subscription(
                    GoalStatusArray, names.in_arm(names.PUSH_ACTION, f"/arm{k}") + "/_action/status",
                    lambda m, k=k: seen["goals"][k].update(bytes(s.goal_info.goal_id.uuid) for s in m.status_list), 10)
            try:
                probe.wait_for(lambda: min(len(g) for g in seen["goals"].values()) >= 4, 240,
                               "4 push goals on each arm")
                probe.wait_for(lambda: len({t.episode for t in seen["transitions"]}) >= 4, 240,
                               "transitions of 4 episodes")
                probe.wait_for(lambda: len(seen["answers"]) >= 2, 240, "2 answers from the teacher")
            except AssertionError as exc:
                raise AssertionError(f"{exc}\n{logs(tmp_path)}") from None
            transitions = list(seen["transitions"])
            by_episode: dict[int, list[int]] = {}
            for t in transitions:
                by_episode.setdefault(t.episode, []).append(t.step)
            # Unique numbers across the arms: each episode's steps are one run of 0, 1, 2, ...
            # (the probe may have joined one episode late, so a run starts anywhere).
            for episode, steps in by_episode.items():
                assert steps == list(range(steps[0], steps[0] + len(steps))), (episode, steps)
            # The arms act at once: some episode's transitions come between two of another's.
            order = [t.episode for t in transitions]
            spans = {e: (order.index(e), len(order) - 1 - order[::-1].index(e)) for e in by_episode}
            assert any(a != b and spans[a][0] < spans[b][0] < spans[a][1]
                       for a in spans for b in spans), order
            status = probe.call(GetStatus, names.STATUS, GetStatus.Request())
            assert status.feedback_count >= 2 and status.segment_count >= 2
            graph = dict(probe.node.get_topic_names_and_types())
            for k in range(2):
                assert probe.node.count_publishers(f"/arm{k}/joint_states") == 1
                assert probe.node.count_publishers(f"/arm{k}/clock") == 1
            assert probe.node.count_publishers(names.JOINT_STATES) == 0, sorted(graph)
            assert probe.node.count_publishers(names.CLOCK) == 0, sorted(graph)
            assert all(launcher.alive().values()), (launcher.alive(), logs(tmp_path))
        finally:
            probe.close()
