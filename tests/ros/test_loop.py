"""The full loop over real DDS: sim, motion, policy, preference and teacher in five processes.

The teacher answers through the preference services; the preference node trains the reward
model after N answers and publishes it latched; the policy relabels and keeps acting.
"""

from __future__ import annotations

import math
import time

import pytest

from tests.ros.suite import Probe, logs, running_nodes

N_ANSWERS = 4  # answers per reward update, small so the test sees an update quickly


@pytest.fixture(scope="module")
def loop(ros_env, tmp_path_factory):
    tmp = tmp_path_factory.mktemp("loop")
    params = {
        "sim": {"ros__parameters": {"real_time_factor": 0.0}},
        "preference": {"ros__parameters": {"answers_per_update": N_ANSWERS, "segment.length": 3,
                                           "reward.max_epochs": 20}},
        "policy": {"ros__parameters": {"dqn.learning_starts": 8, "dqn.batch_size": 8}},
        "teacher": {"ros__parameters": {"period": 0.05}},
    }
    with running_nodes(["sim", "motion", "policy", "preference", "teacher"], tmp, params) as launcher:
        probe = Probe("loop_test_probe")
        from seqrank_interfaces.msg import Preference, RewardModel, Transition
        from seqrank_ros.node_utils import LATCHED

        from diagnostic_msgs.msg import DiagnosticArray

        seen = {"transitions": [], "answers": [], "models": [], "diagnostics": set()}
        probe.node.create_subscription(
            DiagnosticArray, "/diagnostics",
            lambda m: seen["diagnostics"].update(s.name for s in m.status), 50)
        probe.node.create_subscription(Transition, "/policy/transition", seen["transitions"].append, 100)
        probe.node.create_subscription(Preference, "/preference/answers", seen["answers"].append, 100)
        probe.node.create_subscription(RewardModel, "/reward_model", seen["models"].append, LATCHED)
        yield probe, seen, tmp, launcher
        probe.close()


def test_teacher_answers_train_a_reward_model_the_policy_uses(loop) -> None:
    probe, seen, tmp, launcher = loop
    from seqrank_interfaces.srv import GetStatus

    try:
        probe.wait_for(lambda: len(seen["models"]) >= 1, 240, "a reward model on /reward_model")
    except AssertionError as exc:
        raise AssertionError(f"{exc}\n{logs(tmp)}") from None
    model = seen["models"][-1]
    assert model.version >= 1 and len(model.weights) > 1000
    assert model.obs_dim == 10 and model.n_actions == 8
    assert model.feedback_count >= N_ANSWERS and model.pair_count >= model.feedback_count - 1

    status = probe.call(GetStatus, "/preference/status", GetStatus.Request())
    assert status.method == "root"
    assert status.feedback_count >= N_ANSWERS and status.reward_model_version >= 1
    assert status.efficiency == pytest.approx(status.pair_count / status.feedback_count, rel=1e-5)
    # The probe may have joined late: the answers before the model can have gone out before its
    # subscriptions matched (volatile topics), so wait for some it did see. The teacher goes on.
    probe.wait_for(lambda: len(seen["answers"]) >= 1, 60, "an answer on /preference/answers")
    probe.wait_for(lambda: len(seen["transitions"]) >= 6, 60, "6 transitions on /policy/transition")
    answers = list(seen["answers"])
    assert answers and all(a.source == "teacher:oracle" and 1 <= a.label <= 4 for a in answers)
    assert all(a.left.length == 3 and len(a.left.true_rewards) == 3 for a in answers)
    # Display extras kept from the transitions: the state after the segment and the arm's joints.
    assert all(len(a.right.next_observation) == 10 and len(a.right.joint_positions) == 18 for a in answers)

    transitions = list(seen["transitions"])
    assert len(transitions) >= 6
    t = transitions[-1]
    assert len(t.observation) == 10 and all(math.isfinite(v) for v in t.observation)
    assert 0 <= t.action < 8 and t.has_true_reward and len(t.joint_positions) == 6
    # After the update the policy reports learned rewards from the model it received.
    from rclpy.time import Time  # noqa: F401  (import check only)
    probe.wait_for(lambda: any(tr.learned_reward != 0.0 for tr in seen["transitions"]), 120,
                   "a transition with a learned reward")
    assert all(launcher.alive().values()), launcher.alive()


def test_bad_transitions_do_not_reach_the_collector(loop) -> None:
    probe, _, tmp, launcher = loop
    from seqrank_interfaces.msg import Transition

    pub = probe.node.create_publisher(Transition, "/policy/transition", 10)
    probe.wait_for(lambda: pub.get_subscription_count() >= 1, 30, "the preference node's subscription")
    log = tmp / "logs" / "preference.log"
    before = log.read_text().count("transition ignored")
    bad = (Transition(episode=99_999, step=0, observation=[math.nan] * 10, action=1),
           Transition(episode=99_999, step=0, observation=[0.0] * 3, action=1),
           Transition(episode=99_999, step=0, observation=[0.0] * 10, action=200))
    sent = [-math.inf]

    def refused() -> bool:
        # Sent again every second until refused: the publisher may see the subscription before
        # the subscriber has matched it (a message sent then is lost), and the node logs a
        # refusal at most once in 5 s.
        if log.read_text().count("transition ignored") > before:
            return True
        if time.monotonic() - sent[0] > 1.0:
            for msg in bad:
                pub.publish(msg)
            sent[0] = time.monotonic()
        return False

    probe.wait_for(refused, 30, "the preference node to log a refused transition")
    assert all(launcher.alive().values())


def test_every_node_publishes_diagnostics(loop) -> None:
    probe, seen, _, _ = loop
    expected = {"/sim", "/motion", "/policy", "/preference", "/teacher"}
    probe.wait_for(lambda: expected <= seen["diagnostics"], 30, f"/diagnostics from {expected}")
