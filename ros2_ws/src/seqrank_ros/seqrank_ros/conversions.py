"""Message <-> core conversions shared by the nodes (the only place that knows both sides)."""

from __future__ import annotations

import math

import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import Pose, PoseStamped
from seqrank_interfaces.msg import Segment as SegmentMsg
from seqrank_interfaces.msg import Transition

from seqrank_core.comparison import RankingView
from seqrank_core.segments import Segment

# Bounds a message must respect before it reaches the core (fuzzed input stops here).
MAX_SEGMENT_STEPS = 10_000
MAX_OBS_DIM = 1_000


def segment_to_msg(segment: Segment) -> SegmentMsg:
    """Core segment -> message (observations flattened row-major), with the segment's optional
    display columns (``next_observation``, the state after the last action, and
    ``joint_positions``, H x 6) when it carries them."""
    obs = np.asarray(segment.observations, dtype=np.float32)
    next_observation = getattr(segment, "next_observation", None)
    joint_positions = getattr(segment, "joint_positions", None)
    extras = {}
    if next_observation is not None:
        extras["next_observation"] = np.asarray(next_observation, dtype=np.float32).tolist()
    if joint_positions is not None:
        extras["joint_positions"] = np.asarray(joint_positions, dtype=np.float32).reshape(-1).tolist()
    return SegmentMsg(**extras,
        segment_id=int(segment.segment_id), episode=int(segment.episode),
        start_step=int(segment.start_step), length=int(segment.length),
        n_absorbing=int(getattr(segment, "n_absorbing", 0)),
        obs_dim=int(obs.shape[1]) if obs.ndim == 2 else 0,
        observations=obs.reshape(-1).tolist(),
        actions=[int(a) for a in segment.actions],
        true_rewards=np.asarray(segment.true_rewards, dtype=np.float32).tolist(),
    )


def segment_from_msg(msg: SegmentMsg) -> Segment:
    """Message -> core segment; raises ValueError on inconsistent sizes or non-finite values."""
    length, obs_dim = int(msg.length), int(msg.obs_dim)
    if not 0 < length <= MAX_SEGMENT_STEPS or not 0 < obs_dim <= MAX_OBS_DIM:
        raise ValueError(f"segment {msg.segment_id}: bad length {length} or obs_dim {obs_dim}")
    obs = np.asarray(msg.observations, dtype=np.float32)
    if obs.size != length * obs_dim:
        raise ValueError(f"segment {msg.segment_id}: {obs.size} observation values, "
                         f"expected length*obs_dim = {length * obs_dim}")
    actions = np.asarray(msg.actions, dtype=np.int64)
    if actions.size != length:
        raise ValueError(f"segment {msg.segment_id}: {actions.size} actions for length {length}")
    rewards = np.asarray(msg.true_rewards, dtype=np.float32)
    if rewards.size not in (0, length):
        raise ValueError(f"segment {msg.segment_id}: {rewards.size} true rewards for length {length}")
    if not (np.all(np.isfinite(obs)) and np.all(np.isfinite(rewards))):
        raise ValueError(f"segment {msg.segment_id}: non-finite values")
    if msg.n_absorbing > length:
        raise ValueError(f"segment {msg.segment_id}: n_absorbing {msg.n_absorbing} > length {length}")
    next_obs = np.asarray(msg.next_observation, dtype=np.float32)
    if next_obs.size not in (0, obs_dim) or not np.all(np.isfinite(next_obs)):
        raise ValueError(f"segment {msg.segment_id}: next_observation has {next_obs.size} values "
                         f"(0 or obs_dim = {obs_dim}, finite)")
    joints = np.asarray(msg.joint_positions, dtype=np.float32)
    if joints.size not in (0, length * 6):
        raise ValueError(f"segment {msg.segment_id}: {joints.size} joint positions for length {length}")
    return Segment(segment_id=int(msg.segment_id), episode=int(msg.episode),
                   start_step=int(msg.start_step), observations=obs.reshape(length, obs_dim),
                   actions=actions, true_rewards=rewards, n_absorbing=int(msg.n_absorbing),
                   next_observation=next_obs if next_obs.size else None,
                   joint_positions=joints.reshape(length, 6) if joints.size and np.all(np.isfinite(joints)) else None)


def ranking_to_msg(msg, view: RankingView | None) -> None:
    """Fill a Query message's (or GetQuery response's) ``ranking``, ``ranking_rank`` and
    ``bracket_lo``/``bracket_hi`` from a core :class:`RankingView` (None: left empty)."""
    if view is None:
        return
    msg.ranking = [int(s) for cls in view.classes for s in cls]
    msg.ranking_rank = [rank for rank, cls in enumerate(view.classes) for _ in cls]
    msg.bracket_lo, msg.bracket_hi = int(view.lo), int(view.hi)


def joint_positions_by_name(msg) -> np.ndarray | None:
    """The six UR-5 joint positions of a JointState in JOINT_NAMES order, mapped by name.

    None for a message that lacks a joint, has mismatched arrays, duplicate names or values
    that are not joint angles (``validation.ur5_joint_positions`` says which).
    """
    from seqrank_ros.validation import ur5_joint_positions

    try:
        return ur5_joint_positions(msg)
    except ValueError:
        return None


def finite_vector(values, size: int | None, name: str) -> np.ndarray:
    """A float32 vector from a message array, checked for size and finiteness (as float32)."""
    arr = np.asarray(values, dtype=np.float64)
    if size is not None and arr.size != size:
        raise ValueError(f"{name}: {arr.size} values, expected {size}")
    out = arr.astype(np.float32)
    if not np.all(np.isfinite(out)):
        raise ValueError(f"{name}: non-finite values")
    return out


def transition_to_msg(episode: int, step: int, obs: np.ndarray, action: int, next_obs: np.ndarray,
                      true_reward: float | None, learned_reward: float, terminated: bool, truncated: bool,
                      success: bool, push_ok: bool, joints: np.ndarray | None) -> Transition:
    """One policy step as /policy/transition carries it (``true_reward`` None: unknown, a real
    arm without a perceived truth; ``joints`` None: unknown)."""
    return Transition(episode=int(episode), step=int(step), observation=np.asarray(obs, np.float32).tolist(),
                      action=int(action), next_observation=np.asarray(next_obs, np.float32).tolist(),
                      has_true_reward=true_reward is not None,
                      true_reward=float(true_reward) if true_reward is not None else 0.0,
                      learned_reward=float(learned_reward), terminated=bool(terminated),
                      truncated=bool(truncated), success=bool(success), push_ok=bool(push_ok),
                      joint_positions=[] if joints is None else [float(v) for v in joints])


def transition_from_msg(msg: Transition, obs_dim: int, n_actions: int) -> dict:
    """/policy/transition -> the keyword arguments of ``PreferenceService.add_transition``;
    ValueError for a message that does not fit (sizes, non-finite values, action range)."""
    obs = finite_vector(msg.observation, obs_dim, "observation")
    if msg.action >= n_actions:
        raise ValueError(f"action {msg.action} outside 0..{n_actions - 1}")
    reward = float(msg.true_reward) if msg.has_true_reward else None
    if reward is not None and not math.isfinite(reward):
        raise ValueError("true_reward is not finite")
    # An empty next_observation is unknown (not the same state): the segment then carries none.
    next_obs = finite_vector(msg.next_observation, obs_dim, "next_observation") if len(msg.next_observation) else None
    joints = finite_vector(msg.joint_positions, 6, "joint_positions") if len(msg.joint_positions) else None
    return {"episode": int(msg.episode), "step": int(msg.step), "obs": obs, "action": int(msg.action),
            "true_reward": reward, "next_obs": next_obs, "joints": joints,
            "terminated": bool(msg.terminated), "truncated": bool(msg.truncated)}


def pose_msg(position, quat_wxyz, frame_id: str, stamp: Time) -> PoseStamped:
    """PoseStamped from a position and a (w, x, y, z) quaternion (MuJoCo's order)."""
    msg = PoseStamped()
    msg.header.frame_id = frame_id
    msg.header.stamp = stamp
    _fill_pose(msg.pose, position, quat_wxyz)
    return msg


def _fill_pose(pose: Pose, position, quat_wxyz) -> None:
    pose.position.x, pose.position.y, pose.position.z = (float(v) for v in position[:3])
    w, x, y, z = (float(v) for v in quat_wxyz)
    pose.orientation.w, pose.orientation.x, pose.orientation.y, pose.orientation.z = w, x, y, z


def yaw_quat_wxyz(yaw: float) -> tuple[float, float, float, float]:
    """Quaternion (w, x, y, z) of a rotation by ``yaw`` about z."""
    return (math.cos(yaw / 2.0), 0.0, 0.0, math.sin(yaw / 2.0))


def yaw_of(pose: Pose) -> float:
    """Rotation about z of a pose's orientation."""
    q = pose.orientation
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


def time_to_sec(stamp: Time) -> float:
    return float(stamp.sec) + 1e-9 * float(stamp.nanosec)


def clock_sec(clock) -> float:
    """An rclpy clock's time now, in seconds, computed as ``time_to_sec`` computes a stamp's, so
    that a message stamped at the clock's very time compares equal to it. ``nanoseconds * 1e-9``
    rounds differently: 13.872 s came out 1 ulp above the stamp 13.872, and "a pose stamped at
    or after now" then waited for the sim's next publish (120 of 728 pushes, 2 to 5 ms each)."""
    ns = clock.now().nanoseconds
    return float(ns // 1_000_000_000) + 1e-9 * float(ns % 1_000_000_000)


def sec_to_time(t: float) -> Time:
    ns = int(round(t * 1e9))
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)
