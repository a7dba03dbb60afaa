"""The motion node's push deadline against the node clock: a clock going back, a clock racing ahead.

A clock that goes back (the arm's driver restarted) ends the push in flight at once. A respawned
sim starts its clock at 0 and knows nothing of the trajectory in flight; a motion node that
waited for that push's deadline on the old clock held the action, refusing every goal, until the
new clock caught up (140 s once in the chaos test).

A clock racing ahead (a sim at hundreds of times real time) must not time out a push whose arm
arrives: the node-clock margin is then a few milliseconds of wall time, and 16 % of a soak's
pushes failed that way, the next one planned from joints the arm had left (docs/benchmarks.md,
soak).

In both the test is the driver: /clock, /joint_states and /block_pose from a probe, every 10 ms
of wall time, and a real motion node process.
"""

from __future__ import annotations

import contextlib
import subprocess
import sys
import threading
import time
from typing import Callable, Iterator

from tests import processes
from tests.ros.suite import Probe


@contextlib.contextmanager
def _driven_motion_node(ros_env, tmp_path, name: str, sim_time: list[float], step_s: float,
                        joints: Callable[[list], list[float]]) -> Iterator[tuple[Probe, Callable]]:
    """A motion node under a fake driver whose clock advances ``step_s`` every 10 ms of wall time
    (``sim_time[0]`` may be set from outside) and whose arm is at ``joints(trajectories)``;
    ``trajectories`` lists (wall time received, JointTrajectory). Yields the probe and
    ``push()``, which sends one goal once the node is ready and returns (result future, trajectories)."""
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import PoseStamped
    from seqrank_ros.node_utils import RaceFreeActionClient  # rclpy's can drop a goal response (rclpy#1123)
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import JointState
    from trajectory_msgs.msg import JointTrajectory

    from seqrank_core.robot import JOINT_NAMES, WORKSPACE_CENTER
    from seqrank_interfaces.action import Push
    from seqrank_ros import names
    from seqrank_ros.conversions import sec_to_time

    probe = Probe(name)
    node = probe.node
    clock_pub = node.create_publisher(Clock, "/clock", 10)
    joints_pub = node.create_publisher(JointState, names.JOINT_STATES, 10)
    block_pub = node.create_publisher(PoseStamped, names.BLOCK_POSE, 10)
    trajectories: list[tuple[float, JointTrajectory]] = []
    node.create_subscription(JointTrajectory, names.JTC_TOPIC, lambda m: trajectories.append((time.monotonic(), m)), 10)
    motion_diag: list[str] = []
    node.create_subscription(DiagnosticArray, "/diagnostics",
                             lambda m: motion_diag.extend(s.message for s in m.status if s.name == "/motion"), 10)
    stop = threading.Event()

    def driver() -> None:
        while not stop.is_set():
            sim_time[0] += step_s
            stamp = sec_to_time(sim_time[0])
            clock_pub.publish(Clock(clock=stamp))
            state = JointState(name=list(JOINT_NAMES), position=joints(trajectories))
            state.header.stamp = stamp  # a driver stamps its joint states (the motion node plans from fresh ones)
            joints_pub.publish(state)
            block = PoseStamped()
            block.header.stamp, block.header.frame_id = stamp, "base"
            block.pose.position.x, block.pose.position.y, block.pose.position.z = (*WORKSPACE_CENTER, 0.025)
            block.pose.orientation.w = 1.0
            block_pub.publish(block)
            time.sleep(0.01)

    feeder = threading.Thread(target=driver, daemon=True)
    feeder.start()
    log_path = tmp_path / "motion.log"
    log = open(log_path, "w")
    proc = processes.start([sys.executable, "-m", "seqrank_ros.nodes.motion_node", "--ros-args",
                            "-p", "use_sim_time:=true"], env=ros_env, stdout=log, stderr=subprocess.STDOUT)
    client = RaceFreeActionClient(node, Push, names.PUSH_ACTION)

    def push():
        assert client.wait_for_server(timeout_sec=120), log_path.read_text()
        # Also the other way: once the motion node's /diagnostics reach this node, the motion node
        # has matched this participant's endpoints, the goal service's response reader among them.
        # Under two test suites at once, a goal sent on wait_for_server alone once got no response
        # (the server answered before it knew the client's reader; DDS dropped the reply).
        probe.wait_for(lambda: "ready" in motion_diag, 120, "the motion node's diagnostics (ready)")
        handle_future = client.send_goal_async(Push.Goal(heading_bin=0, distance=0.05))
        probe.wait_for(handle_future.done, 60, "the push goal to be answered")
        handle = handle_future.result()
        assert handle.accepted, log_path.read_text()
        return handle.get_result_async(), trajectories

    try:
        yield probe, push
    finally:
        stop.set()
        feeder.join(timeout=5)
        processes.stop(proc)
        log.close()
        client.destroy()
        probe.close()


def test_a_clock_that_goes_back_ends_the_push_in_flight(ros_env, tmp_path) -> None:
    """The arm never moves; once the push's trajectory is out, the clock jumps back and the push
    must end promptly, aborted, saying why."""
    from seqrank_core.robot import HOME_Q

    sim_time = [1000.0]  # the old driver's clock, well past the push's planned duration
    with _driven_motion_node(ros_env, tmp_path, "motion_clock_probe", sim_time, 0.01,
                             lambda _trajectories: list(HOME_Q)) as (probe, push):
        result_future, trajectories = push()
        probe.wait_for(lambda: bool(trajectories), 60, "the push's trajectory")
        assert not result_future.done()  # the arm does not move: the push waits for it
        sim_time[0] = 1.0  # the driver restarted: its clock begins again
        jumped_at = time.monotonic()
        probe.wait_for(result_future.done, 30, "the push to end after the clock went back")
        assert time.monotonic() - jumped_at < 15
        result = result_future.result().result
        assert not result.success and "jumped back" in result.message, result.message


def test_a_fast_clock_does_not_time_out_a_push_whose_arm_arrives(ros_env, tmp_path) -> None:
    """The driver's clock runs at 500 x real time; the arm reaches the trajectory's end 0.2 s of
    wall time after the trajectory came (some 100 s of its clock, far past the node-clock
    deadline of duration + settle + margin). The push must succeed."""
    from seqrank_core.robot import HOME_Q

    def arm(trajectories: list) -> list[float]:
        if trajectories and time.monotonic() - trajectories[-1][0] > 0.2:
            return list(trajectories[-1][1].points[-1].positions)  # arrived, late in wall time
        return list(HOME_Q)

    with _driven_motion_node(ros_env, tmp_path, "motion_fast_clock_probe", [100.0], 5.0, arm) as (probe, push):
        result_future, trajectories = push()
        probe.wait_for(result_future.done, 60, "the push's result")
        result = result_future.result().result
        assert result.success, result.message
        assert len(trajectories) == 1
