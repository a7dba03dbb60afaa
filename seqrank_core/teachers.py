"""Scripted teachers as in B-Pref (Lee et al., NeurIPS 2021 Datasets & Benchmarks).

One teacher model with B-Pref's five parameters; the named teachers are presets of it.
For a query (left, right) with true segment returns ``r_l``, ``r_r`` the answer is, in the
order B-Pref's ``get_label`` applies them:

1. *skip*: if ``thres_skip > 0`` and ``max(r_l, r_r) <= thres_skip`` -> SKIP;
2. *myopic*: returns are re-summed with weight ``gamma^(H-1-t)`` on step ``t`` (the most
   recent step has weight 1, older steps are discounted);
3. *stochastic*: if ``beta > 0``, RIGHT with probability ``sigmoid(beta (r_r - r_l))``
   (Bradley-Terry with rationality beta); otherwise the rational answer (RIGHT iff r_l < r_r);
4. *mistake*: the answer is flipped with probability ``eps_mistake``;
5. *equal*: if ``|r_l - r_r| < thres_equal`` (undiscounted) -> EQUAL, overriding 3-4.

Thresholds. B-Pref sets ``thres = eps * margin`` with
``margin = mean(recent episode returns) * H / max_episode_steps`` (the expected return of a
segment of length H). Its ``train_PEBBLE.py`` passes ``margin * eps`` into setters that
multiply by ``eps`` again after the first reward update, so its thresholds become
``eps^2 * margin``; here ``update_margin`` scales by ``eps`` exactly once.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from seqrank_core.segments import Label, Segment

__all__ = ["TEACHERS", "RecentReturns", "ScriptedTeacher", "TeacherConfig", "make_teacher"]


@dataclass(frozen=True)
class TeacherConfig:
    """B-Pref's teacher parameters (same names and defaults as its ``RewardModel``)."""

    teacher_beta: float = -1.0
    """Rationality of the Bradley-Terry teacher; <= 0 means perfectly rational."""
    teacher_gamma: float = 1.0
    """Myopic discount on older steps, in (0, 1]; 1 = not myopic."""
    teacher_eps_mistake: float = 0.0
    """Probability of flipping the answer, in [0, 1]."""
    teacher_eps_skip: float = 0.0
    """Skip threshold as a fraction of the margin (mean segment return), >= 0."""
    teacher_eps_equal: float = 0.0
    """Equal threshold as a fraction of the margin, >= 0."""

    def __post_init__(self) -> None:
        if not math.isfinite(self.teacher_beta):
            raise ValueError(f"teacher_beta must be finite, got {self.teacher_beta}")
        if not 0.0 < self.teacher_gamma <= 1.0:
            raise ValueError(f"teacher_gamma must be in (0, 1], got {self.teacher_gamma}")
        if not 0.0 <= self.teacher_eps_mistake <= 1.0:
            raise ValueError(
                f"teacher_eps_mistake must be in [0, 1], got {self.teacher_eps_mistake}"
            )
        for name in ("teacher_eps_skip", "teacher_eps_equal"):
            v = getattr(self, name)
            if not (v >= 0.0 and math.isfinite(v)):
                raise ValueError(f"{name} must be finite and >= 0, got {v}")


#: B-Pref's named teachers with the parameter values used in its paper (Sec. 4).
TEACHERS: dict[str, TeacherConfig] = {
    "oracle": TeacherConfig(),
    "stochastic": TeacherConfig(teacher_beta=1.0),
    "mistake": TeacherConfig(teacher_eps_mistake=0.1),
    "skip": TeacherConfig(teacher_eps_skip=0.1),
    "equal": TeacherConfig(teacher_eps_equal=0.1),
    "myopic": TeacherConfig(teacher_gamma=0.9),
}


class ScriptedTeacher:
    """Answers queries from the segments' true rewards (see module docstring)."""

    def __init__(self, config: TeacherConfig | None = None, name: str = "custom") -> None:
        self.config = config or TeacherConfig()
        self.name = name
        self.thres_skip = 0.0
        self.thres_equal = 0.0

    def set_margin(self, margin: float) -> None:
        """Thresholds from the margin (expected segment return): ``eps * margin``, once."""
        if not math.isfinite(margin):
            raise ValueError(f"margin must be finite, got {margin}")
        self.thres_skip = self.config.teacher_eps_skip * margin
        self.thres_equal = self.config.teacher_eps_equal * abs(margin)

    def update_margin(
        self, mean_episode_return: float, segment_length: int, max_episode_steps: int
    ) -> None:
        """B-Pref's margin: mean recent episode return scaled to a segment of length H."""
        if segment_length < 1 or max_episode_steps < 1:
            raise ValueError(
                f"segment_length ({segment_length}) and max_episode_steps "
                f"({max_episode_steps}) must be >= 1"
            )
        self.set_margin(mean_episode_return * segment_length / max_episode_steps)

    def _discounted(self, rewards: np.ndarray) -> float:
        gamma = self.config.teacher_gamma
        if gamma == 1.0:
            return float(np.sum(rewards, dtype=np.float64))
        h = rewards.shape[0]
        weights = gamma ** np.arange(h - 1, -1, -1, dtype=np.float64)
        return float(np.dot(weights, rewards.astype(np.float64)))

    def answer(self, left: Segment, right: Segment, rng: np.random.Generator) -> Label:
        """The teacher's label for (left, right)."""
        for seg in (left, right):
            if not seg.has_true_rewards:
                raise ValueError(
                    f"segment {seg.segment_id} carries no true rewards; a scripted teacher "
                    "cannot answer (real-arm segments need a human)"
                )
        return self.answer_returns(left.true_rewards, right.true_rewards, rng)

    def answer_returns(
        self, left_rewards: np.ndarray, right_rewards: np.ndarray, rng: np.random.Generator
    ) -> Label:
        """The label for two per-step reward arrays (what :meth:`answer` compares)."""
        cfg = self.config
        r_l = float(np.sum(left_rewards, dtype=np.float64))
        r_r = float(np.sum(right_rewards, dtype=np.float64))
        if self.thres_skip > 0.0 and max(r_l, r_r) <= self.thres_skip:
            return Label.SKIP
        if abs(r_l - r_r) < self.thres_equal:
            return Label.EQUAL
        d_l, d_r = self._discounted(left_rewards), self._discounted(right_rewards)
        if cfg.teacher_beta > 0.0:
            z = cfg.teacher_beta * (d_r - d_l)
            p_right = 1.0 / (1.0 + math.exp(-z)) if z > -700 else 0.0
            right_preferred = bool(rng.random() < p_right)
        else:
            right_preferred = d_l < d_r
        if cfg.teacher_eps_mistake > 0.0 and rng.random() < cfg.teacher_eps_mistake:
            right_preferred = not right_preferred
        return Label.RIGHT if right_preferred else Label.LEFT


def make_teacher(name: str, **params: float) -> ScriptedTeacher:
    """A named B-Pref teacher; ``params`` (B-Pref names, e.g. ``teacher_beta=2.0``)
    override the preset. ``margin=...`` sets the skip/equal thresholds' scale."""
    if name not in TEACHERS:
        raise ValueError(f"unknown teacher {name!r}; choose from {sorted(TEACHERS)}")
    margin = params.pop("margin", None)
    unknown = set(params) - set(TeacherConfig.__dataclass_fields__)
    if unknown:
        raise ValueError(
            f"unknown teacher parameter(s) {sorted(unknown)}; valid: "
            f"{sorted(TeacherConfig.__dataclass_fields__)} and margin"
        )
    teacher = ScriptedTeacher(replace(TEACHERS[name], **params), name=name)
    if margin is not None:
        teacher.set_margin(float(margin))
    return teacher


class RecentReturns:
    """B-Pref's margin input: the mean true return of the last ``n`` training episodes.

    The in-process trainer and the teacher node (from /policy/episode) keep one each and apply
    it before every answer, so both transports set the skip and equal thresholds alike."""

    def __init__(self, n: int = 10) -> None:
        from collections import deque

        if n < 1:
            raise ValueError(f"n must be >= 1, got {n}")
        self._returns: deque[float] = deque(maxlen=n)

    def add(self, episode_return: float) -> None:
        """One finished training episode's true return."""
        self._returns.append(float(episode_return))

    def __len__(self) -> int:
        return len(self._returns)

    def apply(self, teacher: ScriptedTeacher, segment_length: int, max_episode_steps: int) -> None:
        """Set ``teacher``'s margin from the recent returns (unchanged while there are none)."""
        if self._returns:
            teacher.update_margin(float(np.mean(self._returns)), segment_length, max_episode_steps)

