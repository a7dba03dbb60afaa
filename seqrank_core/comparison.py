"""Trajectory comparison methods: which segments the next query pits against each other.

One interface, four implementations (the first three are SeqRank's, Sec. 3.2):

- :class:`PairwiseComparison` (baseline): two fresh segments per query, 2N segments for N
  answers, one pair per answer.
- :class:`SequentialComparison`: the defender is the most recent segment; transitivity then
  links monotone runs of answers.
- :class:`RootComparison`: the defender is the root of the ranking tree (the most preferred
  segment so far); a challenger that wins becomes the new root, one that loses becomes a
  child of the root, and every ancestor is preferred over all of its descendants.
- :class:`InsertionComparison` (ours, after LiRE's ranked list): the session keeps a ranked
  list; each challenger is placed by binary search, every query comparing it with the middle
  segment of the bracket still open. The same challenger stays for several queries, so the
  method names it through :meth:`ComparisonMethod.challenger`. Its closure is a total order:
  M(M-1)/2 pairs for M placed segments (ties count as pairs with target 0.5).

Answers arrive one at a time as ``record(defender, challenger, label)`` where the label is
relative to that order (``LEFT`` = the defender is preferred); the next query depends on it.
The challenger is always a segment the method has not ranked yet (insertion: one whose open
bracket holds only segments it has no relation with yet), so within one method the closure
never meets a contradiction: ``graph.conflict_count`` stays 0 unless answers relate two segments
already related (a re-asked or confirming query). Each method owns the :class:`PreferenceGraph` of its
session; ``graph.pairs()`` are the labelled pairs.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections import deque
from dataclasses import dataclass
from typing import ClassVar

from seqrank_core.ranking import AnswerEffect, PreferenceGraph
from seqrank_core.segments import Label

__all__ = [
    "METHODS",
    "ComparisonMethod",
    "InsertionComparison",
    "PairwiseComparison",
    "RankingView",
    "RootComparison",
    "SequentialComparison",
    "make_method",
]

_NO_CHANGE = AnswerEffect(pair_delta=0, conflict=False, redundant=True)


@dataclass(frozen=True)
class RankingView:
    """What the operator is shown of a ranked list before the next answer (the console's strip).

    ``classes`` is the list, best first, as tie classes of segment ids; the next query's
    challenger can still be placed at the insertion positions ``lo..hi`` (``lo == 0``: above
    the best, ``hi == len(classes)``: below the worst), so it is known to rank below every class
    before ``lo`` and above every class from ``hi`` on. The defender is the representative of
    class ``(lo + hi) // 2``.
    """

    classes: tuple[tuple[int, ...], ...]
    lo: int
    hi: int

    def __post_init__(self) -> None:
        if not 0 <= self.lo <= self.hi <= len(self.classes):
            raise ValueError(f"bracket ({self.lo}, {self.hi}) outside a list of {len(self.classes)} classes")

    @property
    def defender_rank(self) -> int | None:
        """Rank (class index) of the next query's defender; None for an empty list."""
        return (self.lo + self.hi) // 2 if self.classes else None


class ComparisonMethod(ABC):
    """Chooses defenders and turns answers into labelled pairs for one session."""

    name: ClassVar[str]

    def __init__(self) -> None:
        self.graph = PreferenceGraph()
        self.answer_count = 0
        self.skip_count = 0

    @abstractmethod
    def defender(self) -> int | None:
        """Segment id the next query must include, or None: the query takes two fresh
        segments (the first of them plays the defender)."""

    def challenger(self) -> int | None:
        """Segment id the next query must use as its challenger, or None (the default): the
        collector draws a fresh segment. Only :class:`InsertionComparison` pins one (the
        segment whose binary search is still open)."""
        return None

    def ranking_view(self) -> RankingView | None:
        """The ranked list and the next challenger's open bracket, for display; None (the
        default) for a method that keeps no list (only :class:`InsertionComparison` has one)."""
        return None

    def record(self, defender: int, challenger: int, label: Label) -> AnswerEffect:
        """Apply one answer. ``label`` is relative to (defender, challenger): LEFT means the
        defender is preferred, RIGHT the challenger. SKIP leaves the pairs unchanged and sets
        the challenger aside (the next query draws another)."""
        expected = self.defender()
        if expected is not None and defender != expected:
            raise ValueError(
                f"{self.name}: defender must be segment {expected}, got {defender}"
            )
        pinned = self.challenger()
        if pinned is not None:
            if challenger != pinned:
                raise ValueError(
                    f"{self.name}: challenger must be segment {pinned}, got {challenger}"
                )
        elif challenger in self.graph:
            raise ValueError(f"{self.name}: challenger {challenger} is already ranked")
        if defender == challenger:
            raise ValueError(f"defender and challenger are the same segment ({defender})")
        label = Label(label)
        self.answer_count += 1
        if label == Label.SKIP:
            self.skip_count += 1
            if expected is None:
                self._on_first_skip(defender)
            return _NO_CHANGE
        if label == Label.LEFT:
            effect = self.graph.add_preference(defender, challenger)
        elif label == Label.RIGHT:
            effect = self.graph.add_preference(challenger, defender)
        else:
            effect = self.graph.add_tie(defender, challenger)
        self._advance(defender, challenger, label)
        return effect

    def _on_first_skip(self, defender: int) -> None:
        """A skip on the first query: the defender stays (it has been seen), only the
        challenger is set aside. Pairwise overrides this to forget both."""
        self.graph.add_segment(defender)
        self._advance(defender, None, Label.SKIP)

    @abstractmethod
    def _advance(self, defender: int, challenger: int | None, label: Label) -> None:
        """Update the defender choice after a recorded answer."""


class PairwiseComparison(ComparisonMethod):
    """Baseline: every query is two fresh segments; one pair per answer."""

    name = "pairwise"

    def defender(self) -> int | None:
        return None

    def _on_first_skip(self, defender: int) -> None:
        pass  # both segments are set aside

    def _advance(self, defender: int, challenger: int | None, label: Label) -> None:
        pass


class SequentialComparison(ComparisonMethod):
    """Defender = the most recent segment (the last challenger that was not skipped)."""

    name = "sequential"

    def __init__(self) -> None:
        super().__init__()
        self._recent: int | None = None

    def defender(self) -> int | None:
        return self._recent

    def _advance(self, defender: int, challenger: int | None, label: Label) -> None:
        self._recent = defender if challenger is None else challenger


class RootComparison(ComparisonMethod):
    """Defender = the root of the ranking tree (the most preferred segment so far).

    The tree is kept explicitly (``parent``) for inspection; the pairs come from the graph,
    where "every ancestor is preferred over all of its descendants" holds by closure. A
    challenger tied with the root joins it as a co-root and shares its relations.
    """

    name = "root"

    def __init__(self) -> None:
        super().__init__()
        self._roots: list[int] = []  # the root and segments tied with it
        self.parent: dict[int, int | None] = {}

    def defender(self) -> int | None:
        return self._roots[0] if self._roots else None

    @property
    def root(self) -> int | None:
        """Current root (most preferred segment)."""
        return self.defender()

    def _advance(self, defender: int, challenger: int | None, label: Label) -> None:
        if not self._roots:
            self._roots = [defender]
            self.parent[defender] = None
        if challenger is None:
            return
        if label == Label.LEFT:  # challenger loses: child of the root
            self.parent[challenger] = self._roots[0]
        elif label == Label.RIGHT:  # challenger wins: the new root above the old one(s)
            for r in self._roots:
                self.parent[r] = challenger
            self.parent[challenger] = None
            self._roots = [challenger]
        else:  # tie with the root
            self.parent[challenger] = None
            self._roots.append(challenger)

    def depth(self, segment_id: int) -> int:
        """Number of tree ancestors of ``segment_id``."""
        d, p = 0, self.parent[segment_id]
        while p is not None:
            d, p = d + 1, self.parent[p]
        return d


class InsertionComparison(ComparisonMethod):
    """Binary insertion into the session's ranked list (not in the paper; LiRE's list, online).

    ``ranked`` is the list, best first, as tie classes: ``ranked[k]`` holds the segments tied
    at rank ``k`` in the order they joined (the first one is the class's representative). A
    new challenger's bracket is every insertion position, ``[0, len(ranked)]``; each query
    compares it with the representative of the middle class ``ranked[(lo + hi) // 2]`` (the
    defender), and the answer halves the bracket:

    - LEFT (defender preferred): the challenger goes below, ``lo = mid + 1``;
    - RIGHT: it goes above, ``hi = mid``;
    - EQUAL: it joins the defender's class (placed beside its equal);
    - SKIP: the challenger is dropped and the next query draws a fresh one. Answers it already
      gave in this bracket stay in the graph (they are true answers; their pairs stay
      labelled), but it never enters the list.

    When ``lo == hi`` the challenger becomes its own class at rank ``lo``. While a bracket is
    open :meth:`challenger` names the segment, so the collector asks about it again instead of
    drawing. Every open-bracket segment is unrelated to the challenger in the closure, so no
    answer is redundant and none can contradict. The first query (empty list) takes two fresh
    segments; the first is the defender and the list becomes the two, ordered.

    ``max_list`` > 0 bounds the list to that many segments: after a placement beyond it the
    segment that entered the list first is evicted (it keeps its pairs in the graph and still
    gains implied ones, but is never a defender again). With the collector's
    ``carry_ranking=True`` the list (and graph) carry across sessions; ``max_list`` then keeps
    each insertion at about log2(max_list) queries.
    """

    name = "insertion"

    def __init__(self, max_list: int = 0) -> None:
        super().__init__()
        if max_list < 0:
            raise ValueError(f"max_list must be >= 0 (0: no limit), got {max_list}")
        self.max_list = max_list
        self.ranked: list[list[int]] = []
        self._entered: deque[int] = deque()  # list members, oldest first (for eviction)
        self._pinned: int | None = None  # the challenger whose bracket is open
        self._lo = self._hi = 0
        self.placed_count = 0  #: challengers placed (EQUAL included; the first defender not)
        self.dropped_count = 0  #: challengers dropped by a SKIP with their bracket open
        self.evicted_count = 0  #: segments evicted by ``max_list``

    @property
    def bracket(self) -> tuple[int, int]:
        """The open bracket ``(lo, hi)`` of insertion positions for the next query's challenger
        (the whole list for a fresh one)."""
        if self._pinned is None:
            return 0, len(self.ranked)
        return self._lo, self._hi

    def defender(self) -> int | None:
        if not self.ranked:
            return None
        lo, hi = self.bracket
        return self.ranked[(lo + hi) // 2][0]

    def challenger(self) -> int | None:
        return self._pinned

    def order(self) -> list[int]:
        """The listed segments, best first (tied segments in the order they joined)."""
        return [s for cls in self.ranked for s in cls]

    def ranking_view(self) -> RankingView:
        lo, hi = self.bracket
        return RankingView(tuple(tuple(cls) for cls in self.ranked), lo, hi)

    def record(self, defender: int, challenger: int, label: Label) -> AnswerEffect:
        effect = super().record(defender, challenger, label)
        if Label(label) == Label.SKIP and self._pinned is not None:
            self._pinned = None  # dropped with its bracket open
            self.dropped_count += 1
        return effect

    def _advance(self, defender: int, challenger: int | None, label: Label) -> None:
        if not self.ranked:  # the first query: its defender starts the list
            self.ranked = [[defender]]
            self._entered.append(defender)
        if challenger is None:
            return
        if self._pinned is None:
            self._pinned = challenger
            self._lo, self._hi = 0, len(self.ranked)
        mid = (self._lo + self._hi) // 2
        if label == Label.EQUAL:
            self.ranked[mid].append(challenger)
            self._placed(challenger)
            return
        if label == Label.LEFT:  # the defender is preferred: the challenger ranks below it
            self._lo = mid + 1
        else:
            self._hi = mid
        if self._lo == self._hi:
            self.ranked.insert(self._lo, [challenger])
            self._placed(challenger)

    def _placed(self, segment: int) -> None:
        self._pinned = None
        self.placed_count += 1
        self._entered.append(segment)
        while self.max_list and len(self._entered) > self.max_list:
            old = self._entered.popleft()
            for k, cls in enumerate(self.ranked):
                if old in cls:
                    cls.remove(old)
                    if not cls:
                        del self.ranked[k]
                    break
            self.evicted_count += 1


METHODS: dict[str, type[ComparisonMethod]] = {
    cls.name: cls
    for cls in (PairwiseComparison, SequentialComparison, RootComparison, InsertionComparison)
}


def make_method(name: str, max_list: int = 0) -> ComparisonMethod:
    """A fresh method by name: ``pairwise``, ``sequential``, ``root`` or ``insertion``.
    ``max_list`` bounds insertion's ranked list (0: no limit); the other methods take none."""
    try:
        cls = METHODS[name]
    except KeyError:
        raise ValueError(f"unknown comparison method {name!r}; choose from {sorted(METHODS)}") from None
    if cls is InsertionComparison:
        return InsertionComparison(max_list)
    if max_list:
        raise ValueError(f"max_list applies to the insertion method only, not {name!r}")
    return cls()
