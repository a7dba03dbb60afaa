"""Push motion planning for the UR-5: Cartesian push phases -> jerk-limited joint trajectories.

A push along heading psi_k = k pi/4 (counter-clockwise from +x of ``base``) by ``distance``:

1. ``approach``: straight line at approach height to the pre-push point behind the block
   (``block_xy - (block_half_size + pusher_radius + prepush_margin) (cos psi, sin psi)``),
   preceded by ``lift`` (straight up) when the tip starts below approach height and by
   ``align`` (a short joint move turning the tool down) when it starts tilted;
2. ``descend`` to push height; 3. ``push``: straight line of length
   ``distance + prepush_margin`` along psi (the block travels about ``distance``);
4. ``retreat`` straight up to approach height.

Every push must keep the pusher tip inside a configured workspace box in ``base``
(``MotionConfig.tool_box_x/y/z``): the phase targets are checked before any IK, and FK of every
sampled point of the finished trajectory (the start included) after it; a push that would leave
the box raises ``OutsideWorkspaceError`` and nothing is returned, so nothing moves. The box is a
second line of defence behind the task's own workspace: whoever can send a goal or publish a
block pose (a bad perception fix, a stray goal) cannot steer the tool out of it.

Each straight phase is turned into joints by damped-least-squares IK (``seqrank_core.ik``) at
knots along the line, each solve starting from the previous knot (continuity), joined by a
cubic spline q(s) in the arc length s. The knots are refined until FK of the spline midway
between knots stays within half of ``max_path_deviation`` of the line. Timing is a 1-D Ruckig
profile s(t) per phase, at rest at every phase boundary, whose limits on s' s'' s''' are
derived from the spline's derivative bounds so that every joint respects ``max_velocity``,
``max_acceleration`` and ``max_jerk`` (chain rule, see ``_path_limits``). The output is sampled
every ``sample_dt`` plus the exact final point.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass
from typing import Sequence

import numpy as np
from ruckig import InputParameter, Result, Ruckig, Trajectory

from seqrank_core.ik import UnreachableError, Ur5Kinematics
from seqrank_core.robot import DEFAULT_MAX_ACCELERATION, DEFAULT_MAX_JERK, MAX_JOINT_VELOCITY

__all__ = [
    "MotionConfig", "JointTrajectory", "PushPlanner", "UnreachableError", "OutsideWorkspaceError",
    "plan_joint_path", "heading_unit",
]

#: Share of each joint limit the planned profile may use (headroom for rounding).
_LIMIT_MARGIN = 0.98
#: Largest joint change between neighbouring IK knots [rad] before we call it a singularity
#: or a branch flip rather than a smooth path.
_MAX_KNOT_JUMP = 0.5
#: Tool tilt [rad] beyond which the start pose gets an ``align`` move, and the largest tilt
#: tolerated along a planned Cartesian phase.
_ALIGN_TILT = 0.01
_MAX_TILT = 0.03
#: Elbow and wrist joint origins must stay this far above the table [m].
_TABLE_CLEARANCE = 0.05
#: How often the knot spacing may be halved to meet ``max_path_deviation``.
_MAX_REFINEMENTS = 4
#: The workspace box's fields, in axis order.
_BOX_FIELDS = ("tool_box_x", "tool_box_y", "tool_box_z")


class OutsideWorkspaceError(UnreachableError):
    """A push whose pusher tip would leave the configured workspace box
    (``MotionConfig.tool_box_x/y/z``); nothing was moved."""


@dataclass(frozen=True)
class MotionConfig:
    """Geometry of the push and limits of its timing. Lengths in metres, in ``base``."""

    table_z: float = 0.0
    """Height of the table surface in ``base`` (0: the arm is mounted on the table)."""
    pusher_length: float = 0.10
    """tool0 origin to pusher tip along tool0 +z (the rod points down while pushing)."""
    pusher_radius: float = 0.01
    """Radius of the pusher rod."""
    block_half_size: float = 0.025
    """Half the edge of the cube being pushed."""
    push_height: float = 0.015
    """Tip height above the table during ``descend`` end, ``push`` and ``retreat`` start."""
    approach_height: float = 0.09
    """Tip height above the table for the approach and after the retreat."""
    prepush_margin: float = 0.01
    """Gap between the pusher surface and the block face at the pre-push point. The push
    segment is ``distance + prepush_margin`` long from there, so a push of ``distance`` moves
    the block about ``distance`` (``PushPlanner.plan_push`` adds the margin itself)."""
    max_velocity: float = MAX_JOINT_VELOCITY
    """Joint speed limit [rad/s], every joint."""
    max_acceleration: float = DEFAULT_MAX_ACCELERATION
    """Joint acceleration limit [rad/s^2], every joint."""
    max_jerk: float = DEFAULT_MAX_JERK
    """Joint jerk limit [rad/s^3], every joint."""
    max_path_deviation: float = 0.005
    """Largest distance of the tip from the straight line of a Cartesian phase."""
    sample_dt: float = 0.008
    """Output sample period [s] (125 Hz, the UR driver's rate)."""
    max_tip_speed: float = 0.5
    """Extension: tip speed cap on approach, descend and retreat [m/s]."""
    push_speed: float = 0.1
    """Extension: tip speed cap during the push [m/s] (slow enough that the block does not
    slide on after the pusher stops)."""
    waypoint_spacing: float = 0.1
    """Extension: initial distance between IK knots along a line (halved when needed)."""
    tool_box_x: tuple[float, float] = (-0.90, -0.10)
    """Workspace box, x extent (low, high) in ``base`` [m], absolute (not relative to
    WORKSPACE_CENTER): every sampled pusher-tip position of a push, its start included, must lie
    inside the box, or the push is refused before anything moves. The default box holds the
    task's workspace (``TaskConfig.workspace_x/y`` about WORKSPACE_CENTER: x -0.775..-0.175,
    y -0.3..0.3) with room for the pre-push point behind the block, 7 cm pushes, larger blocks and
    a 2 cm calibration offset, and keeps the tip 10 cm from the base axis."""
    tool_box_y: tuple[float, float] = (-0.40, 0.40)
    """Workspace box, y extent (low, high) in ``base`` [m] (see ``tool_box_x``)."""
    tool_box_z: tuple[float, float] = (0.005, 0.30)
    """Workspace box, z extent (low, high) in ``base`` [m] (see ``tool_box_x``): by default the
    tip never comes within 5 mm of the table (``table_z`` 0) nor more than 30 cm above it. Must
    hold ``table_z + push_height`` and ``table_z + approach_height``."""

    def __post_init__(self) -> None:
        for name in ("table_z", "pusher_length", "pusher_radius", "block_half_size",
                     "push_height", "approach_height", "prepush_margin", "max_velocity",
                     "max_acceleration", "max_jerk", "max_path_deviation", "sample_dt",
                     "max_tip_speed", "push_speed", "waypoint_spacing"):
            if not math.isfinite(getattr(self, name)):
                raise ValueError(f"MotionConfig.{name} must be finite, got {getattr(self, name)}")
        for name in ("pusher_length", "pusher_radius", "block_half_size", "max_velocity",
                     "max_acceleration", "max_jerk", "max_path_deviation", "sample_dt",
                     "max_tip_speed", "push_speed", "waypoint_spacing"):
            if getattr(self, name) <= 0.0:
                raise ValueError(f"MotionConfig.{name} must be > 0, got {getattr(self, name)}")
        if self.prepush_margin < 0.0:
            raise ValueError(f"MotionConfig.prepush_margin must be >= 0, got {self.prepush_margin}")
        if self.push_height < 0.0:
            raise ValueError(f"MotionConfig.push_height must be >= 0, got {self.push_height}")
        if self.approach_height <= self.push_height:
            raise ValueError(
                f"MotionConfig.approach_height ({self.approach_height}) must exceed "
                f"push_height ({self.push_height})"
            )
        if self.push_height >= 2.0 * self.block_half_size:
            raise ValueError(
                f"MotionConfig.push_height ({self.push_height}) must be below the block top "
                f"(2 * block_half_size = {2.0 * self.block_half_size})"
            )
        if self.approach_height < 2.0 * self.block_half_size + 0.01:
            warnings.warn(
                f"MotionConfig.approach_height={self.approach_height} leaves under 1 cm above "
                f"the block top ({2.0 * self.block_half_size}); the approach may hit blocks",
                stacklevel=2,
            )
        if self.waypoint_spacing > 0.1:
            raise ValueError(f"MotionConfig.waypoint_spacing must be <= 0.1 m, got {self.waypoint_spacing}")
        for name in _BOX_FIELDS:
            value = getattr(self, name)
            try:
                extent = tuple(float(v) for v in value)
            except (TypeError, ValueError):
                extent = ()
            if len(extent) != 2 or not all(math.isfinite(v) for v in extent) or not extent[0] < extent[1]:
                raise ValueError(f"MotionConfig.{name} must be (low, high), finite, low < high, got {value!r}")
            object.__setattr__(self, name, extent)
        z_low, z_high = self.tool_box_z
        for name in ("push_height", "approach_height"):
            z = self.table_z + getattr(self, name)
            if not z_low < z < z_high:
                raise ValueError(
                    f"MotionConfig.table_z + {name} = {z:.4f} m is outside tool_box_z {self.tool_box_z}: "
                    f"every push would leave the workspace box (move the box with the table)"
                )

    @property
    def tool_box(self) -> tuple[np.ndarray, np.ndarray]:
        """(low corner, high corner) of the workspace box in ``base``, xyz."""
        boxes = [getattr(self, name) for name in _BOX_FIELDS]
        return np.array([b[0] for b in boxes]), np.array([b[1] for b in boxes])

    def describe_tool_box(self) -> str:
        """The box in words, for messages: ``x [-0.9, -0.1] y [...] z [...] m in base``."""
        return " ".join(f"{axis} [{lo:g}, {hi:g}]" for axis, (lo, hi)
                        in zip("xyz", (getattr(self, n) for n in _BOX_FIELDS))) + " m in base"


@dataclass(frozen=True, eq=False)
class JointTrajectory:
    """A time-stamped joint trajectory, joints in ``JOINT_NAMES`` order.

    ``phases`` lists ``(name, t_start)`` in time order; a phase ends where the next begins
    (the last at ``t[-1]``). ``qdd`` (an extension) holds the accelerations where known.
    """

    t: np.ndarray
    """float64[T] sample times from the start [s], increasing, t[0] = 0."""
    q: np.ndarray
    """float64[T, 6] joint positions [rad]."""
    qd: np.ndarray
    """float64[T, 6] joint velocities [rad/s]."""
    phases: tuple[tuple[str, float], ...]
    """(name, t_start) of each phase, e.g. approach, descend, push, retreat."""
    qdd: np.ndarray | None = None
    """float64[T, 6] joint accelerations [rad/s^2], or None."""

    def __post_init__(self) -> None:
        n = len(self.t)
        if n < 1 or self.q.shape != (n, 6) or self.qd.shape != (n, 6):
            raise ValueError(f"shapes t{self.t.shape} q{self.q.shape} qd{self.qd.shape} disagree")
        if self.qdd is not None and self.qdd.shape != (n, 6):
            raise ValueError(f"qdd shape {self.qdd.shape} != {(n, 6)}")
        if n > 1 and not np.all(np.diff(self.t) > 0.0):
            raise ValueError("JointTrajectory.t must be strictly increasing")

    @property
    def duration(self) -> float:
        """Time of the last sample [s]."""
        return float(self.t[-1])

    def phase_interval(self, name: str) -> tuple[float, float]:
        """(t_start, t_end) of the phase called ``name``; KeyError if absent."""
        for i, (phase, start) in enumerate(self.phases):
            if phase == name:
                end = self.phases[i + 1][1] if i + 1 < len(self.phases) else self.duration
                return start, end
        raise KeyError(f"no phase {name!r} in {[p for p, _ in self.phases]}")

    def phase_mask(self, name: str) -> np.ndarray:
        """Boolean mask of the samples with t inside phase ``name`` (ends included)."""
        start, end = self.phase_interval(name)
        return (self.t >= start - 1e-12) & (self.t <= end + 1e-12)


def _first_outside(points: np.ndarray, low: np.ndarray, high: np.ndarray) -> int | None:
    """Index of the first of ``points`` ([N, 3]) outside the box ``low``..``high``, or None."""
    outside = np.any((points < low) | (points > high), axis=1)
    return int(np.argmax(outside)) if np.any(outside) else None


def _outside_start(tip: np.ndarray, config: MotionConfig) -> str:
    return (f"the pusher tip starts at {np.round(tip, 4).tolist()}, outside the workspace box "
            f"({config.describe_tool_box()}); move the arm into the box first (for example to "
            f"HOME_Q from the pendant)")


def heading_unit(heading_bin: int) -> np.ndarray:
    """Unit xy vector of heading bin k: (cos k pi/4, sin k pi/4) in ``base``."""
    psi = heading_bin * math.pi / 4.0
    return np.array([math.cos(psi), math.sin(psi)])


class _JointSpline:
    """Cubic spline q(s) through knots (s_k, q_k) with exact derivative bounds.

    ``end_slopes=(dq/ds at s_0, dq/ds at s_n)`` clamps the ends (used for IK paths, whose true
    end tangents are known from the Jacobian); without it the ends are natural (q'' = 0),
    which is exact for straight joint-space segments. Clamping matters: forcing q'' = 0 at the
    ends of a curved IK path puts a spurious third-derivative spike into the end intervals.
    """

    def __init__(self, s: np.ndarray, q: np.ndarray,
                 end_slopes: tuple[np.ndarray, np.ndarray] | None = None) -> None:
        self.s, self.q = np.asarray(s, dtype=float), np.asarray(q, dtype=float)
        n = len(self.s)
        h = np.diff(self.s)
        assert n >= 2 and np.all(h > 0.0), "spline knots must increase"
        slope = np.diff(self.q, axis=0) / h[:, None]
        self.h, self.slope = h, slope
        self.length = float(self.s[-1] - self.s[0])
        if n == 2:
            # One interval: the 2x2 system below in closed form (the common case of short lines).
            if end_slopes is None:
                self.m = np.zeros((2, 6))
            else:
                r0 = 6.0 * (slope[0] - np.asarray(end_slopes[0], dtype=float))
                r1 = 6.0 * (np.asarray(end_slopes[1], dtype=float) - slope[0])
                self.m = np.stack(((2.0 * r0 - r1), (2.0 * r1 - r0))) / (3.0 * h[0])
            return
        # Tridiagonal system for the knot second derivatives m (rows: continuity of q').
        a = np.zeros((n, n))
        rhs = np.zeros_like(self.q)
        idx = np.arange(1, n - 1)
        a[idx, idx - 1], a[idx, idx], a[idx, idx + 1] = h[:-1], 2.0 * (h[:-1] + h[1:]), h[1:]
        rhs[1:-1] = 6.0 * np.diff(slope, axis=0)
        if end_slopes is None:
            a[0, 0] = a[-1, -1] = 1.0  # natural: m_0 = m_n = 0
        else:
            a[0, 0], a[0, 1] = 2.0 * h[0], h[0]
            a[-1, -2], a[-1, -1] = h[-1], 2.0 * h[-1]
            rhs[0] = 6.0 * (slope[0] - np.asarray(end_slopes[0], dtype=float))
            rhs[-1] = 6.0 * (np.asarray(end_slopes[1], dtype=float) - slope[-1])
        self.m = np.linalg.solve(a, rhs)

    def midpoints(self) -> np.ndarray:
        """q in the middle of every interval ([n-1, 6]), i.e. ``evaluate`` there, in closed form."""
        h = self.h[:, None]
        return 0.5 * (self.q[:-1] + self.q[1:]) - (self.m[:-1] + self.m[1:]) * (h * h / 16.0)

    def evaluate(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(q, dq/ds, d2q/ds2) at parameters ``s`` (shape [N]); each [N, 6]."""
        knots = self.s
        s = np.minimum(np.maximum(np.asarray(s, dtype=float), knots[0]), knots[-1])
        if len(self.h) == 1:
            # One interval (most push phases): its rows broadcast, no gather per sample.
            h = self.h[0]
            a = ((knots[1] - s) / h)[:, None]  # weight of the left knot
            m0, m1, q0, q1, slope = self.m[0], self.m[1], self.q[0], self.q[1], self.slope[0]
        else:
            i = np.minimum(np.searchsorted(knots, s, side="right") - 1, len(self.h) - 1)
            h = self.h[i][:, None]
            a = ((knots[i + 1] - s)[:, None]) / h
            m0, m1, q0, q1, slope = self.m[i], self.m[i + 1], self.q[i], self.q[i + 1], self.slope[i]
        b = 1.0 - a
        q = a * q0 + b * q1 + ((a * a * a - a) * m0 + (b * b * b - b) * m1) * (h * h / 6.0)
        dq = slope + ((1.0 - 3.0 * a * a) * m0 + (3.0 * b * b - 1.0) * m1) * (h / 6.0)
        ddq = a * m0 + b * m1
        return q, dq, ddq

    def derivative_bounds(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Per-joint max over s of |q'|, |q''| and |q'''| (each [6])."""
        m, h, slope = self.m, self.h[:, None], self.slope
        g2 = np.max(np.abs(m), axis=0)
        g3 = np.max(np.abs(np.diff(m, axis=0)) / h, axis=0)
        # |q'| peaks at a knot or where q'' (linear on each interval) crosses zero.
        m0, m1 = m[:-1], m[1:]
        dq_left = slope - (2.0 * m0 + m1) * (h / 6.0)  # q' at each interval's left knot
        dq_last = slope[-1] + (m0[-1] + 2.0 * m1[-1]) * (h[-1] / 6.0)
        g1 = np.maximum(np.max(np.abs(dq_left), axis=0), np.abs(dq_last))
        cross = (m0 * m1) < 0.0
        if np.any(cross):
            k, j = np.nonzero(cross)
            a = m1[k, j] / (m1[k, j] - m0[k, j])  # weight of the left knot where q'' = 0
            dq_star = slope[k, j] + ((1.0 - 3.0 * a * a) * m0[k, j]
                                     + (3.0 * (1.0 - a) ** 2 - 1.0) * m1[k, j]) * self.h[k] / 6.0
            np.maximum.at(g1, j, np.abs(dq_star))
        return g1, g2, g3


def _path_limits(
    spline: _JointSpline, v_max: float, a_max: float, j_max: float, speed_cap: float | None
) -> tuple[float, float, float]:
    """Limits on (s', s'', s''') keeping every joint within (v_max, a_max, j_max).

    With q(t) = q(s(t)): q' s' = qd; q' s'' + q'' s'^2 = qdd;
    q' s''' + 3 q'' s' s'' + q''' s'^3 = qddd. Bounding each term by the spline's derivative
    bounds g1, g2, g3 gives sufficient conditions, solved in that order. The curvature terms
    are allowed at most half the acceleration / jerk budget (the speed is lowered otherwise).
    """
    g1, g2, g3 = spline.derivative_bounds()
    v_max, a_max, j_max = (_LIMIT_MARGIN * x for x in (v_max, a_max, j_max))
    moving = g1 > 1e-12
    if not np.any(moving):
        raise UnreachableError("degenerate path: no joint moves along it")
    v = v_max / float(np.max(g1))
    if speed_cap is not None:
        v = min(v, speed_cap)
    for _ in range(60):
        a = float(np.min((a_max - g2[moving] * v * v) / g1[moving]))
        if float(np.max(g2 * v * v)) <= 0.5 * a_max and a > 0.0:
            jerk_rest = j_max - 3.0 * g2 * v * a - g3 * v**3
            if float(np.min(jerk_rest)) >= 0.5 * j_max:
                j = float(np.min(jerk_rest[moving] / g1[moving]))
                return v, a, j
        v *= 0.8
    raise UnreachableError("path too curved in joint space to time within the joint limits")


def _time_profile(length: float, v: float, a: float, j: float) -> Trajectory:
    """Rest-to-rest 1-D Ruckig profile from 0 to ``length`` within (v, a, j)."""
    inp = InputParameter(1)
    inp.current_position, inp.target_position = [0.0], [length]
    inp.max_velocity, inp.max_acceleration, inp.max_jerk = [v], [a], [j]
    trajectory = Trajectory(1)
    result = Ruckig(1).calculate(inp, trajectory)
    if result not in (Result.Working, Result.Finished):
        raise UnreachableError(f"Ruckig failed ({result}) for a {length:.4f} path, limits {v, a, j}")
    return trajectory


def _profile_at(trajectory: Trajectory, times: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(s, s', s'') of a 1-D rest-to-rest Ruckig profile at many ``times`` at once.

    Ruckig's profile is seven constant-jerk phases: durations ``t``, jerks ``j``, and the state
    ``p, v, a`` at the start of each phase (and at the end). Evaluating those cubics in numpy
    gives what ``Trajectory.at_time`` gives (to rounding), without a Python call per sample.
    """
    prof = trajectory.profiles[0][0]
    if len(trajectory.profiles) != 1 or prof.brake.duration > 0.0 or prof.accel.duration > 0.0:
        # Not a plain rest-to-rest profile (never built here): ask Ruckig sample by sample.
        sva = np.array([[x[0] for x in trajectory.at_time(float(t))] for t in np.atleast_1d(times)])
        return sva[:, 0], sva[:, 1], sva[:, 2]
    durations = np.asarray(prof.t, dtype=float)
    jerk = np.asarray(prof.j, dtype=float)
    p0, v0, a0 = (np.asarray(x, dtype=float) for x in (prof.p, prof.v, prof.a))
    ends = np.cumsum(durations)
    t = np.clip(np.asarray(times, dtype=float), 0.0, ends[-1])
    i = np.minimum(np.searchsorted(ends, t, side="right"), len(durations) - 1)
    tau = t - (ends[i] - durations[i])
    j, a, v = jerk[i], a0[i], v0[i]
    pos = p0[i] + tau * (v + tau * (a / 2.0 + tau * j / 6.0))
    vel = v + tau * (a + tau * j / 2.0)
    acc = a + tau * j
    at_end = t >= ends[-1]
    pos[at_end], vel[at_end], acc[at_end] = p0[-1], v0[-1], a0[-1]
    return pos, vel, acc


@dataclass(frozen=True)
class _Piece:
    """One rest-to-rest phase: a spline timed by a 1-D profile (or a zero-length hold)."""

    name: str
    q_end: np.ndarray
    spline: _JointSpline | None = None
    profile: Trajectory | None = None

    @property
    def duration(self) -> float:
        return 0.0 if self.profile is None else float(self.profile.duration)


def _timed_piece(name: str, spline: _JointSpline, config: MotionConfig,
                 speed_cap: float | None) -> _Piece:
    """Time ``spline`` within the joint limits of ``config`` (and ``speed_cap`` on s')."""
    if spline.length < 1e-9 or float(np.max(np.abs(spline.q - spline.q[0]))) < 1e-12:
        return _Piece(name, spline.q[-1])
    v, a, j = _path_limits(spline, config.max_velocity, config.max_acceleration,
                           config.max_jerk, speed_cap)
    return _Piece(name, spline.q[-1], spline, _time_profile(spline.length, v, a, j))


def _sample(pieces: Sequence[_Piece], q_start: np.ndarray, dt: float) -> JointTrajectory:
    """Sample consecutive rest-to-rest pieces every ``dt`` plus the exact final point."""
    starts = np.concatenate(([0.0], np.cumsum([p.duration for p in pieces])))
    total = float(starts[-1])
    n = int(math.floor(total / dt + 1e-9))
    t = np.arange(n + 1) * dt
    if total - t[-1] > 1e-6:
        t = np.append(t, total)
    else:
        t[-1] = total  # within 1 us of the grid: move the last sample onto the end
    q = np.tile(np.asarray(q_start, dtype=float), (len(t), 1))
    qd, qdd = np.zeros_like(q), np.zeros_like(q)
    # Piece k owns (start_k, end_k]; boundary samples are at rest, so the choice is moot.
    owner = np.minimum(np.searchsorted(starts[1:], t, side="left"), len(pieces) - 1)
    for k, piece in enumerate(pieces):
        sel = np.nonzero(owner == k)[0]
        if sel.size == 0:
            continue
        if piece.profile is None or piece.spline is None:
            q[sel] = piece.q_end
            continue
        local = np.clip(t[sel] - starts[k], 0.0, piece.duration)
        pos, vel, acc = _profile_at(piece.profile, local)
        qs, dqs, ddqs = piece.spline.evaluate(pos)
        q[sel] = qs
        qd[sel] = dqs * vel[:, None]
        qdd[sel] = dqs * acc[:, None] + ddqs * (vel * vel)[:, None]
    phases = tuple((p.name, float(s)) for p, s in zip(pieces, starts[:-1]))
    return JointTrajectory(t=t, q=q, qd=qd, phases=phases, qdd=qdd)


def plan_joint_path(
    waypoints_q: np.ndarray | Sequence[Sequence[float]],
    *,
    max_velocity: float = MAX_JOINT_VELOCITY,
    max_acceleration: float = DEFAULT_MAX_ACCELERATION,
    max_jerk: float = DEFAULT_MAX_JERK,
    sample_dt: float = 0.008,
    stop_at_waypoints: bool = True,
    phase_names: Sequence[str] | None = None,
) -> JointTrajectory:
    """Jerk-limited joint trajectory through joint waypoints, from rest to rest.

    ``stop_at_waypoints=True``: a straight joint-space segment per pair of waypoints, at rest
    at each waypoint (phases ``segment_0, segment_1, ...`` unless named). ``False``: one
    natural cubic spline through all waypoints (chord-length parameter), one phase ``path``.
    Use it for moves that need no Cartesian path, e.g. going to ``HOME_Q``.

    Raises:
        ValueError: fewer than 2 waypoints, wrong shape, non-finite values or bad limits.
    """
    wps = np.asarray(waypoints_q, dtype=float)
    if wps.ndim != 2 or wps.shape[1] != 6 or len(wps) < 2 or not np.all(np.isfinite(wps)):
        raise ValueError(f"waypoints_q must be finite, shape [N>=2, 6], got shape {wps.shape}")
    # Reuse MotionConfig's validation of the limits and the sample period.
    config = MotionConfig(max_velocity=max_velocity, max_acceleration=max_acceleration,
                          max_jerk=max_jerk, sample_dt=sample_dt)
    if stop_at_waypoints:
        splines = [_JointSpline(np.array([0.0, max(np.linalg.norm(b - a), 1e-12)]), np.stack((a, b)))
                   for a, b in zip(wps[:-1], wps[1:])]
        names = list(phase_names) if phase_names else [f"segment_{i}" for i in range(len(splines))]
    else:
        keep = np.concatenate(([True], np.linalg.norm(np.diff(wps, axis=0), axis=1) > 1e-9))
        pts = wps[keep]
        if len(pts) < 2:
            pts = wps[[0, -1]]
        chord = np.concatenate(([0.0], np.cumsum(np.maximum(
            np.linalg.norm(np.diff(pts, axis=0), axis=1), 1e-12))))
        splines = [_JointSpline(chord, pts)]
        names = list(phase_names) if phase_names else ["path"]
    if len(names) != len(splines):
        raise ValueError(f"{len(names)} phase_names for {len(splines)} phases")
    pieces = [_timed_piece(name, spline, config, None) for name, spline in zip(names, splines)]
    return _sample(pieces, wps[0], sample_dt)


class PushPlanner:
    """Plans pushes of the block as jerk-limited joint trajectories (see the module docstring).

    Pure and deterministic: the same inputs give the same trajectory, and a push that cannot be
    executed raises ``UnreachableError`` before anything is returned, so nothing moves.
    Not thread-safe (it shares the kinematics' scratch data): one planner per thread.

    Args:
        config: geometry and limits; default ``MotionConfig()``.
        kinematics: a prepared ``Ur5Kinematics`` (default: built from the UR-5 URDF with
            ``config.pusher_length``).
    """

    def __init__(self, config: MotionConfig | None = None,
                 kinematics: Ur5Kinematics | None = None) -> None:
        self.config = config if config is not None else MotionConfig()
        self.kinematics = (kinematics if kinematics is not None
                           else Ur5Kinematics(self.config.pusher_length))
        if abs(self.kinematics.pusher_length - self.config.pusher_length) > 1e-12:
            raise ValueError(
                f"kinematics.pusher_length={self.kinematics.pusher_length} differs from "
                f"config.pusher_length={self.config.pusher_length}"
            )

    # -------------------------------------------------------------- kinematics shortcuts
    def fk(self, q: np.ndarray) -> np.ndarray:
        """4x4 pose of ``tool0`` in ``base``."""
        return self.kinematics.fk(q)

    def tip_position(self, q: np.ndarray) -> np.ndarray:
        """Pusher-tip xyz in ``base``."""
        return self.kinematics.tip_position(q)

    def ik(self, position: np.ndarray, q_init: np.ndarray) -> np.ndarray:
        """Joints with the pusher tip at ``position`` (``base``), tool down, from ``q_init``."""
        return self.kinematics.ik(position, q_init)

    # ------------------------------------------------------------------------ planning
    def push_points(self, block_xy: np.ndarray, heading_bin: int,
                    distance: float) -> dict[str, np.ndarray]:
        """Tip waypoints of a push of the block by ``distance`` in ``base``: ``prepush_above``,
        ``prepush``, ``push_end``, ``retreat`` (the end of the retreat, above ``push_end``).

        ``prepush`` is ``prepush_margin`` short of the block face, and the push segment is
        ``distance + prepush_margin`` long, so the pusher ends ``distance`` past where the face
        was."""
        cfg = self.config
        xy = np.asarray(block_xy, dtype=float).reshape(-1)
        if xy.shape != (2,) or not np.all(np.isfinite(xy)):
            raise ValueError(f"block_xy must be 2 finite numbers, got {block_xy!r}")
        if isinstance(heading_bin, bool) or int(heading_bin) != heading_bin or not 0 <= heading_bin <= 7:
            raise ValueError(f"heading_bin must be an integer in 0..7, got {heading_bin!r}")
        if not math.isfinite(distance) or distance < 0.0:
            raise ValueError(f"distance must be finite and >= 0, got {distance!r}")
        u = heading_unit(int(heading_bin))
        pre = xy - (cfg.block_half_size + cfg.pusher_radius + cfg.prepush_margin) * u
        end = pre + (distance + cfg.prepush_margin) * u
        z_push, z_app = cfg.table_z + cfg.push_height, cfg.table_z + cfg.approach_height
        return {
            "prepush_above": np.array([pre[0], pre[1], z_app]),
            "prepush": np.array([pre[0], pre[1], z_push]),
            "push_end": np.array([end[0], end[1], z_push]),
            "retreat": np.array([end[0], end[1], z_app]),
        }

    def plan_push(self, q0: np.ndarray, block_xy: np.ndarray, heading_bin: int,
                  distance: float) -> JointTrajectory:
        """Trajectory from joints ``q0`` that pushes the block at ``block_xy`` by ``distance``
        along heading bin ``heading_bin``; phases ``[align,] [lift,] approach, descend, push,
        retreat``. ``distance`` is the block's travel: the planner adds ``prepush_margin`` to
        the push segment itself (see :meth:`push_points`).

        Raises:
            ValueError: malformed input (shapes, heading outside 0..7, q0 outside the limits).
            UnreachableError: some part of the push is out of reach, near a singularity, or
                would bring the arm to the table; the message names the phase and the point.
            OutsideWorkspaceError: (an ``UnreachableError``) the pusher tip would leave the
                workspace box, or starts outside it; the message names the phase, the point
                and the box.
        """
        cfg, kin = self.config, self.kinematics
        q0 = np.asarray(q0, dtype=float).reshape(-1)
        if q0.shape != (6,) or not np.all(np.isfinite(q0)):
            raise ValueError(f"q0 must be 6 finite joint positions, got {q0!r}")
        if np.any(q0 < kin.lower - 1e-6) or np.any(q0 > kin.upper + 1e-6):
            raise ValueError(f"q0={np.round(q0, 4).tolist()} is outside the joint limits")
        points = self.push_points(block_xy, heading_bin, distance)
        context = (f"push of block {np.round(np.asarray(block_xy, float), 4).tolist()} heading "
                   f"{heading_bin} by {distance} m")
        for point in points.values():
            try:
                kin.check_reach(point)
            except UnreachableError as err:
                raise UnreachableError(f"{context}: {err}") from err
        # The box before any IK, with the phase that would leave it; then every sample, below.
        for phase, name in (("approach", "prepush_above"), ("descend", "prepush"), ("push", "push_end"),
                            ("retreat", "retreat")):
            if _first_outside(points[name][None, :], *cfg.tool_box) is not None:
                raise OutsideWorkspaceError(
                    f"{context}: the {phase} phase would take the pusher tip to "
                    f"{np.round(points[name], 4).tolist()}, outside the workspace box "
                    f"({cfg.describe_tool_box()})")
        tip, axis = kin.tip_pose(q0)
        if _first_outside(tip[None, :], *cfg.tool_box) is not None:
            raise OutsideWorkspaceError(f"{context}: {_outside_start(tip, cfg)}")
        pieces: list[_Piece] = []
        q = q0
        try:
            if math.acos(min(1.0, max(-1.0, float(-axis[2])))) > _ALIGN_TILT:
                q = kin.ik(tip, q0)
                pieces.append(_timed_piece(
                    "align", _JointSpline(np.array([0.0, 1.0]), np.stack((q0, q))), cfg, None))
            legs = []
            z_app = cfg.table_z + cfg.approach_height
            if tip[2] < z_app - 1e-3:
                legs.append(("lift", np.array([tip[0], tip[1], z_app]), cfg.max_tip_speed))
            legs += [("approach", points["prepush_above"], cfg.max_tip_speed),
                     ("descend", points["prepush"], cfg.max_tip_speed),
                     ("push", points["push_end"], cfg.push_speed),
                     ("retreat", points["retreat"], cfg.max_tip_speed)]
            for name, target, cap in legs:
                try:
                    pieces.append(self._line_piece(name, tip, target, q, cap))
                except UnreachableError as err:
                    raise UnreachableError(f"{name} phase: {err}") from err
                q, tip = pieces[-1].q_end, target
        except UnreachableError as err:
            raise UnreachableError(f"{context}: {err}") from err
        trajectory = _sample(pieces, q0, cfg.sample_dt)
        if np.any(trajectory.q < kin.lower - 1e-6) or np.any(trajectory.q > kin.upper + 1e-6):
            raise UnreachableError(f"{context}: the trajectory leaves the joint limits")
        try:
            self.check_tool_path(trajectory)
        except OutsideWorkspaceError as err:
            raise OutsideWorkspaceError(f"{context}: {err}") from err
        return trajectory

    def check_tool_path(self, trajectory: JointTrajectory) -> None:
        """Raise ``OutsideWorkspaceError`` if FK puts the pusher tip of any sample of
        ``trajectory`` outside the workspace box; the message names the phase and the point."""
        tips = self.kinematics.tip_positions(trajectory.q)
        index = _first_outside(tips, *self.config.tool_box)
        if index is None:
            return
        if index == 0:
            raise OutsideWorkspaceError(_outside_start(tips[0], self.config))
        where = np.round(tips[index], 4).tolist()
        box = self.config.describe_tool_box()
        t = float(trajectory.t[index])
        phase = next((name for name, start in reversed(trajectory.phases) if t >= start), "?")
        raise OutsideWorkspaceError(
            f"the {phase} phase would take the pusher tip to {where} at t = {t:.3f} s, outside the "
            f"workspace box ({box})")

    def _line_piece(self, name: str, start: np.ndarray, end: np.ndarray,
                    q_start: np.ndarray, speed_cap: float) -> _Piece:
        """Straight tip line ``start`` -> ``end`` from ``q_start``: IK knots, spline, timing."""
        cfg, kin = self.config, self.kinematics
        length = float(np.linalg.norm(end - start))
        if length < 1e-6:
            return _Piece(name, np.asarray(q_start, dtype=float))
        direction = (end - start) / length
        spacing, dev, tilt = cfg.waypoint_spacing, math.inf, math.inf
        for _ in range(_MAX_REFINEMENTS + 1):
            n = max(1, math.ceil(length / spacing - 1e-9))
            s, knots, tangents = kin.ik_line(start, end, q_start, n, max_knot_jump=_MAX_KNOT_JUMP,
                                             min_joint_height=cfg.table_z + _TABLE_CLEARANCE)
            spline = _JointSpline(s, knots, (tangents[0], tangents[-1]))
            dev, tilt = kin.line_deviation(spline.midpoints(), start, end)
            # Half the tolerance at the midpoints leaves room for the samples in between.
            if dev <= 0.5 * cfg.max_path_deviation and tilt <= _MAX_TILT:
                return _timed_piece(name, spline, cfg, speed_cap)
            spacing *= 0.5
        raise UnreachableError(
            f"cannot keep the tip within {cfg.max_path_deviation} m of the line "
            f"{np.round(start, 4).tolist()} -> {np.round(end, 4).tolist()} "
            f"(deviation {dev * 1e3:.2f} mm, tilt {math.degrees(tilt):.2f} deg)"
        )
