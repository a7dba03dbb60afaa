"""The policy node survives SIGKILL: sim, motion and policy in their own processes over real DDS;
the policy checkpoints every few steps, is killed, and a new policy process on the same data dir
resumes its step count and episode numbering, relabels the resumed replay with the latched
/reward_model, and carries on acting, and a clean shutdown checkpoints every step it took.

Marked slow (about 35 s on two busy cores): tests/ros/test_launcher_recovery.py covers the
same resume through `seqrank up`'s respawn in the default run.
"""

from __future__ import annotations

import os
import re
import signal
import threading

import pytest
import torch

from tests.ros.suite import Probe, logs, running_nodes

INTERVAL = 4  # checkpoint every 4 policy steps


def _progress(path) -> dict:
    return torch.load(path, weights_only=True)["progress"]


def _wait(probe, predicate, timeout: float, what: str, tmp_path) -> None:
    try:
        probe.wait_for(predicate, timeout, what)
    except AssertionError as exc:
        raise AssertionError(f"{exc}\n{logs(tmp_path)}") from None


@pytest.mark.slow
def test_policy_resumes_after_sigkill(ros_env, tmp_path) -> None:
    from seqrank_core.checkpoint import policy_checkpoint_path
    from seqrank_core.reward_model import RewardModel as CoreRewardModel
    from seqrank_interfaces.msg import RewardModel, Transition
    from seqrank_ros.launcher import Launcher
    from seqrank_ros.node_utils import LATCHED
    from seqrank_ros.validation import REWARD_MODEL_FORMAT

    data = tmp_path / "data"
    ckpt = policy_checkpoint_path(data)
    params = {
        "sim": {"ros__parameters": {"real_time_factor": 0.0}},
        "policy": {"ros__parameters": {"checkpoint_interval_steps": INTERVAL, "task.max_steps": 3,
                                       "dqn.learning_starts": 4, "dqn.batch_size": 4}},
    }
    with running_nodes(["sim", "motion", "policy"], tmp_path, params, data_dir=data) as first:
        probe = Probe("policy_checkpoint_probe")
        lock = threading.Lock()
        seen: list[Transition] = []

        def on_transition(msg: Transition) -> None:
            with lock:
                seen.append(msg)

        probe.node.create_subscription(Transition, "/policy/transition", on_transition, 100)
        second = None
        try:
            # Two checkpoints, so the resumed step count is clearly not a first write.
            _wait(probe, lambda: ckpt.is_file() and _progress(ckpt)["total_steps"] >= 2 * INTERVAL,
                  90, f"a checkpoint at step >= {2 * INTERVAL}", tmp_path)
            os.kill(first.pid("policy"), signal.SIGKILL)
            probe.wait_for(lambda: not first.alive()["policy"], 10, "the policy process to die")
            saved = _progress(ckpt)
            with lock:
                before = list(seen)
            assert saved["total_steps"] % INTERVAL == 0 and saved["total_steps"] >= 2 * INTERVAL

            # What the preference node would have latched: the restarted policy must pick it up.
            model_pub = probe.node.create_publisher(RewardModel, "/reward_model", LATCHED)
            model = CoreRewardModel(10, 8, seed=0)
            model_pub.publish(RewardModel(version=1, format=REWARD_MODEL_FORMAT, obs_dim=10, n_actions=8,
                                          ensemble_size=1, weights=model.to_bytes()))

            env = {**os.environ, "SEQRANK_DATA_DIR": str(data)}
            log = tmp_path / "logs" / "policy.log"
            first_run = len(log.read_text())
            second = Launcher(["policy"], tmp_path / "params.yaml", tmp_path / "logs", env=env,
                              max_restarts=0, echo=lambda _m: None)  # appends to the same log
            second.start()
            _wait(probe, lambda: len(seen) >= len(before) + 4, 90, "transitions from the restarted policy",
                  tmp_path)
            text = log.read_text()[first_run:]
            resumed = re.search(r"resumed from (\S+): step (\d+), episode (\d+), replay (\d+) transitions", text)
            assert resumed and resumed.group(1) == str(ckpt), text
            assert int(resumed.group(2)) == saved["total_steps"]  # not 0
            assert int(resumed.group(4)) == saved["total_steps"]  # every step is in the replay
            # The latched model relabels the whole resumed replay (and later steps).
            relabelled = [int(n) for n in re.findall(r"reward model v1: relabelled (\d+) transitions", text)]
            assert relabelled and relabelled[0] >= saved["total_steps"], text
            with lock:
                after = seen[len(before):]
            # No episode number is reused, even those published after the checkpoint.
            assert min(t.episode for t in after) > max(t.episode for t in before)
            assert any(t.learned_reward != 0.0 for t in after)
            assert second.alive()["policy"] and first.alive() == {"sim": True, "motion": True, "policy": False}
            second.stop()  # a clean shutdown checkpoints every step taken, not just the last interval
            with lock:
                published = len(seen) - len(before)
            assert _progress(ckpt)["total_steps"] >= saved["total_steps"] + published
        finally:
            if second is not None:
                second.stop()
            probe.close()


def test_a_corrupt_checkpoint_stops_the_node_unless_told_to_start_fresh(ros_env, tmp_path) -> None:
    """Exit 1 naming the file by default (hours of robot learning are not discarded silently);
    ``on_bad_checkpoint: fresh`` moves the file aside and starts over."""
    import subprocess
    import sys
    import time

    from seqrank_core.checkpoint import policy_checkpoint_path

    procs = {}
    for mode in ("fail", "fresh"):
        ckpt = policy_checkpoint_path(tmp_path / mode)
        ckpt.parent.mkdir(parents=True)
        ckpt.write_bytes(b"PK\x03\x04 this is not a checkpoint any more")
        cmd = [sys.executable, "-m", "seqrank_ros.nodes.policy_node", "--ros-args", "-r", f"__node:=policy_{mode}",
               "-p", f"data_dir:={tmp_path / mode}", "-p", f"on_bad_checkpoint:={mode}"]
        procs[mode] = subprocess.Popen(cmd, env=ros_env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    out, _ = procs["fail"].communicate(timeout=90)
    bad = policy_checkpoint_path(tmp_path / "fail")
    assert procs["fail"].returncode == 1, out
    assert f"policy checkpoint {bad}: unreadable" in out and "on_bad_checkpoint: fresh" in out, out
    assert "Traceback" not in out and bad.read_bytes().startswith(b"PK"), out  # left as it was

    fresh = procs["fresh"]
    try:
        deadline = time.monotonic() + 90
        moved = list((tmp_path / "fresh" / "policy").glob("checkpoint.pt.bad-*"))
        while not moved and fresh.poll() is None and time.monotonic() < deadline:
            time.sleep(0.2)
            moved = list((tmp_path / "fresh" / "policy").glob("checkpoint.pt.bad-*"))
        time.sleep(1.0)  # past the constructor: the node is up
        assert fresh.poll() is None, fresh.communicate()[0]
        fresh.send_signal(signal.SIGINT)
        out, _ = fresh.communicate(timeout=30)
    finally:
        if fresh.poll() is None:
            fresh.kill()
    assert len(moved) == 1 and moved[0].read_bytes().startswith(b"PK"), out
    assert f"moved it to {moved[0]} and starting over" in out, out
    # It took no step, so its shutdown wrote no checkpoint (a later start still finds none).
    assert not policy_checkpoint_path(tmp_path / "fresh").exists() and fresh.returncode == 0, out
