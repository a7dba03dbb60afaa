"""Feedback efficiency: labelled pairs per answer, measured and derived.

``simulate_efficiency`` is a Monte Carlo of the comparison code itself (the same
:mod:`seqrank_core.comparison` objects the preference collector runs): a noiseless oracle
answers over a random total order (segment values are a random permutation), and we count
the pairs after N answers.

The closed forms below are derived for that same setting (no ties, no skips); see
``docs/seqrank.md`` for the derivations and how they relate to the paper's Table 1.

- pairwise: exactly N pairs.
- sequential: the pair (s_i, s_j), i < j, is implied iff s_i..s_j is monotone, which for a
  random permutation has probability 2/(j-i+1)!; so
  E[pairs] = sum_{k=2}^{N+1} (N+2-k) * 2/k!  ->  2(e-2) N ~ 1.437 N.
- root: before answer i the tree holds i segments and the root is their maximum; the
  challenger wins with probability 1/(i+1) and then tops all i (i pairs), else it gets one
  pair with the root; E[pairs] = sum_{i=1}^N 2i/(i+1) = 2N - 2(H_{N+1} - 1)  ->  ~2N.
- insertion (ours): the first answer orders two segments; each later challenger is placed into
  the list of m by binary search, its rank uniform over the m + 1 positions, in
  floor(log2(m+1)) or ceil(log2(m+1)) answers; a placed list of m is m(m-1)/2 pairs, and a
  challenger cut off by the N-th answer with k segments left in its bracket adds m - k. No
  closed form: :func:`insertion_pairs` computes E[pairs] exactly by a forward recursion over
  (answers used, list length), the same recursion with max / min gives the best and worst
  case, and the tests check it against every permutation for small N.
- best case (sequential, root): every answer extends one chain, N(N+1)/2 pairs; worst case:
  N pairs (sequential: alternating answers; root: the first segment is the best).

The paper's own averages (Table 1, ``../shared/PAPER.md``), :func:`paper_pairs`: sequential
(M - 1.324)/(e - 2) = 1.392 (N - 0.324) with M = N + 1 (its Lemma 1, a rounded asymptotic
solution), root 2 (N + 1 - H_{N+1}) (its Theorem 2), identical to ours above.
"""

from __future__ import annotations

import math
from collections import defaultdict
from collections.abc import Callable
from dataclasses import asdict, dataclass
from fractions import Fraction
from functools import lru_cache

import numpy as np

from seqrank_core.comparison import METHODS, make_method
from seqrank_core.segments import Label

__all__ = [
    "BurdenResult",
    "EfficiencyResult",
    "best_case_pairs",
    "coin_model_pairs",
    "expected_pairs",
    "insertion_pairs",
    "paper_pairs",
    "segments_needed",
    "simulate_burden",
    "simulate_efficiency",
    "worst_case_pairs",
]


def _check(method: str, feedback: int) -> None:
    if method not in METHODS:
        raise ValueError(f"unknown method {method!r}; choose from {sorted(METHODS)}")
    if feedback < 1:
        raise ValueError(f"feedback must be >= 1, got {feedback}")


def segments_needed(method: str, feedback: int) -> int:
    """Segments consumed by N answers without skips: 2N (pairwise) or M = N + 1 (insertion:
    at most N + 1, as each placement takes one answer or more)."""
    _check(method, feedback)
    return 2 * feedback if method == "pairwise" else feedback + 1


@lru_cache(maxsize=4096)
def _insertion_paths(m: int) -> tuple[tuple[int, ...], ...]:
    """For each final position p = 0..m of a challenger inserted into a list of m (best first),
    the bracket sizes hi - lo after each of its answers, exactly as
    :class:`~seqrank_core.comparison.InsertionComparison` halves them (mid = (lo + hi) // 2)."""
    paths = []
    for p in range(m + 1):
        lo, hi, sizes = 0, m, []
        while lo < hi:
            mid = (lo + hi) // 2
            if p <= mid:  # the challenger is preferred over ranked[mid]
                hi = mid
            else:
                lo = mid + 1
            sizes.append(hi - lo)
        paths.append(tuple(sizes))
    return tuple(paths)


def insertion_pairs(feedback: int, model: str = "order", exact: bool = False) -> float | Fraction:
    """Pairs after N answers of :class:`~seqrank_core.comparison.InsertionComparison`, strict
    answers, no skips.

    ``model``: ``order`` (default) E[pairs] over a uniformly random total order (a challenger's
    rank among the m listed segments is uniform over the m + 1 positions, independent of the
    past); ``coin`` E[pairs] if every answer were an independent fair coin (position p then has
    probability 2^-depth); ``best`` / ``worst`` the most / fewest pairs any order can give.
    ``exact=True`` computes the expectations in rational arithmetic.

    Forward recursion over (answers used a, list length m): after the first answer a = 1, m = 2.
    From (a, m) a challenger with final position p needs c_p answers; if c_p <= N - a it leads to
    (a + c_p, m + 1), else the N-th answer leaves it with k = sizes_p[N - a - 1] segments of its
    bracket unrelated and the session ends with m(m-1)/2 + m - k pairs; at a = N, m(m-1)/2.
    """
    if feedback < 1:
        raise ValueError(f"feedback must be >= 1, got {feedback}")
    if model not in ("order", "coin", "best", "worst"):
        raise ValueError(f"model must be order, coin, best or worst, got {model!r}")
    n = feedback
    if model in ("best", "worst"):
        pick: Callable[..., int] = max if model == "best" else min
        # value[a][m]: best/worst pairs from a full list of m with a answers used
        value: dict[tuple[int, int], int] = {}
        for a in range(n, 0, -1):
            for m in range(2, a + 2):  # a answers place at most a + 1 segments
                r = n - a
                if r == 0:
                    value[a, m] = m * (m - 1) // 2
                    continue
                outcomes = []
                for sizes in _insertion_paths(m):
                    c = len(sizes)
                    if c <= r:
                        outcomes.append(value[a + c, m + 1])
                    else:
                        outcomes.append(m * (m - 1) // 2 + m - sizes[r - 1])
                value[a, m] = pick(outcomes)
        return value[1, 2]
    one: float | Fraction = Fraction(1) if exact else 1.0
    layers: dict[int, dict[int, float | Fraction]] = defaultdict(lambda: defaultdict(lambda: 0 * one))
    layers[1][2] = one
    total = 0 * one
    for a in range(1, n + 1):
        r = n - a
        for m, prob in layers.pop(a, {}).items():
            if r == 0:
                total += prob * (m * (m - 1) // 2)
                continue
            for sizes in _insertion_paths(m):
                c = len(sizes)
                w = prob / (m + 1) if model == "order" else prob / 2**c
                if c <= r:
                    layers[a + c][m + 1] += w
                else:
                    total += w * (m * (m - 1) // 2 + m - sizes[r - 1])
    return total


def paper_pairs(method: str, feedback: int) -> float | None:
    """The paper's own average pairs after N answers (Table 1, ``../shared/PAPER.md``):
    pairwise N; sequential (M - 1.324)/(e - 2) with M = N + 1, i.e. 1.392 (N - 0.324);
    root 2 (N + 1 - H_{N+1}). None for insertion, which the paper does not have."""
    _check(method, feedback)
    n = feedback
    if method == "pairwise":
        return float(n)
    if method == "sequential":
        return (n + 1 - 1.324) / (math.e - 2)
    if method == "root":
        return 2.0 * (n + 1 - sum(1.0 / k for k in range(1, n + 2)))
    return None


def expected_pairs(method: str, feedback: int) -> float:
    """Exact E[pairs] after N answers over a uniformly random total order."""
    _check(method, feedback)
    n = feedback
    if method == "pairwise":
        return float(n)
    if method == "insertion":
        return float(insertion_pairs(n))
    if method == "sequential":
        # terms vanish fast (2/30! < 1e-31); stop before k! overflows a float
        return sum((n + 2 - k) * 2.0 / math.factorial(k) for k in range(2, min(n + 1, 170) + 1))
    return sum(2.0 * i / (i + 1) for i in range(1, n + 1))


def coin_model_pairs(method: str, feedback: int) -> float:
    """E[pairs] if every answer were an independent fair coin (P(challenger wins) = 1/2,
    regardless of what the defender has already beaten). This is *not* what a total order
    gives; it is the figure a per-answer 50/50 analysis produces (see docs/seqrank.md)."""
    _check(method, feedback)
    n = feedback
    if method == "pairwise":
        return float(n)
    if method == "insertion":
        return float(insertion_pairs(n, "coin"))
    if method == "sequential":
        # a window of k segments is monotone with probability 2 * 2^-(k-1)
        return sum((n + 2 - k) * 2.0 ** (2 - k) for k in range(2, min(n + 1, 1100) + 1))
    return sum((i + 1) / 2.0 for i in range(1, n + 1))  # win: i pairs, lose: 1 pair


def best_case_pairs(method: str, feedback: int) -> int:
    """Most pairs N strict answers can yield: N (pairwise) or N(N+1)/2 (one chain; insertion:
    the best orders of :func:`insertion_pairs`)."""
    _check(method, feedback)
    if method == "insertion":
        return int(insertion_pairs(feedback, "best"))
    return feedback if method == "pairwise" else feedback * (feedback + 1) // 2


def worst_case_pairs(method: str, feedback: int) -> int:
    """Fewest pairs N strict answers can yield: N for pairwise, sequential and root (insertion:
    the worst orders of :func:`insertion_pairs`, more than N from N = 4 on)."""
    _check(method, feedback)
    if method == "insertion":
        return int(insertion_pairs(feedback, "worst"))
    return feedback


@dataclass(frozen=True)
class EfficiencyResult:
    """Monte Carlo result for one method and N."""

    method: str  #: comparison method
    feedback: int  #: N, answers per trial
    trials: int  #: T, independent random orders
    mean_pairs: float  #: mean labelled pairs after N answers
    std_pairs: float  #: standard deviation over trials
    stderr_pairs: float  #: standard error of mean_pairs
    min_pairs: int  #: fewest pairs seen in a trial
    max_pairs: int  #: most pairs seen in a trial
    efficiency: float  #: mean_pairs / N
    expected_efficiency: float  #: derived exact E[pairs]/N for this setting
    coin_model_efficiency: float  #: E[pairs]/N under independent fair-coin answers
    paper_efficiency: float | None  #: the paper's Table 1 average / N (None: not in the paper)
    best_efficiency: float  #: best case pairs / N
    worst_efficiency: float  #: worst case pairs / N

    def to_dict(self) -> dict[str, float | int | str]:
        """JSON-able form."""
        return asdict(self)


def run_trial(method: str, values: np.ndarray, feedback: int,
              trace: list[tuple[int, int]] | None = None) -> int:
    """Run the comparison code once against a noiseless oracle over ``values`` (segment
    ``k``'s value is ``values[k]``; fresh segments come in id order). Returns the pairs;
    ``trace`` (when given) receives the (defender, challenger) of every query in order."""
    comparison = make_method(method)
    next_fresh = 0
    for _ in range(feedback):
        defender = comparison.defender()
        if defender is None:
            defender, next_fresh = next_fresh, next_fresh + 1
        challenger = comparison.challenger()  # insertion pins it while its bracket is open
        if challenger is None:
            challenger, next_fresh = next_fresh, next_fresh + 1
        if trace is not None:
            trace.append((defender, challenger))
        label = Label.LEFT if values[defender] > values[challenger] else Label.RIGHT
        comparison.record(defender, challenger, label)
    return comparison.graph.pair_count


@dataclass(frozen=True)
class BurdenResult:
    """The operator's burden: what changes on screen over ``window`` consecutive answers of one
    session of N answers (noiseless oracle over random total orders, no skips). Means over every
    full window of every trial; the ``*_by_window`` lists are the means per window position."""

    method: str
    feedback: int  #: N, answers in the session
    window: int  #: answers per window (10)
    trials: int
    defenders: float  #: distinct defenders in a window (pairwise: the left segment of each query)
    defenders_stderr: float
    defender_changes: float  #: queries whose defender differs from the previous query's (the
    #: session's first query has none before it, so the first window counts at most window - 1)
    challengers: float  #: distinct challengers in a window
    segments: float  #: distinct segments shown in a window (defenders and challengers)
    new_segments: float  #: segments shown for the first time in the session
    defenders_by_window: list[float]
    new_segments_by_window: list[float]

    def to_dict(self) -> dict[str, object]:
        """JSON-able form."""
        return asdict(self)


def simulate_burden(method: str, feedback: int, trials: int, rng: np.random.Generator,
                    window: int = 10) -> BurdenResult:
    """Distinct defenders (and challengers, new segments) per ``window`` answers over
    ``trials`` random total orders (the paper's users preferred root because its defender
    rarely changes; insertion keeps the challenger and moves the defender instead)."""
    _check(method, feedback)
    if not 1 <= window <= feedback:
        raise ValueError(f"window must be in 1..feedback ({feedback}), got {window}")
    if trials < 2:
        raise ValueError(f"trials must be >= 2, got {trials}")
    n_windows = feedback // window
    stats = np.zeros((trials, n_windows, 5))  # defenders, changes, challengers, segments, new ones
    m = segments_needed(method, feedback)
    for t in range(trials):
        trace: list[tuple[int, int]] = []
        run_trial(method, rng.permutation(m), feedback, trace)
        seen: set[int] = set()
        previous = None
        for w in range(n_windows):
            part = trace[w * window:(w + 1) * window]
            defenders = [d for d, _ in part]
            shown = {s for pair in part for s in pair}
            changes = sum(d != p for p, d in zip([previous, *defenders[:-1]], defenders) if p is not None)
            stats[t, w] = (len(set(defenders)), changes, len({c for _, c in part}), len(shown),
                           len(shown - seen))
            seen |= shown
            previous = defenders[-1]
    per_trial = stats.mean(axis=1)
    mean = per_trial.mean(axis=0)
    return BurdenResult(
        method=method, feedback=feedback, window=window, trials=trials,
        defenders=float(mean[0]),
        defenders_stderr=float(per_trial[:, 0].std(ddof=1) / math.sqrt(trials)),
        defender_changes=float(mean[1]), challengers=float(mean[2]), segments=float(mean[3]),
        new_segments=float(mean[4]),
        defenders_by_window=[float(x) for x in stats[:, :, 0].mean(axis=0)],
        new_segments_by_window=[float(x) for x in stats[:, :, 4].mean(axis=0)],
    )


def simulate_efficiency(
    method: str, feedback: int, trials: int, rng: np.random.Generator
) -> EfficiencyResult:
    """Mean pairs after N answers over ``trials`` random total orders."""
    _check(method, feedback)
    if trials < 1:
        raise ValueError(f"trials must be >= 1, got {trials}")
    m = segments_needed(method, feedback)
    pairs = np.array(
        [run_trial(method, rng.permutation(m), feedback) for _ in range(trials)], dtype=np.int64
    )
    mean = float(pairs.mean())
    std = float(pairs.std(ddof=1)) if trials > 1 else 0.0
    paper = paper_pairs(method, feedback)
    n = float(feedback)
    return EfficiencyResult(
        method=method,
        feedback=feedback,
        trials=trials,
        mean_pairs=mean,
        std_pairs=std,
        stderr_pairs=std / math.sqrt(trials),
        min_pairs=int(pairs.min()),
        max_pairs=int(pairs.max()),
        efficiency=mean / n,
        expected_efficiency=expected_pairs(method, feedback) / n,
        coin_model_efficiency=coin_model_pairs(method, feedback) / n,
        paper_efficiency=None if paper is None else paper / n,
        best_efficiency=best_case_pairs(method, feedback) / n,
        worst_efficiency=worst_case_pairs(method, feedback) / n,
    )
