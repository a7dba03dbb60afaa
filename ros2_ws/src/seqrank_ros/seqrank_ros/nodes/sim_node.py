"""sim node: the MuJoCo UR-5 as a drop-in stand-in for ``ur_robot_driver``.

It steps ``sim.SimArm`` (the same physics and trajectory follower the gymnasium env uses),
publishes /clock and the driver's topics, executes JointTrajectory messages with the joint
trajectory controller's semantics, and offers the dashboard services and /sim/reset_episode.
Physics runs in its own thread; ROS callbacks take the same lock.
"""

from __future__ import annotations

import math
import sys
import threading
import time
from dataclasses import dataclass

import numpy as np
from diagnostic_msgs.msg import DiagnosticStatus
from rclpy.node import Node
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool, Float64
from std_srvs.srv import Trigger
from rclpy.serialization import deserialize_message
from trajectory_msgs.msg import JointTrajectory

from seqrank_core.robot import JOINT_NAMES
from seqrank_interfaces.srv import ResetEpisode
from seqrank_ros import names, trace, trajectory_cdr
from seqrank_ros.conversions import pose_msg, sec_to_time, time_to_sec, yaw_quat_wxyz
from seqrank_ros.node_utils import LATCHED, Diagnostics, run_node, stream_qos
from seqrank_ros.params import declare_config
from seqrank_ros.validation import check_trajectory_limits, urdf_joint_limits


@dataclass(frozen=True)
class SimNodeConfig:
    """Parameters of the sim node."""

    profile: str = "nominal"
    """Scene profile: ``nominal`` (pre-training), ``shifted`` or ``real`` (the stand-in for the
    authors' arm); ``sim/profiles.py`` defines them."""
    real_time_factor: float = 1.0
    """Sim seconds per wall second; 0 runs as fast as possible."""
    joint_state_rate: float = 125.0
    """Rate of /joint_states and the pose topics, in Hz of the node's clock (the driver's 125 Hz)."""
    clock_rate: float = 250.0
    """Rate of /clock in Hz of sim time (physics runs in between)."""
    fast_tick: float = 0.04
    """Sim seconds stepped between two /clock messages when real_time_factor is 0 and the arm is
    at rest: the loop then waits for the next publish (or a command) instead of stepping ticks
    nobody sees (``idle_wait``), so the sim time runs at fast_tick a publish while idle."""
    fast_burst: float = 0.5
    """When real_time_factor is 0, while a trajectory runs and for this long after its end (the
    settling a push waits for): sim seconds of physics one tick steps, in one call (``SimArm.step``
    loops them in C through ``mujoco.rollout``, bit-identical to stepping one by one), instead of
    fast_tick. Fewer Python ticks per push leave the GIL and the cores to the node's callbacks
    and to the other nodes: 1.31x the push rate of sim + motion + policy (docs/benchmarks.md).
    A trajectory or a stop that comes during a burst starts at its end, as one that comes during
    a tick starts at the tick's end. 0 turns bursts off. Unused at a real-time factor > 0."""
    fast_followup: float = 0.1
    """When running faster than real time, the wall gap (s) before the second publish after a
    push's last burst or a reset; it doubles with each publish up to the cap's 1 /
    max_publish_rate. The state that ends a burst, and the scene after a reset, go out at once,
    past the cap. 0 turns that off too: the cap alone.

    At 1 ms (the default before) the next publishes followed 1, 2, 4 and 8 ms later, for a goal
    that waited for a joint state taken after it. The policy's goals now carry the stamp of the
    state they were chosen from (``Push.Goal.state_stamp``) and wait for nothing, so those
    publishes only cost the subscribers' CPU: at 0.1 s a loop of pushes publishes little more
    than each push's end, 1.21x the pushes of the whole suite in 100 s of the demo's
    fine-tuning (3,529 and 3,076 against 2,998 and 2,440, alternating) and 1.07x sim + motion +
    policy (docs/benchmarks.md). A client that sends goals with no stamp waits for the next
    publish after its goal: up to 0.1 s here."""
    pose_rate: float = 30.0
    """Rate of /block_pose, /target_pose and /sim/block_pose_true in Hz of the node's clock (a camera's rate)."""
    max_publish_rate: float = 100.0
    """Cap on /clock and state messages per wall second when running faster than real time
    (real_time_factor 0 or > 1); at real time or slower every message goes out at its rate.
    Every subscriber pays for each message in rclpy's executor (the /clock alone, in every node
    on sim time), so the best cap depends on how many nodes share the cores: `seqrank up` sets 50
    for its seven processes (100 s of the demo's fine-tuning on 2 cores: 586 and 558 pushes at
    50, 516 and 507 at 100; on the EventsExecutor 656 and 830 at 50, 534 and 527 at 100;
    docs/benchmarks.md)."""
    seed: int = 0
    """Seed of the first spawn and of the observation noise."""
    frame_id: str = "base"
    """Frame of the tcp, block and target poses."""

    def __post_init__(self) -> None:
        from sim.profiles import PROFILES  # plain data, no MuJoCo

        if self.profile not in PROFILES:
            raise ValueError(f"profile must be one of {sorted(PROFILES)}, got {self.profile!r}")
        if not (math.isfinite(self.real_time_factor) and self.real_time_factor >= 0.0):
            raise ValueError(f"real_time_factor must be >= 0, got {self.real_time_factor}")
        if not (math.isfinite(self.fast_tick) and 0.0 < self.fast_tick <= 0.1):
            raise ValueError(f"fast_tick must be in (0, 0.1] s, got {self.fast_tick}")
        if not (math.isfinite(self.fast_burst) and 0.0 <= self.fast_burst <= 2.0):
            raise ValueError(f"fast_burst must be in [0, 2] s, got {self.fast_burst}")
        if not (math.isfinite(self.fast_followup) and 0.0 <= self.fast_followup <= 0.1):
            raise ValueError(f"fast_followup must be in [0, 0.1] s, got {self.fast_followup}")
        for name in ("joint_state_rate", "clock_rate", "pose_rate", "max_publish_rate"):
            value = getattr(self, name)
            if not (math.isfinite(value) and 0.0 < value <= 2000.0):
                raise ValueError(f"{name} must be in (0, 2000] Hz, got {value}")


def slice_lengths(config: SimNodeConfig, dt: float) -> tuple[int, int]:
    """Physics steps (of ``dt`` s) of the sim loop's tick and of its burst under ``config``: a tick
    is one /clock period at real time and ``fast_tick`` as fast as possible, where a push's
    trajectory and its settling go in bursts of ``fast_burst`` (at least a tick; a tick long at
    a real-time factor > 0)."""
    fast = config.real_time_factor == 0.0
    tick = max(1, int(round((config.fast_tick if fast else 1.0 / config.clock_rate) / dt)))
    return tick, max(tick, int(round(config.fast_burst / dt))) if fast else tick


def slice_steps(follower, now: float, tick_steps: int, burst_steps: int, hold: float, dt: float) -> int:
    """Physics steps (of ``dt`` s) of the sim loop's next slice at sim time ``now``: a burst while
    the follower's trajectory runs and until ``hold`` seconds after its last point, else a tick.
    The burst that reaches the hold's end stops there (at least a tick long): a whole one ran on
    past it by 0.25 s of sim time on average, 8 % of a push's physics that nobody waited for."""
    if burst_steps > tick_steps and not follower.done(now - hold):
        left = math.ceil((follower.end_time + hold - now) / dt - 1e-9)
        return max(tick_steps, min(burst_steps, left))
    return tick_steps


def idle_wait(idle: bool, fast: bool, since_publish: float, gap: float) -> float:
    """Wall seconds the sim loop waits before its next tick, as fast as possible (``fast``), when
    the arm is ``idle`` (no trajectory, its hold over): until the next publish is due, ``gap``
    after the last one (``since_publish`` ago), so that each publish carries one tick of
    physics, and a trajectory, stop, pause, play or reset ends the wait at once. 0 otherwise:
    a burst goes on at once, and at a real-time factor the loop keeps to the clock."""
    if not (idle and fast):
        return 0.0
    return max(0.0, gap - since_publish)


def next_gap(gap: float, cap_gap: float) -> float:
    """The wall gap before the next publish after one at ``gap`` (fast_followup): doubled, up to
    the cap's ``cap_gap``."""
    return min(2.0 * gap, cap_gap)


#: Most points a trajectory may have (a push has a few hundred; 100,000 is over 13 min at 8 ms).
MAX_TRAJECTORY_POINTS = 100_000


def joint_order(names: list[str], position_of: dict[str, int]) -> list[int]:
    """The index in ``names`` of each of JOINT_NAMES; ValueError unless they are exactly those."""
    if len(set(names)) != len(names):
        raise ValueError(f"duplicate joint names in {names[:12]}")
    unknown = sorted(set(names) - set(position_of))
    missing = sorted(set(position_of) - set(names))
    if unknown or missing:
        raise ValueError(f"joint_names must name all 6 UR-5 joints: unknown {unknown[:6]}, missing {missing}")
    return [names.index(j) for j in JOINT_NAMES]


def trajectory_arrays(msg: JointTrajectory, position_of: dict[str, int]):
    """(t, q, qd or None) in JOINT_NAMES order from a JointTrajectory; ValueError when malformed."""
    names = list(msg.joint_names)
    order = joint_order(names, position_of)
    if len(msg.points) > MAX_TRAJECTORY_POINTS:
        raise ValueError(f"{len(msg.points)} points, at most {MAX_TRAJECTORY_POINTS}")
    points = msg.points
    positions = [point.positions for point in points]
    velocities = [point.velocities for point in points]
    for i, p in enumerate(positions):
        if len(p) != 6:
            raise ValueError(f"point {i} has {len(p)} positions, expected 6")
    with_vel = [len(v) for v in velocities]
    for i, n in enumerate(with_vel):
        if n not in (0, 6):
            raise ValueError(f"point {i} has {n} velocities, expected 0 or 6")
    if any(with_vel) and not all(with_vel):
        raise ValueError("either every point or no point carries velocities")
    t = np.array([time_to_sec(point.time_from_start) for point in points], dtype=np.float64)
    q = np.array(positions, dtype=np.float64).reshape(-1, 6)[:, order]
    qd = np.array(velocities, dtype=np.float64).reshape(-1, 6)[:, order] if points and all(with_vel) else None
    return t, q, qd


class SimNode(Node):
    def __init__(self) -> None:
        super().__init__("sim")
        from sim.arm import SimArm  # MuJoCo is imported here, not at module import

        self.config = declare_config(self, SimNodeConfig)
        self.arm = SimArm(self.config.profile, seed=self.config.seed)
        self._lock = threading.RLock()
        self._clock_offset = 0.0  # sim clock = offset + arm.time (arm time restarts each reset)
        self._program_running = True
        self._paused_remainder = None  # (t, q, qd) left of a trajectory interrupted by pause
        self._reset_pending = False  # a reset since the last publish (fast_followup)
        # Set by every command (trajectory, dashboard, reset): it ends the idle wait of the
        # physics loop as fast as possible (idle_wait).
        self._wake = threading.Event()
        self._refused = 0
        self._executed = 0
        self._position_of = {name: i for i, name in enumerate(JOINT_NAMES)}
        self._limits = urdf_joint_limits()

        # Stream topics keep a few seconds of history, so a stalled subscriber (the recorder)
        # loses nothing (node_utils.stream_qos). Their wall-clock rate is at most the larger of
        # their sim-time rate and the publish cap.
        cfg = self.config
        cap = cfg.max_publish_rate
        # Every interface under this node's namespace (names.in_arm): /arm0/joint_states for the
        # sim of arm 0 under `seqrank up --arms K`, /joint_states when started without one.
        namespace = self.get_namespace()

        def arm(name: str) -> str:
            return names.in_arm(name, namespace)

        self._clock_pub = self.create_publisher(Clock, arm(names.CLOCK), stream_qos(max(cfg.clock_rate, cap)))
        state_qos = stream_qos(max(cfg.joint_state_rate, cap))
        self._joint_pub = self.create_publisher(JointState, arm(names.JOINT_STATES), state_qos)
        self._scaling_pub = self.create_publisher(Float64, arm(names.SPEED_SCALING), state_qos)
        from geometry_msgs.msg import PoseStamped
        self._tcp_pub = self.create_publisher(PoseStamped, arm(names.TCP_POSE), state_qos)
        pose_qos = stream_qos(max(cfg.pose_rate, cap))
        self._block_pub = self.create_publisher(PoseStamped, arm(names.BLOCK_POSE), pose_qos)
        self._target_pub = self.create_publisher(PoseStamped, arm(names.TARGET_POSE), pose_qos)
        # Ground truth, sim only: the policy node computes the true task reward from it, as the
        # env does, while acting on the (noisy) /block_pose like a real perception pipeline.
        self._true_block_pub = self.create_publisher(PoseStamped, arm(names.BLOCK_POSE_TRUE), pose_qos)
        self._running_pub = self.create_publisher(Bool, arm(names.PROGRAM_RUNNING), LATCHED)
        # Raw: a trajectory's arrays are read from its CDR bytes (trajectory_cdr), 1.8 ms less
        # a push than rclpy's message objects; rclpy reads whatever that does not.
        self.create_subscription(JointTrajectory, arm(names.JTC_TOPIC), self._on_trajectory, 10, raw=True)
        self.create_service(Trigger, arm(names.DASHBOARD_PLAY), self._on_play)
        self.create_service(Trigger, arm(names.DASHBOARD_PAUSE), self._on_pause)
        self.create_service(Trigger, arm(names.DASHBOARD_STOP), self._on_stop)
        self.create_service(ResetEpisode, arm(names.RESET_EPISODE), self._on_reset)
        Diagnostics(self, self._diagnostics)
        self._publish_running()

        self._stop_event = threading.Event()
        self._thread = threading.Thread(target=self._physics_loop, name="physics", daemon=True)
        self._thread.start()
        self.get_logger().info(f"sim ready: profile {self.config.profile}, real_time_factor "
                               f"{self.config.real_time_factor}, joint states at {self.config.joint_state_rate} Hz")

    # -- physics thread ---------------------------------------------------------------------------
    def _physics_loop(self) -> None:
        try:
            self._physics()
        except Exception as exc:  # the context is gone at shutdown: end quietly then
            if self.context.ok():
                self.get_logger().fatal(f"physics loop died: {exc!r}")
                raise

    def _physics(self) -> None:
        dt = self.arm.timestep
        # As fast as possible, a longer slice of physics per tick lets SimArm sample the
        # trajectory for many steps at once, and a push goes in bursts (fast_burst).
        steps_per_tick, burst_steps = slice_lengths(self.config, dt)
        burst_hold = self.config.fast_burst
        state_period = 1.0 / self.config.joint_state_rate
        # As fast as possible, the sim outruns real time many times over; publishing /clock and
        # the state topics at their sim-time rates would flood every subscriber (and the 2 cores
        # they share). Their wall-clock rate is capped instead; the node clock still only moves
        # forward with the physics, so every consumer's timing stays consistent.
        rtf = self.config.real_time_factor
        min_wall_gap = 0.0 if 0.0 < rtf <= 1.0 else 1.0 / self.config.max_publish_rate
        pose_period = 1.0 / self.config.pose_rate
        followup = self.config.fast_followup if min_wall_gap > 0.0 else 0.0
        gap = min_wall_gap  # the wall gap before the next publish: the cap's, or a follow-up's
        next_state = next_pose = 0.0
        last_clock_wall = -1.0
        wall0, sim0 = time.monotonic(), self.sim_time()
        while not self._stop_event.is_set() and self.context.ok():
            with self._lock:
                n = slice_steps(self.arm.follower, self.arm.time, steps_per_tick, burst_steps, burst_hold, dt)
                self.arm.step(n)
                if n > steps_per_tick:
                    trace.mark("sim.burst")
                now = self.sim_time()
                wall = time.monotonic()
                now_at_once = False
                if followup > 0.0 and (self._reset_pending or (
                        n > steps_per_tick and slice_steps(self.arm.follower, self.arm.time, steps_per_tick,
                                                           burst_steps, burst_hold, dt) == steps_per_tick)):
                    # The push's last burst, or a reset: its state goes out now, and the next
                    # ones soon after (fast_followup).
                    now_at_once, gap, self._reset_pending = True, followup, False
                if now_at_once or wall - last_clock_wall >= gap:
                    if not now_at_once:
                        gap = next_gap(gap, min_wall_gap)
                    trace.mark("sim.publish")
                    self._clock_pub.publish(Clock(clock=sec_to_time(now)))
                    last_clock_wall = wall
                    if now + 1e-9 >= next_state:
                        self._publish_state(now)
                        next_state = now + state_period
                    if now + 1e-9 >= next_pose:
                        self._publish_poses(now)
                        next_pose = now + pose_period
                idle = self.arm.follower.done(self.arm.time - burst_hold)
            rtf = self.config.real_time_factor
            # As fast as possible with the arm at rest, nothing needs physics between two
            # publishes: the loop waits for the next one (or a command) instead of spinning a
            # core through ticks nobody sees (about 2.7 s of sim time between two pushes, and
            # the core the motion and policy nodes then lacked).
            wait = idle_wait(idle, rtf == 0.0, time.monotonic() - last_clock_wall, gap)
            if wait > 0.0:
                if self._wake.wait(wait):
                    self._wake.clear()
            elif rtf > 0.0:
                ahead = (now - sim0) / rtf - (time.monotonic() - wall0)
                if ahead > 0:
                    self._stop_event.wait(ahead)  # a sleep that close() cuts short
                elif ahead < -0.5:  # fell behind (slow machine): don't try to catch up forever
                    wall0, sim0 = time.monotonic(), now
            else:
                time.sleep(0)  # let the ROS threads take the GIL between ticks

    def sim_time(self) -> float:
        return self._clock_offset + self.arm.time

    def _publish_state(self, now: float) -> None:
        stamp = sec_to_time(now)
        js = JointState()
        js.header.stamp = stamp
        js.name = list(JOINT_NAMES)
        js.position = self.arm.joint_positions.tolist()
        js.velocity = self.arm.joint_velocities.tolist()
        js.effort = self.arm.joint_efforts.tolist()
        self._joint_pub.publish(js)
        paused = self._paused_remainder is not None or not self._program_running
        self._scaling_pub.publish(Float64(data=0.0 if paused else 100.0))
        pos, quat = self.arm.tcp_pose
        self._tcp_pub.publish(pose_msg(pos, quat, self.config.frame_id, stamp))

    def _publish_poses(self, now: float) -> None:
        stamp = sec_to_time(now)
        xy, yaw = self.arm.observed_block_pose()
        z = float(self.arm.block_pose[0][2])
        self._block_pub.publish(pose_msg([xy[0], xy[1], z], yaw_quat_wxyz(yaw), self.config.frame_id, stamp))
        tpos, tquat = self.arm.target_pose
        self._target_pub.publish(pose_msg(tpos, tquat, self.config.frame_id, stamp))
        bpos, bquat = self.arm.block_pose
        self._true_block_pub.publish(pose_msg(bpos, bquat, self.config.frame_id, stamp))

    # -- trajectory controller ----------------------------------------------------------------------
    def _read_trajectory(self, raw: bytes):
        """(header stamp in s, number of points, (t, q, qd or None) in JOINT_NAMES order or the
        ValueError that refuses them) from a JointTrajectory's CDR bytes: numpy reads the
        arrays when it can (trajectory_cdr), rclpy's deserialize_message reads the rest. A
        ValueError when rclpy cannot read the bytes either."""
        d = trajectory_cdr.decode(raw, MAX_TRAJECTORY_POINTS)
        if d is not None and (d.positions.shape[0] == 0 or d.positions.shape[1] == 6):
            stamp, n = d.stamp[0] + d.stamp[1] * 1e-9, len(d.time_from_start)
            if not n:
                return stamp, 0, None
            try:
                order = joint_order(d.joint_names, self._position_of)
            except ValueError as exc:
                return stamp, n, exc
            qd = d.velocities[:, order] if d.velocities.shape[1] else None
            return stamp, n, (d.time_from_start, d.positions[:, order], qd)
        try:
            msg = deserialize_message(raw, JointTrajectory)
        except Exception as exc:  # noqa: BLE001 -- bytes no JointTrajectory reader takes
            raise ValueError(f"not a JointTrajectory: {exc}") from exc
        stamp, n = time_to_sec(msg.header.stamp), len(msg.points)
        if not n:
            return stamp, 0, None
        try:
            return stamp, n, trajectory_arrays(msg, self._position_of)
        except ValueError as exc:
            return stamp, n, exc

    def _on_trajectory(self, raw: bytes) -> None:
        """A trajectory on the controller topic, as its CDR bytes (the subscription is raw)."""
        try:
            stamp, points, parsed = self._read_trajectory(raw)
        except ValueError as exc:
            self._refuse(str(exc))
            return
        if points and not isinstance(parsed, ValueError):  # outside the lock: a long message must not stall the physics
            try:
                # The URDF's joint limits, as the UR controller enforces them, checked here
                # whatever the follower (sim.controller) accepts: nothing beyond them runs.
                check_trajectory_limits(*parsed, self._limits)
            except ValueError as exc:
                parsed = exc
        with self._lock:
            if not self._program_running:
                self._refuse("robot program is stopped; call /dashboard_client/play first")
                return
            if not points:
                self.arm.stop()
                self._paused_remainder = None
                self._wake.set()
                self.get_logger().info("empty trajectory: stopping the arm")
                return
            try:
                if isinstance(parsed, ValueError):
                    raise parsed
                t, q, qd = parsed
                start = self.arm.time if stamp == 0.0 else stamp - self._clock_offset
                if not math.isfinite(start) or start < self.arm.time - 1.0:
                    raise ValueError(f"header stamp {stamp:.3f} s lies in the past (now {self.sim_time():.3f} s)")
                if self._paused_remainder is not None:
                    raise ValueError("the arm is paused; call /dashboard_client/play first")
                start = max(start, self.arm.time)
                # The way from where the arm will be to the first point, too (the points
                # themselves were checked above).
                check_trajectory_limits(t[:1], q[:1], None, self._limits,
                                        q_start=self.arm.follower.command(start)[0])
                self.arm.set_trajectory(t, q, qd, start_time=start)
            except ValueError as exc:
                self._refuse(str(exc))
                return
            self._executed += 1
            self._wake.set()
            trace.mark("sim.trajectory")

    def _refuse(self, reason: str) -> None:
        self._refused += 1
        self.get_logger().error(f"trajectory refused, arm holds: {reason}")

    # -- dashboard --------------------------------------------------------------------------------------
    def _on_pause(self, _req, res: Trigger.Response) -> Trigger.Response:
        with self._lock:
            if self._paused_remainder is None and self._program_running:
                now = self.arm.time
                f = self.arm.follower
                left = max(0.0, f.end_time - now)
                remaining = np.arange(now, f.end_time, 0.008)
                if remaining.size > 1:
                    q, qd = f.sample(remaining)
                    self._paused_remainder = (remaining[1:] - now, q[1:], qd[1:])
                else:
                    self._paused_remainder = (np.empty(0), np.empty((0, 6)), None)
                self.arm.stop()
                self.get_logger().info(f"pause: holding, {left:.3f} s of the trajectory left to resume")
            res.success, res.message = True, "Pausing program"
        return res

    def _on_play(self, _req, res: Trigger.Response) -> Trigger.Response:
        with self._lock:
            self._program_running = True
            if self._paused_remainder is not None:
                t, q, qd = self._paused_remainder
                self._paused_remainder = None
                if t.size:
                    try:  # resume the rest of the interrupted trajectory from where the arm holds
                        self.arm.set_trajectory(t, q, qd)
                        self.get_logger().info(f"play: resuming the paused trajectory ({t[-1]:.3f} s)")
                    except ValueError as exc:
                        self.get_logger().error(f"could not resume the paused trajectory: {exc}")
            self._publish_running()
            self._wake.set()
            res.success, res.message = True, "Starting program"
        return res

    def _on_stop(self, _req, res: Trigger.Response) -> Trigger.Response:
        with self._lock:
            self.arm.stop()
            self._paused_remainder = None
            self._program_running = False
            self._publish_running()
            self._wake.set()
            res.success, res.message = True, "Stopped"
        return res

    def _publish_running(self) -> None:
        self._running_pub.publish(Bool(data=self._program_running))

    # -- episodes ---------------------------------------------------------------------------------------
    def _on_reset(self, req: ResetEpisode.Request, res: ResetEpisode.Response) -> ResetEpisode.Response:
        with self._lock:
            try:
                block = target = None
                if req.use_given_poses:
                    block = [req.block_position.x, req.block_position.y]
                    target = [req.target_position.x, req.target_position.y]
                    if not all(math.isfinite(v) for v in block + target):
                        raise ValueError("block and target positions must be finite")
                    self._check_in_workspace(block, "block")
                    self._check_in_workspace(target, "target")
                    gap = math.dist(block, target)
                    if gap < self.arm.spawn.min_target_distance:
                        raise ValueError(f"block and target are {gap:.3f} m apart, less than "
                                         f"{self.arm.spawn.min_target_distance} m")
                rng = int(req.seed) if req.seed >= 0 else None
                # One physics step on: every state stamped after the reset is newer than every
                # state before it (a state published at the reset's instant showed the old scene).
                offset = self._clock_offset + self.arm.time + self.arm.timestep
                self.arm.reset(rng, block_xy=block, target_xy=target)
                self._clock_offset = offset
                self._paused_remainder = None
                self._reset_pending = True  # the physics loop publishes the new scene at once
                self._wake.set()
            except ValueError as exc:
                res.success, res.message = False, str(exc)
                return res
            stamp = sec_to_time(self.sim_time())
            bpos, bquat = self.arm.block_pose
            tpos, tquat = self.arm.target_pose
            res.block_pose = pose_msg(bpos, bquat, self.config.frame_id, stamp)
            res.target_pose = pose_msg(tpos, tquat, self.config.frame_id, stamp)
            res.success, res.message = True, f"episode reset (seed {req.seed})"
        return res

    def _check_in_workspace(self, xy, what: str) -> None:
        spawn = self.arm.spawn
        cx, cy = spawn.center
        xs = (min(spawn.block_x_range[0], spawn.target_x_range[0]), max(spawn.block_x_range[1], spawn.target_x_range[1]))
        ys = (min(spawn.block_y_range[0], spawn.target_y_range[0]), max(spawn.block_y_range[1], spawn.target_y_range[1]))
        if not (xs[0] <= xy[0] - cx <= xs[1] and ys[0] <= xy[1] - cy <= ys[1]):
            raise ValueError(f"{what} position {list(map(float, xy))} is outside the spawn area "
                             f"x in {[cx + xs[0], cx + xs[1]]}, y in {[cy + ys[0], cy + ys[1]]}")

    def _diagnostics(self):
        return (DiagnosticStatus.OK, "simulating", {
            "sim_time": f"{self.sim_time():.3f}", "profile": self.config.profile,
            "program_running": self._program_running, "paused": self._paused_remainder is not None,
            "trajectories_executed": self._executed, "trajectories_refused": self._refused})

    def close(self) -> None:
        """Stop the physics thread before run_node destroys the node: each tick ends on the stop
        event, so the join is short; its timeout only guards against a stuck middleware call (a
        2 s timeout could expire on a loaded machine and leave the thread publishing on a node
        being destroyed)."""
        self._stop_event.set()
        self._wake.set()
        self._thread.join(timeout=10.0)
        if self._thread.is_alive():
            print("[sim] the physics thread did not stop within 10 s", file=sys.stderr)


def main(args: list[str] | None = None) -> int:
    return run_node(SimNode, args=args)


if __name__ == "__main__":
    raise SystemExit(main())
