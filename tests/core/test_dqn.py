"""DQN: schedule, replay buffer relabelling and persistence, and learning a toy push task.

The toy env below (:class:`PointPushEnv`) has the sim's interface (Discrete(8) headings,
``info["true_reward"]``, ``info["success"]``) without MuJoCo, so the learner is tested on its own.
``tests/core/test_training.py`` reuses it.
"""

from __future__ import annotations

import math
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch

from seqrank_core.dqn import DQNAgent, DQNConfig, ReplayBuffer, linear_schedule

torch.set_num_threads(1)


class PointPushEnv(gym.Env):
    """A 2-D block pushed ``step_size`` along one of eight headings psi_k = k*pi/4 per action.

    Observation: block xy, target xy, target - block (float32[6]); reward: 10 x the decrease in
    block-target distance, +1 on success. Ends on success (distance < ``success_radius``) or after
    ``max_steps`` actions (truncation) -- the same episode rules as the sim.
    """

    def __init__(self, profile: str = "nominal", seed: int = 0, max_steps: int = 50,
                 step_size: float = 0.05, success_radius: float = 0.05, half_width: float = 0.25) -> None:
        self.action_space = gym.spaces.Discrete(8)
        self.observation_space = gym.spaces.Box(-1.0, 1.0, shape=(6,), dtype=np.float32)
        self.max_steps = max_steps
        self.step_size = step_size
        self.success_radius = success_radius
        self.half_width = half_width
        self.profile = profile
        self._rng = np.random.default_rng(seed)
        self._block = np.zeros(2)
        self._target = np.zeros(2)
        self._t = 0

    def _obs(self) -> np.ndarray:
        return np.concatenate([self._block, self._target, self._target - self._block]).astype(np.float32)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        while True:
            self._block = self._rng.uniform(-self.half_width, self.half_width, 2)
            self._target = self._rng.uniform(-self.half_width, self.half_width, 2)
            if np.linalg.norm(self._target - self._block) > 2 * self.success_radius:
                break
        self._t = 0
        return self._obs(), {"success": False}

    def step(self, action: int) -> tuple[np.ndarray, float, bool, bool, dict]:
        if not self.action_space.contains(int(action)):
            raise ValueError(f"action {action!r} outside Discrete(8)")
        before = np.linalg.norm(self._target - self._block)
        psi = int(action) * math.pi / 4
        self._block = np.clip(self._block + self.step_size * np.array([math.cos(psi), math.sin(psi)]),
                              -1.0, 1.0)
        self._t += 1
        after = np.linalg.norm(self._target - self._block)
        success = bool(after < self.success_radius)
        reward = 10.0 * (before - after) + (1.0 if success else 0.0)
        truncated = not success and self._t >= self.max_steps
        return self._obs(), reward, success, truncated, {"true_reward": reward, "success": success}


def _run_episodes(agent: DQNAgent | None, env: PointPushEnv, episodes: int, rng: np.random.Generator) -> float:
    """Success rate of the greedy agent (or a uniform-random policy when ``agent`` is None)."""
    wins = 0
    for _ in range(episodes):
        obs, _ = env.reset()
        while True:
            action = int(rng.integers(8)) if agent is None else agent.greedy_action(obs)
            obs, _, terminated, truncated, info = env.step(action)
            if terminated or truncated:
                wins += int(info["success"])
                break
    return wins / episodes


def test_linear_schedule_endpoints_and_clamp() -> None:
    assert linear_schedule(1.0, 0.05, 100, 0) == 1.0
    assert linear_schedule(1.0, 0.05, 100, 50) == pytest.approx(0.525)
    assert linear_schedule(1.0, 0.05, 100, 100) == pytest.approx(0.05)
    assert linear_schedule(1.0, 0.05, 100, 10_000) == pytest.approx(0.05)
    assert linear_schedule(1.0, 0.05, 0, 3) == 0.05


@pytest.mark.parametrize(
    "changes",
    [{"gamma": 1.0}, {"batch_size": 0}, {"tau": 0.0}, {"end_epsilon": 1.5},
     {"hidden_sizes": ()}, {"batch_size": 64, "buffer_size": 32}, {"learning_rate": 0.0}],
)
def test_config_rejects_bad_values(changes: dict[str, Any]) -> None:
    with pytest.raises(ValueError) as err:
        DQNConfig(**changes)
    assert any(str(v) in str(err.value) for v in changes.values())


def test_replay_relabel_replaces_training_rewards_and_keeps_true_rewards() -> None:
    buf = ReplayBuffer(capacity=8, obs_dim=2)
    for i in range(5):
        buf.add(np.array([i, 0.0]), action=i % 8, next_obs=np.array([i + 1, 0.0]), done=i == 4, true_reward=float(i))
    np.testing.assert_array_equal(buf.rewards[:5], np.arange(5))
    buf.relabel(lambda obs, act, nxt: (obs[:, 0] * 100 + act).astype(np.float32), chunk_size=2)
    np.testing.assert_array_equal(buf.rewards[:5], np.arange(5) * 100 + np.arange(5))
    np.testing.assert_array_equal(buf.true_rewards[:5], np.arange(5))
    buf.use_true_rewards()
    np.testing.assert_array_equal(buf.rewards[:5], np.arange(5))
    with pytest.raises(ValueError, match="shape"):
        buf.relabel(lambda obs, act, nxt: np.zeros(1, dtype=np.float32))


def test_replay_ring_wraps_and_state_round_trips_in_age_order() -> None:
    buf = ReplayBuffer(capacity=4, obs_dim=1)
    for i in range(6):  # transitions 2..5 survive
        buf.add(np.array([i]), 0, np.array([i + 1]), False, true_reward=float(i))
    assert len(buf) == 4
    state = buf.state_dict()
    np.testing.assert_array_equal(state["observations"].numpy()[:, 0], [2, 3, 4, 5])
    small = ReplayBuffer(capacity=3, obs_dim=1)
    small.load_state_dict(state)  # keeps the newest three
    np.testing.assert_array_equal(small.true_rewards[:3], [3, 4, 5])
    with pytest.raises(ValueError, match="finite"):
        buf.add(np.array([0]), 0, np.array([0]), False)  # neither reward given (real arm misuse)


def test_save_load_round_trip_reproduces_q_values(tmp_path) -> None:
    cfg = DQNConfig(hidden_sizes=(16,), batch_size=4, buffer_size=32, learning_starts=0)
    agent = DQNAgent(3, 8, cfg, rng=np.random.default_rng(0))
    for i in range(10):
        agent.buffer.add(np.full(3, i, np.float32), i % 8, np.full(3, i + 1, np.float32), False, 1.0)
    for _ in range(3):
        assert agent.update() is not None
    agent.save(tmp_path / "dqn.pt")
    restored = DQNAgent.from_checkpoint(tmp_path / "dqn.pt", rng=np.random.default_rng(1))
    obs = np.random.default_rng(2).normal(size=(5, 3)).astype(np.float32)
    np.testing.assert_allclose(restored.q_values(obs), agent.q_values(obs))
    assert restored.update_count == 3 and len(restored.buffer) == 10
    other = DQNAgent(4, 8, cfg)
    with pytest.raises(ValueError, match="obs_dim"):
        other.load(tmp_path / "dqn.pt")


def test_same_seed_same_network() -> None:
    a = DQNAgent(6, 8, DQNConfig(hidden_sizes=(8,)), rng=np.random.default_rng(7))
    b = DQNAgent(6, 8, DQNConfig(hidden_sizes=(8,)), rng=np.random.default_rng(7))
    obs = np.ones((1, 6), np.float32)
    np.testing.assert_array_equal(a.q_values(obs), b.q_values(obs))


@pytest.mark.parametrize("double_dqn", [True, False])
def test_dqn_learns_point_push(double_dqn: bool) -> None:
    """A few thousand steps take the greedy policy far above a random one (~15 % here)."""
    steps = 3000
    cfg = DQNConfig(hidden_sizes=(64, 64), learning_rate=1e-3, batch_size=64, learning_starts=300,
                    target_update_interval=200, exploration_fraction=0.5, double_dqn=double_dqn)
    agent = DQNAgent(6, 8, cfg, rng=np.random.default_rng(0))
    env = PointPushEnv(seed=0)
    obs, _ = env.reset(seed=0)
    for step in range(steps):
        action = agent.act(obs, agent.epsilon(step, steps))
        next_obs, _, terminated, truncated, info = env.step(action)
        agent.buffer.add(obs, action, next_obs, terminated, true_reward=info["true_reward"])
        obs = next_obs if not (terminated or truncated) else env.reset()[0]
        if step >= cfg.learning_starts and step % cfg.train_frequency == 0:
            agent.update()
    eval_rng = np.random.default_rng(123)
    random_rate = _run_episodes(None, PointPushEnv(seed=99), 50, eval_rng)
    learned_rate = _run_episodes(agent, PointPushEnv(seed=99), 50, eval_rng)
    assert learned_rate >= 0.7, (learned_rate, random_rate)
    assert learned_rate > random_rate + 0.4
