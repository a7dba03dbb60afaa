"""The push task, apart from any physics: observation layout, headings, true reward, episode end.

One definition that every transport shares (dm_control's task apart from physics): the MuJoCo
env (``sim.env``) builds its observations and rewards with it, and so do the policy node (from
the pose topics of a sim or of a real arm's perception), the operator console, ``seqrank
train-reward`` and the benchmarks. Pure numpy: importing this never loads MuJoCo or gymnasium,
so the nodes that run on the robot PC can use it.

Observation (float32, :data:`OBS_NAMES`), positions in metres relative to ``WORKSPACE_CENTER``
(the workspace centre in ``base``; axes are those of ``base``):

====  =================  ===================================================================
idx   name               meaning
====  =================  ===================================================================
0-1   block_x, block_y   observed block centre (with the profile's observation noise)
2-3   block_sin4yaw,     sin / cos of 4 x observed block yaw: a cube looks the same every
      block_cos4yaw      quarter turn, so this is its full, continuous orientation
4-5   target_x, target_y target centre
6-7   dx, dy             target minus observed block (the vector still to push)
8-9   tool_x, tool_y     pusher tip (tool0) xy, measured
====  =================  ===================================================================

Actions: :data:`N_ACTIONS` heading bins; bin k pushes the block along ``psi_k = k pi/4``,
counter-clockwise from +x of ``base`` (:func:`heading`).

True reward of one action, with d the true block-target distance before and after it:
``30 (d_before - d_after) - 0.02 + 10 [success] - 2 [block left the workspace]``
(:meth:`TaskConfig.reward`). The episode terminates on success (block centre within 5 cm of
the target) or when the block leaves the workspace, and is truncated after 50 actions
(:meth:`TaskConfig.outcome`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from seqrank_core.robot import WORKSPACE_CENTER

__all__ = [
    "OBS_NAMES", "OBS_DIM", "OBS_BOUND", "N_ACTIONS", "BLOCK_XY", "BLOCK_SIN4YAW", "BLOCK_COS4YAW",
    "TARGET_XY", "DELTA_XY", "TOOL_XY", "TaskConfig", "StepOutcome", "heading", "observation_from_state",
]

OBS_NAMES: tuple[str, ...] = (
    "block_x", "block_y", "block_sin4yaw", "block_cos4yaw",
    "target_x", "target_y", "dx", "dy", "tool_x", "tool_y",
)
#: Observation size.
OBS_DIM: int = len(OBS_NAMES)
#: Number of push headings (the DQN's discrete actions).
N_ACTIONS: int = 8
#: Column indices of the observation, by meaning.
BLOCK_XY = (OBS_NAMES.index("block_x"), OBS_NAMES.index("block_y"))
BLOCK_SIN4YAW, BLOCK_COS4YAW = OBS_NAMES.index("block_sin4yaw"), OBS_NAMES.index("block_cos4yaw")
TARGET_XY = (OBS_NAMES.index("target_x"), OBS_NAMES.index("target_y"))
DELTA_XY = (OBS_NAMES.index("dx"), OBS_NAMES.index("dy"))
TOOL_XY = (OBS_NAMES.index("tool_x"), OBS_NAMES.index("tool_y"))
#: Loose bounds of the observation: positions lie within the arm's reach (< 1.5 m from the
#: centre), sin/cos in [-1, 1].
OBS_BOUND = np.array([2.0, 2.0, 1.0, 1.0, 2.0, 2.0, 4.0, 4.0, 2.0, 2.0], dtype=np.float32)


def heading(action: int) -> float:
    """The push heading psi_k = k pi / 4 of heading bin ``action`` (radians, in ``base``)."""
    if not 0 <= int(action) < N_ACTIONS:
        raise ValueError(f"heading bin must be in 0..{N_ACTIONS - 1}, got {action!r}")
    return int(action) * 2.0 * math.pi / N_ACTIONS


class StepOutcome(NamedTuple):
    """What one action did to the task (:meth:`TaskConfig.outcome`)."""

    reward: float
    success: bool
    out_of_workspace: bool
    terminated: bool
    truncated: bool


@dataclass(frozen=True)
class TaskConfig:
    """Task definition (rewards, limits, workspace); the sim env's and the policy node's ``task.*``."""

    max_steps: int = 50
    """Actions per episode before truncation."""
    success_radius: float = 0.05
    """Success when the block centre is this close to the target (m)."""
    progress_weight: float = 30.0
    """Reward per metre of decrease in block-target distance."""
    step_penalty: float = 0.02
    """Subtracted from the reward of every action."""
    success_bonus: float = 10.0
    """Added on the action that reaches success."""
    out_of_workspace_penalty: float = 2.0
    """Subtracted when the block leaves the workspace (which ends the episode)."""
    workspace_x: tuple[float, float] = (-0.3, 0.3)
    """Workspace x extent relative to WORKSPACE_CENTER (m); the spawn area is [-0.2, 0.2]."""
    workspace_y: tuple[float, float] = (-0.2, 0.4)
    """Workspace y extent relative to WORKSPACE_CENTER (m); the spawn area is [-0.1, 0.3]."""
    push_distance: float = 0.0
    """Block travel per action (m); 0 takes the profile's ``push_distance`` (sim) or the motion
    node's default (ROS)."""
    settle_time: float = 0.2
    """Sim only: hold after each trajectory before observing (s); more if the block still slides."""

    def __post_init__(self) -> None:
        if self.max_steps < 1:
            raise ValueError(f"TaskConfig.max_steps must be >= 1, got {self.max_steps!r}")
        for name in ("success_radius", "progress_weight", "step_penalty", "success_bonus",
                     "out_of_workspace_penalty", "push_distance", "settle_time"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"TaskConfig.{name} must be finite and >= 0, got {value!r}")
        if self.success_radius <= 0.0:
            raise ValueError(f"TaskConfig.success_radius must be > 0, got {self.success_radius!r}")
        for name in ("workspace_x", "workspace_y"):
            low, high = getattr(self, name)
            if not (math.isfinite(low) and math.isfinite(high) and low < high):
                raise ValueError(f"TaskConfig.{name} must be (low, high) with low < high, got {(low, high)!r}")

    def reward(self, d_before: float, d_after: float, success: bool, out_of_workspace: bool) -> float:
        """The true task reward of one action (module docstring)."""
        reward = self.progress_weight * (d_before - d_after) - self.step_penalty
        return float(reward + self.success_bonus * success - self.out_of_workspace_penalty * out_of_workspace)

    def in_workspace(self, xy_from_center: np.ndarray) -> bool:
        """Whether a block at ``xy_from_center`` (relative to WORKSPACE_CENTER) is inside the workspace."""
        x, y = float(xy_from_center[0]), float(xy_from_center[1])
        (x0, x1), (y0, y1) = self.workspace_x, self.workspace_y
        return bool(x0 <= x <= x1 and y0 <= y <= y1)

    def outcome(self, block_before: np.ndarray, block_after: np.ndarray, target: np.ndarray,
                steps_taken: int, on_table: bool = True,
                center: tuple[float, float] = WORKSPACE_CENTER) -> StepOutcome:
        """Reward, success and episode end of the action that moved the true block centre
        from ``block_before`` to ``block_after`` (xy in ``base``), ``steps_taken`` actions into
        the episode (this one included). ``on_table`` False (the block fell or tunnelled) counts
        as out of the workspace."""
        target = np.asarray(target, dtype=np.float64)
        d_before = float(np.linalg.norm(np.asarray(block_before, dtype=np.float64) - target))
        d_after = float(np.linalg.norm(np.asarray(block_after, dtype=np.float64) - target))
        success = d_after <= self.success_radius
        out = not (on_table and self.in_workspace(np.asarray(block_after) - np.asarray(center)))
        terminated = bool(success or out)
        truncated = bool(steps_taken >= self.max_steps and not terminated)
        return StepOutcome(self.reward(d_before, d_after, success, out), bool(success), bool(out),
                           terminated, truncated)


def observation_from_state(
    block_xy: np.ndarray, block_yaw: float, target_xy: np.ndarray, tool_xy: np.ndarray,
    center: tuple[float, float] = WORKSPACE_CENTER,
) -> np.ndarray:
    """The float32 observation (:data:`OBS_NAMES`) from poses in ``base``."""
    c = np.asarray(center, dtype=np.float64)
    block, target, tool = np.asarray(block_xy) - c, np.asarray(target_xy) - c, np.asarray(tool_xy) - c
    delta = target - block
    return np.array(
        [block[0], block[1], math.sin(4.0 * block_yaw), math.cos(4.0 * block_yaw),
         target[0], target[1], delta[0], delta[1], tool[0], tool[1]],
        dtype=np.float32,
    )
