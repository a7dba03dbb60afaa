"""``SimArm``: the physics wrapper that the gymnasium env and the ROS sim node both drive.

One :class:`SimArm` owns a compiled scene (:mod:`sim.scene`), its ``MjData`` and a
:class:`~sim.controller.TrajectoryFollower`. Each physics step it asks the follower for the
setpoint at the current time, passes it through the profile's actuation delay line, and hands it
to the joint PD actuators; MuJoCo does the rest, contact included. The block is only ever placed
at reset; afterwards it moves because something touches it.

Everything is in the UR ``base`` frame (which is MuJoCo's world frame here). Quaternions are
``(w, x, y, z)`` as MuJoCo stores them. Joint arrays are in ``JOINT_NAMES`` order.

It can be stepped one physics step at a time (the ROS node steps it against its clock) or run a
whole trajectory with :meth:`SimArm.execute` (the env).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import mujoco
import numpy as np
from mujoco import rollout
from numpy.typing import ArrayLike, NDArray

from seqrank_core.robot import HOME_Q, JOINT_NAMES, WORKSPACE_CENTER
from sim.controller import FollowerConfig, TrajectoryFollower
from sim.profiles import Profile, get_profile
from sim.scene import BLOCK_BODY, TABLE_Z, TARGET_BODY, TOOL_BODY, SceneConfig, build_model

__all__ = ["SpawnConfig", "TrajectoryLike", "SimArm", "yaw_from_quat"]

FloatArray = NDArray[np.float64]

#: Runs of controls longer than this are stepped through ``mujoco.rollout`` (C loop).
_ROLLOUT_MIN_STEPS = 16
_FULL_STATE = mujoco.mjtState.mjSTATE_FULLPHYSICS
#: What rollout sets every step: the controls and the target marker (rollout resets the rest).
_CTRL_STATE = (mujoco.mjtState.mjSTATE_CTRL | mujoco.mjtState.mjSTATE_MOCAP_POS
               | mujoco.mjtState.mjSTATE_MOCAP_QUAT)


class TrajectoryLike(Protocol):
    """Anything with ``t`` (T,), ``q`` (T, 6) and ``qd`` (T, 6), e.g. ``motion.JointTrajectory``."""

    t: np.ndarray
    q: np.ndarray
    qd: np.ndarray


@dataclass(frozen=True)
class SpawnConfig:
    """Where :meth:`SimArm.reset` places block and target (offsets from ``center``, metres)."""

    center: tuple[float, float] = WORKSPACE_CENTER
    """Workspace centre in ``base`` (from ``seqrank_core.robot.WORKSPACE_CENTER``)."""
    block_x_range: tuple[float, float] = (-0.2, 0.2)
    """Range of the block's x offset from the centre."""
    block_y_range: tuple[float, float] = (-0.1, 0.3)
    """Range of the block's y offset from the centre."""
    target_x_range: tuple[float, float] = (-0.2, 0.2)
    """Range of the target's x offset from the centre."""
    target_y_range: tuple[float, float] = (-0.1, 0.3)
    """Range of the target's y offset from the centre."""
    min_target_distance: float = 0.10
    """Smallest block-target distance at spawn (rejection sampling)."""
    random_yaw: bool = True
    """Draw the block's yaw uniformly (a cube looks the same every quarter turn)."""

    def __post_init__(self) -> None:
        for name in ("block_x_range", "block_y_range", "target_x_range", "target_y_range"):
            low, high = getattr(self, name)
            if not (math.isfinite(low) and math.isfinite(high) and low <= high):
                raise ValueError(f"SpawnConfig.{name} must be (low, high) with low <= high, got {(low, high)!r}")
        if not self.min_target_distance >= 0.0:
            raise ValueError(
                f"SpawnConfig.min_target_distance must be >= 0, got {self.min_target_distance!r}"
            )
        span = math.hypot(
            max(self.block_x_range[1], self.target_x_range[1]) - min(self.block_x_range[0], self.target_x_range[0]),
            max(self.block_y_range[1], self.target_y_range[1]) - min(self.block_y_range[0], self.target_y_range[0]),
        )
        if self.min_target_distance >= span:
            raise ValueError(
                f"SpawnConfig.min_target_distance {self.min_target_distance!r} cannot be met in "
                f"spawn areas only {span:.3f} m across"
            )


def yaw_from_quat(quat: ArrayLike) -> float:
    """Rotation about +z (rad, in (-pi, pi]) of a ``(w, x, y, z)`` quaternion."""
    w, x, y, z = np.asarray(quat, dtype=np.float64)
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


class SimArm:
    """The simulated UR-5, block and target under one profile.

    Args:
        profile: a :class:`~sim.profiles.Profile` or its name.
        scene: physics and rendering settings.
        spawn: where :meth:`reset` puts block and target.
        follower: limits of the trajectory follower (UR-5 defaults).
        seed: seed of the generator :meth:`reset` uses when given none.
    """

    def __init__(
        self,
        profile: Profile | str = "nominal",
        scene: SceneConfig | None = None,
        spawn: SpawnConfig | None = None,
        follower: FollowerConfig | None = None,
        seed: int | None = None,
    ) -> None:
        self.profile = get_profile(profile)
        self.scene = scene or SceneConfig()
        self.spawn = spawn or SpawnConfig()
        self.model = build_model(self.profile, self.scene)
        self.data = mujoco.MjData(self.model)
        self.follower = TrajectoryFollower(HOME_Q, follower)
        self._rng = np.random.default_rng(seed)
        self._noise_rng = np.random.default_rng(self._rng.integers(2**63))
        self._qadr = np.array([self.model.joint(n).qposadr[0] for n in JOINT_NAMES])
        self._dofadr = np.array([self.model.joint(n).dofadr[0] for n in JOINT_NAMES])
        self._act = np.array([self.model.actuator(n).id for n in JOINT_NAMES])
        block_joint = self.model.joint(BLOCK_BODY)
        self._block_qadr = int(block_joint.qposadr[0])
        self._block_dofadr = int(block_joint.dofadr[0])
        self._block_body = self.model.body(BLOCK_BODY).id
        self._tool_body = self.model.body(TOOL_BODY).id
        self._target_mocap = int(self.model.body(TARGET_BODY).mocapid[0])
        # ctrl = q_des + (kv / kp) qd_des turns the position actuator into PD with feed-forward.
        kp = self.model.actuator_gainprm[self._act, 0]
        kv = -self.model.actuator_biasprm[self._act, 2]
        self._ff_ratio = kv / kp
        self._delay_steps = int(round(self.profile.actuation_latency / self.model.opt.timestep))
        self._pending = np.empty((0, 6))
        self._act_slice = (slice(int(self._act[0]), int(self._act[0]) + 6)
                           if np.array_equal(self._act, np.arange(self._act[0], self._act[0] + 6)) else self._act)
        self.physics_steps = 0
        """MuJoCo steps taken since construction."""
        self._ctrl_is_actuators = self.model.nu == 6 and isinstance(self._act_slice, slice)
        self._state = np.empty(mujoco.mj_stateSize(self.model, _FULL_STATE))
        self._rollout = rollout.Rollout(nthread=0)
        self.reset()

    # -- episode -------------------------------------------------------------------------------
    def reset(
        self,
        rng: np.random.Generator | int | None = None,
        block_xy: ArrayLike | None = None,
        target_xy: ArrayLike | None = None,
        block_yaw: float | None = None,
        q: ArrayLike | None = None,
    ) -> None:
        """Start an episode: arm at ``q`` (``HOME_Q``), block and target spawned or placed.

        Args:
            rng: generator (or seed) for the spawn and the observation noise; ``None`` continues
                the arm's own stream.
            block_xy, target_xy, block_yaw: fixed placements instead of random ones.
            q: initial joints (default ``HOME_Q``).
        """
        if rng is not None:
            self._rng = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
        block, target = self._spawn(block_xy, target_xy)
        yaw = block_yaw
        if yaw is None:
            yaw = float(self._rng.uniform(-math.pi, math.pi)) if self.spawn.random_yaw else 0.0
        self._noise_rng = np.random.default_rng(self._rng.integers(2**63))

        q0 = np.asarray(HOME_Q if q is None else q, dtype=np.float64)
        self.follower.reset(q0, time=0.0)
        mujoco.mj_resetData(self.model, self.data)
        d = self.data
        d.qpos[self._qadr] = q0
        half = self.profile.block_size / 2
        d.qpos[self._block_qadr : self._block_qadr + 7] = [
            block[0], block[1], TABLE_Z + half, math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2),
        ]
        d.mocap_pos[self._target_mocap] = [target[0], target[1], TABLE_Z]
        hold = q0  # zero velocity: no feed-forward
        d.ctrl[self._act] = hold
        self._pending = np.tile(hold, (self._delay_steps, 1))
        mujoco.mj_forward(self.model, d)

    def _spawn(
        self, block_xy: ArrayLike | None, target_xy: ArrayLike | None
    ) -> tuple[FloatArray, FloatArray]:
        cfg, centre = self.spawn, np.asarray(self.spawn.center, dtype=np.float64)

        def draw(xr: tuple[float, float], yr: tuple[float, float]) -> FloatArray:
            return centre + np.array([self._rng.uniform(*xr), self._rng.uniform(*yr)])

        block = draw(cfg.block_x_range, cfg.block_y_range) if block_xy is None else _xy(block_xy, "block_xy")
        if target_xy is not None:
            return block, _xy(target_xy, "target_xy")
        for _ in range(1000):
            target = draw(cfg.target_x_range, cfg.target_y_range)
            if np.linalg.norm(target - block) >= cfg.min_target_distance:
                return block, target
        raise ValueError(
            f"no target at least {cfg.min_target_distance} m from block {block.tolist()} in the spawn area"
        )

    # -- stepping ------------------------------------------------------------------------------
    @property
    def timestep(self) -> float:
        """Physics step (s)."""
        return float(self.model.opt.timestep)

    @property
    def time(self) -> float:
        """Simulated time since reset (s)."""
        return float(self.data.time)

    def set_trajectory(
        self,
        t: ArrayLike,
        q: ArrayLike,
        qd: ArrayLike | None = None,
        start_time: float | None = None,
    ) -> None:
        """Send a joint trajectory to the follower (``start_time`` defaults to now).

        Raises:
            ValueError: the follower refused it (the running trajectory continues).
        """
        self.follower.set_trajectory(t, q, qd, self.time if start_time is None else start_time)

    def stop(self) -> None:
        """Hold the current setpoint (an empty trajectory)."""
        self.follower.stop(self.time)

    def step(self, n: int = 1) -> None:
        """Advance the physics by ``n`` steps of :attr:`timestep`, tracking the follower's setpoints."""
        if n <= 0:
            return
        rows = self._controls(n)
        if rows is None:
            # Holding still: the same control for every step, let MuJoCo loop in C.
            mujoco.mj_step(self.model, self.data, nstep=n)
            self.physics_steps += n
        else:
            self._apply(rows)

    def _controls(self, n: int) -> FloatArray | None:
        """The actuator controls of the next ``n`` steps (shape ``(n, 6)``) through the delay line,
        or ``None`` when the arm holds one setpoint for all of them (then it is in ``ctrl``)."""
        d = self.data
        t0 = d.time
        dt = self.model.opt.timestep
        if self.follower.done(t0):
            hold = self.follower.command(t0)[0]
            if self._pending.size == 0 or np.array_equal(self._pending, np.broadcast_to(hold, self._pending.shape)):
                d.ctrl[self._act_slice] = hold
                return None
        times = t0 + dt * np.arange(n)
        q_des, qd_des = self.follower.sample(times)
        ctrl = q_des + self._ff_ratio * qd_des
        if self._delay_steps:
            # Transport delay: the servos see what was commanded `actuation_latency` ago.
            ctrl = np.vstack([self._pending, ctrl])
            self._pending = ctrl[n:].copy()
        return ctrl[:n]

    def _apply(self, rows: FloatArray) -> None:
        """One physics step per control row.

        Long runs go through ``mujoco.rollout`` (the same ``mj_step`` calls, looped in C) for all
        but the last row; the last is stepped here so that ``MjData``'s derived quantities are
        exactly those of a plain loop. Bit-identical to stepping every row in Python.
        """
        m, d, act = self.model, self.data, self._act_slice
        n = len(rows)
        if n > _ROLLOUT_MIN_STEPS and self._ctrl_is_actuators:
            state = self._state
            mujoco.mj_getState(m, d, state, _FULL_STATE)
            controls = np.empty((1, n - 1, 6 + 7 * m.nmocap))
            controls[0, :, :6] = rows[:-1]
            controls[0, :, 6 : 6 + 3 * m.nmocap] = d.mocap_pos.reshape(-1)
            controls[0, :, 6 + 3 * m.nmocap :] = d.mocap_quat.reshape(-1)
            out, _ = self._rollout.rollout(
                m, d, state[None], controls, control_spec=_CTRL_STATE,
                initial_warmstart=d.qacc_warmstart[None].copy(),
            )
            mujoco.mj_setState(m, d, out[0, -1], _FULL_STATE)
            rows = rows[-1:]
        for row in rows:
            d.ctrl[act] = row
            mujoco.mj_step(m, d)
        self.physics_steps += n

    def execute(self, trajectory: TrajectoryLike, settle_time: float = 0.2, max_settle_time: float = 1.0,
                rest_speed: float = 0.002) -> int:
        """Run ``trajectory`` from now to its end, then let the scene settle; physics steps taken.

        After the last point (plus the actuation delay) the arm holds for ``settle_time``; with
        ``SceneConfig.early_settle`` the hold ends sooner, at the first 20 ms boundary where the
        block moves slower than ``rest_speed`` (m/s) and every joint slower than
        ``SceneConfig.arm_rest_speed``. While the block still moves faster than ``rest_speed`` it
        goes on, up to ``max_settle_time`` in total, so that the next observation sees the block
        at rest.

        Raises:
            ValueError: the follower refused the trajectory (nothing moved).
        """
        self.set_trajectory(trajectory.t, trajectory.q, trajectory.qd)
        dt = self.timestep
        before = self.physics_steps
        # The trajectory, until the servos have seen its last point (one sampling of it).
        end = self.follower.end_time + self._delay_steps * dt
        self.step(max(0, int(math.ceil((end - self.time) / dt - 1e-9))))
        # Settle: hold for settle_time, or until block and arm are at rest.
        settle = max(0, int(math.ceil(settle_time / dt - 1e-9)))
        if self.scene.early_settle:
            chunk = max(1, int(round(0.02 / dt)))
            held = 0
            while held < settle and not self._at_rest(rest_speed):
                k = min(chunk, settle - held)
                self.step(k)
                held += k
        else:
            self.step(settle)
            held = settle
        # The block still slides: go on in 50 ms chunks, up to max_settle_time in total.
        extra = 0
        chunk = max(1, int(round(0.05 / dt)))
        while (held + extra) * dt < max_settle_time and self.block_speed() > rest_speed:
            self.step(chunk)
            extra += chunk
        return self.physics_steps - before

    def _at_rest(self, rest_speed: float) -> bool:
        """Block slower than ``rest_speed`` (m/s), every joint slower than ``arm_rest_speed``."""
        if self.block_speed() > rest_speed:
            return False
        return float(np.max(np.abs(self.data.qvel[self._dofadr]))) < self.scene.arm_rest_speed

    # -- state ---------------------------------------------------------------------------------
    @property
    def rng(self) -> np.random.Generator:
        """The generator spawns are drawn from."""
        return self._rng

    @property
    def joint_positions(self) -> FloatArray:
        """Measured joint positions (rad), JOINT_NAMES order."""
        return self.data.qpos[self._qadr].copy()

    @property
    def joint_velocities(self) -> FloatArray:
        """Measured joint velocities (rad/s), JOINT_NAMES order."""
        return self.data.qvel[self._dofadr].copy()

    @property
    def joint_efforts(self) -> FloatArray:
        """Actuator torques (N m) applied in the last step, JOINT_NAMES order."""
        return self.data.actuator_force[self._act].copy()

    def joint_state(self) -> dict[str, tuple[float, float]]:
        """``{joint_name: (position, velocity)}`` for the six arm joints."""
        return {
            name: (float(p), float(v))
            for name, p, v in zip(JOINT_NAMES, self.joint_positions, self.joint_velocities)
        }

    @property
    def tcp_pose(self) -> tuple[FloatArray, FloatArray]:
        """``(position (3,), quaternion (w, x, y, z))`` of tool0 in ``base``."""
        return self.data.xpos[self._tool_body].copy(), self.data.xquat[self._tool_body].copy()

    @property
    def block_pose(self) -> tuple[FloatArray, FloatArray]:
        """True ``(position (3,), quaternion (w, x, y, z))`` of the block centre in ``base``."""
        qpos = self.data.qpos[self._block_qadr : self._block_qadr + 7]
        return qpos[:3].copy(), qpos[3:].copy()

    @property
    def block_xy(self) -> FloatArray:
        """True xy of the block centre in ``base``."""
        return self.data.qpos[self._block_qadr : self._block_qadr + 2].copy()

    @property
    def block_yaw(self) -> float:
        """True yaw of the block (rad, in (-pi, pi])."""
        return yaw_from_quat(self.data.qpos[self._block_qadr + 3 : self._block_qadr + 7])

    def block_speed(self) -> float:
        """Linear speed of the block centre (m/s)."""
        return float(np.linalg.norm(self.data.qvel[self._block_dofadr : self._block_dofadr + 3]))

    def observed_block_pose(self) -> tuple[FloatArray, float]:
        """``(xy, yaw)`` of the block as a camera would see it: the truth plus the profile's
        calibration offset and noise.

        Each call draws fresh noise from the arm's own generator (reseeded at every reset).
        """
        xy, yaw = self.block_xy, self.block_yaw
        p = self.profile
        if p.obs_offset_xy != (0.0, 0.0):
            xy = xy + np.asarray(p.obs_offset_xy)
        if p.obs_noise_xy > 0.0:
            xy = xy + self._noise_rng.normal(0.0, p.obs_noise_xy, size=2)
        if p.obs_noise_yaw > 0.0:
            yaw = math.remainder(yaw + float(self._noise_rng.normal(0.0, p.obs_noise_yaw)), 2 * math.pi)
        return xy, yaw

    @property
    def target_xy(self) -> FloatArray:
        """xy of the target in ``base``."""
        return self.data.mocap_pos[self._target_mocap, :2].copy()

    @property
    def target_pose(self) -> tuple[FloatArray, FloatArray]:
        """``(position (3,), quaternion (w, x, y, z))`` of the target marker in ``base``."""
        return self.data.mocap_pos[self._target_mocap].copy(), self.data.mocap_quat[self._target_mocap].copy()


def _xy(value: ArrayLike, name: str) -> FloatArray:
    arr = np.asarray(value, dtype=np.float64).reshape(-1)
    if arr.shape != (2,) or not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be two finite numbers, got {value!r}")
    return arr
