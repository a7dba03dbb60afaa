"""Confirming re-asks (CollectorConfig.confirm_fraction): held answers, conflicts, replay."""

from __future__ import annotations

import json
from collections import Counter

import numpy as np
import pytest

from seqrank_core.comparison import make_method
from seqrank_core.confirmation import CONFIRMED, DECLINED, DISAGREED, resolve
from seqrank_core.preferences import CollectorConfig, PreferenceCollector, Query
from seqrank_core.reward_model import RewardModelConfig
from seqrank_core.segments import Label, SegmentConfig
from seqrank_core.teachers import make_teacher

OBS_DIM = 4
METHODS = ("pairwise", "sequential", "root", "insertion")


def _collector(method: str = "root", n: int = 100, seed: int = 0, **kw) -> PreferenceCollector:
    cfg = CollectorConfig(method=method, answers_per_update=n, segment=SegmentConfig(length=4),
                          reward=RewardModelConfig(hidden=8, max_epochs=2), train_reward_model=False, **kw)
    c = PreferenceCollector(OBS_DIM, 8, cfg, np.random.default_rng(seed))
    rng = np.random.default_rng(100 + seed)
    for ep in range(30):
        obs = rng.normal(size=(12, OBS_DIM)).astype(np.float32)
        c.add_episode(ep, obs, rng.integers(8, size=12), obs.sum(1).astype(np.float32))
    return c


def _better(q: Query) -> Label:
    """The oracle's answer as submitted (left/right)."""
    return Label.LEFT if q.left.true_return() >= q.right.true_return() else Label.RIGHT


def _swap(label: Label) -> Label:
    return {Label.LEFT: Label.RIGHT, Label.RIGHT: Label.LEFT}.get(Label(label), Label(label))


def _defender(q: Query) -> int:
    return (q.left if q.defender_side == Label.LEFT else q.right).segment_id


def test_resolve_rules() -> None:
    assert resolve(Label.LEFT, Label.LEFT) == (Label.LEFT, CONFIRMED)
    assert resolve(Label.EQUAL, Label.EQUAL) == (Label.EQUAL, CONFIRMED)
    assert resolve(Label.RIGHT, Label.SKIP) == (Label.SKIP, DECLINED)
    assert resolve(Label.LEFT, Label.RIGHT) == (Label.SKIP, DISAGREED)
    assert resolve(Label.EQUAL, Label.LEFT) == (Label.SKIP, DISAGREED)
    with pytest.raises(ValueError, match="never held"):
        resolve(Label.SKIP, Label.SKIP)


@pytest.mark.parametrize("bad", [-0.1, 1.5, float("nan")])
def test_config_refuses_a_fraction_outside_0_1(bad: float) -> None:
    with pytest.raises(ValueError, match="confirm_fraction"):
        CollectorConfig(confirm_fraction=bad)


@pytest.mark.parametrize("method", METHODS)
def test_every_answer_waits_for_the_same_pair_asked_again_sides_swapped(method: str) -> None:
    c = _collector(method, confirm_fraction=1.0)
    shadow = make_method(method)  # the confirmed answers alone, fed straight to the method
    for _ in range(12):
        q = c.get_query()
        assert q.confirms == 0
        pairs = c.pair_count
        res = c.submit(q.query_id, _better(q))
        assert res.accepted and "held" in res.message
        assert c.pair_count == pairs and c.status().held_query_id == q.query_id  # not in the ranking yet
        again = c.get_query()
        assert again.confirms == q.query_id and again.query_id == q.query_id + 1
        assert (again.left.segment_id, again.right.segment_id) == (q.right.segment_id, q.left.segment_id)
        assert _defender(again) == _defender(q) and again.ranking == q.ranking
        res = c.submit(again.query_id, _better(again))
        assert res.accepted and "confirmed" in res.message, res.message
        record = c.answers[-2]
        shadow.record(record.defender_id, record.challenger_id, record.relative_label())
        assert sorted(c.labelled_pairs()) == sorted(shadow.graph.pairs())
    s = c.status()
    assert (s.feedback_count, s.confirm_count, s.confirmed_count, s.conflict_count, s.held_query_id) == (24, 12, 12, 0, 0)


@pytest.mark.parametrize("method", METHODS)
def test_confirming_asks_the_same_fresh_queries_as_without(method: str) -> None:
    """A confirming query draws nothing, and a confirmed answer leaves the method as the plain
    answer does: with a teacher who repeats itself, the other queries are those of a run without."""
    plain, confirming = _collector(method), _collector(method, confirm_fraction=1.0)
    for _ in range(15):
        q, r = plain.get_query(), confirming.get_query()
        assert (q.left.segment_id, q.right.segment_id, q.defender_side) == (
            r.left.segment_id, r.right.segment_id, r.defender_side)
        assert plain.submit(q.query_id, _better(q)).accepted
        assert confirming.submit(r.query_id, _better(r)).accepted
        again = confirming.get_query()
        assert again.confirms == r.query_id and confirming.submit(again.query_id, _better(again)).accepted
        assert confirming.labelled_pairs() == plain.labelled_pairs()
    assert confirming.rng.bit_generator.state == plain.rng.bit_generator.state


@pytest.mark.parametrize("method", METHODS)
def test_a_contradicting_confirmation_is_a_conflict_and_drops_the_pair(method: str) -> None:
    c = _collector(method, confirm_fraction=1.0)
    outcomes = []
    for first, second, outcome in [(Label.LEFT, Label.LEFT, "contradicted"),  # sides swapped: disagrees
                                   (Label.RIGHT, Label.SKIP, "not confirmed"),
                                   (Label.EQUAL, Label.LEFT, "contradicted"),
                                   (Label.EQUAL, Label.EQUAL, "confirmed")]:
        q = c.get_query()
        challenger = (q.right if q.defender_side == Label.LEFT else q.left).segment_id
        before = c.pair_count
        assert c.submit(q.query_id, first).accepted
        again = c.get_query()
        res = c.submit(again.query_id, second)
        assert outcome in res.message, res.message
        outcomes.append(c.pair_count - before)
        if outcome != "confirmed":  # dropped: no pair, and the challenger is set aside
            assert c.pair_count == before and challenger not in c.method.graph.segment_ids[2:]
            assert c.get_query().confirms == 0 and challenger not in (
                c.pending_query.left.segment_id, c.pending_query.right.segment_id)
    s = c.status()
    assert (s.conflict_count, s.confirm_count, s.confirmed_count, s.skip_count, s.equal_count) == (2, 4, 1, 1, 3)
    assert outcomes[-1] > 0 and c.method.graph.conflict_count == 0  # the closure never saw the conflicts


def test_a_noisy_teacher_is_caught_and_an_oracle_never() -> None:
    rng = np.random.default_rng(3)
    for name, eps in (("oracle", None), ("mistake", 0.3)):
        c = _collector("root", confirm_fraction=1.0)
        teacher = make_teacher(name) if eps is None else make_teacher(name, teacher_eps_mistake=eps)
        for _ in range(80):
            assert c.answer_with(teacher, rng).accepted
        s = c.status()
        if eps is None:
            assert s.conflict_count == 0 and s.confirmed_count == s.confirm_count == 40
        else:  # each confirmation disagrees with probability 2 eps (1 - eps) = 0.42
            assert 8 <= s.conflict_count <= 28 and s.confirmed_count == 40 - s.conflict_count


def test_sessions_and_the_budget_never_end_with_an_answer_held() -> None:
    c = _collector("root", n=5, confirm_fraction=1.0, feedback_budget=13)
    while (q := c.get_query()) is not None:
        assert c.submit(q.query_id, _better(q)).accepted
    s = c.status()
    assert s.feedback_count == 13 and s.held_query_id == 0
    assert Counter(a.session for a in c.answers) == {0: 5, 1: 5, 2: 3}
    # per session: held, confirmation, held, confirmation, then one answer straight in (no room);
    # the budget leaves the last one of session 2 no room either
    assert s.confirm_count == 2 + 2 + 1
    assert "budget of 13 answers" in c.query_unavailable_reason()


def test_a_fraction_holds_some_answers_and_the_log_replays_under_any_fraction() -> None:
    c = _collector("insertion", n=20, confirm_fraction=0.5)
    teacher, rng = make_teacher("mistake", teacher_eps_mistake=0.2), np.random.default_rng(1)
    for _ in range(61):
        assert c.answer_with(teacher, rng).accepted
    s = c.status()
    assert 5 <= s.confirm_count <= 25 and s.feedback_count == 61
    state = json.loads(json.dumps(c.state_dict()))
    for fraction in (0.5, 0.0, 1.0):  # which answers were held is read from the log, not the config
        state["config"]["confirm_fraction"] = fraction
        back = PreferenceCollector.from_state_dict(state, np.random.default_rng(0))
        assert back.labelled_pairs() == c.labelled_pairs()
        b = back.status()
        for name in ("conflict_count", "confirm_count", "confirmed_count", "held_query_id", "session_index"):
            assert getattr(b, name) == getattr(s, name), name
        assert (back.method.defender(), back.method.challenger()) == (c.method.defender(), c.method.challenger())
