"""Segments: fixed-length windows of one episode, and the replay they are sampled from.

A *segment* is what a teacher compares: ``H`` consecutive steps of one episode
(observations, discrete actions and, in the sim, the true per-step rewards). Segments never
cross into another episode. A window may run past the end of an episode that *terminated*
(success, or the block leaving the workspace; told by :meth:`SegmentReplay.end_episode`): the
steps past the end are the *absorbing* terminal state, as in an MDP whose terminal state loops
on itself with zero reward. They repeat the final observation, carry action 0 and true reward
0, and are counted by ``Segment.n_absorbing`` (the reward model predicts exactly 0 for them).
Without this, an episode shorter than H, which in the push task is every good one, could never
be shown to a teacher, and the reward model would never learn what ending an episode is worth.
Truncated episodes (time limit) are never padded: what follows them is unknown. :class:`SegmentReplay` stores transitions as they arrive
(``add_transition`` from the policy node or the in-process trainer) and draws segments from
them; every drawn segment gets a fresh, monotonic ``segment_id`` and keeps its own copy of the
arrays, so evicting old episodes never invalidates a segment already shown to a teacher.
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass
from enum import IntEnum
from typing import Any

import numpy as np

__all__ = ["Label", "Segment", "SegmentConfig", "SegmentReplay", "SAMPLING_MODES"]


class Label(IntEnum):
    """A teacher's answer to a query (values as in ``SubmitPreference.srv``; 0 is never valid)."""

    LEFT = 1  #: the left segment is preferred
    RIGHT = 2  #: the right segment is preferred
    EQUAL = 3  #: both are equally preferable (trained with a 0.5 target)
    SKIP = 4  #: the teacher cannot tell; no pair is produced


@dataclass(frozen=True, eq=False)
class Segment:
    """H consecutive steps of one episode.

    ``eq=False``: segments are compared by identity/``segment_id``, never element-wise.
    """

    segment_id: int  #: unique, monotonic id assigned when the segment is drawn
    episode: int  #: episode index the steps come from
    start_step: int  #: step index (within the episode) of the first step
    observations: np.ndarray  #: float32[H, obs_dim]
    actions: np.ndarray  #: int64[H], heading bins in 0..n_actions-1
    true_rewards: np.ndarray  #: float32[H]; length 0 where the scene does not know them
    n_absorbing: int = 0  #: trailing steps that are the absorbing terminal state (padding)
    #: Display column (optional): float32[obs_dim], the state after the last step, for the
    #: console's clips; None when the replay was not fed it.
    next_observation: np.ndarray | None = None
    #: Display column (optional): float32[H, 6], the arm's joints at each step (absorbing steps
    #: repeat the last real one: the arm no longer moves there); None when not fed.
    joint_positions: np.ndarray | None = None

    @property
    def length(self) -> int:
        """Number of steps H."""
        return int(self.actions.shape[0])

    @property
    def mask(self) -> np.ndarray:
        """float32[H]: 1 for real steps, 0 for the absorbing padding at the end."""
        m = np.ones(self.length, dtype=np.float32)
        if self.n_absorbing:
            m[self.length - self.n_absorbing :] = 0.0
        return m

    @property
    def has_true_rewards(self) -> bool:
        """Whether a scripted teacher can answer about this segment."""
        return self.true_rewards.shape[0] == self.actions.shape[0] and self.length > 0

    def true_return(self) -> float:
        """Sum of the true rewards (raises if they are unknown)."""
        if not self.has_true_rewards:
            raise ValueError(f"segment {self.segment_id} has no true rewards")
        return float(np.sum(self.true_rewards, dtype=np.float64))

    def to_dict(self) -> dict[str, Any]:
        """JSON-able form (arrays as lists)."""
        return {
            "segment_id": self.segment_id,
            "episode": self.episode,
            "start_step": self.start_step,
            "observations": self.observations.tolist(),
            "actions": self.actions.tolist(),
            "true_rewards": self.true_rewards.tolist(),
            "n_absorbing": self.n_absorbing,
            **({} if self.next_observation is None else {"next_observation": self.next_observation.tolist()}),
            **({} if self.joint_positions is None else {"joint_positions": self.joint_positions.tolist()}),
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Segment:
        """Inverse of :meth:`to_dict`."""
        obs = np.asarray(d["observations"], dtype=np.float32)
        if obs.ndim == 1:  # H == 0 or obs_dim lost by tolist(); keep 2-D
            obs = obs.reshape(len(d["actions"]), -1)
        return cls(
            segment_id=int(d["segment_id"]),
            episode=int(d["episode"]),
            start_step=int(d["start_step"]),
            observations=obs,
            actions=np.asarray(d["actions"], dtype=np.int64),
            true_rewards=np.asarray(d["true_rewards"], dtype=np.float32),
            n_absorbing=int(d.get("n_absorbing", 0)),
            next_observation=None if d.get("next_observation") is None
            else np.asarray(d["next_observation"], dtype=np.float32),
            joint_positions=None if d.get("joint_positions") is None
            else np.asarray(d["joint_positions"], dtype=np.float32).reshape(len(d["actions"]), -1),
        )


SAMPLING_MODES = ("uniform", "episode_uniform", "recent")


@dataclass(frozen=True)
class SegmentConfig:
    """How segments are cut from the replay."""

    length: int = 10
    """H: steps per segment (the paper's segment length)."""
    sampling: str = "uniform"
    """``uniform``: every valid (episode, start) window equally likely (default);
    ``episode_uniform``: pick an episode uniformly, then a start uniformly within it;
    ``recent``: uniform over the windows of the newest episodes holding ``recent_steps`` steps
    (what the current policy does, so a reward the policy exploits is corrected quickly)."""
    recent_steps: int = 2_000
    """With ``recent``: transitions (whole episodes, newest first) the windows are drawn from."""
    capacity_steps: int = 100_000
    """Replay capacity in transitions; oldest whole episodes are evicted first."""
    pad_terminal: bool = True
    """Let windows run past the end of a *terminated* episode into its absorbing terminal state
    (module docstring); only episodes closed with ``end_episode(..., terminated=True)``."""

    def __post_init__(self) -> None:
        if self.length < 1:
            raise ValueError(f"SegmentConfig.length must be >= 1, got {self.length}")
        if self.sampling not in SAMPLING_MODES:
            raise ValueError(
                f"SegmentConfig.sampling must be one of {SAMPLING_MODES}, got {self.sampling!r}"
            )
        if self.recent_steps < 1:
            raise ValueError(f"SegmentConfig.recent_steps must be >= 1, got {self.recent_steps}")
        if self.capacity_steps < self.length:
            raise ValueError(
                f"SegmentConfig.capacity_steps ({self.capacity_steps}) must be >= length "
                f"({self.length})"
            )


class _Episode:
    """Growing per-episode arrays (lists until read)."""

    __slots__ = ("obs", "actions", "rewards", "next_obs", "joints", "next_step", "closed", "terminal_obs")

    def __init__(self) -> None:
        self.obs: list[np.ndarray] = []
        self.actions: list[int] = []
        self.rewards: list[float] = []
        self.next_obs: list[np.ndarray | None] = []  #: display column (None where not fed)
        self.joints: list[np.ndarray | None] = []  #: display column (None where not fed)
        self.next_step = 0
        self.closed = False  #: end_episode was called
        self.terminal_obs: np.ndarray | None = None  #: set when it terminated (absorbing state)


class SegmentReplay:
    """Transitions grouped by episode, from which fixed-length segments are drawn.

    Steps of one episode must arrive in order (``step`` = 0, 1, 2, ...); a gap or a repeat
    raises ``ValueError``, because a segment silently spanning a gap would be a lie.
    """

    def __init__(self, obs_dim: int, n_actions: int, config: SegmentConfig | None = None) -> None:
        if obs_dim < 1:
            raise ValueError(f"obs_dim must be >= 1, got {obs_dim}")
        if n_actions < 1:
            raise ValueError(f"n_actions must be >= 1, got {n_actions}")
        self.obs_dim = obs_dim
        self.n_actions = n_actions
        self.config = config or SegmentConfig()
        self._episodes: OrderedDict[int, _Episode] = OrderedDict()
        self._n_steps = 0
        self._next_segment_id = 0
        self._has_rewards = True

    # ----------------------------------------------------------------- feeding
    def add_transition(
        self, episode: int, step: int, obs: np.ndarray, action: int, true_reward: float | None,
        next_obs: np.ndarray | None = None, joints: np.ndarray | None = None,
    ) -> None:
        """Append one step. ``true_reward`` None (real arm) makes segments carry no rewards.

        ``next_obs`` (the state after the step) and ``joints`` (the arm's 6 joint positions at
        it) are optional display columns: a segment whose every real step has them carries
        them (``Segment.next_observation``, ``Segment.joint_positions``) for the console."""
        obs_arr = np.asarray(obs, dtype=np.float32).reshape(-1)
        if obs_arr.shape[0] != self.obs_dim:
            raise ValueError(f"obs has {obs_arr.shape[0]} entries, expected obs_dim={self.obs_dim}")
        next_arr = None if next_obs is None else np.asarray(next_obs, dtype=np.float32).reshape(-1)
        if next_arr is not None and next_arr.shape[0] != self.obs_dim:
            raise ValueError(f"next_obs has {next_arr.shape[0]} entries, expected obs_dim={self.obs_dim}")
        joint_arr = None if joints is None else np.asarray(joints, dtype=np.float32).reshape(-1)
        if joint_arr is not None and (joint_arr.shape[0] != 6 or not np.isfinite(joint_arr).all()):
            joint_arr = None  # unknown joints (a NaN row, or not 6 of them): no clip column
        if not 0 <= int(action) < self.n_actions:
            raise ValueError(f"action {action} outside 0..{self.n_actions - 1}")
        ep = self._episodes.get(episode)
        if ep is not None and ep.closed:
            raise ValueError(f"episode {episode} was ended; it takes no more steps")
        expected = 0 if ep is None else ep.next_step
        if step != expected:
            raise ValueError(
                f"episode {episode}: expected step {expected}, got {step} (steps must be "
                "consecutive from 0)"
            )
        if ep is None:  # only now: a refused step must not leave an empty episode behind
            ep = _Episode()
            self._episodes[episode] = ep
        ep.obs.append(obs_arr)
        ep.actions.append(int(action))
        ep.next_obs.append(next_arr)
        ep.joints.append(joint_arr)
        if true_reward is None:
            self._has_rewards = False
            ep.rewards.append(float("nan"))
        else:
            ep.rewards.append(float(true_reward))
        ep.next_step += 1
        self._n_steps += 1
        self._evict()

    def add_episode(
        self,
        episode: int,
        observations: np.ndarray,
        actions: np.ndarray,
        true_rewards: np.ndarray | None = None,
    ) -> None:
        """Append a whole episode (steps 0..T-1) at once."""
        actions = np.asarray(actions).reshape(-1)
        for t in range(actions.shape[0]):
            reward = None if true_rewards is None else float(true_rewards[t])
            self.add_transition(episode, t, observations[t], int(actions[t]), reward)

    def end_episode(self, episode: int, terminated: bool, final_obs: np.ndarray | None = None) -> None:
        """Close ``episode``. ``terminated`` (not a time-limit truncation) lets windows run into
        its absorbing terminal state when ``config.pad_terminal``; ``final_obs`` is the
        observation after the last action (default: the last stored observation)."""
        ep = self._episodes.get(episode)
        if ep is None:
            return  # evicted already, or never fed (nothing to pad)
        if ep.closed:
            raise ValueError(f"episode {episode} was already ended")
        last = None
        if terminated and ep.actions:
            last = ep.obs[-1] if final_obs is None else np.asarray(final_obs, dtype=np.float32).reshape(-1)
            if last.shape[0] != self.obs_dim:
                raise ValueError(f"final_obs has {last.shape[0]} entries, expected obs_dim={self.obs_dim}")
        ep.closed = True
        ep.terminal_obs = last

    def _windows(self, ep: _Episode) -> int:
        """Valid window starts of ``ep``: every real step of a padded terminated episode."""
        if self.config.pad_terminal and ep.terminal_obs is not None:
            return len(ep.actions)
        return max(0, len(ep.actions) - self.config.length + 1)

    def _evict(self) -> None:
        # Evict oldest whole episodes, but never the one being written (the newest).
        while self._n_steps > self.config.capacity_steps and len(self._episodes) > 1:
            _, ep = self._episodes.popitem(last=False)
            self._n_steps -= len(ep.actions)

    # ----------------------------------------------------------------- sampling
    @property
    def n_steps(self) -> int:
        """Transitions currently held."""
        return self._n_steps

    @property
    def n_episodes(self) -> int:
        """Episodes currently held (including one in progress)."""
        return len(self._episodes)

    def n_windows(self) -> int:
        """Number of distinct valid segment windows."""
        return sum(self._windows(ep) for ep in self._episodes.values())

    def can_sample(self) -> bool:
        """Whether at least one window of length H exists."""
        return self.n_windows() > 0

    def sample(self, rng: np.random.Generator) -> Segment:
        """Draw one segment (see :class:`SegmentConfig` for the distribution)."""
        h = self.config.length
        episodes = list(self._episodes.items())
        if self.config.sampling == "recent":
            newest, held, sampleable = [], 0, False
            for k, ep in reversed(episodes):
                if held >= self.config.recent_steps and sampleable:
                    break
                newest.append((k, ep))
                held += len(ep.actions)
                sampleable = sampleable or self._windows(ep) > 0
            episodes = newest[::-1]
        keys = [k for k, ep in episodes if self._windows(ep) > 0]
        if not keys:
            raise ValueError(
                f"no episode holds {h} steps yet ({self._n_steps} steps in "
                f"{len(self._episodes)} episodes)"
            )
        counts = np.array([self._windows(self._episodes[k]) for k in keys], dtype=np.int64)
        if self.config.sampling in ("uniform", "recent"):
            flat = int(rng.integers(int(counts.sum())))
            idx = int(np.searchsorted(np.cumsum(counts), flat, side="right"))
            start = flat - int(counts[:idx].sum())
        else:
            idx = int(rng.integers(len(keys)))
            start = int(rng.integers(int(counts[idx])))
        return self._cut(keys[idx], start)

    def _cut(self, episode: int, start: int) -> Segment:
        ep = self._episodes[episode]
        h = self.config.length
        pad = max(0, start + h - len(ep.actions))  # > 0 only for a padded terminated episode
        obs = ep.obs[start : start + h] + [ep.terminal_obs] * pad
        rewards = np.asarray(ep.rewards[start : start + h] + [0.0] * pad, dtype=np.float32)
        if np.isnan(rewards).any():
            rewards = np.zeros(0, dtype=np.float32)
        seg = Segment(
            segment_id=self._next_segment_id,
            episode=episode,
            start_step=start,
            observations=np.stack(obs).astype(np.float32, copy=False),
            actions=np.asarray(ep.actions[start : start + h] + [0] * pad, dtype=np.int64),
            true_rewards=rewards,
            n_absorbing=pad,
            **self._display(ep, start, h, pad),
        )
        self._next_segment_id += 1
        return seg

    @staticmethod
    def _display(ep: _Episode, start: int, h: int, pad: int) -> dict[str, np.ndarray | None]:
        """The display columns of a window, each None unless every real step has it."""
        real = h - pad
        next_obs = ep.next_obs[start : start + real]
        joints = ep.joints[start : start + real]
        out: dict[str, np.ndarray | None] = {"next_observation": None, "joint_positions": None}
        if real < 1:
            return out
        if pad:  # the state after a terminated episode's last step is its absorbing state
            out["next_observation"] = ep.terminal_obs
        elif next_obs[-1] is not None:
            out["next_observation"] = next_obs[-1]
        if all(j is not None for j in joints):
            out["joint_positions"] = np.stack(joints + [joints[-1]] * pad).astype(np.float32, copy=False)
        return out

    # ----------------------------------------------------------------- state
    @property
    def next_segment_id(self) -> int:
        """Id the next drawn segment will get."""
        return self._next_segment_id

    def reserve_ids(self, next_segment_id: int) -> None:
        """Continue numbering at ``next_segment_id`` (after a restore); never goes back."""
        self._next_segment_id = max(self._next_segment_id, int(next_segment_id))

    def mean_episode_return(self, last: int = 10) -> float:
        """Mean true return of the last ``last`` complete-looking episodes (nan if unknown).

        B-Pref scales its skip/equal thresholds by this (see ``teachers.py``).
        """
        eps = list(self._episodes.values())[-last:]
        rets = [float(np.sum(ep.rewards)) for ep in eps if ep.rewards]
        return float(np.mean(rets)) if rets else float("nan")
