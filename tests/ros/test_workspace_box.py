"""The motion node never sends a push whose tool path leaves the workspace box.

A sim node and a motion node run in their own processes for the module, the motion node with a
box whose +y side runs 15 cm from the spawn area's middle (``planner.tool_box_y``). A push toward
that side is aborted with the reason and no trajectory goes out: the probe in the test process
subscribes to the controller topic itself and, as the control, sees the trajectory of a push
that stays inside the box. Waits are barriers (the result, sim time on /joint_states), never sleeps.
"""

from __future__ import annotations

import threading

import numpy as np
import pytest

from tests.ros.suite import Probe, current_state_qos, logs, running_nodes

JTC = "/scaled_joint_trajectory_controller/joint_trajectory"
NAMES = ["shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint", "wrist_1_joint",
         "wrist_2_joint", "wrist_3_joint"]
BOX_Y = (-0.40, 0.15)
BLOCK = (-0.475, 0.14)  # in the spawn area; a +y push of 5 cm ends the tip at y = 0.155


class _Watch:
    """The sim's joints with their sim-time stamp, and every trajectory sent to the arm."""

    def __init__(self, probe: Probe) -> None:
        from sensor_msgs.msg import JointState
        from trajectory_msgs.msg import JointTrajectory

        self.q, self.stamp, self.trajectories = None, 0.0, []
        self._lock = threading.Lock()

        def on_js(msg) -> None:
            idx = {n: i for i, n in enumerate(msg.name)}
            with self._lock:
                self.q = np.array([msg.position[idx[n]] for n in NAMES])
                self.stamp = msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec

        probe.node.create_subscription(JointState, "/joint_states", on_js, current_state_qos())  # the current one
        self.jtc = probe.node.create_subscription(JointTrajectory, JTC, self.trajectories.append, 10)

    def joints(self) -> np.ndarray:
        with self._lock:
            return self.q.copy()


@pytest.fixture(scope="module")
def arm(ros_env, tmp_path_factory):
    tmp = tmp_path_factory.mktemp("workspace_box")
    params = {"sim": {"ros__parameters": {"real_time_factor": 1.0}},
              "motion": {"ros__parameters": {"planner.tool_box_y": list(BOX_Y)}}}
    with running_nodes(["sim", "motion"], tmp, params):
        probe = Probe("workspace_box_probe")
        try:
            watch = _Watch(probe)
            try:
                probe.wait_for(lambda: watch.q is not None, 60, "the sim's /joint_states")
                # The motion node's trajectory publisher has matched ours: a trajectory it sent
                # would reach this probe as surely as the sim.
                probe.wait_for(lambda: watch.jtc.get_publisher_count() > 0, 60, "the motion node's publisher")
            except AssertionError as exc:
                raise AssertionError(f"{exc}\n{logs(tmp)}") from None
            yield probe, watch, tmp
        finally:
            probe.close()


def _place_block(probe: Probe) -> None:
    from geometry_msgs.msg import Point
    from seqrank_interfaces.srv import ResetEpisode

    reset = probe.call(ResetEpisode, "/sim/reset_episode", ResetEpisode.Request(
        use_given_poses=True, block_position=Point(x=BLOCK[0], y=BLOCK[1]),
        target_position=Point(x=-0.45, y=-0.1)))
    assert reset.success, reset.message


def _push(probe: Probe, heading: int, distance: float = 0.05):
    from seqrank_ros.node_utils import RaceFreeActionClient  # rclpy's can drop a goal response (rclpy#1123)
    from seqrank_interfaces.action import Push

    client = RaceFreeActionClient(probe.node, Push, "/motion/push")
    try:
        assert client.wait_for_server(timeout_sec=30), "no /motion/push server"
        future = client.send_goal_async(Push.Goal(heading_bin=heading, distance=distance))
        probe.wait_for(future.done, 30, "the goal response")
        handle = future.result()
        assert handle.accepted, "the goal was rejected before planning"
        result = handle.get_result_async()
        probe.wait_for(result.done, 90, "the push result")
        return result.result().status, result.result().result
    finally:
        client.destroy()


def _sim_seconds(probe: Probe, watch: _Watch, seconds: float) -> None:
    start = watch.stamp
    probe.wait_for(lambda: watch.stamp >= start + seconds, 30 + 5 * seconds, f"{seconds} s of sim time")


def test_a_push_leaving_the_box_is_aborted_and_nothing_reaches_the_arm(arm) -> None:
    from action_msgs.msg import GoalStatus

    probe, watch, tmp = arm
    _place_block(probe)
    _sim_seconds(probe, watch, 0.5)  # the block's pose after the reset reaches the motion node
    q0, sent = watch.joints(), len(watch.trajectories)
    status, result = _push(probe, heading=2)  # +y, toward the box's near side
    assert status == GoalStatus.STATUS_ABORTED and not result.success, result.message
    assert result.message.startswith("refused: ") and "the push phase would take the pusher tip" in result.message
    assert "outside the workspace box (x [-0.9, -0.1] y [-0.4, 0.15] z [0.005, 0.3] m in base)" in result.message
    _sim_seconds(probe, watch, 1.5)  # a trajectory sent anyway would be under way by now
    assert len(watch.trajectories) == sent, "a trajectory was sent for a refused push"
    assert np.max(np.abs(watch.joints() - q0)) < 2e-3, f"the arm moved: {q0} -> {watch.joints()}"
    assert "push refused, nothing sent to the arm" in (tmp / "logs" / "motion.log").read_text(errors="replace")


def test_a_push_inside_the_box_is_sent(arm) -> None:
    """The control: the same block pushed along -x stays inside the box, and its trajectory is
    the one message the probe sees."""
    probe, watch, _ = arm
    _place_block(probe)
    _sim_seconds(probe, watch, 0.5)
    sent = len(watch.trajectories)
    status, result = _push(probe, heading=4)  # -x: the tip stays at y = 0.14
    assert result.success, result.message
    assert len(watch.trajectories) == sent + 1
