"""DQN over the eight push headings, CleanRL-style, with a relabelling replay buffer.

One file reads top to bottom: the config, the epsilon schedule, the Q-network, the replay buffer
and the agent. The pieces RLHF needs on top of plain DQN:

- the replay buffer stores ``(s, a, s', done)`` plus the *true* reward (NaN where the scene does not
  know it, e.g. on a real arm) and a separate *training* reward column;
- ``relabel(reward_fn)`` overwrites the training rewards of every stored transition with
  ``r_hat(s, a)`` from the current reward model. PEBBLE (Lee et al., 2021, Sec. 4) does this on
  every reward-model update so that old transitions never carry a stale reward.

``done`` means *terminated* (the block reached the target), never time-limit truncation:
bootstrapping through a truncation is the correct target (Pardo et al., 2018).

Defaults (:class:`DQNConfig`) learn an eight-heading push task in about 20,000 steps; the reasons
for each are in the field comments.
"""

from __future__ import annotations

import dataclasses
import io
import math
import os
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from seqrank_core.optim import adam, load_state_keeping_kernel

RewardFn = Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray]
"""``reward_fn(observations float32[N, obs_dim], actions int64[N], next_observations
float32[N, obs_dim]) -> float32[N]`` (a transition reward; ``RewardModel.step_rewards``)."""


@dataclass(frozen=True)
class DQNConfig:
    """Hyper-parameters of :class:`DQNAgent` (defaults tuned for the 8-heading push task)."""

    hidden_sizes: tuple[int, ...] = (256, 256)
    """Widths of the Q-network's hidden layers (ReLU). Two layers of 256 are the CleanRL default;
    the push task's observation is ~10 numbers, so this is ample and still ~1 ms per update."""
    learning_rate: float = 5e-4
    """Adam step size. 5e-4 is a little below CleanRL's 2.5e-4..1e-3 middle ground: the learned
    reward moves under the network after every relabelling, and a smaller step keeps it stable."""
    gamma: float = 0.95
    """Discount. Reaching the target takes ~5-20 pushes, so a horizon of 1/(1-gamma) = 20 steps
    covers an episode while keeping the bootstrap targets well conditioned."""
    buffer_size: int = 20_000
    """Replay capacity in transitions: a 20,000-step run keeps every transition, so each
    relabelling reaches the whole history, as in PEBBLE."""
    batch_size: int = 128
    """Transitions per gradient step."""
    learning_starts: int = 500
    """Environment steps of pure exploration before the first gradient step (~10 episodes)."""
    train_frequency: int = 1
    """Gradient steps happen every ``train_frequency`` environment steps. Env steps are the
    expensive part (a simulated arm motion), so one update per step is cheap by comparison."""
    target_update_interval: int = 500
    """Environment steps between target-network updates."""
    tau: float = 1.0
    """Target update weight: 1.0 copies the online network (hard update, Mnih et al. 2015);
    values below 1 blend ``tau * online + (1 - tau) * target`` (Polyak averaging)."""
    start_epsilon: float = 1.0
    """Epsilon-greedy exploration at step 0."""
    end_epsilon: float = 0.05
    """Epsilon after the decay; kept above zero so the agent keeps visiting off-policy pushes."""
    exploration_fraction: float = 0.4
    """Fraction of the run over which epsilon decays linearly from start to end. 40 percent lets the
    first reward models see varied behaviour before the policy commits."""
    double_dqn: bool = True
    """Double DQN targets (van Hasselt et al., 2016): the online net picks a', the target net
    scores it; curbs the over-estimation that a noisy learned reward makes worse."""
    huber_loss: bool = True
    """Smooth-L1 TD loss (as in SB3) instead of MSE: robust to the large TD errors that follow a
    relabelling, when every reward in the buffer changes at once."""
    max_grad_norm: float = 10.0
    """Gradient-norm clip per update (SB3's DQN default); inf disables clipping."""

    def __post_init__(self) -> None:
        if not self.hidden_sizes or any(int(h) < 1 for h in self.hidden_sizes):
            raise ValueError(f"hidden_sizes must be non-empty positive widths, got {self.hidden_sizes!r}")
        object.__setattr__(self, "hidden_sizes", tuple(int(h) for h in self.hidden_sizes))
        if not self.learning_rate > 0:
            raise ValueError(f"learning_rate must be > 0, got {self.learning_rate!r}")
        if not 0.0 <= self.gamma < 1.0:
            raise ValueError(f"gamma must be in [0, 1), got {self.gamma!r}")
        for name in ("buffer_size", "batch_size", "train_frequency", "target_update_interval"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)!r}")
        if self.batch_size > self.buffer_size:
            raise ValueError(f"batch_size ({self.batch_size}) exceeds buffer_size ({self.buffer_size})")
        if self.learning_starts < 0:
            raise ValueError(f"learning_starts must be >= 0, got {self.learning_starts!r}")
        if not 0.0 < self.tau <= 1.0:
            raise ValueError(f"tau must be in (0, 1], got {self.tau!r}")
        for name in ("start_epsilon", "end_epsilon"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"{name} must be in [0, 1], got {getattr(self, name)!r}")
        if not 0.0 < self.exploration_fraction <= 1.0:
            raise ValueError(f"exploration_fraction must be in (0, 1], got {self.exploration_fraction!r}")
        if not self.max_grad_norm > 0:
            raise ValueError(f"max_grad_norm must be > 0 (math.inf disables), got {self.max_grad_norm!r}")


def linear_schedule(start_e: float, end_e: float, duration: int, t: int) -> float:
    """Epsilon at step ``t``: linear from ``start_e`` to ``end_e`` over ``duration`` steps, then flat."""
    if duration <= 0:
        return end_e
    slope = (end_e - start_e) / duration
    return max(slope * t + start_e, end_e) if end_e <= start_e else min(slope * t + start_e, end_e)


class QNetwork(nn.Module):
    """MLP from an observation to one Q-value per heading bin."""

    def __init__(self, obs_dim: int, n_actions: int, hidden_sizes: tuple[int, ...]) -> None:
        super().__init__()
        layers: list[nn.Module] = []
        width = obs_dim
        for hidden in hidden_sizes:
            layers += [nn.Linear(width, hidden), nn.ReLU()]
            width = hidden
        layers.append(nn.Linear(width, n_actions))
        self.net = nn.Sequential(*layers)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        """``float32[B, obs_dim] -> float32[B, n_actions]``."""
        return self.net(obs)


class ReplayBatch(NamedTuple):
    """A sampled mini-batch (torch tensors, batch first)."""

    observations: torch.Tensor  #: float32[B, obs_dim]
    actions: torch.Tensor  #: int64[B]
    rewards: torch.Tensor  #: float32[B], the training reward (true or relabelled)
    next_observations: torch.Tensor  #: float32[B, obs_dim]
    dones: torch.Tensor  #: float32[B], 1.0 where the episode terminated at s'


class ReplayBuffer:
    """Ring buffer of ``(s, a, s', done)`` with a true-reward and a training-reward column."""

    def __init__(self, capacity: int, obs_dim: int) -> None:
        if capacity < 1 or obs_dim < 1:
            raise ValueError(f"capacity and obs_dim must be >= 1, got {capacity!r}, {obs_dim!r}")
        self.capacity = capacity
        self.obs_dim = obs_dim
        self.observations = np.zeros((capacity, obs_dim), dtype=np.float32)
        self.next_observations = np.zeros((capacity, obs_dim), dtype=np.float32)
        self.actions = np.zeros(capacity, dtype=np.int64)
        self.dones = np.zeros(capacity, dtype=np.float32)
        self.true_rewards = np.full(capacity, np.nan, dtype=np.float32)
        self.rewards = np.zeros(capacity, dtype=np.float32)
        self._next = 0
        self.size = 0

    def __len__(self) -> int:
        return self.size

    def add(
        self,
        obs: np.ndarray,
        action: int,
        next_obs: np.ndarray,
        done: bool,
        true_reward: float = math.nan,
        reward: float | None = None,
    ) -> None:
        """Store one transition; the training reward is ``reward``, or ``true_reward`` if omitted."""
        if reward is None:
            reward = true_reward
        if not math.isfinite(reward):
            raise ValueError(f"training reward must be finite, got {reward!r} (pass reward= on a real arm)")
        i = self._next
        self.observations[i] = obs
        self.actions[i] = action
        self.next_observations[i] = next_obs
        self.dones[i] = float(done)
        self.true_rewards[i] = true_reward
        self.rewards[i] = reward
        self._next = (i + 1) % self.capacity
        self.size = min(self.size + 1, self.capacity)

    def relabel(self, reward_fn: RewardFn, chunk_size: int = 4096) -> None:
        """Replace every stored training reward by ``reward_fn(s, a, s')`` (PEBBLE's relabelling)."""
        for start in range(0, self.size, chunk_size):
            stop = min(start + chunk_size, self.size)
            new = np.asarray(reward_fn(self.observations[start:stop], self.actions[start:stop],
                                       self.next_observations[start:stop]))
            if new.shape != (stop - start,):
                raise ValueError(f"reward_fn returned shape {new.shape}, expected ({stop - start},)")
            if not np.all(np.isfinite(new)):
                raise ValueError("reward_fn returned non-finite rewards")
            self.rewards[start:stop] = new

    def use_true_rewards(self) -> None:
        """Train on the stored true rewards again (oracle baseline); fails if any is unknown."""
        if np.isnan(self.true_rewards[: self.size]).any():
            raise ValueError("some stored transitions have no true reward (NaN)")
        self.rewards[: self.size] = self.true_rewards[: self.size]

    def sample(self, batch_size: int, rng: np.random.Generator) -> ReplayBatch:
        """Draw ``batch_size`` transitions uniformly with replacement."""
        if self.size == 0:
            raise ValueError("cannot sample from an empty replay buffer")
        idx = rng.integers(0, self.size, size=batch_size)
        return ReplayBatch(
            observations=torch.from_numpy(self.observations[idx]),
            actions=torch.from_numpy(self.actions[idx]),
            rewards=torch.from_numpy(self.rewards[idx]),
            next_observations=torch.from_numpy(self.next_observations[idx]),
            dones=torch.from_numpy(self.dones[idx]),
        )

    def state_dict(self) -> dict[str, Any]:
        """The stored transitions (as tensors, so ``torch.load(weights_only=True)`` reads them)."""
        n = self.size
        # Unroll the ring so that index 0 is the oldest transition.
        order = np.arange(n) if n < self.capacity else (np.arange(n) + self._next) % self.capacity
        return {
            "capacity": self.capacity,
            "obs_dim": self.obs_dim,
            "next": self._next,  # the ring's write position, so a resumed buffer samples identically
            **{
                name: torch.from_numpy(getattr(self, name)[order].copy())
                for name in ("observations", "next_observations", "actions", "dones", "true_rewards", "rewards")
            },
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Replace the contents by ``state``; keeps the newest transitions if it holds more than fit."""
        if int(state["obs_dim"]) != self.obs_dim:
            raise ValueError(f"replay obs_dim {state['obs_dim']} does not match {self.obs_dim}")
        n = int(state["actions"].shape[0])
        keep = min(n, self.capacity)
        # A full ring of the same capacity goes back to its old layout (same sampled indices).
        shift = int(state.get("next", 0)) if n == keep == self.capacity else 0
        for name in ("observations", "next_observations", "actions", "dones", "true_rewards", "rewards"):
            getattr(self, name)[:keep] = np.roll(state[name][n - keep :].numpy(), shift, axis=0)
        self.size = keep
        self._next = (keep + shift) % self.capacity


class DQNAgent:
    """Double DQN with a target network, epsilon-greedy acting and a relabelling replay buffer."""

    def __init__(
        self,
        obs_dim: int,
        n_actions: int,
        config: DQNConfig | None = None,
        rng: np.random.Generator | None = None,
    ) -> None:
        self.config = config or DQNConfig()
        self.obs_dim = obs_dim
        self.n_actions = n_actions
        self.rng = rng if rng is not None else np.random.default_rng()
        # Seed the network initialisation from rng without touching torch's global generator.
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(int(self.rng.integers(2**63 - 1)))
            self.q_network = QNetwork(obs_dim, n_actions, self.config.hidden_sizes)
        self.target_network = QNetwork(obs_dim, n_actions, self.config.hidden_sizes)
        self.target_network.load_state_dict(self.q_network.state_dict())
        self.target_network.requires_grad_(False)
        self.optimizer = adam(self.q_network.parameters(), lr=self.config.learning_rate)
        self.buffer = ReplayBuffer(self.config.buffer_size, obs_dim)
        self.update_count = 0  #: gradient steps taken so far

    def epsilon(self, step: int, total_steps: int) -> float:
        """Exploration rate at env step ``step`` of a ``total_steps`` run (the config's schedule)."""
        c = self.config
        return linear_schedule(c.start_epsilon, c.end_epsilon, int(c.exploration_fraction * total_steps), step)

    def greedy_action(self, obs: np.ndarray) -> int:
        """The heading bin with the highest Q-value."""
        with torch.no_grad():
            q = self.q_network(torch.as_tensor(obs, dtype=torch.float32).reshape(1, -1))
        return int(q.argmax(dim=1).item())

    def act(self, obs: np.ndarray, epsilon: float) -> int:
        """Epsilon-greedy action: uniform with probability ``epsilon``, greedy otherwise."""
        if self.rng.random() < epsilon:
            return int(self.rng.integers(self.n_actions))
        return self.greedy_action(obs)

    def q_values(self, obs: np.ndarray) -> np.ndarray:
        """``float32[B, n_actions]`` Q-values of a batch of observations (diagnostics)."""
        with torch.no_grad():
            return self.q_network(torch.as_tensor(obs, dtype=torch.float32).reshape(-1, self.obs_dim)).numpy()

    def relabel(self, reward_fn: RewardFn) -> None:
        """Relabel the whole replay buffer with ``reward_fn(s, a, s')`` (call on every reward update)."""
        self.buffer.relabel(reward_fn)

    def update(self) -> dict[str, float] | None:
        """One gradient step on a sampled batch; returns loss and mean Q, or None if too little data.

        Also updates the target network every ``target_update_interval`` gradient steps.
        """
        c = self.config
        if len(self.buffer) < c.batch_size:
            return None
        batch = self.buffer.sample(c.batch_size, self.rng)
        with torch.no_grad():
            next_target_q = self.target_network(batch.next_observations)
            if c.double_dqn:
                next_actions = self.q_network(batch.next_observations).argmax(dim=1, keepdim=True)
                next_q = next_target_q.gather(1, next_actions).squeeze(1)
            else:
                next_q = next_target_q.max(dim=1).values
            td_target = batch.rewards + c.gamma * (1.0 - batch.dones) * next_q
        q = self.q_network(batch.observations).gather(1, batch.actions.unsqueeze(1)).squeeze(1)
        loss = F.smooth_l1_loss(q, td_target) if c.huber_loss else F.mse_loss(q, td_target)
        self.optimizer.zero_grad()
        loss.backward()
        if math.isfinite(c.max_grad_norm):
            nn.utils.clip_grad_norm_(self.q_network.parameters(), c.max_grad_norm)
        self.optimizer.step()
        self.update_count += 1
        if self.update_count % max(1, c.target_update_interval // c.train_frequency) == 0:
            self._update_target()
        return {"loss": float(loss.item()), "q_mean": float(q.mean().item())}

    def _update_target(self) -> None:
        tau = self.config.tau
        with torch.no_grad():
            for target, online in zip(self.target_network.parameters(), self.q_network.parameters()):
                target.mul_(1.0 - tau).add_(online, alpha=tau)

    # --- persistence -------------------------------------------------------------------------

    def state_dict(self, include_replay: bool = True) -> dict[str, Any]:
        """Everything needed to resume: networks, optimizer, replay (optional), update counter."""
        state: dict[str, Any] = {
            "config": dataclasses.asdict(self.config),
            "obs_dim": self.obs_dim,
            "n_actions": self.n_actions,
            "q_network": self.q_network.state_dict(),
            "target_network": self.target_network.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "update_count": self.update_count,
        }
        if include_replay:
            state["replay"] = self.buffer.state_dict()
        return state

    def load_state_dict(self, state: dict[str, Any], load_replay: bool = True, load_optimizer: bool = True) -> None:
        """Restore from :meth:`state_dict`; the network shape must match this agent's."""
        if (int(state["obs_dim"]), int(state["n_actions"])) != (self.obs_dim, self.n_actions):
            raise ValueError(
                f"checkpoint is for obs_dim={state['obs_dim']}, n_actions={state['n_actions']}; "
                f"this agent has obs_dim={self.obs_dim}, n_actions={self.n_actions}"
            )
        self.q_network.load_state_dict(state["q_network"])
        self.target_network.load_state_dict(state["target_network"])
        if load_optimizer:
            load_state_keeping_kernel(self.optimizer, state["optimizer"])
            self.update_count = int(state["update_count"])
        if load_replay and "replay" in state:
            self.buffer.load_state_dict(state["replay"])

    def save(self, path: str | os.PathLike[str], include_replay: bool = True) -> None:
        """Write :meth:`state_dict` to ``path`` with ``torch.save``."""
        torch.save(self.state_dict(include_replay=include_replay), path)

    def load(self, path: str | os.PathLike[str] | io.BytesIO, load_replay: bool = True) -> None:
        """Restore from :meth:`save`'s file or a ``seqrank train`` checkpoint (``weights_only``)."""
        self.load_state_dict(read_dqn_state(path), load_replay=load_replay)

    @classmethod
    def from_checkpoint(cls, path: str | os.PathLike[str], rng: np.random.Generator | None = None) -> DQNAgent:
        """Build an agent with the checkpoint's config and shapes, then load it."""
        state = read_dqn_state(path)
        agent = cls(int(state["obs_dim"]), int(state["n_actions"]), DQNConfig(**state["config"]), rng=rng)
        agent.load_state_dict(state)
        return agent


def read_dqn_state(path: str | os.PathLike[str] | io.BytesIO) -> dict[str, Any]:
    """The :meth:`DQNAgent.state_dict` in a :meth:`DQNAgent.save` file or a ``seqrank train``
    checkpoint (which keeps it under ``"dqn"``), loaded with ``weights_only=True``."""
    state = torch.load(path, weights_only=True)
    return state["dqn"] if "dqn" in state else state
