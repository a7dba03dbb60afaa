"""The sim node as a ur_robot_driver stand-in, and the /motion/push action, over real DDS.

One sim node and one motion node run in their own processes for the whole module; a plain
JointTrajectory publisher and an action client in the test process drive them.
"""

from __future__ import annotations

import math
import time
from collections import deque

import numpy as np
import pytest

from tests.ros.suite import Probe, current_state_qos, logs, running_nodes

JTC = "/scaled_joint_trajectory_controller/joint_trajectory"
NAMES = ["shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint", "wrist_1_joint",
         "wrist_2_joint", "wrist_3_joint"]


@pytest.fixture(scope="module")
def suite(ros_env, tmp_path_factory):
    tmp = tmp_path_factory.mktemp("arm")
    params = {"sim": {"ros__parameters": {"real_time_factor": 1.0}},
              "motion": {"ros__parameters": {"result_timeout": 2.0}}}
    with running_nodes(["sim", "motion"], tmp, params) as launcher:
        probe = Probe("arm_test_probe")
        from sensor_msgs.msg import JointState
        from geometry_msgs.msg import PoseStamped

        # Latest joints and block with their sim-time stamps, and the recent joints: waits below go
        # by sim time, which a loaded machine slows down along with everything the sim does.
        state = {"q": None, "block": None, "n": 0, "stamp": 0.0, "block_stamp": 0.0, "history": deque(maxlen=400)}

        def on_js(msg):
            idx = {n: i for i, n in enumerate(msg.name)}
            q = np.array([msg.position[idx[n]] for n in NAMES])
            stamp = msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec
            state["history"].append((stamp, q))
            state["q"], state["stamp"] = q, stamp
            state["n"] += 1

        def on_block(msg):
            state["block"] = np.array([msg.pose.position.x, msg.pose.position.y])
            state["block_stamp"] = msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec

        # Best effort, the last few: the probe's view of the arm is the current one.
        probe.node.create_subscription(JointState, "/joint_states", on_js, current_state_qos())
        probe.node.create_subscription(PoseStamped, "/block_pose", on_block, current_state_qos())
        try:
            probe.wait_for(lambda: state["q"] is not None and state["block"] is not None, 60,
                           "the sim's /joint_states and /block_pose")
        except AssertionError:
            probe.close()
            raise AssertionError(logs(tmp))
        yield probe, state, tmp, launcher
        probe.close()


def _wait_sim(probe, state, seconds: float) -> None:
    """Until /joint_states stamped ``seconds`` of sim time after the latest one arrive."""
    start = state["stamp"]
    probe.wait_for(lambda: state["stamp"] >= start + seconds, 30 + 5 * seconds, f"{seconds} s of sim time")


def _at_rest(probe, state, hold: float = 0.3, tol: float = 2e-4) -> np.ndarray:
    """The joints once they have stayed within ``tol`` for ``hold`` s of sim time: a snapshot
    taken while the arm still settles would make the "it did not move" checks fail."""
    def still() -> bool:
        history = list(state["history"])
        if not history or history[0][0] > history[-1][0] - hold:
            return False
        last = history[-1][1]
        return all(np.max(np.abs(q - last)) < tol for t, q in history if t >= history[-1][0] - hold)

    probe.wait_for(still, 30, "the arm to come to rest")
    return state["q"].copy()


def _moving(probe, state, q0: np.ndarray, what: str) -> None:
    """Until the arm has left ``q0`` (it is mid-trajectory), rather than sleeping for a wall time."""
    probe.wait_for(lambda: np.max(np.abs(state["q"] - q0)) > 0.02, 30, what)


def _count(tmp, text: str, node: str = "sim") -> int:
    return (tmp / "logs" / f"{node}.log").read_text(errors="replace").count(text)


STOPPED = "empty trajectory: stopping the arm"  # the sim's log line when it takes a stop
PAUSED = "pause: holding"  # ... and when it takes a pause


class Timeline:
    """Wall times of a real-time test's steps, with the joints and the sim time then, and the sim
    log's own time of the lines it waits for: when a command lands late, the assertion says
    which hop took the time (the probe seeing the motion, the call, or the sim taking it)."""

    def __init__(self, state, tmp) -> None:
        self.state, self.tmp, self.t0, self.rows = state, tmp, time.time(), []

    def mark(self, what: str) -> None:
        q = self.state["q"]
        self.rows.append(f"{time.time() - self.t0:7.3f} s  {what}: joint 0 at {q[0]:+.4f} rad, "
                         f"state stamped {self.state['stamp']:.3f} s")

    def __str__(self) -> str:
        lines = [f"{self.t0:.3f} + ..."] + self.rows
        for line in (self.tmp / "logs" / "sim.log").read_text(errors="replace").splitlines():
            if STOPPED in line or PAUSED in line or "resume" in line:
                try:
                    at = float(line.split("]")[1].strip(" ["))  # [LEVEL] [wall time] [sim]: ...
                except (IndexError, ValueError):
                    continue
                if at >= self.t0:
                    lines.append(f"{at - self.t0:7.3f} s  sim log: {line.split(': ', 1)[-1]}")
        return "\n".join(lines)


def _trajectory(q_target, t, names=NAMES, velocities=None):
    from builtin_interfaces.msg import Duration
    from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

    msg = JointTrajectory(joint_names=list(names))
    point = JointTrajectoryPoint(positions=[float(v) for v in q_target],
                                 time_from_start=Duration(sec=int(t), nanosec=int((t % 1) * 1e9)))
    if velocities is not None:
        point.velocities = velocities
    msg.points = [point]
    return msg


def test_joint_states_by_name_at_the_driver_rate(suite) -> None:
    """125 Hz of the node's clock: consecutive stamps 8 ms apart (load-independent)."""
    probe, state, _, _ = suite
    from sensor_msgs.msg import JointState

    stamps: list[float] = []
    sub = probe.node.create_subscription(
        JointState, "/joint_states",
        lambda m: stamps.append(m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec), 50)
    probe.wait_for(lambda: len(stamps) > 40, 30, "40 joint states")
    probe.node.destroy_subscription(sub)
    gaps = np.diff(np.array(stamps))
    assert np.median(gaps) == pytest.approx(1 / 125, abs=1e-3), np.median(gaps)


def test_plain_joint_trajectory_moves_the_arm_in_any_joint_order(suite) -> None:
    probe, state, _, _ = suite
    from trajectory_msgs.msg import JointTrajectory

    pub = probe.node.create_publisher(JointTrajectory, JTC, 10)
    probe.wait_for(lambda: pub.get_subscription_count() > 0, 20, "the sim's JTC subscription")
    q0 = state["q"].copy()
    target = q0.copy()
    target[0] += 0.15
    target[5] -= 0.2
    order = [5, 3, 0, 1, 4, 2]  # joint names shuffled: the sim maps by name
    pub.publish(_trajectory(target[order], 1.0, names=[NAMES[i] for i in order]))
    probe.wait_for(lambda: np.max(np.abs(state["q"] - target)) < 0.01, 30, "the arm to reach the goal")
    probe.node.destroy_publisher(pub)


@pytest.mark.parametrize("case", ["nan", "unknown_joint", "missing_joint", "over_limit", "too_fast"])
def test_bad_trajectories_are_refused_and_the_arm_holds(suite, case) -> None:
    probe, state, tmp, launcher = suite
    from trajectory_msgs.msg import JointTrajectory

    pub = probe.node.create_publisher(JointTrajectory, JTC, 10)
    probe.wait_for(lambda: pub.get_subscription_count() > 0, 20, "the sim's JTC subscription")
    q0 = _at_rest(probe, state)  # the last test's motion has settled
    target = q0 + 0.1
    names = list(NAMES)
    t = 1.0
    if case == "nan":
        target[2] = math.nan
    elif case == "unknown_joint":
        names[3] = "wrist_9_joint"
    elif case == "missing_joint":
        names, target = names[:5], target[:5]
    elif case == "over_limit":
        target[2] = 3.5  # elbow beyond +-pi
    elif case == "too_fast":
        target[0] += 1.0
        t = 0.1  # 11 rad/s on the shoulder, above pi rad/s
    log = tmp / "logs" / "sim.log"
    refused_before = log.read_text().count("trajectory refused")
    pub.publish(_trajectory(target, t, names=names))
    probe.wait_for(lambda: log.read_text().count("trajectory refused") > refused_before, 30,
                   f"the sim to log the refusal of a {case} trajectory")
    _wait_sim(probe, state, 1.2)  # a trajectory wrongly taken as well would be under way by now
    assert np.max(np.abs(state["q"] - q0)) < 2e-3, f"the arm moved on a refused {case} trajectory"
    assert launcher.alive()["sim"]
    probe.node.destroy_publisher(pub)


def test_empty_trajectory_stops_the_arm(suite) -> None:
    probe, state, tmp, _ = suite
    from trajectory_msgs.msg import JointTrajectory

    pub = probe.node.create_publisher(JointTrajectory, JTC, 10)
    probe.wait_for(lambda: pub.get_subscription_count() > 0, 20, "the sim's JTC subscription")
    q0 = _at_rest(probe, state)
    target = q0.copy()
    target[0] -= 0.4
    timeline = Timeline(state, tmp)
    # 10 s: the stop lands mid-way even when a loaded machine delays it by seconds; the test does
    # not wait for the end, so the length costs nothing (it did fail once with 4 s).
    pub.publish(_trajectory(target, 10.0))
    timeline.mark("trajectory published")
    _moving(probe, state, q0, "the arm to start along the trajectory")
    timeline.mark("the probe sees the arm moving")
    stops = _count(tmp, STOPPED)
    pub.publish(JointTrajectory(joint_names=list(NAMES)))
    timeline.mark("empty trajectory published")
    probe.wait_for(lambda: _count(tmp, STOPPED) > stops, 30, "the sim to take the empty trajectory")
    timeline.mark("the sim's log says it stopped")
    _wait_sim(probe, state, 0.5)  # the arm settles on the setpoint it held at the stop
    q_stop = state["q"].copy()
    timeline.mark("0.5 s of sim time later")
    _wait_sim(probe, state, 1.5)
    assert np.max(np.abs(state["q"] - q_stop)) < 5e-3, f"the arm kept moving after an empty trajectory\n{timeline}"
    assert abs(state["q"][0] - target[0]) > 0.05, f"the arm reached the goal despite the stop\n{timeline}"
    probe.node.destroy_publisher(pub)


def test_reset_episode_refuses_bad_poses_and_places_good_ones(suite) -> None:
    probe, _, _, _ = suite
    from geometry_msgs.msg import Point
    from seqrank_interfaces.srv import ResetEpisode

    bad = probe.call(ResetEpisode, "/sim/reset_episode",
                     ResetEpisode.Request(use_given_poses=True, block_position=Point(x=math.nan),
                                          target_position=Point(x=0.0)))
    assert not bad.success and "finite" in bad.message
    far = probe.call(ResetEpisode, "/sim/reset_episode",
                     ResetEpisode.Request(use_given_poses=True, block_position=Point(x=5.0, y=0.0),
                                          target_position=Point(x=-0.45, y=0.0)))
    assert not far.success and "outside" in far.message
    ok = probe.call(ResetEpisode, "/sim/reset_episode", ResetEpisode.Request(seed=3))
    assert ok.success and ok.block_pose.header.frame_id == "base"
    again = probe.call(ResetEpisode, "/sim/reset_episode", ResetEpisode.Request(seed=3))
    assert again.block_pose.pose.position.x == pytest.approx(ok.block_pose.pose.position.x)


def _push(probe, heading: int, distance: float = 0.05, state_stamp: float = 0.0, on_feedback=None):
    from seqrank_ros.conversions import sec_to_time
    from seqrank_ros.node_utils import RaceFreeActionClient  # rclpy's can drop a goal response (rclpy#1123)
    from seqrank_interfaces.action import Push

    # One client per probe (the module's suite), not one per push: each new client's first goal
    # can lose its response while the server's writer is still matching the client's reader
    # (DDS discovery, rmw_fastrtps#418), and a resent goal would be a second push.
    client = getattr(probe, "push_client", None)
    if client is None:
        client = probe.push_client = RaceFreeActionClient(probe.node, Push, "/motion/push")
        assert client.wait_for_server(timeout_sec=30), "no /motion/push server"
    phases = []

    def feedback(f):
        phases.append(f.feedback.phase)
        if on_feedback is not None:
            on_feedback(f.feedback.phase)

    future = client.send_goal_async(Push.Goal(heading_bin=heading, distance=distance,
                                              state_stamp=sec_to_time(state_stamp)),
                                    feedback_callback=feedback)
    probe.wait_for(future.done, 30, "the goal response")
    handle = future.result()
    if not handle.accepted:
        return None, phases
    result = handle.get_result_async()
    probe.wait_for(result.done, 60, "the push result")
    return result.result().result, phases


def test_push_action_moves_the_block_along_the_heading(suite) -> None:
    probe, state, _, _ = suite
    from seqrank_interfaces.srv import ResetEpisode

    from seqrank_interfaces.action import Push

    # The phases as the feedback topic carries them. rclpy's ActionClient forgets a goal's
    # feedback callback once its result is in, and the topic and the result service are
    # separate channels: on a fast machine the result was often handled first (the probe spins
    # two threads) and the last feedback never reached the client's callback.
    topic = "/motion/push/_action/feedback"
    phases: list[str] = []
    probe.node.create_subscription(Push.Impl.FeedbackMessage, topic, lambda m: phases.append(m.feedback.phase), 10)
    probe.wait_for(lambda: probe.node.count_publishers(topic) > 0, 30, "the motion node's feedback publisher")
    reset = probe.call(ResetEpisode, "/sim/reset_episode", ResetEpisode.Request(seed=11))
    # Stamped after the reset: the last pose before it can carry the reset's own stamp.
    stamp = reset.block_pose.header.stamp.sec + 1e-9 * reset.block_pose.header.stamp.nanosec
    probe.wait_for(lambda: state["block_stamp"] > stamp, 30, "a /block_pose after the reset")
    before = state["block"].copy()
    result, _ = _push(probe, heading=2)  # +y
    assert result is not None and result.success, result.message if result else "rejected"
    done = state["stamp"]  # the block settled before the result: a pose stamped after this shows it
    probe.wait_for(lambda: state["block_stamp"] > done, 30, "a /block_pose after the push")
    moved = state["block"] - before
    # The cube's yaw is random, so it may slide sideways a little; it must go along +y.
    assert 0.03 <= moved[1] <= 0.07 and abs(moved[0]) < 0.03, moved
    assert result.block_displacement.y == pytest.approx(moved[1], abs=0.01)
    # The node announces every phase, settling last, before the result.
    probe.wait_for(lambda: "settling" in phases, 30, f"the push's last feedback (so far {phases})")
    assert "planning" in phases and [p for p in phases if p != "planning"] == [
        "approach", "descend", "push", "retreat", "settling"], phases  # each once, in order


def test_finished_goals_leave_the_action_status_after_result_timeout(suite) -> None:
    """The server forgets a finished goal after ``result_timeout`` (2 s here): every kept goal
    is in each status message, and rclpy's default of 900 s let that message grow to thousands
    of goals over a long run. rclpy drops expired goals without publishing, so the next goal's
    status shows it; a later push is tried while a loaded machine has not expired it yet."""
    probe, _, _, _ = suite
    from action_msgs.msg import GoalStatusArray

    listed: list[list[bytes]] = []
    probe.node.create_subscription(GoalStatusArray, "/motion/push/_action/status",
                                   lambda m: listed.append([bytes(s.goal_info.goal_id.uuid) for s in m.status_list]), 10)
    result, _ = _push(probe, heading=6)
    assert result is not None, "the push was rejected"
    probe.wait_for(lambda: any(listed), 30, "a status listing the goal")
    first = listed[-1][-1]
    for attempt in range(4):
        time.sleep(3.0)  # past the 2 s result_timeout: the property under test is a duration
        listed.clear()
        result, _ = _push(probe, heading=2 if attempt % 2 == 0 else 6)
        assert result is not None, "the push was rejected"
        probe.wait_for(lambda: any(listed), 30, "a status listing the new goal")
        if first not in listed[-1]:
            return
    raise AssertionError(f"the first goal is still listed after 4 more pushes: {len(listed[-1])} goals kept")


def test_bad_push_goals_are_rejected(suite) -> None:
    probe, _, _, launcher = suite
    for heading, distance, stamp in ((9, 0.05, 0.0), (1, math.nan, 0.0), (1, 5.0, 0.0), (1, 0.05, -3.0)):
        result, _ = _push(probe, heading, distance, state_stamp=stamp)
        assert result is None, f"goal heading {heading} distance {distance} state_stamp {stamp} was accepted"
    assert launcher.alive()["motion"]


def test_a_goal_is_planned_from_a_state_as_new_as_its_state_stamp(suite) -> None:
    """A goal stamped with the state its client chose from is planned from joints and a block
    pose at least that new: stamped 1.5 s of sim time ahead, the arm starts moving only once
    the sim has got there (at real time, at least 1 s of wall time later, a bound a loaded
    machine only lengthens; the sim catches up at most 0.5 s), and the push then succeeds.
    Stamped with the state the probe holds, it starts at once (the rule the policy node uses)."""
    probe, state, _, _ = suite
    _at_rest(probe, state)
    started: list[float] = []

    def on_feedback(phase: str) -> None:
        if phase != "planning" and not started:
            started.append(time.monotonic())

    ahead = state["block_stamp"] + 1.5
    sent = time.monotonic()
    result, _ = _push(probe, heading=0, state_stamp=ahead, on_feedback=on_feedback)
    assert result is not None and result.success, result.message if result else "rejected"
    assert started and started[0] - sent >= 1.0, f"the push started {started[0] - sent if started else None} s after the goal"
    _at_rest(probe, state)
    started.clear()
    sent = time.monotonic()
    result, _ = _push(probe, heading=4, state_stamp=state["block_stamp"], on_feedback=on_feedback)
    assert result is not None and result.success, result.message if result else "rejected"
    assert started, "no feedback past planning"


def test_dashboard_pause_resume_and_stop(suite) -> None:
    probe, state, tmp, _ = suite
    from std_msgs.msg import Bool, Float64
    from std_srvs.srv import Trigger
    from trajectory_msgs.msg import JointTrajectory
    from seqrank_ros.node_utils import LATCHED

    scaling, running = [], []
    probe.node.create_subscription(Float64, "/speed_scaling_state_broadcaster/speed_scaling",
                                   lambda m: scaling.append(m.data), current_state_qos())  # as the joints
    probe.node.create_subscription(Bool, "/io_and_status_controller/robot_program_running",
                                   lambda m: running.append(m.data), LATCHED)
    probe.wait_for(lambda: running and running[-1] is True, 30, "latched robot_program_running")
    pub = probe.node.create_publisher(JointTrajectory, JTC, 10)
    probe.wait_for(lambda: pub.get_subscription_count() > 0, 20, "the sim's JTC subscription")
    q0 = _at_rest(probe, state)
    target = q0.copy()
    target[0] += 0.3
    timeline = Timeline(state, tmp)
    # Slow (8 s), so that the pause lands mid-way even when a loaded machine delays it by
    # seconds (it did once with 4 s; the timeline in the message says where the time went).
    pub.publish(_trajectory(target, 8.0))
    timeline.mark("trajectory published")
    _moving(probe, state, q0, "the arm to start along the trajectory")
    timeline.mark("the probe sees the arm moving")
    assert probe.call(Trigger, "/dashboard_client/pause", Trigger.Request()).success
    timeline.mark("the pause call returned")
    # Scaling 0 comes with the states published after the pause; then the arm holds.
    probe.wait_for(lambda: scaling and scaling[-1] == 0.0, 30, "speed scaling 0 while paused")
    timeline.mark("the probe sees speed scaling 0")
    _wait_sim(probe, state, 0.5)
    q_paused = state["q"].copy()
    timeline.mark("0.5 s of sim time later")
    _wait_sim(probe, state, 1.0)
    assert np.max(np.abs(state["q"] - q_paused)) < 5e-3, f"the arm moved while paused\n{timeline}"
    assert scaling[-1] == 0.0
    assert abs(q_paused[0] - target[0]) > 0.05, f"the pause landed at the trajectory's end\n{timeline}"
    assert probe.call(Trigger, "/dashboard_client/play", Trigger.Request()).success
    probe.wait_for(lambda: abs(state["q"][0] - target[0]) < 0.01, 30, "the resumed trajectory to finish")
    probe.wait_for(lambda: scaling[-1] == 100.0, 30, "speed scaling 100 after play")
    assert probe.call(Trigger, "/dashboard_client/stop", Trigger.Request()).success
    probe.wait_for(lambda: running[-1] is False, 30, "robot_program_running to become false")
    q_stopped = _at_rest(probe, state)
    refused = _count(tmp, "trajectory refused")
    pub.publish(_trajectory(q_stopped + 0.1, 1.0))
    probe.wait_for(lambda: _count(tmp, "trajectory refused") > refused, 30, "the stopped sim to refuse a trajectory")
    _wait_sim(probe, state, 1.5)  # a trajectory wrongly taken as well would be done by now
    assert np.max(np.abs(state["q"] - q_stopped)) < 5e-3, "a stopped program executed a trajectory"
    assert probe.call(Trigger, "/dashboard_client/play", Trigger.Request()).success
    probe.wait_for(lambda: running[-1] is True, 30, "the program to run again")
    probe.node.destroy_publisher(pub)


def test_cancelling_a_push_stops_the_arm(suite) -> None:
    probe, state, tmp, _ = suite
    from seqrank_ros.node_utils import RaceFreeActionClient  # rclpy's can drop a goal response (rclpy#1123)
    from seqrank_interfaces.action import Push
    from seqrank_interfaces.srv import ResetEpisode

    probe.call(ResetEpisode, "/sim/reset_episode", ResetEpisode.Request(seed=5))
    client = RaceFreeActionClient(probe.node, Push, "/motion/push")
    assert client.wait_for_server(timeout_sec=30)
    phases: list[str] = []
    q0 = _at_rest(probe, state)
    goal = client.send_goal_async(Push.Goal(heading_bin=4, distance=0.05),
                                  feedback_callback=lambda f: phases.append(f.feedback.phase))
    probe.wait_for(goal.done, 30, "the goal response")
    handle = goal.result()
    assert handle.accepted
    # Mid-approach: the trajectory is out and the arm on its way (not a wall-clock guess).
    probe.wait_for(lambda: "approach" in phases, 30, "the approach phase")
    _moving(probe, state, q0, "the arm to start the approach")
    stops = _count(tmp, STOPPED)
    cancel = handle.cancel_goal_async()
    probe.wait_for(cancel.done, 30, "the cancel response")
    result = handle.get_result_async()
    probe.wait_for(result.done, 30, "the cancelled result")
    assert not result.result().result.success and "cancel" in result.result().result.message
    # The result and the stop (a JointTrajectory to the sim) travel apart: wait for the sim's.
    probe.wait_for(lambda: _count(tmp, STOPPED) > stops, 30, "the sim to take the motion node's stop")
    _wait_sim(probe, state, 0.5)
    q = state["q"].copy()
    _wait_sim(probe, state, 1.0)
    assert np.max(np.abs(state["q"] - q)) < 5e-3, "the arm kept moving after the cancel"
