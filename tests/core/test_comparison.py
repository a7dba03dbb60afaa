"""Comparison methods: pairwise / sequential / root / insertion over random orders."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from seqrank_core.comparison import METHODS, InsertionComparison, RankingView, RootComparison, make_method
from seqrank_core.efficiency import best_case_pairs, run_trial, worst_case_pairs
from seqrank_core.preferences import CollectorConfig, PreferenceCollector
from seqrank_core.reward_model import RewardModelConfig
from seqrank_core.segments import Label, SegmentConfig


def _run(method: str, values: list[int], labels: list[Label] | None = None):
    """Drive a method with fresh ids 0, 1, 2...; oracle answers unless ``labels`` given."""
    m = make_method(method)
    fresh = 0
    for k in range(len(labels) if labels is not None else 10**9):
        d = m.defender()
        if d is None:
            d, fresh = fresh, fresh + 1
        c = m.challenger()  # insertion pins the challenger while its bracket is open
        if c is None:
            if fresh >= len(values):
                break
            c, fresh = fresh, fresh + 1
        label = labels[k] if labels is not None else (Label.LEFT if values[d] > values[c] else Label.RIGHT)
        m.record(d, c, label)
    return m


@settings(max_examples=40, deadline=None)
@given(st.integers(1, 40), st.randoms(use_true_random=False))
def test_pairwise_yields_exactly_n(n: int, rnd) -> None:
    values = list(range(2 * n))
    rnd.shuffle(values)
    m = _run("pairwise", values)
    assert m.answer_count == n and len(m.graph) == 2 * n and m.graph.pair_count == n


@pytest.mark.parametrize("method", ["sequential", "root"])
@pytest.mark.parametrize("n", [1, 2, 5, 17])
def test_best_and_worst_cases(method: str, n: int) -> None:
    increasing = list(range(n + 1))  # every challenger wins: one chain
    assert run_trial(method, increasing, n) == best_case_pairs(method, n) == n * (n + 1) // 2
    if method == "root":
        worst = [n + 1] + list(range(n))  # the first segment is the best: every challenger loses
    else:
        worst = [(i % 2) * 100 + i for i in range(n + 1)]  # zig-zag: no run longer than 1
    assert run_trial(method, worst, n) == worst_case_pairs(method, n) == n


@settings(max_examples=60, deadline=None)
@given(st.permutations(list(range(15))))
def test_root_tree_ancestors_preferred_over_descendants(values: list[int]) -> None:
    m = _run("root", values)
    assert isinstance(m, RootComparison)
    root = m.root
    assert values[root] == max(values[i] for i in m.graph.segment_ids)
    for seg in m.graph.segment_ids:
        p = m.parent[seg]
        while p is not None:
            assert m.graph.relation(p, seg) == 1.0
            assert values[p] > values[seg]
            p = m.parent[p]
        if seg != root:
            assert m.graph.relation(root, seg) == 1.0


@settings(max_examples=60, deadline=None)
@given(st.sampled_from(["pairwise", "sequential", "root", "insertion"]), st.permutations(list(range(14))))
def test_methods_produce_consistent_closed_pairs(method: str, values: list[int]) -> None:
    m = _run(method, values)
    strict = {(a, b) for a, b, t in m.graph.pairs()}
    assert all(values[a] > values[b] for a, b in strict)
    for a, b in strict:
        for c, d in strict:
            if b == c:
                assert (a, d) in strict


def test_sequential_defender_is_most_recent_and_skip_sets_challenger_aside() -> None:
    m = make_method("sequential")
    m.record(0, 1, Label.LEFT)
    assert m.defender() == 1
    effect = m.record(1, 2, Label.SKIP)
    assert effect.pair_delta == 0 and m.defender() == 1 and 2 not in m.graph
    m.record(1, 3, Label.RIGHT)  # 3 > 1, and 0 > 1 gives nothing between 0 and 3
    assert m.defender() == 3 and m.graph.pair_count == 2
    with pytest.raises(ValueError, match="defender must be"):
        m.record(0, 4, Label.LEFT)
    with pytest.raises(ValueError, match="already ranked"):
        m.record(3, 0, Label.LEFT)


def test_root_equal_makes_a_co_root_sharing_relations() -> None:
    m = make_method("root")
    m.record(0, 1, Label.LEFT)  # 0 > 1
    effect = m.record(0, 2, Label.EQUAL)  # 2 = 0, so 2 > 1
    assert effect.pair_delta == 2 and m.defender() == 0
    assert m.graph.relation(2, 1) == 1.0 and m.graph.relation(0, 2) == 0.5
    m.record(0, 3, Label.RIGHT)  # 3 beats the root: above 0, 2 and 1
    assert m.root == 3 and m.parent[0] == 3 and m.parent[2] == 3
    assert m.graph.pair_count == 6


def test_first_query_skip_keeps_defender() -> None:
    for name in ("sequential", "root", "insertion"):
        m = make_method(name)
        m.record(0, 1, Label.SKIP)
        assert m.defender() == 0 and m.graph.pair_count == 0
    p = make_method("pairwise")
    p.record(0, 1, Label.SKIP)
    assert p.defender() is None and len(p.graph) == 0


def test_unknown_method() -> None:
    with pytest.raises(ValueError, match="unknown comparison method"):
        make_method("bubble")


# ------------------------------------------------------------------ insertion


def _oracle(values, d: int, c: int) -> Label:
    if values[d] == values[c]:
        return Label.EQUAL
    return Label.LEFT if values[d] > values[c] else Label.RIGHT


def test_only_insertion_pins_a_challenger() -> None:
    for name in METHODS:
        m = make_method(name)
        m.record(0, 1, Label.LEFT)
        assert m.challenger() is None
        d = m.defender()
        m.record(2 if d is None else d, 3, Label.RIGHT)  # insertion: 3 > 1, its bracket [0, 1) open
        assert (m.challenger() is not None) == (name == "insertion")
    with pytest.raises(ValueError, match="insertion method only"):
        make_method("root", max_list=3)
    with pytest.raises(ValueError, match="max_list"):
        make_method("insertion", max_list=-1)


@settings(max_examples=60, deadline=None)
@given(st.permutations(list(range(20))))
def test_insertion_ranks_by_binary_search_into_a_total_order(values: list[int]) -> None:
    m = make_method("insertion")
    assert isinstance(m, InsertionComparison)
    fresh, queries_of = 0, {}
    while True:
        d = m.defender()
        if d is None:
            d, fresh = fresh, fresh + 1
        c = m.challenger()
        if c is None:
            if fresh >= len(values):
                break
            c, fresh = fresh, fresh + 1
            lo, hi = 0, len(m.ranked)
        else:
            lo, hi = m.bracket
        # the defender is the middle segment of the still-open bracket
        assert m.ranked == [] or d == m.ranked[(lo + hi) // 2][0]
        queries_of[c] = queries_of.get(c, 0) + 1
        m.record(d, c, _oracle(values, d, c))
    order = m.order()
    assert m.challenger() is None and len(order) == len(values)
    assert [values[s] for s in order] == sorted(values, reverse=True)
    assert m.graph.pair_count == len(values) * (len(values) - 1) // 2  # M(M-1)/2: total order
    assert all(values[a] > values[b] for a, b, _ in m.graph.pairs())
    assert m.graph.conflict_count == 0
    # segment k (k >= 2) entered a list of k: floor or ceil of log2(k + 1) answers
    for k in range(2, len(values)):
        assert math.floor(math.log2(k + 1)) <= queries_of[k] <= math.ceil(math.log2(k + 1))
    assert queries_of[1] == 1 and 0 not in queries_of


def test_insertion_equal_places_beside_its_equal_and_counts_ties_as_pairs() -> None:
    values = [5, 3, 5, 1, 3, 9, 5]
    m = InsertionComparison()
    _run_into(m, values)
    assert [[values[s] for s in cls] for cls in m.ranked] == [[9], [5, 5, 5], [3, 3], [1]]
    assert m.graph.pair_count == 7 * 6 // 2  # ties are pairs (target 0.5), as in the graph
    ties = [(a, b) for a, b, t in m.graph.pairs() if t == 0.5]
    assert len(ties) == 3 + 1 and all(values[a] == values[b] for a, b in ties)


def test_insertion_skip_drops_the_challenger_and_keeps_its_answers() -> None:
    m = make_method("insertion")
    m.record(0, 1, Label.LEFT)  # list [0, 1], best first
    assert m.challenger() is None and m.defender() == 1  # a fresh challenger: mid of [0, 2)
    m.record(1, 2, Label.RIGHT)  # 2 > 1: its bracket is now [0, 1)
    assert m.challenger() == 2 and m.defender() == 0
    with pytest.raises(ValueError, match="challenger must be segment 2"):
        m.record(0, 3, Label.LEFT)
    effect = m.record(0, 2, Label.SKIP)
    assert effect.pair_delta == 0 and m.challenger() is None and m.dropped_count == 1
    assert m.order() == [0, 1] and m.graph.relation(2, 1) == 1.0  # its answer stays labelled
    with pytest.raises(ValueError, match="already ranked"):
        m.record(1, 2, Label.LEFT)  # a dropped challenger is not asked again
    m.record(1, 3, Label.LEFT)  # 1 > 3: placed at the bottom in one answer
    assert m.order() == [0, 1, 3] and m.graph.pair_count == 5  # 0>1, 2>1, 0>3, 1>3, 2>3
    assert m.skip_count == 1 and m.answer_count == 4


def test_insertion_max_list_evicts_the_oldest_and_keeps_its_pairs() -> None:
    m = InsertionComparison(max_list=3)
    values = list(range(10))  # every challenger is the best so far
    _run_into(m, values)
    assert m.order() == [9, 8, 7] and m.evicted_count == 7 and len(m.graph) == 10
    assert m.graph.pair_count == 45  # evicted segments keep, and gain, implied pairs


def _run_into(m: InsertionComparison, values) -> None:
    fresh = 0
    while True:
        d = m.defender()
        if d is None:
            d, fresh = fresh, fresh + 1
        c = m.challenger()
        if c is None:
            if fresh >= len(values):
                return
            c, fresh = fresh, fresh + 1
        m.record(d, c, _oracle(values, d, c))


def _collector(method: str, n: int = 50, **kw) -> PreferenceCollector:
    cfg = CollectorConfig(method=method, answers_per_update=n, segment=SegmentConfig(length=4),
                          reward=RewardModelConfig(hidden=8, max_epochs=2), train_reward_model=False, **kw)
    c = PreferenceCollector(4, 8, cfg, np.random.default_rng(0))
    rng = np.random.default_rng(1)
    for ep in range(30):
        obs = rng.normal(size=(12, 4)).astype(np.float32)
        c.add_episode(ep, obs, rng.integers(8, size=12), obs.sum(1).astype(np.float32))
    return c


def _true_return(seg) -> float:
    return float(np.sum(seg.true_rewards))


def test_collector_asks_about_the_same_challenger_until_it_is_placed() -> None:
    c = _collector("insertion")
    method = c.method
    assert isinstance(method, InsertionComparison)
    for _ in range(40):
        pinned, expected = method.challenger(), method.defender()
        q = c.get_query()
        defender, challenger = (q.left, q.right) if q.defender_side == Label.LEFT else (q.right, q.left)
        assert expected is None or defender.segment_id == expected  # None: two fresh segments
        if pinned is not None:
            assert challenger.segment_id == pinned  # the hook: no new draw while the bracket is open
        else:
            assert challenger.segment_id not in method.graph  # a fresh draw
        better = _true_return(q.left) >= _true_return(q.right)
        assert c.submit(q.query_id, Label.LEFT if better else Label.RIGHT).accepted
    order = method.order()
    returns = [_true_return(c.segment(s)) for s in order]
    assert returns == sorted(returns, reverse=True)
    placed = len(order)
    open_bracket = 0 if method.challenger() is None else 1
    lo, hi = method.bracket
    assert c.pair_count == placed * (placed - 1) // 2 + open_bracket * (placed - (hi - lo))
    assert c.status().method == "insertion" and c.status().conflict_count == 0


def test_collector_config_takes_insertion_and_its_list_limit() -> None:
    CollectorConfig(method="insertion", insertion_max_list=8)
    with pytest.raises(ValueError, match="insertion_max_list"):
        CollectorConfig(method="root", insertion_max_list=8)
    with pytest.raises(ValueError, match="insertion_max_list"):
        CollectorConfig(method="insertion", insertion_max_list=-1)


def test_carried_list_is_bounded_across_sessions() -> None:
    c = _collector("insertion", n=6, carry_ranking=True, insertion_max_list=5)
    for _ in range(30):
        q = c.get_query()
        better = _true_return(q.left) >= _true_return(q.right)
        assert c.submit(q.query_id, Label.LEFT if better else Label.RIGHT).accepted
        assert len(c.method.order()) <= 5
    assert c.status().session_index == 5 and c.method.evicted_count > 0
    fresh = _collector("insertion", n=6)  # default: a new list per session
    for _ in range(7):
        q = fresh.get_query()
        assert fresh.submit(q.query_id, Label.LEFT).accepted
    assert fresh.status().session_index == 1 and len(fresh.method.graph) == 2


def test_only_insertion_shows_a_ranking_view_with_the_open_bracket() -> None:
    for name in ("pairwise", "sequential", "root"):
        m = make_method(name)
        m.record(0, 1, Label.LEFT)
        assert m.ranking_view() is None
    m = make_method("insertion")
    view = m.ranking_view()
    assert view == RankingView((), 0, 0) and view.defender_rank is None  # the first query
    m.record(0, 1, Label.LEFT)  # list [0, 1]
    m.record(1, 2, Label.EQUAL)  # 2 joins 1's class
    view = m.ranking_view()  # a fresh challenger: every position is open
    assert view == RankingView(((0,), (1, 2)), 0, 2) and view.classes[view.defender_rank][0] == m.defender()
    m.record(m.defender(), 3, Label.LEFT)  # 3 ranks below 1: bracket [2, 2) closes, placed last
    m.record(m.defender(), 4, Label.RIGHT)  # 4 above class 1 of [0], [1, 2], [3]: bracket (0, 1)
    view = m.ranking_view()
    assert view.classes == ((0,), (1, 2), (3,)) and (view.lo, view.hi) == m.bracket == (0, 1)
    assert view.classes[view.defender_rank][0] == m.defender() == 0
    with pytest.raises(ValueError, match="bracket"):
        RankingView(((0,),), 1, 2)
