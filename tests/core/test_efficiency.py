"""Efficiency: Monte Carlo of the comparison code agrees with the derived expectations."""

from __future__ import annotations

import itertools
import json
import math
import subprocess
import sys
from fractions import Fraction

import numpy as np
import pytest

from seqrank_core.comparison import make_method
from seqrank_core.efficiency import (
    best_case_pairs,
    coin_model_pairs,
    expected_pairs,
    insertion_pairs,
    paper_pairs,
    run_trial,
    simulate_efficiency,
    worst_case_pairs,
)
from seqrank_core.segments import Label


@pytest.mark.parametrize("method,n", [("pairwise", 20), ("sequential", 3), ("sequential", 30), ("root", 4), ("root", 30),
                                      ("insertion", 7), ("insertion", 40)])
def test_monte_carlo_matches_derivation(method: str, n: int) -> None:
    res = simulate_efficiency(method, n, 1500, np.random.default_rng(n))
    if method == "pairwise":
        assert res.mean_pairs == n and res.std_pairs == 0
    else:
        assert abs(res.mean_pairs - expected_pairs(method, n)) < 4.5 * res.stderr_pairs


def test_small_n_exact_values() -> None:
    # N=2, sequential: 3 segments, 2 pairs + 1 more iff the 3 are monotone (prob 1/3)
    assert expected_pairs("sequential", 2) == pytest.approx(2 + 1 / 3)
    # N=2, root: answer 1 gives 1 pair; answer 2 gives 2 w.p. 1/3 else 1
    assert expected_pairs("root", 2) == pytest.approx(1 + 2 / 3 + 2 * 1 / 3)
    assert coin_model_pairs("root", 3) == pytest.approx(1 + 1.5 + 2)
    assert expected_pairs("sequential", 2000) / 2000 == pytest.approx(2 * (np.e - 2), abs=1e-3)


def test_cli_json_last_line() -> None:
    out = subprocess.run(
        [sys.executable, "-m", "seqrank_cli.main", "efficiency", "--method", "sequential",
         "--feedback", "10", "--trials", "50", "--seed", "3", "--json"],
        capture_output=True, text=True, check=True, timeout=60,
    ).stdout.strip().splitlines()
    result = json.loads(out[-1])
    for key in ("method", "feedback", "trials", "mean_pairs", "efficiency"):
        assert key in result
    assert result["method"] == "sequential" and result["feedback"] == 10 and result["trials"] == 50
    assert result["efficiency"] == pytest.approx(result["mean_pairs"] / 10)
    again = simulate_efficiency("sequential", 10, 50, np.random.default_rng(3))
    assert result["mean_pairs"] == again.mean_pairs  # seeded: reproducible


# ------------------------------------------------------------------ insertion


@pytest.mark.parametrize("method", ["sequential", "root"])
def test_sequential_and_root_exact_expectations_equal_every_order_enumerated(method: str) -> None:
    for n in range(1, 7):
        pairs = [run_trial(method, list(p), n) for p in itertools.permutations(range(n + 1))]
        assert sum(pairs) / len(pairs) == pytest.approx(expected_pairs(method, n), rel=1e-12)


@pytest.mark.parametrize("n", range(1, 7))
def test_insertion_exact_expectation_equals_every_order_enumerated(n: int) -> None:
    """All (N+1)! orders through the comparison code: mean, max and min are the derivation's."""
    pairs = [run_trial("insertion", list(p), n) for p in itertools.permutations(range(n + 1))]
    assert Fraction(sum(pairs), len(pairs)) == insertion_pairs(n, exact=True)
    assert max(pairs) == best_case_pairs("insertion", n) and min(pairs) == worst_case_pairs("insertion", n)


def _coin_run(n: int, answers: tuple[Label, ...]) -> int:
    """Drive insertion with a fixed answer sequence (no order behind it)."""
    m, fresh = make_method("insertion"), 0
    for label in answers:
        d = m.defender()
        if d is None:
            d, fresh = fresh, fresh + 1
        c = m.challenger()
        if c is None:
            c, fresh = fresh, fresh + 1
        m.record(d, c, label)
    return m.graph.pair_count


@pytest.mark.parametrize("n", [1, 4, 9])
def test_insertion_coin_model_equals_every_answer_sequence_enumerated(n: int) -> None:
    runs = [_coin_run(n, a) for a in itertools.product((Label.LEFT, Label.RIGHT), repeat=n)]
    assert Fraction(sum(runs), len(runs)) == insertion_pairs(n, "coin", exact=True)
    assert coin_model_pairs("insertion", n) == pytest.approx(sum(runs) / len(runs))


def test_insertion_small_values_by_hand_and_the_target() -> None:
    # N=2: the list of 2 (1 pair); the challenger meets the lower one: below it w.p. 1/3
    # (3 pairs), else above it with one segment left open (2 pairs)
    assert insertion_pairs(2, exact=True) == Fraction(7, 3)
    assert (best_case_pairs("insertion", 2), worst_case_pairs("insertion", 2)) == (3, 2)
    # issue 16's target: at least 2.4 pairs per answer at N = 40, growing with N
    eff = [expected_pairs("insertion", n) / n for n in (10, 20, 40, 100, 200)]
    assert eff[2] >= 2.4 and eff == sorted(eff)
    # about log2 answers per segment: M segments after N answers, M(M-1)/2 ~ pairs
    assert 2.6 < eff[2] < 2.61


def test_paper_values_of_table1() -> None:
    for n in (1, 10, 100, 800):
        assert paper_pairs("pairwise", n) == n
        assert paper_pairs("root", n) == pytest.approx(expected_pairs("root", n))  # identical
        assert paper_pairs("sequential", n) == pytest.approx(1.392 * (n - 0.324), rel=2e-4)
    assert paper_pairs("insertion", 10) is None
    # sequential: the paper's slope 1/(e-2) = 1.392 against our exact 2(e-2) = 1.437
    assert paper_pairs("sequential", 800) / 800 == pytest.approx(1 / (math.e - 2), abs=1e-3)
    assert expected_pairs("sequential", 800) / 800 == pytest.approx(2 * (math.e - 2), abs=1e-3)
    assert paper_pairs("sequential", 2) == pytest.approx(expected_pairs("sequential", 2), abs=1e-3)


def test_cli_takes_insertion() -> None:
    out = subprocess.run(
        [sys.executable, "-m", "seqrank_cli.main", "efficiency", "--method", "insertion",
         "--feedback", "12", "--trials", "40", "--json"],
        capture_output=True, text=True, check=True, timeout=60,
    ).stdout.strip().splitlines()
    result = json.loads(out[-1])
    assert result["method"] == "insertion" and result["paper_efficiency"] is None
    assert result["expected_efficiency"] == pytest.approx(insertion_pairs(12) / 12)


def test_operator_burden_per_ten_answers() -> None:
    from seqrank_core.efficiency import simulate_burden

    rng = np.random.default_rng(4)
    for method in ("pairwise", "sequential"):  # a new defender for every query
        r = simulate_burden(method, 20, 20, rng)
        assert r.defenders == 10 and r.challengers == 10 and r.defender_changes == 9.5
        assert r.new_segments == (20 if method == "pairwise" else 10.5)
    # root: the defender of the first 10 answers changes when a challenger wins; answer i (of
    # i + 1 segments) wins with probability 1/(i + 1), so E[distinct] = 1 + sum_{i<10} 1/(i+1) = H_10
    r = simulate_burden("root", 10, 3000, rng)
    h10 = sum(1 / k for k in range(1, 11))
    assert abs(r.defenders - h10) < 4 * r.defenders_stderr and r.challengers == 10
    ins = simulate_burden("insertion", 40, 300, rng)
    assert 1 < ins.defenders < 10 and ins.challengers < 10 and ins.new_segments < 10
    assert len(ins.defenders_by_window) == 4
    trace: list[tuple[int, int]] = []
    values = np.random.default_rng(0).permutation(41)
    assert run_trial("insertion", values, 40, trace) == run_trial("insertion", values, 40)
    assert len(trace) == 40 and all(d != c for d, c in trace)
    with pytest.raises(ValueError, match="window"):
        simulate_burden("root", 5, 10, rng)
