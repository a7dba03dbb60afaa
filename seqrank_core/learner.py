"""The acting learner: one object for the policy side of RLHF, whatever carries its transitions.

:class:`ActingLearner` holds the DQN and its replay, the learned reward with its normalisation,
the PEBBLE relabelling, the rule for when the DQN may take a gradient step, the exploration
schedule and the policy checkpoints. ``seqrank train`` drives it in process
(``seqrank_core.training``) and the policy node drives it from the pose topics and the Push
action; both call exactly these methods in the same order, once per push:

1. ``action = learner.act(obs)``: epsilon-greedy on the schedule (greedy in ``eval`` mode);
2. the push runs (the env's ``step``, or the motion node over DDS);
3. ``step = learner.observe(obs, action, next_obs, terminated, true_reward)``: stores the
   transition with its training reward and takes a gradient step when :meth:`may_learn` says so;
4. whenever a new reward model arrives, ``learner.set_reward_model(model, version)`` relabels
   the whole replay (in process at once, over DDS between two pushes).

Training reward: ``reward_source="true"`` trains on the task's true reward (the oracle
baseline); ``"learned"`` on r_hat(s, a) of the latest reward model, normalised over the replay at
each relabelling (``reward_normalization``): ``scale`` divides by its std and keeps the zero (the
absorbing padding of terminated episodes pins r_hat's zero to "episode over", which is what the
DQN's terminal bootstrap of 0 assumes), ``standardize`` also subtracts the mean, ``none`` keeps
raw r_hat. The statistics stay frozen until the next relabelling, so a transition stored
between two models is scaled like the replay around it. With an ensemble reward model,
``pessimism_beta`` > 0 relabels with the pessimistic r_hat = mean - beta * std over its members
(per step, before the normalisation), so the DQN is not drawn to what the members dispute.

When the DQN may learn: after ``dqn.learning_starts`` transitions, every ``dqn.train_frequency``
transitions, and with a learned reward only once a reward model trained on at least
``min_reward_answers`` answers exists: never a gradient step on an untrained reward model's
noise, nor on a pre-trained policy before its first (or first good enough) reward model.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from seqrank_core.dqn import DQNAgent, DQNConfig
from seqrank_core.reward_model import RewardModel

__all__ = ["LearnerConfig", "ActingLearner", "StepResult", "REWARD_SOURCES", "REWARD_NORMALIZATIONS", "MODES"]

REWARD_SOURCES = ("true", "learned")
REWARD_NORMALIZATIONS = ("none", "scale", "standardize")
MODES = ("train", "eval")


@dataclass(frozen=True)
class LearnerConfig:
    """How the acting learner trains (the policy node's parameters of the same names)."""

    mode: str = "train"
    """``train``: epsilon-greedy acting and online DQN updates; ``eval``: greedy, no updates."""
    reward_source: str = "learned"
    """Training reward: ``learned`` (the latest reward model, PEBBLE relabelling) or ``true``."""
    reward_normalization: str = "scale"
    """How r_hat is normalised over the replay at each relabelling: ``scale`` (divide by its
    std), ``standardize`` (also subtract the mean) or ``none`` (module docstring)."""
    total_steps: int = 20_000
    """Length of the run the epsilon schedule is laid out over (steps)."""
    min_reward_answers: int = 0
    """With a learned reward, the DQN takes no gradient step until the reward model was trained
    on at least this many answers (0: from the first model). In fine-tuning this keeps a model
    of a first session's 20 answers from overwriting the pre-trained Q-function."""
    pessimism_beta: float = 0.0
    """beta: relabel with mean - beta * std of r_hat over the reward model's ensemble members, per
    step (0: the ensemble mean; needs ``ensemble_size >= 2`` to change anything)."""

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, got {self.mode!r}")
        if self.reward_source not in REWARD_SOURCES:
            raise ValueError(f"reward_source must be one of {REWARD_SOURCES}, got {self.reward_source!r}")
        if self.reward_normalization not in REWARD_NORMALIZATIONS:
            raise ValueError(f"reward_normalization must be one of {REWARD_NORMALIZATIONS}, "
                             f"got {self.reward_normalization!r}")
        if self.total_steps < 1:
            raise ValueError(f"total_steps must be >= 1, got {self.total_steps!r}")
        if self.min_reward_answers < 0:
            raise ValueError(f"min_reward_answers must be >= 0, got {self.min_reward_answers!r}")
        if not (math.isfinite(self.pessimism_beta) and self.pessimism_beta >= 0):
            raise ValueError(f"pessimism_beta must be finite and >= 0, got {self.pessimism_beta!r}")


class StepResult(NamedTuple):
    """What :meth:`ActingLearner.observe` did with one transition."""

    learned_reward: float  #: normalised r_hat(s, a, s') (0 before the first reward model)
    train_reward: float  #: the reward stored for the DQN
    updated: bool  #: whether a gradient step was taken
    update_due: bool = False  #: a gradient step is due and was deferred (``observe(defer_update=True)``)


class ActingLearner:
    """DQN, learned reward, relabelling, learning rule, exploration (module docstring).

    Args:
        obs_dim, n_actions: the task's sizes (``seqrank_core.task``).
        config: training reward, mode and schedule.
        dqn: the DQN's hyper-parameters.
        rng: exploration, batch sampling and the network's initialisation.
    """

    def __init__(self, obs_dim: int, n_actions: int, config: LearnerConfig | None = None,
                 dqn: DQNConfig | None = None, rng: np.random.Generator | None = None) -> None:
        self.config = config or LearnerConfig()
        self.agent = DQNAgent(obs_dim, n_actions, dqn or DQNConfig(), rng=rng)
        self.steps = 0  #: transitions observed so far (the schedule's clock)
        self.reward_model: RewardModel | None = None
        self.reward_model_version = 0  #: the model the replay was last relabelled with
        self.reward_model_answers = 0  #: answers that model was trained on
        self.reward_mean, self.reward_std = 0.0, 1.0  #: normalisation of r_hat (frozen between models)

    # ---------------------------------------------------------------------------------- acting
    @property
    def training(self) -> bool:
        """Whether this learner explores and learns (``mode == "train"``)."""
        return self.config.mode == "train"

    @property
    def learned(self) -> bool:
        """Whether the DQN trains on the learned reward."""
        return self.config.reward_source == "learned"

    def epsilon(self) -> float:
        """Exploration rate of the next action (0 in eval mode)."""
        return self.agent.epsilon(self.steps, self.config.total_steps) if self.training else 0.0

    def act(self, obs: np.ndarray) -> int:
        """The next action: epsilon-greedy on the schedule (greedy in eval mode)."""
        return self.agent.act(obs, self.epsilon())

    def greedy_action(self, obs: np.ndarray) -> int:
        """The greedy action (evaluations)."""
        return self.agent.greedy_action(obs)

    # -------------------------------------------------------------------------------- learning
    def learned_reward(self, obs: np.ndarray, action: int, next_obs: np.ndarray) -> float:
        """Normalised r_hat(s, a, s') of one step (0 before the first reward model)."""
        if self.reward_model is None:
            return 0.0
        raw = float(self._reward_fn(np.asarray(obs, np.float32)[None], np.array([int(action)]),
                                    np.asarray(next_obs, np.float32)[None])[0])
        return (raw - self.reward_mean) / self.reward_std

    def _reward_fn(self, obs: np.ndarray, actions: np.ndarray, next_obs: np.ndarray) -> np.ndarray:
        """Raw r_hat per step of the installed model: the ensemble mean, pessimistic with beta."""
        assert self.reward_model is not None
        return self.reward_model.step_rewards(obs, actions, next_obs, pessimism=self.config.pessimism_beta)

    def may_learn(self) -> bool:
        """Whether the transition just observed is followed by a gradient step (module docstring)."""
        c = self.agent.config
        return (self.training and self.steps > c.learning_starts and self.steps % c.train_frequency == 0
                and (not self.learned or (self.reward_model_version > 0
                                          and self.reward_model_answers >= self.config.min_reward_answers)))

    def observe(self, obs: np.ndarray, action: int, next_obs: np.ndarray, terminated: bool,
                true_reward: float, defer_update: bool = False) -> StepResult:
        """Store one transition (train mode) and take a gradient step when allowed; with
        ``defer_update`` the due step is left to a later :meth:`learn` call (``seqrank train``
        takes it while the env worker runs the next push)."""
        learned = self.learned_reward(obs, action, next_obs)
        train_reward = learned if self.learned else float(true_reward)
        updated = False
        if self.training:
            self.agent.buffer.add(obs, int(action), next_obs, bool(terminated),
                                  true_reward=float(true_reward), reward=train_reward)
        self.steps += 1
        if self.may_learn():
            if defer_update:
                return StepResult(learned, train_reward, False, True)
            updated = self.agent.update() is not None
        return StepResult(learned, train_reward, updated)

    def learn(self) -> bool:
        """One DQN gradient step (a deferred one, see :meth:`observe`); whether it ran."""
        return self.agent.update() is not None

    def set_reward_model(self, model: RewardModel, version: int, answers: int = 0) -> dict[str, float]:
        """Install reward model ``version`` (trained on ``answers`` answers) and relabel the whole
        replay with it (PEBBLE), refitting the normalisation first; returns the relabelling's
        statistics."""
        if self.config.pessimism_beta and len(model.members) < 2:
            warnings.warn(f"pessimism_beta {self.config.pessimism_beta} with a reward model of "
                          f"{len(model.members)} member: no spread, the relabelling is the plain r_hat",
                          stacklevel=2)
        self.reward_model, self.reward_model_version = model, int(version)
        self.reward_model_answers = int(answers)
        self.reward_mean, self.reward_std = 0.0, 1.0
        buf = self.agent.buffer
        n = len(buf)
        if not self.learned or n == 0:
            return {"reward_mean": 0.0, "reward_std": 1.0, "reward_raw_mean": math.nan,
                    "reward_true_correlation": math.nan}
        buf.relabel(self._reward_fn)
        raw = buf.rewards[:n].copy()
        if self.config.reward_normalization != "none" and n > 1:
            self.reward_mean = float(raw.mean()) if self.config.reward_normalization == "standardize" else 0.0
            self.reward_std = max(float(raw.std()), 1e-6)
            buf.rewards[:n] = (raw - self.reward_mean) / self.reward_std
        true = buf.true_rewards[:n]
        known = np.isfinite(true)
        corr = (float(np.corrcoef(raw[known], true[known])[0, 1])
                if known.sum() > 2 and raw.std() > 0 and true[known].std() > 0 else math.nan)
        return {"reward_mean": self.reward_mean, "reward_std": self.reward_std,
                "reward_raw_mean": float(raw.mean()), "reward_true_correlation": corr}

    def set_reward_model_bytes(self, weights: bytes, version: int, answers: int = 0) -> dict[str, float]:
        """:meth:`set_reward_model` from ``RewardModel.to_bytes()`` (what a message carries)."""
        return self.set_reward_model(RewardModel.from_bytes(bytes(weights)), version, answers)

    # ------------------------------------------------------------------------------ start state
    def start_from(self, dqn_state: dict[str, Any], load_replay: bool = False) -> None:
        """Start from a pre-trained DQN (fine-tuning): its weights, a fresh Adam (the old moments
        belong to the pre-training run), optionally its replay, whose rewards then follow this
        learner's reward source (zero until the first reward model when it is learned)."""
        self.agent.load_state_dict(dqn_state, load_replay=load_replay, load_optimizer=False)
        self.reset_replay_rewards()

    def reset_replay_rewards(self) -> None:
        """Make a replay loaded from elsewhere fit the reward source: the true rewards, or zeros
        until the first reward model relabels it."""
        buf = self.agent.buffer
        if not len(buf):
            return
        if self.learned:
            buf.rewards[: len(buf)] = 0.0
        else:
            buf.use_true_rewards()

    # ----------------------------------------------------------------------------- checkpoints
    def save_checkpoint(self, path: str | Path, next_episode: int) -> None:
        """The policy's resume checkpoint (``seqrank_core.checkpoint``; atomic, fsynced)."""
        from seqrank_core.checkpoint import PolicyProgress, save_policy_checkpoint

        save_policy_checkpoint(path, self.agent, PolicyProgress(
            total_steps=self.steps, next_episode=next_episode, schedule_steps=self.config.total_steps,
            reward_model_version=self.reward_model_version))
