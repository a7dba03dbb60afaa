"""The sim node's bursts as fast as possible (``fast_burst``): which slices of physics are a
burst, and the parameter's bounds; and the publishes soon after a push's end (``fast_followup``).
The pushes themselves run through bursts and follow-ups in every test of the suite that runs the
sim at ``real_time_factor`` 0 (tests/ros/test_loop.py, test_arms.py, ...)."""

from __future__ import annotations

import numpy as np
import pytest


def test_a_slice_is_a_burst_while_a_trajectory_runs_and_for_the_hold_after_it() -> None:
    from seqrank_ros.nodes.sim_node import slice_steps
    from seqrank_core.robot import HOME_Q
    from sim.controller import TrajectoryFollower

    follower = TrajectoryFollower(HOME_Q)
    follower.reset(HOME_Q, time=0.0)
    tick, burst, hold, dt = 10, 125, 0.5, 0.004
    # Just after a reset the arm holds one point at t=0: the hold after it is still a burst,
    # one that ends with the hold (0.3 s left: 75 steps).
    assert slice_steps(follower, 0.2, tick, burst, hold, dt) == 75
    assert slice_steps(follower, 0.6, tick, burst, hold, dt) == tick  # at rest: plain ticks
    q1 = HOME_Q + np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.02])
    follower.set_trajectory([0.0, 1.0], [HOME_Q, q1], None, start_time=5.0)  # runs 5.0 to 6.0
    # A trajectory stamped to start later is bursted up to (the motion node's start at once).
    assert slice_steps(follower, 4.9, tick, burst, hold, dt) == burst
    assert slice_steps(follower, 5.0, tick, burst, hold, dt) == burst
    assert slice_steps(follower, 5.99, tick, burst, hold, dt) == burst
    # Settling: the last burst stops where the hold ends (6.5), and is at least a tick.
    assert slice_steps(follower, 6.3, tick, burst, hold, dt) == 50
    assert slice_steps(follower, 6.3 + 50 * dt, tick, burst, hold, dt) == tick  # the hold is over
    assert slice_steps(follower, 6.49, tick, burst, hold, dt) == tick  # 3 steps left: a tick
    assert slice_steps(follower, 6.5, tick, burst, hold, dt) == tick
    # Bursts off (fast_burst 0, or a real-time factor > 0: burst_steps is the tick).
    assert slice_steps(follower, 5.5, tick, tick, 0.0, dt) == tick
    assert slice_steps(follower, 5.5, tick, tick, hold, dt) == tick


def test_slice_lengths_are_ticks_at_real_time_and_bursts_as_fast_as_possible() -> None:
    from seqrank_ros.nodes.sim_node import SimNodeConfig, slice_lengths

    dt = 0.004
    assert slice_lengths(SimNodeConfig(real_time_factor=1.0), dt) == (1, 1)  # 250 Hz /clock: 4 ms
    assert slice_lengths(SimNodeConfig(real_time_factor=2.0, clock_rate=125.0), dt) == (2, 2)
    assert slice_lengths(SimNodeConfig(real_time_factor=0.0), dt) == (10, 125)  # 40 ms ticks, 0.5 s bursts
    assert slice_lengths(SimNodeConfig(real_time_factor=0.0, fast_burst=0.0), dt) == (10, 10)  # bursts off
    assert slice_lengths(SimNodeConfig(real_time_factor=0.0, fast_burst=0.02), dt) == (10, 10)  # at least a tick


def test_fast_burst_is_bounded() -> None:
    from seqrank_ros.nodes.sim_node import SimNodeConfig

    assert SimNodeConfig().fast_burst == 0.5
    assert SimNodeConfig(fast_burst=0.0).fast_burst == 0.0
    for bad in (-0.1, 2.5, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="fast_burst must be in"):
            SimNodeConfig(fast_burst=bad)


def test_followup_publishes_come_sooner_then_back_off_to_the_cap() -> None:
    from seqrank_ros.nodes.sim_node import SimNodeConfig, next_gap

    cap_gap = 0.01  # max_publish_rate 100
    gaps, gap = [], 0.001  # the first gap after the push's end (published at once) or a reset
    for _ in range(6):
        gaps.append(gap)
        gap = next_gap(gap, cap_gap)
    assert gaps == pytest.approx([0.001, 0.002, 0.004, 0.008, 0.01, 0.01])
    assert next_gap(cap_gap, cap_gap) == cap_gap  # the cap alone (fast_followup 0) stays the cap
    assert next_gap(0.0, 0.0) == 0.0  # at real time: every message at its rate
    assert SimNodeConfig().fast_followup == 0.1
    for bad in (-0.001, 0.2, float("nan")):
        with pytest.raises(ValueError, match="fast_followup must be in"):
            SimNodeConfig(fast_followup=bad)


def test_as_fast_as_possible_an_idle_arm_waits_for_the_next_publish() -> None:
    from seqrank_ros.nodes.sim_node import idle_wait

    gap = 0.01  # the cap's (or a follow-up's) wall gap
    assert idle_wait(True, True, 0.003, gap) == pytest.approx(0.007)  # until the next publish
    assert idle_wait(True, True, 0.02, gap) == 0.0  # due already: step and publish now
    assert idle_wait(False, True, 0.003, gap) == 0.0  # a trajectory or its hold: bursts go on
    assert idle_wait(True, False, 0.003, gap) == 0.0  # at a real-time factor: the clock rules


def test_an_idle_sim_steps_one_tick_a_clock_and_a_trajectory_ends_the_wait(ros_env, tmp_path) -> None:
    """Real DDS, the sim alone as fast as possible with the arm at rest: consecutive /clock
    messages are one fast_tick apart (no unseen ticks between them), and a trajectory sent to
    the resting arm still runs at once, in bursts, to its end."""
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import JointState
    from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint
    from builtin_interfaces.msg import Duration

    from tests.ros.suite import Probe, running_nodes

    params = {"sim": {"ros__parameters": {"real_time_factor": 0.0, "max_publish_rate": 50.0}}}
    with running_nodes(["sim"], tmp_path, params):
        probe = Probe("idle_probe")
        try:
            clocks: list[float] = []
            joints: dict = {}
            probe.node.create_subscription(Clock, "/clock", lambda m: clocks.append(m.clock.sec + 1e-9 * m.clock.nanosec), 100)

            def on_js(m):
                joints["q"] = dict(zip(m.name, m.position))
            probe.node.create_subscription(JointState, "/joint_states", on_js, 10)
            probe.wait_for(lambda: len(clocks) > 60 and "q" in joints, 60, "60 clock messages")
            gaps = np.diff(np.array(clocks[-40:]))  # the arm at rest (the reset's hold long over)
            assert np.median(gaps) == pytest.approx(0.04, abs=1e-6), gaps
            pub = probe.node.create_publisher(JointTrajectory, "/scaled_joint_trajectory_controller/joint_trajectory", 10)
            probe.wait_for(lambda: pub.get_subscription_count() > 0, 20, "the sim's JTC subscription")
            q = dict(joints["q"])
            target = q["shoulder_pan_joint"] + 0.2
            msg = JointTrajectory(joint_names=list(q))
            msg.points = [JointTrajectoryPoint(positions=[target if n == "shoulder_pan_joint" else v for n, v in q.items()],
                                               time_from_start=Duration(sec=2))]
            pub.publish(msg)
            probe.wait_for(lambda: abs(joints["q"]["shoulder_pan_joint"] - target) < 0.01, 30,
                           "the arm at rest to run the trajectory to its end")
        finally:
            probe.close()
