"""Checks on incoming messages, shared by the nodes: bad input stops here with a clear error.

Each ``check_*`` raises ``ValueError`` with the offending value in the message; the node's
callback catches it and answers a refusal (service, action) or drops the message with a
throttled warning (topic), changing nothing. Jazzy's generated message classes do not
range-check fields, and any process on the DDS domain may publish, so a callback cannot assume
that a field holds what its comment says. The bounds below reject corrupt values, not unusual
ones: they sit far outside anything the arm, the sim or the task produce.
"""

from __future__ import annotations

import functools
import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass

import numpy as np

from seqrank_core.robot import BASE_FRAME, JOINT_NAMES

#: Serialisation format of RewardModel.weights (``seqrank_core.reward_model.RewardModel.to_bytes``).
REWARD_MODEL_FORMAT = "seqrank-reward-model/v1"
#: No pose in the arm's scene lies further than this from ``base`` (m); the UR-5 reaches 0.85 m.
MAX_POSE_RANGE = 10.0
#: tf2's tolerance on |q|^2 - 1 for a quaternion (BufferCore::setTransform refuses beyond it).
QUATERNION_TOLERANCE = 0.01
#: UR joints turn at most +-2 pi; a reading past this margin is not a joint angle (rad).
MAX_ABS_JOINT = 2.0 * math.pi + 0.1
#: Largest reward-model blob a node will load (bytes); the default model is ~0.5 MB.
MAX_REWARD_MODEL_BYTES = 64 * 1024 * 1024
#: Largest |episode return| taken as real: the push task earns at most ~30 per step over 50.
MAX_ABS_RETURN = 1e6
#: Longest ``source`` of an answer (characters).
MAX_SOURCE_LENGTH = 200


def check_pose(msg, what: str = "pose") -> None:
    """A PoseStamped in ``base``: finite, within MAX_POSE_RANGE, with a unit quaternion."""
    frame = msg.header.frame_id
    if frame not in ("", BASE_FRAME):
        raise ValueError(f"{what}: frame {frame!r}, expected {BASE_FRAME!r}")
    p, q = msg.pose.position, msg.pose.orientation
    position = (p.x, p.y, p.z)
    if not all(math.isfinite(v) and abs(v) <= MAX_POSE_RANGE for v in position):
        raise ValueError(f"{what}: position {position} is not finite or lies beyond {MAX_POSE_RANGE} m")
    quat = (q.w, q.x, q.y, q.z)
    if not all(math.isfinite(v) for v in quat) or abs(sum(v * v for v in quat) - 1.0) > QUATERNION_TOLERANCE:
        raise ValueError(f"{what}: orientation (w, x, y, z) = {quat} is not a unit quaternion")


def ur5_joint_positions(msg) -> np.ndarray | None:
    """The six UR-5 joint positions of a JointState in JOINT_NAMES order, mapped by name.

    None for a message that names none of the six (another device's joint states share the
    topic); ValueError for one that names some but is partial, ambiguous or not finite.
    """
    names = list(msg.name)
    if not any(j in names for j in JOINT_NAMES):
        return None
    if len(msg.position) != len(names):
        raise ValueError(f"joint state: {len(names)} names but {len(msg.position)} positions")
    if len(set(names)) != len(names):
        raise ValueError(f"joint state: duplicate joint names in {names}")
    missing = [j for j in JOINT_NAMES if j not in names]
    if missing:
        raise ValueError(f"joint state: missing {missing}")
    q = np.array([msg.position[names.index(j)] for j in JOINT_NAMES], dtype=np.float64)
    if not np.all(np.isfinite(q) & (np.abs(q) <= MAX_ABS_JOINT)):
        raise ValueError(f"joint state: positions {q.tolist()} are not finite joint angles")
    return q


@dataclass(frozen=True)
class JointLimits:
    """Position and speed limits of the six joints, in JOINT_NAMES order (rad, rad/s)."""

    lower: tuple[float, ...]
    upper: tuple[float, ...]
    velocity: tuple[float, ...]


@functools.lru_cache(maxsize=4)
def _urdf_limits(path: str) -> JointLimits:
    joints = {j.get("name"): j for j in ET.parse(path).getroot().findall("joint")}  # not <transmission>s
    lower, upper, velocity = [], [], []
    for name in JOINT_NAMES:
        limit = joints[name].find("limit") if name in joints else None
        if limit is None:
            raise ValueError(f"joint {name!r} or its <limit> missing in {path}")
        lower.append(float(limit.get("lower")))
        upper.append(float(limit.get("upper")))
        velocity.append(float(limit.get("velocity")))
    return JointLimits(tuple(lower), tuple(upper), tuple(velocity))


def urdf_joint_limits() -> JointLimits:
    """The ``<limit lower upper velocity>`` of each UR-5 joint in the URDF (``ur5_urdf_path``)."""
    from seqrank_core.robot import ur5_urdf_path

    return _urdf_limits(str(ur5_urdf_path()))


#: Slack on the limits for rounding in a planner's output (rad, rad/s): a point planned exactly at
#: a limit and written out in floating point must not be refused.
LIMIT_SLACK = 1e-6


def check_trajectory_limits(t: np.ndarray, q: np.ndarray, qd: np.ndarray | None, limits: JointLimits,
                            q_start: np.ndarray | None = None) -> None:
    """A joint trajectory (times from start, positions and optional velocities in JOINT_NAMES
    order) keeps within the URDF's joint limits, as the UR controller requires: every position
    within [lower, upper], every given velocity and every velocity implied by consecutive points
    (and by ``q_start`` to the first point, when its time is > 0) at most the joint's speed limit.
    ValueError naming the point, joint, value and limit otherwise."""
    lower, upper, vmax = (np.asarray(v) for v in (limits.lower, limits.upper, limits.velocity))
    outside = (q < lower - LIMIT_SLACK) | (q > upper + LIMIT_SLACK)
    if np.any(outside):
        k, j = np.argwhere(outside)[0]
        raise ValueError(f"point {k}: {JOINT_NAMES[j]} at {q[k, j]:.4f} rad is beyond its URDF position "
                         f"limits [{lower[j]:.4f}, {upper[j]:.4f}]")
    if qd is not None:
        over = np.abs(qd) > vmax + LIMIT_SLACK
        if np.any(over):
            k, j = np.argwhere(over)[0]
            raise ValueError(f"point {k}: {JOINT_NAMES[j]} velocity {qd[k, j]:.4f} rad/s is beyond its URDF "
                             f"velocity limit {vmax[j]:.4f} rad/s")
    times, points = np.asarray(t, dtype=np.float64), np.asarray(q, dtype=np.float64)
    first = 0
    if q_start is not None and times.size and times[0] > 0.0:
        times, points, first = np.concatenate([[0.0], times]), np.vstack([q_start, points]), -1
    if times.size < 2:
        return
    dt = np.diff(times)
    if np.any(dt <= 0.0):
        k = int(np.argmax(dt <= 0.0)) + first
        raise ValueError(f"times from start must increase; point {k + 1} is not after point {k}")
    implied = np.abs(np.diff(points, axis=0)) / dt[:, None]
    over = implied > vmax + LIMIT_SLACK
    if np.any(over):
        k, j = np.argwhere(over)[0]
        seg = "from the current position to point 0" if k + first < 0 else f"from point {k + first} to {k + first + 1}"
        raise ValueError(f"{JOINT_NAMES[j]} would move at {implied[k, j]:.4f} rad/s {seg}, beyond its URDF "
                         f"velocity limit {vmax[j]:.4f} rad/s")


def check_speed_scaling(value: float) -> float:
    """The driver's speed scaling in percent, 0..100."""
    if not (math.isfinite(value) and 0.0 <= value <= 100.0):
        raise ValueError(f"speed scaling {value} is not a percentage in 0..100")
    return float(value)


def check_push_goal(goal, max_distance: float) -> None:
    """A Push goal: heading bin 0..7, a finite distance up to ``max_distance`` (<= 0: default)
    and a state stamp that is not negative (0: none)."""
    if not 0 <= goal.heading_bin <= 7:
        raise ValueError(f"heading_bin {goal.heading_bin} is outside 0..7")
    if not (math.isfinite(goal.distance) and goal.distance <= max_distance):
        raise ValueError(f"distance {goal.distance} m is not finite or exceeds {max_distance} m")
    if goal.state_stamp.sec < 0:
        raise ValueError(f"state_stamp {goal.state_stamp.sec} s is negative")


def check_answer_source(source: str) -> None:
    """``source`` of an answer: printable (no control characters) and at most MAX_SOURCE_LENGTH."""
    if len(source) > MAX_SOURCE_LENGTH:
        raise ValueError(f"source is {len(source)} characters long (at most {MAX_SOURCE_LENGTH})")
    if not source.isprintable():
        raise ValueError(f"source {source!r} contains control characters")


def check_episode_summary(msg) -> float:
    """The true return of an EpisodeSummary (what a teacher's margin averages)."""
    if not msg.has_true_return:
        raise ValueError(f"episode {msg.episode} carries no true return")
    if msg.length < 1:
        raise ValueError(f"episode {msg.episode}: length {msg.length}")
    value = float(msg.true_return)
    if not (math.isfinite(value) and abs(value) <= MAX_ABS_RETURN):
        raise ValueError(f"episode {msg.episode}: true_return {value} is not finite or beyond {MAX_ABS_RETURN:g}")
    return value


def load_reward_model(msg, obs_dim: int, n_actions: int):
    """The core RewardModel a RewardModel message carries, checked to be usable as a reward.

    ValueError when the message's format, sizes or weights do not fit, or the weights do not
    load or hold non-finite values.
    """
    if msg.format != REWARD_MODEL_FORMAT:
        raise ValueError(f"format {msg.format!r}, expected {REWARD_MODEL_FORMAT!r}")
    if msg.version < 1:
        raise ValueError("version 0 is the untrained model, which is never published")
    if msg.obs_dim != obs_dim or msg.n_actions != n_actions:
        raise ValueError(f"obs_dim {msg.obs_dim}, n_actions {msg.n_actions} (expected {obs_dim}, {n_actions})")
    if not 0 < len(msg.weights) <= MAX_REWARD_MODEL_BYTES:
        raise ValueError(f"{len(msg.weights)} bytes of weights (1..{MAX_REWARD_MODEL_BYTES})")
    from seqrank_core.reward_model import RewardModel

    try:
        model = RewardModel.from_bytes(bytes(msg.weights))
    except Exception as exc:  # torch.load raises many kinds (UnpicklingError, RuntimeError, EOFError, ...)
        first_line = str(exc).strip().splitlines()[0][:200] if str(exc).strip() else ""
        raise ValueError(f"weights do not load: {type(exc).__name__}: {first_line}") from None
    if model.obs_dim != obs_dim or model.n_actions != n_actions:
        raise ValueError(f"weights are for obs_dim {model.obs_dim}, n_actions {model.n_actions}")
    arrays = [p.detach().cpu().numpy() for m in model.members for p in m.state_dict().values()]
    if not all(np.all(np.isfinite(a)) for a in arrays + [model.obs_mean]) or not (
            np.all(np.isfinite(model.obs_std)) and np.all(model.obs_std > 0)):
        raise ValueError("weights or input normalisation hold non-finite values")
    return model


def check_shown_query(msg, n_actions: int = 8) -> None:
    """Extra checks on a Query the console will show (ConsoleQuery.from_msg checks the sizes)."""
    if not msg.available:
        return
    for side in ("left", "right"):
        segment = getattr(msg, side)
        bad = [a for a in segment.actions if a >= n_actions]
        if bad:
            raise ValueError(f"query {msg.query_id}: {side} segment has actions {bad[:5]} outside 0..{n_actions - 1}")
    if not str(msg.method).isprintable() or len(msg.method) > 64:
        raise ValueError(f"query {msg.query_id}: method {msg.method!r} is not a method name")
