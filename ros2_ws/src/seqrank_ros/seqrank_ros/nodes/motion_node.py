"""motion node: the /motion/push action server.

Reads /joint_states (by name) and /block_pose, plans the push with
``seqrank_core.motion.PushPlanner``, sends the trajectory on the joint trajectory controller's
topic and watches the joints until the arm has arrived. It uses only the UR driver's
interfaces, so it runs unchanged against ``ur_robot_driver`` on a real arm.

A push whose pusher tip would leave the workspace box (parameters ``planner.tool_box_x/y/z``,
checked by the planner on every sampled point) is aborted with the reason and nothing is sent.
"""

from __future__ import annotations

import array
import math
import threading
import time
from dataclasses import dataclass

import numpy as np
from builtin_interfaces.msg import Duration as DurationMsg
from diagnostic_msgs.msg import DiagnosticStatus
from geometry_msgs.msg import PoseStamped
from rclpy.action import ActionServer, CancelResponse, GoalResponse
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup, ReentrantCallbackGroup
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from seqrank_core.motion import MotionConfig, OutsideWorkspaceError, PushPlanner, UnreachableError
from seqrank_core.robot import JOINT_NAMES
from seqrank_interfaces.action import Push
from seqrank_ros.conversions import clock_sec, time_to_sec, yaw_of
from seqrank_ros import names, trace, trajectory_cdr
from seqrank_ros.node_utils import Diagnostics, InThread, run_node
from seqrank_ros.params import declare_config
from seqrank_ros.validation import check_pose, check_push_goal, check_speed_scaling, ur5_joint_positions


@dataclass(frozen=True)
class MotionNodeConfig:
    """Parameters of the motion node."""

    default_distance: float = 0.05
    """Block displacement of a push when the goal's distance is <= 0 (m)."""
    max_distance: float = 0.20
    """Longest push a goal may ask for (m)."""
    goal_tolerance: float = 0.02
    """Largest joint error (rad) at the end for the push to count as arrived."""
    settle_time: float = 0.3
    """Time to wait after the trajectory's end for the block to come to rest (s, node clock)."""
    timeout_margin: float = 3.0
    """Extra seconds past the planned duration before the push fails as a timeout: node-clock
    seconds past the planned end and, as well, wall seconds since the trajectory was sent. The
    wall floor matters only under a sim faster than real time: there 3 sim seconds are some 30
    ms of wall time, less than a loaded machine may take to deliver the arm's last joint states,
    and 16 % of a soak's pushes (735 of 4,639, sim at 50-130x) failed as timeouts with the arm
    arriving; the next push was then planned from joints the arm had already left. At real time
    (a real arm) the node-clock deadline is the later one, so nothing changes there."""
    state_timeout: float = 5.0
    """How long to wait for /joint_states and for a /block_pose stamped after the goal came (or
    at or after its ``state_stamp``), and
    at the end for one stamped after the arm arrived (s, wall clock)."""
    result_timeout: float = 30.0
    """How long (s) the action server keeps a finished goal for its client to fetch the result.
    Every kept goal is listed in each /motion/push/_action/status message, so rclpy's default of
    900 s made that message grow to thousands of entries at a few pushes a second (the status
    topic was most of a 30-minute soak's bag, and the recorder's memory grew with it)."""

    def __post_init__(self) -> None:
        for name in ("default_distance", "max_distance", "goal_tolerance", "timeout_margin", "state_timeout",
                     "result_timeout"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be > 0, got {value}")
        if self.default_distance > self.max_distance:
            raise ValueError(f"default_distance {self.default_distance} > max_distance {self.max_distance}")


#: Longest wait (s, wall) between two looks at the clock and the arm's state in a push; a joint
#: state or block pose that arrives ends the wait at once.
POLL_S = 0.005


def trajectory_msg(traj) -> JointTrajectory:
    """The JointTrajectory of a planned ``motion.JointTrajectory`` (positions, velocities, times
    from start; header stamp 0: start now), built with array.array sequences (rclpy stores them as
    they are) and one rounding of all times: 0.7 of the time of a point-by-point build from lists
    (a push has some 350 points)."""
    ns = np.round(np.asarray(traj.t, dtype=np.float64) * 1e9).astype(np.int64)
    secs, nsecs = (ns // 1_000_000_000).tolist(), (ns % 1_000_000_000).tolist()
    q = np.ascontiguousarray(traj.q, dtype=np.float64)
    qd = np.ascontiguousarray(traj.qd, dtype=np.float64)
    points = []
    for i in range(len(secs)):
        point = JointTrajectoryPoint()
        point.positions = array.array("d", q[i].tobytes())
        point.velocities = array.array("d", qd[i].tobytes())
        point.time_from_start = DurationMsg(sec=secs[i], nanosec=nsecs[i])
        points.append(point)
    msg = JointTrajectory(joint_names=list(JOINT_NAMES))
    msg.points = points
    return msg


def trajectory_bytes(traj) -> bytes:
    """The CDR bytes of :func:`trajectory_msg`'s message for ``traj``, written by numpy
    (``trajectory_cdr.encode``; rclpy reads them back as that very message): what the motion
    node publishes, 0.03 against 1.6 ms for building the message and serialising it
    (docs/benchmarks.md)."""
    return trajectory_cdr.encode((0, 0), list(JOINT_NAMES), traj.t, traj.q, traj.qd)


class MotionNode(Node):
    def __init__(self) -> None:
        super().__init__("motion")
        self.config = declare_config(self, MotionNodeConfig)
        self.motion = declare_config(self, MotionConfig, prefix="planner.")
        self.planner = PushPlanner(self.motion)
        self._lock = threading.Lock()
        # Notified on every joint state and block pose: the push thread waits on it for fresh
        # state instead of polling (at most POLL_S between looks at the clock either way).
        self._fresh = threading.Condition(self._lock)
        self._q: np.ndarray | None = None
        self._q_stamp = -math.inf  # node-clock stamp of the joints in _q
        self._q_count = 0  # joint states taken so far (_state: one taken after the goal came)
        self._block: PoseStamped | None = None
        self._speed_scaling = 100.0
        self._busy = False
        self._counts = {"succeeded": 0, "failed": 0, "rejected": 0, "dropped": 0, "outside_box": 0}
        self._failures: dict[str, int] = {}  # failed pushes by kind (_failure_kind), in diagnostics
        group = ReentrantCallbackGroup()  # the action: its execute callback waits for the arm
        # The state topics in one mutually exclusive group: each message is taken and handled
        # in arrival order. In the reentrant group two executor threads (rclpy's multi-threaded
        # executor, which this node used before the EventsExecutor) could take two joint
        # states and finish them out of order, leaving _q older than the newest message; under
        # a sim at 50-130x real time a 30 ms wall lag is seconds of arm motion, and 1 % of the
        # soak's pushes were planned from such joints and refused by the controller.
        state = MutuallyExclusiveCallbackGroup()
        # The arm's interfaces under this node's namespace (names.in_arm): under `seqrank up
        # --arms K` the motion node of arm k runs in /arm<k>, beside that arm's driver (or sim).
        namespace = self.get_namespace()

        def arm(name: str) -> str:
            return names.in_arm(name, namespace)

        self.create_subscription(JointState, arm(names.JOINT_STATES), self._on_joints, 10, callback_group=state)
        self.create_subscription(PoseStamped, arm(names.BLOCK_POSE), self._on_block, 10, callback_group=state)
        self.create_subscription(Float64, arm(names.SPEED_SCALING),
                                 self._on_scaling, 10, callback_group=state)
        self._traj_pub = self.create_publisher(JointTrajectory, arm(names.JTC_TOPIC), 10)
        self._server = ActionServer(self, Push, arm(names.PUSH_ACTION), execute_callback=self._execute,
                                    goal_callback=self._on_goal, cancel_callback=lambda _g: CancelResponse.ACCEPT,
                                    callback_group=group, result_timeout=max(1, round(self.config.result_timeout)))
        Diagnostics(self, self._diagnostics)

    # -- inputs -------------------------------------------------------------------------------------
    def _on_joints(self, msg: JointState) -> None:
        try:
            q = ur5_joint_positions(msg)
        except ValueError as exc:  # a malformed message keeps the last good state
            self._drop(f"/joint_states: {exc}")
            return
        trace.mark("motion.joints")  # when the executor takes it: the push coroutine's poll holds it up
        if q is not None:  # None: another device's joints on the topic
            with self._lock:
                self._q = q
                self._q_stamp = time_to_sec(msg.header.stamp)
                self._q_count += 1
                self._fresh.notify_all()

    def _on_block(self, msg: PoseStamped) -> None:
        try:
            check_pose(msg, names.BLOCK_POSE)
        except ValueError as exc:
            self._drop(str(exc))
            return
        with self._lock:
            self._block = msg
            self._fresh.notify_all()

    def _on_scaling(self, msg: Float64) -> None:
        try:
            self._speed_scaling = check_speed_scaling(msg.data)
        except ValueError as exc:
            self._drop(str(exc))

    def _drop(self, reason: str) -> None:
        self._counts["dropped"] += 1
        self.get_logger().warning(f"message dropped: {reason}", throttle_duration_sec=5.0)

    def _on_goal(self, goal: Push.Goal) -> GoalResponse:
        trace.mark("motion.goal")
        try:
            check_push_goal(goal, self.config.max_distance)
        except ValueError as exc:
            self._counts["rejected"] += 1
            self.get_logger().error(f"push goal rejected: {exc}")
            return GoalResponse.REJECT
        with self._lock:  # reserved here, not in execute: two goals arriving together both saw idle
            if self._busy:
                self._counts["rejected"] += 1
                self.get_logger().error("push goal rejected: a push is already running")
                return GoalResponse.REJECT
            self._busy = True
        return GoalResponse.ACCEPT

    def _state(self, after: float, joints_after: int | None = None) -> tuple[np.ndarray, PoseStamped] | None:
        """Joints and a /block_pose both stamped at or after node time ``after``: a push is
        planned from a view of the block taken once the goal came, never from one before a reset
        or before the operator placed the block (the policy's observations follow the same rule),
        and from the arm where it is now, not from joints received before a reset (which puts
        the sim's arm home at once).

        With ``joints_after`` (the joint-state count when the goal came) the joints must also be
        taken after that: this node's clock can lag the arm's (a busy machine, a sim far faster
        than real time), so a joint state stamped after this node's "now" could still be one from
        before an episode's reset. Planned from it, the push was refused by the controller (0.8 %
        of the pushes under `seqrank up` with the sim publishing 50 states a wall second), and each
        refusal then waited out the push's timeout.

        A goal with a ``state_stamp`` (the stamp of the observation its client chose from) asks
        for joints and a pose at least that new instead, with no count: the sim stamps every
        state after a reset later than every state before it, so they are not from before a
        reset the client saw, and the arm's newest state usually qualifies at once (the wait
        for the next joint state was 3.3 ms of an 18.5 ms push through the node suite)."""
        deadline = time.monotonic() + self.config.state_timeout
        with self._fresh:
            while True:
                if (self._q is not None and self._block is not None and self._q_stamp >= after
                        and time_to_sec(self._block.header.stamp) >= after
                        and (joints_after is None or self._q_count > joints_after)):
                    return self._q.copy(), self._block
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    return None
                self._fresh.wait(min(remaining, POLL_S))

    # -- the action ----------------------------------------------------------------------------------
    async def _execute(self, handle) -> Push.Result:
        """The push runs in a thread of its own (it waits for the arm's joint states and poses),
        while this node's one executor thread goes on taking them (run_node's EventsExecutor)."""
        return await InThread(self._execute_push, handle, name="push")

    def _execute_push(self, handle) -> Push.Result:
        try:  # _busy was set when the goal was accepted
            result = self._push(handle)
        finally:
            self._busy = False
        self._counts["succeeded" if result.success else "failed"] += 1
        if not result.success:
            kind = _failure_kind(result.message)
            self._failures[kind] = self._failures.get(kind, 0) + 1
        return result

    def _push(self, handle) -> Push.Result:
        goal: Push.Goal = handle.request
        trace.mark("motion.execute")
        result = Push.Result()
        feedback = Push.Feedback(phase="planning", progress=0.0)
        handle.publish_feedback(feedback)
        observed_at = time_to_sec(goal.state_stamp)
        if observed_at > 0.0:
            # The client says which state it chose from: one at least that new will do, and the
            # arm's newest usually is (the one that ended the last push), so nothing is waited for.
            asked_at, joints_seen, since = observed_at, None, f"at or after the goal's state_stamp {observed_at:.3f} s"
        else:
            asked_at = clock_sec(self.get_clock())
            with self._lock:
                joints_seen = self._q_count
            since = "after the goal"
        state = self._state(asked_at, joints_seen)
        if state is None:
            handle.abort()
            with self._lock:
                have_block, have_q = self._block is not None, self._q is not None
                block_fresh = have_block and time_to_sec(self._block.header.stamp) >= asked_at
            if not (have_block and have_q):
                result.message = "no /joint_states or /block_pose received; is the arm driver running?"
            elif not block_fresh:
                result.message = (f"no /block_pose stamped {since} within {self.config.state_timeout:.0f} s "
                                  "(is perception running, and stamping its poses?)")
            else:
                result.message = (f"no /joint_states stamped {since} within {self.config.state_timeout:.0f} s "
                                  "(is the driver publishing, with stamps on the node's clock?)")
            return result
        q0, block = state
        trace.mark("motion.state")
        result.block_pose_before = block.pose
        distance = goal.distance if goal.distance > 0 else self.config.default_distance
        block_xy = np.array([block.pose.position.x, block.pose.position.y])
        try:
            # As in sim.env: the push starts prepush_margin short of the block face.
            traj = self.planner.plan_push(q0, block_xy, int(goal.heading_bin),
                                          distance)
        except OutsideWorkspaceError as exc:  # nothing is sent: the box fences the tool
            handle.abort()
            self._counts["outside_box"] += 1
            self.get_logger().warning(f"push refused, nothing sent to the arm: {exc}")
            result.message = f"refused: {exc}"
            return result
        except (UnreachableError, ValueError) as exc:
            handle.abort()
            result.message = f"unreachable: {exc}"
            return result

        trace.mark("motion.planned")
        clock = self.get_clock()
        msg = trajectory_bytes(traj)  # the message's bytes: Publisher.publish sends them as they are
        trace.mark("motion.message")
        start = clock_sec(clock)
        wall_deadline = time.monotonic() + self.config.timeout_margin
        self._traj_pub.publish(msg)  # header stamp 0: start now
        trace.mark("motion.sent")
        duration = traj.duration
        deadline = start + duration + self.config.settle_time + self.config.timeout_margin
        paused_for = 0.0
        last = start
        # A clock that stops (the sim died, /clock lost) must not hang the action forever.
        clock_moved_at = time.monotonic()
        phases = list(traj.phases)  # (name, start time), in order
        reached = 0  # phases announced so far
        arrived = jumped = False
        while True:
            now = clock_sec(clock)
            if now < last:
                # The clock went back: the arm's driver restarted (a respawned sim starts its
                # clock at 0) and knows nothing of this trajectory. Waiting for the old deadline
                # would hold the action, and refuse every goal, until the new clock caught up
                # with it (140 s once, after a sim kill under `seqrank up`).
                jumped = True
                break
            if self._speed_scaling <= 0.0:  # paused on the pendant: the deadline waits too
                paused_for += max(0.0, now - last)
            if now != last:
                clock_moved_at = time.monotonic()
            last = now
            if handle.is_cancel_requested:
                self._traj_pub.publish(JointTrajectory(joint_names=list(JOINT_NAMES)))  # empty = stop
                handle.canceled()
                result.message = "cancelled: arm stopped"
                return result
            elapsed = now - start - paused_for
            # Every phase is announced once, in order, also the ones a slow loop (a loaded
            # machine, a sim far faster than real time) stepped over between two looks.
            while reached < len(phases) and elapsed >= phases[reached][1]:
                feedback = Push.Feedback(phase=phases[reached][0],
                                         progress=float(min(1.0, max(0.0, phases[reached][1] / duration))))
                handle.publish_feedback(feedback)
                reached += 1
            if elapsed > duration and feedback.phase != "settling":
                feedback = Push.Feedback(phase="settling", progress=1.0)
                handle.publish_feedback(feedback)
            if elapsed >= duration + self.config.settle_time:
                with self._lock:
                    q = self._q.copy()
                if np.max(np.abs(q - traj.q[-1])) <= self.config.goal_tolerance:
                    arrived = True
                    break
            stalled = time.monotonic() - clock_moved_at > self.config.state_timeout
            if (now > deadline + paused_for and time.monotonic() > wall_deadline) or stalled or not self.context.ok():
                break
            with self._fresh:  # the next joint state (the clock moves with them), or POLL_S
                self._fresh.wait(POLL_S)
        # The block where it came to rest: a pose taken after the settle time, if one comes
        # (stamped at or after its end; the one that came with the clock that ended it will do).
        trace.mark("motion.arrived")
        with self._lock:
            after = self._block
        if arrived:
            settled = self._state(start + paused_for + duration + self.config.settle_time)
            after = settled[1] if settled is not None else after
        result.block_pose_after = after.pose
        result.block_displacement.x = after.pose.position.x - block.pose.position.x
        result.block_displacement.y = after.pose.position.y - block.pose.position.y
        result.block_displacement.z = after.pose.position.z - block.pose.position.z
        result.duration = max(0.0, clock_sec(clock) - start)
        if not arrived:
            handle.abort()
            with self._lock:
                err = float(np.max(np.abs(self._q - traj.q[-1])))
            why = ("the node clock jumped back (the arm's driver restarted?)" if jumped
                   else "the node clock stopped" if stalled else "timeout")
            result.message = f"{why}: joints {err:.3f} rad from the goal after {result.duration:.1f} s"
            return result
        trace.mark("motion.succeeded")
        handle.succeed()
        result.success = True
        result.message = (f"pushed heading {goal.heading_bin} by {distance:.3f} m; block moved "
                          f"{math.hypot(result.block_displacement.x, result.block_displacement.y):.3f} m, "
                          f"yaw {math.degrees(yaw_of(after.pose) - yaw_of(block.pose)):.1f} deg")
        return result

    def _diagnostics(self):
        have = self._q is not None and self._block is not None
        level = DiagnosticStatus.OK if have else DiagnosticStatus.WARN
        return level, "ready" if have else "waiting for /joint_states and /block_pose", {
            "busy": self._busy, "speed_scaling": self._speed_scaling, **self._counts,
            **{f"failed_{kind}": n for kind, n in sorted(self._failures.items())}}


def _failure_kind(message: str) -> str:
    """A failed push's kind from its result message: ``timeout``, ``unreachable``, ``refused``
    (outside the workspace box), ``cancelled``, ``no_state`` (no fresh joints or block pose),
    ``clock`` (the node clock stopped or jumped back) or ``other``."""
    head = message.split(":", 1)[0].strip()
    if head in ("timeout", "unreachable", "refused", "cancelled"):
        return head
    if message.startswith("no "):
        return "no_state"
    if message.startswith("the node clock"):
        return "clock"
    return "other"


def main(args: list[str] | None = None) -> int:
    return run_node(MotionNode, args=args)


if __name__ == "__main__":
    raise SystemExit(main())
