"""UR-5 kinematics for the pusher: forward kinematics and damped-least-squares IK (Pinocchio).

The pusher is a vertical rod along tool0's +z; its tip is the point the planner steers. The IK
task is 5-D: the tip position (3) and "tool pointing down" (tool0 z along -z of ``base``, 2).
Rotation about the tool axis is left free because the rod is round: wrist 3's axis *is* the
tool axis, so wrist 3 has a zero column in the task Jacobian and the minimum-norm DLS step never
turns it. The tool yaw therefore follows from the other joints and wrist 3 stays where the
episode started (``HOME_Q`` puts it at 0, 2 pi from either limit).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pinocchio as pin

from seqrank_core.robot import (
    BASE_FRAME,
    JOINT_NAMES,
    TOOL_FRAME,
    joint_position_limits,
    ur5_package_dir,
    ur5_urdf_path,
)

#: Tool0 z axis when "pointing down", in ``base`` (and in the URDF world: both share z).
TOOL_DOWN = np.array([0.0, 0.0, -1.0])
_EYE5 = np.eye(5)
#: Beyond this distance from the shoulder-lift axis [m] no tool-down pose exists
#: (upper arm 0.425 + forearm 0.392 + wrist offsets); used to fail fast on far targets.
_MAX_REACH = 0.95
#: Convergence threshold of the knot solves along a line [m, rad]: 0.1 mm and 0.006 degrees,
#: 25 times inside the planner's 2.5 mm check of the path between knots. From the first-order
#: guess one DLS step lands at about 30 um, so knots stop there instead of taking a further
#: step to 1e-6.
_KNOT_TOLERANCE = 1e-4


class UnreachableError(ValueError):
    """A requested pose or push cannot be realised by the arm; nothing was moved."""


try:  # the gufunc behind np.linalg.solve, without its Python wrapper (a quarter of the time on 5x5)
    from numpy.linalg._umath_linalg import solve1 as _gufunc_solve1
except ImportError:  # pragma: no cover - another numpy layout
    _gufunc_solve1 = None


def _solve5(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``np.linalg.solve(a, b)`` for one small system, raising ``UnreachableError`` when ``a`` is
    singular (a kinematic singularity) instead of returning non-finite values."""
    if _gufunc_solve1 is None:
        try:
            return np.linalg.solve(a, b)
        except np.linalg.LinAlgError as err:
            raise UnreachableError(f"singular task Jacobian: {err}") from err
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        x = _gufunc_solve1(a, b)
    if not math.isfinite(float(x @ x)):
        raise UnreachableError("singular task Jacobian (the arm is at a kinematic singularity)")
    return x


class Ur5Kinematics:
    """Pinocchio model of the UR-5 plus a pusher-tip frame, with FK and DLS IK in ``base``.

    Holds one Pinocchio ``Data`` scratch buffer: not thread-safe, use one instance per thread.

    Args:
        pusher_length: tool0 origin to pusher tip along tool0 +z [m].
        urdf_path: URDF to load (default: example-robot-data's UR-5).
    """

    def __init__(self, pusher_length: float = 0.10, urdf_path: Path | None = None) -> None:
        if not np.isfinite(pusher_length) or pusher_length < 0.0:
            raise ValueError(f"pusher_length must be finite and >= 0, got {pusher_length}")
        path = Path(urdf_path) if urdf_path is not None else ur5_urdf_path()
        self.model: pin.Model = pin.buildModelFromUrdf(str(path))
        names = tuple(self.model.names[i] for i in range(1, self.model.njoints))
        if names != JOINT_NAMES or self.model.nq != 6:
            raise ValueError(f"{path} has joints {names}, expected {JOINT_NAMES}")
        tool_id = self.model.getFrameId(TOOL_FRAME)
        tool = self.model.frames[tool_id]
        tip_in_tool = pin.SE3(np.eye(3), np.array([0.0, 0.0, pusher_length]))
        self._tip_id = self.model.addFrame(
            pin.Frame("pusher_tip", tool.parentJoint, tool_id,
                      tool.placement * tip_in_tool, pin.FrameType.OP_FRAME)
        )
        self._tool_id = self.model.getFrameId(TOOL_FRAME)
        self.data: pin.Data = self.model.createData()
        pin.framesForwardKinematics(self.model, self.data, np.zeros(6))
        # world (= base_link) <- base; constant, the rotation by pi about z.
        self._world_base: pin.SE3 = self.data.oMf[self.model.getFrameId(BASE_FRAME)].copy()
        self._base_world: pin.SE3 = self._world_base.inverse()
        self.pusher_length = float(pusher_length)
        self.lower, self.upper = joint_position_limits()
        self.package_dir = ur5_package_dir()
        # Shoulder-lift axis position in base (fixed: it only turns with the pan about z).
        pin.forwardKinematics(self.model, self.data, np.zeros(6))
        self._shoulder_height = float(self.data.oMi[2].translation[2])
        # (q bytes, task Jacobian) of the last converged solve, reused for the next line's start.
        self._last_jac: tuple[bytes, np.ndarray] = (b"", np.zeros((5, 6)))
        self._chain = self._serial_chain()

    def _serial_chain(self) -> tuple[list[tuple[np.ndarray, np.ndarray, int]], np.ndarray, pin.SE3]:
        """The model's joints as (placement rotation, placement translation, axis index) from the
        root to the tip's joint, the tip's placement in that joint, for :meth:`tip_poses`.
        Read from the Pinocchio model itself, so the batched FK and :meth:`tip_position` share
        one source of truth (a test holds them equal)."""
        axes = {"JointModelRX": 0, "JointModelRY": 1, "JointModelRZ": 2}
        chain = []
        for i in range(1, self.model.njoints):
            kind = self.model.joints[i].shortname()
            if self.model.parents[i] != i - 1 or kind not in axes:
                raise ValueError(f"batched FK needs a serial chain of RX/RY/RZ joints; joint {i} is {kind} "
                                 f"under {self.model.parents[i]}")
            placement = self.model.jointPlacements[i]
            chain.append((placement.rotation.copy(), placement.translation.copy(), axes[kind]))
        tip = self.model.frames[self._tip_id]
        if tip.parentJoint != self.model.njoints - 1:
            raise ValueError("batched FK needs the pusher tip on the last joint")
        # The chain starts from base <- world (its translation is added in tip_poses).
        return chain, self._base_world.rotation.copy(), tip.placement

    def tip_poses(self, qs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`tip_pose` of many joint vectors at once: ``(tips [N, 3], tool z axes [N, 3])``
        in ``base``, by the same model's placements composed in numpy (one pass over the six
        joints for all N, instead of N Pinocchio calls)."""
        qs = np.asarray(qs, dtype=float).reshape(-1, 6)
        chain, base_r, tip = self._chain
        n = len(qs)
        # cols[b, a, i] = R_i[a, b]: the N rotations' columns, contiguous per column, so a
        # constant right factor is one small matrix product for all N and a joint rotation mixes
        # two contiguous blocks.
        cols = np.repeat(base_r.T[:, :, None], n, axis=2)
        pos = np.repeat(self._base_world.translation[:, None], n, axis=1)
        c, s = np.cos(qs.T), np.sin(qs.T)
        for j, (r_place, p_place, axis) in enumerate(chain):
            flat = cols.reshape(3, 3 * n)
            pos += (p_place @ flat).reshape(3, n)
            cols = (r_place.T @ flat).reshape(3, 3, n)
            # Right-multiply by the rotation about the joint axis: it mixes two columns.
            u, v = ((1, 2), (2, 0), (0, 1))[axis]
            col_u, col_v = cols[u].copy(), cols[v]
            cols[u] = col_u * c[j] + col_v * s[j]
            cols[v] = col_v * c[j] - col_u * s[j]
        flat = cols.reshape(3, 3 * n)
        tips = (pos + (tip.translation @ flat).reshape(3, n)).T
        axes = (tip.rotation[:, 2] @ flat).reshape(3, n).T
        return tips, axes

    def tip_positions(self, qs: np.ndarray) -> np.ndarray:
        """:meth:`tip_position` of many joint vectors at once ([N, 6] -> [N, 3]); see :meth:`tip_poses`."""
        return self.tip_poses(qs)[0]

    # ----------------------------------------------------------------- forward kinematics
    def fk(self, q: np.ndarray) -> np.ndarray:
        """4x4 pose of ``tool0`` in ``base`` for joints ``q``."""
        pin.framesForwardKinematics(self.model, self.data, np.asarray(q, dtype=float))
        return (self._base_world * self.data.oMf[self._tool_id]).homogeneous

    def tip_position(self, q: np.ndarray) -> np.ndarray:
        """Pusher-tip position (xyz) in ``base`` for joints ``q``."""
        pin.forwardKinematics(self.model, self.data, np.asarray(q, dtype=float))
        oMtip = pin.updateFramePlacement(self.model, self.data, self._tip_id)
        return self._base_world.act(oMtip.translation)

    def tip_pose(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(tip position in ``base``, tool0 z axis in ``base``) for joints ``q``."""
        pin.forwardKinematics(self.model, self.data, np.asarray(q, dtype=float))
        oMtip = pin.updateFramePlacement(self.model, self.data, self._tip_id)
        return (self._base_world.act(oMtip.translation),
                self._base_world.rotation @ oMtip.rotation[:, 2])

    def joint_heights(self, q: np.ndarray) -> np.ndarray:
        """z in ``base`` of the elbow, wrist 1, wrist 2 and wrist 3 joint origins."""
        pin.forwardKinematics(self.model, self.data, np.asarray(q, dtype=float))
        return np.array([self.data.oMi[j].translation[2] for j in range(3, 7)])

    # ------------------------------------------------------------------ inverse kinematics
    def ik(
        self,
        position: np.ndarray,
        q_init: np.ndarray,
        *,
        tolerance: float = 1e-6,
        max_iterations: int = 100,
        damping: float = 1e-3,
        max_step: float = 0.3,
    ) -> np.ndarray:
        """Joints putting the pusher tip at ``position`` (``base``) with the tool pointing down.

        Damped least squares from ``q_init`` (so the solution stays on ``q_init``'s branch and
        near it), clamped to the joint limits after every step.

        Args:
            position: tip target xyz in ``base`` [m].
            q_init: joints to start from, normally the current joints [rad].
            tolerance: convergence threshold on the position error [m] and on the tool-axis
                error [rad].
            max_iterations: DLS iterations before giving up.
            damping: DLS damping lambda (keeps steps bounded near singularities).
            max_step: largest joint step per iteration (2-norm) [rad].

        Raises:
            UnreachableError: no converged solution within the joint limits.
        """
        target_base = np.asarray(position, dtype=float).reshape(3)
        q = np.clip(np.asarray(q_init, dtype=float).reshape(6), self.lower, self.upper)
        if not (np.all(np.isfinite(target_base)) and np.all(np.isfinite(q))):
            raise ValueError(f"non-finite IK input: position={target_base}, q_init={q}")
        self.check_reach(target_base)
        return self._solve(target_base, q, tolerance, max_iterations, damping, max_step)[0]

    def _solve(self, target_base: np.ndarray, q: np.ndarray, tolerance: float = 1e-6,
               max_iterations: int = 100, damping: float = 1e-3,
               max_step: float = 0.3) -> tuple[np.ndarray, np.ndarray]:
        """The DLS loop of :meth:`ik` from a clipped, finite ``q``: ``(q, task Jacobian at q)``.

        On return ``self.data`` holds the kinematics of the returned ``q`` (joint placements
        ``oMi`` included), which :meth:`ik_line_knots` reads instead of recomputing them.
        """
        target = self._world_base.act(target_base)
        model, data, tip_id = self.model, self.data, self._tip_id
        lower, upper = self.lower, self.upper
        damping_sq = damping * damping * _EYE5
        task_jac = np.empty((5, 6))
        task_err = np.empty(5)
        err_pos = err_rot = math.inf
        for _ in range(max_iterations):
            pin.computeJointJacobians(model, data, q)
            oMtip = pin.updateFramePlacement(model, data, tip_id)
            rot = oMtip.rotation
            e_pos = target - oMtip.translation
            e_axis = _axis_error_to_down(rot[:, 2], rot[:, 0])
            err_pos = math.sqrt(float(e_pos @ e_pos))
            err_rot = math.sqrt(float(e_axis @ e_axis))
            jac = pin.getFrameJacobian(model, data, tip_id, pin.LOCAL_WORLD_ALIGNED)
            # Angular rows projected on the tool's x and y: tilt only, yaw about z left free.
            rot_xy = rot[:, :2].T
            task_jac[:3] = jac[:3]
            task_jac[3:] = rot_xy @ jac[3:]
            if err_pos < tolerance and err_rot < tolerance:
                self._last_jac = (q.tobytes(), task_jac)
                return q, task_jac
            task_err[:3] = e_pos
            task_err[3:] = rot_xy @ e_axis
            dq = task_jac.T @ _solve5(task_jac @ task_jac.T + damping_sq, task_err)
            step = math.sqrt(float(dq @ dq))
            if step > max_step:
                dq *= max_step / step
            q = np.minimum(np.maximum(q + dq, lower), upper)
        raise UnreachableError(
            f"IK did not converge for tip target {np.round(target_base, 4).tolist()} in base "
            f"(residual {err_pos * 1e3:.2f} mm, tool tilt {np.degrees(err_rot):.2f} deg after "
            f"{max_iterations} iterations, joint limits "
            f"{np.round(self.lower, 2).tolist()}..{np.round(self.upper, 2).tolist()})"
        )

    # ----------------------------------------------------------------- straight lines
    def ik_line_knots(
        self,
        start: np.ndarray,
        end: np.ndarray,
        q_start: np.ndarray,
        n_intervals: int,
        *,
        max_knot_jump: float = 0.5,
        min_joint_height: float | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """IK at ``n_intervals + 1`` evenly spaced tip points from ``start`` to ``end``.

        Knots are solved to ``_KNOT_TOLERANCE`` (0.1 mm, 1e-4 rad), not to :meth:`ik`'s 1e-6.
        The first knot is ``q_start`` itself (its tip is taken to be at ``start``); each
        further solve starts from the previous knot moved along the line's tangent (a
        first-order prediction on the same branch), so the joints follow one branch.

        Args:
            start, end: tip positions in ``base`` [m].
            q_start: joints at ``start``.
            n_intervals: number of line segments between knots (>= 1).
            max_knot_jump: largest change of any joint between neighbouring knots [rad];
                more means a singularity or a branch flip, reported as unreachable.
            min_joint_height: if given, the elbow and wrist joint origins must stay above
                this z in ``base`` at every knot (keeps the arm off the table).

        Returns:
            (s [n+1] arc length along the line from ``start`` [m], q [n+1, 6]).

        Raises:
            UnreachableError: a knot has no IK solution, jumps, or hits the height floor.
        """
        s, knots, _ = self.ik_line(start, end, q_start, n_intervals, max_knot_jump=max_knot_jump,
                                   min_joint_height=min_joint_height)
        return s, knots

    def ik_line(
        self,
        start: np.ndarray,
        end: np.ndarray,
        q_start: np.ndarray,
        n_intervals: int,
        *,
        max_knot_jump: float = 0.5,
        min_joint_height: float | None = None,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`ik_line_knots` plus the tangent dq/ds at every knot (see :meth:`line_tangent`),
        taken from the Jacobians the solves computed anyway: ``(s, q, dq/ds)``, each [n+1, ...]."""
        if n_intervals < 1:
            raise ValueError(f"n_intervals must be >= 1, got {n_intervals}")
        start, end = np.asarray(start, dtype=float), np.asarray(end, dtype=float)
        length = float(np.linalg.norm(end - start))
        if length <= 0.0:
            raise ValueError("ik_line needs start != end")
        rhs = np.zeros(5)
        rhs[:3] = self._world_base.rotation @ ((end - start) / length)
        frac = np.linspace(0.0, 1.0, n_intervals + 1)
        points = start + frac[:, None] * (end - start)
        h = length / n_intervals
        knots = np.empty((n_intervals + 1, 6))
        tangents = np.empty((n_intervals + 1, 6))
        knots[0] = np.asarray(q_start, dtype=float)
        cached_q, cached_jac = self._last_jac
        if cached_q == knots[0].tobytes():  # the previous line ended here: its last Jacobian
            tangents[0] = cached_jac.T @ _solve5(cached_jac @ cached_jac.T, rhs)
        else:
            tangents[0] = self.line_tangent(knots[0], (end - start) / length)
        lower, upper = self.lower, self.upper
        for k in range(1, n_intervals + 1):
            guess = np.minimum(np.maximum(knots[k - 1] + h * tangents[k - 1], lower), upper)
            q, task_jac = self._solve(points[k], guess, _KNOT_TOLERANCE)
            knots[k] = q
            tangents[k] = task_jac.T @ _solve5(task_jac @ task_jac.T, rhs)
            jump = float(np.max(np.abs(q - knots[k - 1])))
            if jump > max_knot_jump:
                raise UnreachableError(
                    f"joints jump {jump:.2f} rad between tip points "
                    f"{np.round(points[k - 1], 4).tolist()} and {np.round(points[k], 4).tolist()}: "
                    f"the line passes near a singularity"
                )
            if min_joint_height is not None:
                # self.data holds the kinematics of q (see _solve).
                oMi = self.data.oMi
                low = min(oMi[3].translation[2], oMi[4].translation[2], oMi[5].translation[2],
                          oMi[6].translation[2])
                if low < min_joint_height:
                    raise UnreachableError(
                        f"at tip {np.round(points[k], 4).tolist()} an elbow/wrist joint is at "
                        f"z={low:.3f} m, below the allowed {min_joint_height:.3f} m (table)"
                    )
        return frac * length, knots, tangents

    def line_tangent(self, q: np.ndarray, direction: np.ndarray) -> np.ndarray:
        """dq/ds of the IK solution moving the tip along unit ``direction`` (``base``) at ``q``,
        tool kept down: the minimum-norm solution of J dq = (direction, 0, 0), which is the
        one the DLS iterations follow (wrist 3 does not turn)."""
        q = np.asarray(q, dtype=float)
        pin.computeJointJacobians(self.model, self.data, q)
        rot = pin.updateFramePlacement(self.model, self.data, self._tip_id).rotation
        jac = pin.getFrameJacobian(self.model, self.data, self._tip_id, pin.LOCAL_WORLD_ALIGNED)
        task_jac = np.vstack((jac[:3], rot[:, :2].T @ jac[3:]))
        rhs = np.concatenate((self._world_base.rotation @ np.asarray(direction, float), [0.0, 0.0]))
        return task_jac.T @ _solve5(task_jac @ task_jac.T, rhs)

    def line_deviation(
        self, q_samples: np.ndarray, start: np.ndarray, end: np.ndarray
    ) -> tuple[float, float]:
        """(largest tip distance to segment start-end [m], largest tool tilt [rad]) over samples."""
        start, end = np.asarray(start, dtype=float), np.asarray(end, dtype=float)
        seg = end - start
        seg_sq = float(seg @ seg)
        dist = tilt = 0.0
        for q in np.atleast_2d(q_samples):
            tip, axis = self.tip_pose(q)
            u = 0.0 if seg_sq == 0.0 else min(max(float((tip - start) @ seg) / seg_sq, 0.0), 1.0)
            dist = max(dist, float(np.linalg.norm(tip - start - u * seg)))
            tilt = max(tilt, math.acos(min(1.0, max(-1.0, float(-axis[2])))))
        return dist, tilt

    def check_reach(self, tip_base: np.ndarray) -> None:
        """Raise ``UnreachableError`` (fast, clear message) if a tip target in ``base`` is far
        outside the arm's reach; passing does not guarantee an IK solution."""
        tool0 = tip_base + np.array([0.0, 0.0, self.pusher_length])
        reach = float(np.hypot(np.hypot(tool0[0], tool0[1]), tool0[2] - self._shoulder_height))
        if reach > _MAX_REACH:
            raise UnreachableError(
                f"tip target {np.round(tip_base, 4).tolist()} in base puts tool0 {reach:.3f} m "
                f"from the shoulder; the UR-5 reaches at most ~{_MAX_REACH} m with the tool down"
            )


def _axis_error_to_down(axis: np.ndarray, fallback: np.ndarray) -> np.ndarray:
    """Rotation vector (world frame) turning unit ``axis`` onto ``TOOL_DOWN`` = (0, 0, -1).

    Written out (``axis x (0, 0, -1) = (-a_y, a_x, 0)``) because ``np.cross`` costs more than a
    whole Pinocchio Jacobian here.
    """
    ax, ay, az = float(axis[0]), float(axis[1]), float(axis[2])
    sin = math.hypot(ax, ay)
    cos = -az
    if sin < 1e-12:
        # Aligned (no error) or opposite (turn pi about any perpendicular axis).
        return np.zeros(3) if cos > 0.0 else np.pi * fallback
    scale = math.atan2(sin, cos) / sin
    return np.array([-ay * scale, ax * scale, 0.0])
