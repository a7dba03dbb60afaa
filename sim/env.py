"""``PushEnv``: the UR-5 block-pushing task as a gymnasium env, on real MuJoCo contact.

Action: ``Discrete(8)``. Action k pushes the block ``push_distance`` (profile default 5 cm)
along ``psi_k = k pi/4``, counter-clockwise from +x of ``base``. The push is planned by
``seqrank_core.motion.PushPlanner`` from the current joints and the *observed* block position
(approach behind the block, descend, push, retreat), and the resulting joint trajectory is run
through :class:`~sim.controller.TrajectoryFollower` and the joint PD actuators by
:class:`~sim.arm.SimArm` (the same code the ROS sim node runs). The block moves only because
the pusher touches it. ``plan_push`` takes the block's travel, ``push_distance``, and starts its
push segment ``prepush_margin`` short of the block face itself.

Observation, headings, true reward and episode end are the task's
(:mod:`seqrank_core.task`, shared with the policy node): the observation is built from the
*observed* block pose (with the profile's noise and calibration), the reward and success from
the true one. An action the planner cannot realise (``UnreachableError``) moves nothing and earns the step
penalty only (``info["executed"]`` is False).

"""

from __future__ import annotations

import warnings
from dataclasses import fields
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from seqrank_core.config import replace_validated
from seqrank_core.motion import MotionConfig, PushPlanner, UnreachableError
from seqrank_core.task import N_ACTIONS, OBS_BOUND, OBS_NAMES, TaskConfig, observation_from_state
from sim.arm import SimArm, SpawnConfig
from sim.profiles import Profile, get_profile
from sim.scene import PUSHER_LENGTH, PUSHER_RADIUS, TABLE_Z, SceneConfig

__all__ = ["OBS_NAMES", "N_ACTIONS", "PushEnvConfig", "PushEnv", "make_env", "observation_from_state"]

#: The env's task definition is the core's (``seqrank_core.task.TaskConfig``); the old name stays.
PushEnvConfig = TaskConfig


class PushEnv(gym.Env[np.ndarray, np.int64]):
    """Push the block onto the target with 8 heading actions (see the module docstring).

    Args:
        profile: physical profile (``"nominal"``, ``"real"`` or a :class:`Profile`).
        config: task definition.
        seed: seed of the first :meth:`reset` when that call passes none.
        scene, spawn: physics settings and spawn areas of the underlying :class:`SimArm`.
        render_mode: ``"rgb_array"`` to get top-down frames from :meth:`render`.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 4}

    def __init__(
        self,
        profile: Profile | str = "nominal",
        config: PushEnvConfig | None = None,
        seed: int | None = 0,
        scene: SceneConfig | None = None,
        spawn: SpawnConfig | None = None,
        render_mode: str | None = None,
    ) -> None:
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.profile = get_profile(profile)
        self.config = config or PushEnvConfig()
        self.render_mode = render_mode
        self.arm = SimArm(self.profile, scene=scene, spawn=spawn, seed=seed)
        self.motion_config = MotionConfig(
            table_z=TABLE_Z,
            pusher_length=PUSHER_LENGTH,
            pusher_radius=PUSHER_RADIUS,
            block_half_size=self.profile.block_size / 2,
        )
        self.planner = PushPlanner(self.motion_config)
        self.push_distance = self.config.push_distance or self.profile.push_distance
        self.action_space = spaces.Discrete(N_ACTIONS)
        self.observation_space = spaces.Box(-OBS_BOUND, OBS_BOUND, dtype=np.float32)
        self._center = np.asarray(self.arm.spawn.center, dtype=np.float64)
        self._first_seed = seed
        self._steps = 0
        self._observed_xy = self.arm.block_xy
        self._renderer: Any = None

    # -- gymnasium API -------------------------------------------------------------------------
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """New episode. ``options`` may fix ``block_xy``, ``target_xy`` and ``block_yaw`` (base frame)."""
        if seed is None and self._first_seed is not None:
            seed, self._first_seed = self._first_seed, None
        super().reset(seed=seed)
        options = options or {}
        unknown = set(options) - {"block_xy", "target_xy", "block_yaw"}
        if unknown:
            raise ValueError(f"unknown reset options {sorted(unknown)}")
        self.arm.reset(
            self.np_random, block_xy=options.get("block_xy"), target_xy=options.get("target_xy"),
            block_yaw=options.get("block_yaw"),
        )
        self._steps = 0
        obs = self._observe()
        return obs, self._info(success=False, true_reward=0.0, executed=False, physics_steps=0)

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """Run one planned push through the physics; see the module docstring for the reward."""
        if not self.action_space.contains(action):
            raise ValueError(f"action must be an integer in 0..{N_ACTIONS - 1}, got {action!r}")
        block_before = self.arm.block_xy
        executed, physics_steps, message = self._push(int(action))
        self._steps += 1
        on_table = bool(self.arm.block_pose[0][2] > TABLE_Z)  # fell off or tunnelled: out
        outcome = self.config.outcome(block_before, self.arm.block_xy, self.arm.target_xy,
                                      self._steps, on_table, tuple(self._center))
        reward, success, out = outcome.reward, outcome.success, outcome.out_of_workspace
        terminated, truncated = outcome.terminated, outcome.truncated
        obs = self._observe()
        info = self._info(success, float(reward), executed, physics_steps)
        info["out_of_workspace"] = out
        info["message"] = message
        return obs, float(reward), terminated, truncated, info

    def render(self) -> np.ndarray | None:
        """A top-down RGB frame (``render_mode="rgb_array"``), else None."""
        if self.render_mode != "rgb_array":
            return None
        if self._renderer is None:
            from sim.render import SegmentRenderer

            self._renderer = SegmentRenderer(profile=self.profile, scene=self.arm.scene)
        return self._renderer.render_arm(self.arm)

    def close(self) -> None:
        """Release the off-screen renderer, if one was opened."""
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    # -- helpers -------------------------------------------------------------------------------
    @property
    def steps(self) -> int:
        """Actions taken in the current episode."""
        return self._steps

    def _push(self, heading_bin: int) -> tuple[bool, int, str]:
        distance = self.push_distance
        try:
            trajectory = self.planner.plan_push(
                self.arm.joint_positions, self._observed_xy, heading_bin, distance
            )
        except UnreachableError as err:
            return False, 0, f"unreachable: {err}"
        try:
            steps = self.arm.execute(trajectory, settle_time=self.config.settle_time)
        except ValueError as err:  # the follower refused the plan: a planner/limit mismatch
            warnings.warn(f"trajectory refused by the follower, nothing moved: {err}", stacklevel=3)
            return False, 0, f"refused: {err}"
        return True, steps, "ok"

    def _distance(self) -> float:
        return float(np.linalg.norm(self.arm.block_xy - self.arm.target_xy))

    def _observe(self) -> np.ndarray:
        xy, yaw = self.arm.observed_block_pose()
        self._observed_xy = xy
        tool_xy = self.arm.tcp_pose[0][:2]
        return observation_from_state(xy, yaw, self.arm.target_xy, tool_xy, tuple(self._center))

    def _info(self, success: bool, true_reward: float, executed: bool, physics_steps: int) -> dict[str, Any]:
        return {
            "block_xy": self.arm.block_xy,
            "target_xy": self.arm.target_xy,
            "observed_block_xy": self._observed_xy.copy(),
            "success": bool(success),
            "true_reward": float(true_reward),
            "distance": self._distance(),
            "executed": bool(executed),
            "physics_steps": int(physics_steps),
            "step": self._steps,
            "profile": self.profile.name,
        }


def make_env(profile: Profile | str = "nominal", seed: int | None = 0, **overrides: Any) -> PushEnv:
    """The push env under ``profile``; ``overrides`` replace fields of :class:`PushEnvConfig`
    or of the :class:`~sim.profiles.Profile` (e.g. ``max_steps=20``, ``table_friction=0.4``),
    or pass ``render_mode``, ``scene`` or ``spawn``.

    Raises:
        ValueError: an override names no field of either.
    """
    prof = get_profile(profile)
    extra = {k: overrides.pop(k) for k in ("render_mode", "scene", "spawn") if k in overrides}
    env_fields = {f.name for f in fields(PushEnvConfig)}
    profile_fields = {f.name for f in fields(Profile)} - {"name"}
    env_changes = {k: v for k, v in overrides.items() if k in env_fields}
    profile_changes = {k: v for k, v in overrides.items() if k in profile_fields and k not in env_fields}
    unknown = set(overrides) - env_fields - profile_fields
    if unknown:
        raise ValueError(
            f"make_env got unknown overrides {sorted(unknown)}; PushEnvConfig fields: "
            f"{sorted(env_fields)}, Profile fields: {sorted(profile_fields)}"
        )
    if profile_changes:
        prof = replace_validated(prof, **profile_changes)
    config = replace_validated(PushEnvConfig(), **env_changes)
    return PushEnv(prof, config, seed=seed, **extra)
