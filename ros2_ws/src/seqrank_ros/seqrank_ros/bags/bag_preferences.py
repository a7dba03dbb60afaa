"""Offline preference data from a bag: rebuild the labelled pairs from ``/preference/answers``.

Each ``Preference`` message carries the answered query's two segments, which side was the
defender, the label and the session. The pairs are rebuilt by replaying the answers, session by
session, through the core comparison code (``ComparisonMethod.record`` and its
``PreferenceGraph`` closure), exactly as the preference node's ``PreferenceCollector`` did
online; nothing of the augmentation is written twice. Answers are keyed by query id, so a query
id seen twice (a bag that also holds a replay, overlapping splits) counts once.
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass, field, replace
from pathlib import Path

from rclpy.serialization import deserialize_message
from seqrank_interfaces.msg import Preference, Query

from seqrank_core.comparison import ComparisonMethod, make_method
from seqrank_core.confirmation import confirms, resolve
from seqrank_core.preferences import AnswerRecord
from seqrank_core.reward_model import PairDataset
from seqrank_core.segments import Label, Segment
from seqrank_ros.bags.bagfile import BagError, BagReader
from seqrank_ros.conversions import segment_from_msg

__all__ = ["ANSWERS_TOPIC", "BagPreferences", "load_answers", "rebuild_pairs"]

ANSWERS_TOPIC = "/preference/answers"
#: Tried in this order when the method is not given: root and sequential differ only in which
#: defender they accept (the closure of a given answer sequence is the same); pairwise has none.
_AUTO_ORDER = ("root", "sequential", "insertion")


@dataclass
class BagPreferences:
    """The answers of a bag, their segments, and the pairs rebuilt from them."""

    answers: list[AnswerRecord]
    segments: dict[int, Segment]
    method: str = ""
    pairs: list[tuple[int, int, float]] = field(default_factory=list)
    duplicates: int = 0  #: answer messages ignored because their query id was already seen
    sessions: int = 0

    def pair_dataset(self) -> PairDataset:
        """The pairs over a table of their segments (what ``RewardModel.train`` takes)."""
        if not self.pairs:
            raise ValueError("the bag's answers yield no labelled pair (only skips?)")
        first = next(iter(self.segments.values()))
        return PairDataset.from_pairs(self.pairs, self.segments, first.length,
                                      first.observations.shape[1])


def load_answers(bag: str | Path, allow_truncated: bool = False) -> BagPreferences:
    """Decode every ``/preference/answers`` message of a bag (first occurrence of each query id)."""
    reader = BagReader(bag, allow_truncated=allow_truncated)
    if ANSWERS_TOPIC not in {t.name for t in reader.topics}:
        raise BagError(f"{bag} has no {ANSWERS_TOPIC} topic")
    records: OrderedDict[int, AnswerRecord] = OrderedDict()
    segments: dict[int, Segment] = {}
    duplicates = 0
    for m in reader.messages({ANSWERS_TOPIC}):
        msg: Preference = deserialize_message(m.data, Preference)
        if msg.query_id in records:
            duplicates += 1
            continue
        left, right = segment_from_msg(msg.left), segment_from_msg(msg.right)
        segments[left.segment_id], segments[right.segment_id] = left, right
        # Pairwise has no defender; its pairs do not depend on the order, so take the left one.
        side = Label.RIGHT if msg.defender == Query.DEFENDER_RIGHT else Label.LEFT
        defender, challenger = (left, right) if side == Label.LEFT else (right, left)
        records[msg.query_id] = AnswerRecord(
            int(msg.query_id), int(msg.session), defender.segment_id, challenger.segment_id,
            side, Label(int(msg.label)), str(msg.source))
    return BagPreferences(list(records.values()), segments, duplicates=duplicates)


def _replay(answers: list[AnswerRecord], method: str, carry_ranking: bool) -> list[tuple[int, int, float]]:
    """Pairs of the answers replayed through ``method``, a fresh ranking per session unless
    ``carry_ranking`` (mirrors ``PreferenceCollector``'s session handling). An answer followed
    by a confirming one (the same pair again, ``seqrank_core.confirmation``) enters as the two
    resolve it; a held answer whose confirmation the bag does not hold enters as it is."""
    pairs: list[tuple[int, int, float]] = []
    current: ComparisonMethod | None = None
    session = None
    held: AnswerRecord | None = None
    for i, a in enumerate(answers):
        if current is None or (a.session != session and not carry_ranking):
            if current is not None:
                pairs.extend(current.graph.pairs())
            current, session = make_method(method), a.session
        if held is not None:
            label, _ = resolve(held.relative_label(), _confirmation(held, a).relative_label())
            current.record(held.defender_id, held.challenger_id, label)
            held = None
        elif i + 1 < len(answers) and a.label != Label.SKIP and _confirmation(a, answers[i + 1]):
            held = a
        else:
            current.record(a.defender_id, a.challenger_id, a.relative_label())
    if current is not None:
        pairs.extend(current.graph.pairs())
    return pairs


def rebuild_pairs(prefs: BagPreferences, method: str = "auto", carry_ranking: bool = False) -> BagPreferences:
    """Fill ``prefs.pairs`` by replaying the answers; ``method='auto'`` picks the one whose
    defender rule the recorded queries follow (ValueError when none does)."""
    if not prefs.answers:
        raise ValueError("no answers to rebuild pairs from")
    if method == "auto":
        pairwise = all(a.defender_side == Label.LEFT for a in prefs.answers) and _all_fresh(prefs.answers)
        candidates = ("pairwise",) if pairwise else _AUTO_ORDER
    else:
        candidates = (method,)
    errors = []
    for name in candidates:
        try:
            prefs.pairs = _replay(prefs.answers, name, carry_ranking)
        except ValueError as exc:
            errors.append(f"{name}: {exc}")
            continue
        prefs.method = name
        prefs.sessions = len({a.session for a in prefs.answers})
        return prefs
    raise ValueError("the recorded answers follow no comparison method: " + "; ".join(errors))


def _confirmation(held: AnswerRecord, answer: AnswerRecord) -> AnswerRecord | None:
    """``answer`` as the confirmation of ``held`` (the same pair again), or None. A pairwise
    query names no defender, so its confirmation (sides swapped) comes back with defender and
    challenger swapped: it is turned round (the label as submitted keeps its meaning)."""
    if confirms(held, answer):
        return answer
    side = Label.LEFT if answer.defender_side == Label.RIGHT else Label.RIGHT
    turned = replace(answer, defender_id=answer.challenger_id, challenger_id=answer.defender_id,
                     defender_side=side)
    return turned if confirms(held, turned) else None


def _all_fresh(answers: list[AnswerRecord]) -> bool:
    """Whether no segment appears in two answers of one session (pairwise queries; a
    confirming answer asks its held answer's pair again and is not counted)."""
    seen: set[tuple[int, int]] = set()
    for i, a in enumerate(answers):
        if i and answers[i - 1].label != Label.SKIP and _confirmation(answers[i - 1], a):
            continue
        for sid in (a.defender_id, a.challenger_id):
            if (a.session, sid) in seen:
                return False
            seen.add((a.session, sid))
    return True
