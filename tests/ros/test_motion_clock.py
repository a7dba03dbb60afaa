"""The motion node's push deadline against the node clock: a clock going back, a clock racing ahead.

A clock that goes back (the arm's driver restarted) ends the push in flight at once:

A respawned sim starts its clock at 0 and knows nothing of the trajectory in flight; a motion
node that waited for that push's deadline on the old clock held the action, refusing every
goal, until the new clock caught up (140 s once in the chaos test). Here the test is the driver:
/clock, /joint_states and /block_pose from a probe, the arm never moving; once the push's
trajectory is out, the clock jumps back and the push must end promptly, aborted, saying why.

A clock racing ahead (a sim at hundreds of times real time) must not time out a push whose arm
arrives: the node-clock margin is then a few milliseconds of wall time, and 16 % of a soak's pushes
failed that way, the next one planned from joints the arm had left (docs/benchmarks.md, soak).
"""

from __future__ import annotations

import subprocess
import sys
import threading
import time

from tests import processes
from tests.ros.suite import Probe


def test_a_clock_that_goes_back_ends_the_push_in_flight(ros_env, tmp_path) -> None:
    from geometry_msgs.msg import PoseStamped
    from rclpy.action import ActionClient
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import JointState
    from trajectory_msgs.msg import JointTrajectory

    from seqrank_core.robot import HOME_Q, JOINT_NAMES, WORKSPACE_CENTER
    from seqrank_interfaces.action import Push
    from seqrank_ros import names
    from seqrank_ros.conversions import sec_to_time

    probe = Probe("motion_clock_probe")
    node = probe.node
    clock_pub = node.create_publisher(Clock, "/clock", 10)
    joints_pub = node.create_publisher(JointState, names.JOINT_STATES, 10)
    block_pub = node.create_publisher(PoseStamped, names.BLOCK_POSE, 10)
    trajectories: list[JointTrajectory] = []
    node.create_subscription(JointTrajectory, names.JTC_TOPIC, trajectories.append, 10)
    from diagnostic_msgs.msg import DiagnosticArray

    motion_diag: list[str] = []
    node.create_subscription(DiagnosticArray, "/diagnostics",
                             lambda m: motion_diag.extend(s.message for s in m.status if s.name == "/motion"), 10)
    sim_time = [1000.0]  # the old driver's clock, well past the push's planned duration
    stop = threading.Event()

    def driver() -> None:  # 100 Hz of wall time; the arm holds HOME_Q whatever it is sent
        while not stop.is_set():
            sim_time[0] += 0.01
            stamp = sec_to_time(sim_time[0])
            clock_pub.publish(Clock(clock=stamp))
            joints = JointState(name=list(JOINT_NAMES), position=list(HOME_Q))
            joints.header.stamp = stamp  # a driver stamps its joint states (the motion node plans from fresh ones)
            joints_pub.publish(joints)
            block = PoseStamped()
            block.header.stamp, block.header.frame_id = stamp, "base"
            block.pose.position.x, block.pose.position.y, block.pose.position.z = (*WORKSPACE_CENTER, 0.025)
            block.pose.orientation.w = 1.0
            block_pub.publish(block)
            time.sleep(0.01)

    feeder = threading.Thread(target=driver, daemon=True)
    feeder.start()
    log = open(tmp_path / "motion.log", "w")
    proc = processes.start([sys.executable, "-m", "seqrank_ros.nodes.motion_node", "--ros-args",
                            "-p", "use_sim_time:=true"], env=ros_env, stdout=log, stderr=subprocess.STDOUT)
    client = ActionClient(node, Push, names.PUSH_ACTION)
    try:
        assert client.wait_for_server(timeout_sec=120), (tmp_path / "motion.log").read_text()
        # Also the other way: once the motion node's /diagnostics reach this node, the motion node
        # has matched this participant's endpoints, the goal service's response reader among them.
        # Under two test suites at once, a goal sent on wait_for_server alone once got no response
        # (the server answered before it knew the client's reader; DDS dropped the reply).
        probe.wait_for(lambda: "ready" in motion_diag, 120, "the motion node's diagnostics (ready)")
        handle_future = client.send_goal_async(Push.Goal(heading_bin=0, distance=0.05))
        probe.wait_for(handle_future.done, 60, "the push goal to be answered")
        handle = handle_future.result()
        assert handle.accepted, (tmp_path / "motion.log").read_text()
        result_future = handle.get_result_async()
        probe.wait_for(lambda: bool(trajectories), 60, "the push's trajectory")
        assert not result_future.done()  # the arm does not move: the push waits for it
        sim_time[0] = 1.0  # the driver restarted: its clock begins again
        jumped_at = time.monotonic()
        probe.wait_for(result_future.done, 30, "the push to end after the clock went back")
        assert time.monotonic() - jumped_at < 15
        result = result_future.result().result
        assert not result.success and "jumped back" in result.message, result.message
    finally:
        stop.set()
        feeder.join(timeout=5)
        processes.stop(proc)
        log.close()
        client.destroy()
        probe.close()


def test_a_fast_clock_does_not_time_out_a_push_whose_arm_arrives(ros_env, tmp_path) -> None:
    """The driver's clock runs at 500 x real time; the arm reaches the trajectory's end 0.2 s of
    wall time after the trajectory came (some 100 s of its clock, far past the node-clock
    deadline of duration + settle + margin). The push must succeed."""
    from geometry_msgs.msg import PoseStamped
    from rclpy.action import ActionClient
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import JointState
    from trajectory_msgs.msg import JointTrajectory

    from seqrank_core.robot import HOME_Q, JOINT_NAMES, WORKSPACE_CENTER
    from seqrank_interfaces.action import Push
    from seqrank_ros import names
    from seqrank_ros.conversions import sec_to_time

    probe = Probe("motion_fast_clock_probe")
    node = probe.node
    clock_pub = node.create_publisher(Clock, "/clock", 10)
    joints_pub = node.create_publisher(JointState, names.JOINT_STATES, 10)
    block_pub = node.create_publisher(PoseStamped, names.BLOCK_POSE, 10)
    trajectories: list[tuple[float, JointTrajectory]] = []
    node.create_subscription(JointTrajectory, names.JTC_TOPIC,
                             lambda m: trajectories.append((time.monotonic(), m)), 10)
    from diagnostic_msgs.msg import DiagnosticArray

    motion_diag: list[str] = []
    node.create_subscription(DiagnosticArray, "/diagnostics",
                             lambda m: motion_diag.extend(s.message for s in m.status if s.name == "/motion"), 10)
    sim_time = [100.0]
    stop = threading.Event()

    def driver() -> None:  # every 10 ms of wall time, 5 s of the driver's clock
        while not stop.is_set():
            sim_time[0] += 5.0
            stamp = sec_to_time(sim_time[0])
            clock_pub.publish(Clock(clock=stamp))
            q = list(HOME_Q)
            if trajectories and time.monotonic() - trajectories[-1][0] > 0.2:
                q = list(trajectories[-1][1].points[-1].positions)  # arrived, late in wall time
            joints = JointState(name=list(JOINT_NAMES), position=q)
            joints.header.stamp = stamp
            joints_pub.publish(joints)
            block = PoseStamped()
            block.header.stamp, block.header.frame_id = stamp, "base"
            block.pose.position.x, block.pose.position.y, block.pose.position.z = (*WORKSPACE_CENTER, 0.025)
            block.pose.orientation.w = 1.0
            block_pub.publish(block)
            time.sleep(0.01)

    feeder = threading.Thread(target=driver, daemon=True)
    feeder.start()
    log = open(tmp_path / "motion.log", "w")
    proc = processes.start([sys.executable, "-m", "seqrank_ros.nodes.motion_node", "--ros-args",
                            "-p", "use_sim_time:=true"], env=ros_env, stdout=log, stderr=subprocess.STDOUT)
    client = ActionClient(node, Push, names.PUSH_ACTION)
    try:
        assert client.wait_for_server(timeout_sec=120), (tmp_path / "motion.log").read_text()
        probe.wait_for(lambda: "ready" in motion_diag, 120, "the motion node's diagnostics (ready)")
        handle_future = client.send_goal_async(Push.Goal(heading_bin=0, distance=0.05))
        probe.wait_for(handle_future.done, 60, "the push goal to be answered")
        handle = handle_future.result()
        assert handle.accepted, (tmp_path / "motion.log").read_text()
        result_future = handle.get_result_async()
        probe.wait_for(result_future.done, 60, "the push's result")
        result = result_future.result().result
        assert result.success, result.message
        assert len(trajectories) == 1
    finally:
        stop.set()
        feeder.join(timeout=5)
        processes.stop(proc)
        log.close()
        client.destroy()
        probe.close()
