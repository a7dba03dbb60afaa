"""Confirming re-asks: an answer held back until the same pair, asked again, agrees with it.

No comparison method ever asks about two segments the closure already relates (every challenger
is fresh; insertion's is compared only inside its open bracket), so a wrong answer is silent: it
enters the ranking and its implied pairs inherit the error (docs/seqrank.md, "Noise"). With
``CollectorConfig.confirm_fraction`` > 0 the collector holds a share of the answers: the held
answer does not enter the ranking yet, and the next query asks the same pair again with the
sides swapped (the *confirming query*). Then (:func:`resolve`):

- the same answer (relative to defender and challenger): the held answer enters, once;
- SKIP: the operator declines to confirm; the pair is dropped (entered as a SKIP);
- any other answer contradicts the held one, a two-answer cycle: it is counted as a conflict
  (``Status.conflict_count``) and the pair is dropped as well.

Why drop a disagreement rather than record a tie: one of the two answers is wrong and nothing
says which. A tie would be a third claim, and a strong one: tied segments share every relation
(``ranking.py``), so under root the challenger would become a co-root and gain a strict pair
with every descendant of the root, and under insertion it would take the defender's place in
the list. Under B-Pref's mistake teacher, the case this option is for, the truth is strict, so
the tie target 0.5 would be wrong every time. Dropping costs the two answers and nothing else,
as a SKIP does.

Both answers are in the answer log, so nothing new is stored: a confirmation is recognised in
the log as the record right after a held one with the same session, defender and challenger
(no method asks one pair twice in a row otherwise), and a held answer still waiting for its
confirmation is named by ``held_query_id`` in the collector's session state, written in the
same transaction as the answer.
"""

from __future__ import annotations

from typing import Protocol

from seqrank_core.segments import Label

__all__ = ["CONFIRMED", "DECLINED", "DISAGREED", "confirms", "resolve"]

CONFIRMED = "confirmed"  #: the confirmation repeated the held answer: it enters
DECLINED = "declined"  #: the confirmation was SKIP: the pair is dropped
DISAGREED = "disagreed"  #: the confirmation contradicted the held answer: a conflict, dropped


class _Answer(Protocol):
    session: int
    defender_id: int
    challenger_id: int


def confirms(held: _Answer, answer: _Answer) -> bool:
    """Whether ``answer`` asks the pair of ``held`` again (same session, defender, challenger)."""
    return (answer.session, answer.defender_id, answer.challenger_id) == (
        held.session, held.defender_id, held.challenger_id)


def resolve(held: Label, confirmation: Label) -> tuple[Label, str]:
    """(label that enters the ranking, outcome) for a held answer and its confirmation, both
    relative to (defender, challenger)."""
    held, confirmation = Label(held), Label(confirmation)
    if held == Label.SKIP:
        raise ValueError("a SKIP is never held for confirmation")
    if confirmation == held:
        return held, CONFIRMED
    if confirmation == Label.SKIP:
        return Label.SKIP, DECLINED
    return Label.SKIP, DISAGREED
