"""Benchmark: the paper's Table 1, feedback efficiency (labelled pairs per answer) of each method.

Run: ``.venv/bin/python tests/benchmarks/bench_efficiency.py [--feedback 10 50 100 200 800]
[--trials 5000] [--seed 0] [--burden-feedback 20 100] [--burden-only]`` (also ``seqrank bench
efficiency``).

For each N and method it runs the comparison code itself (``seqrank_core.efficiency``: the same
comparison objects and ranking graph the preference collector uses) against a noiseless oracle
over ``--trials`` random total orders, and prints beside the measured mean:

- ``paper``: the paper's own Table 1 average (``../shared/PAPER.md``): sequential
  1.392 (N - 0.324), root 2 (N + 1 - H_{N+1}), pairwise N; insertion is ours, not in the paper;
- ``exact (ours)``: our derivation for a random total order (sequential 2(e-2)(N - 0.392) + o(1)
  -> 1.437 per answer, root the paper's own formula, insertion the exact recursion of
  ``seqrank_core.efficiency.insertion_pairs``), docs/seqrank.md;
- the best and worst cases.

The JSON keeps the fair-coin figures too (``coin_model_efficiency``: every answer an independent
50/50 coin), which is not what a total order gives.

The operator's burden (issue 16, item 5; ``seqrank_core.efficiency.simulate_burden``): over one
session of N answers (``--burden-feedback``, the paper's N = 20 and a long 100), how many
distinct defenders, defender changes, distinct challengers and segments the operator sees per 10
consecutive answers, and how many of those segments are new to the session. The paper's users
preferred root because its defender stays; insertion keeps the challenger and moves the defender.

Writes ``table1.json`` and ``table1.png`` (not with ``--burden-only``) and
``operator_burden.json`` into ``--results``. Printed figures, no asserts.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from seqrank_core.efficiency import simulate_burden, simulate_efficiency  # noqa: E402

METHODS = ("pairwise", "sequential", "root", "insertion")
FEEDBACK = (10, 50, 100, 200, 800)
BURDEN_FEEDBACK = (20, 100)
WINDOW = 10


def measure(feedback: list[int], trials: int, seed: int,
            methods: tuple[str, ...] = METHODS) -> list[dict[str, Any]]:
    """One row per (method, N): the Monte Carlo result and the reference values (the seed of a
    cell depends only on ``seed``, N's position and the method, not on which others run)."""
    rows = []
    for method in methods:
        for i, n in enumerate(feedback):
            t0 = time.perf_counter()
            r = simulate_efficiency(method, n, trials, np.random.default_rng([seed, i, METHODS.index(method)]))
            rows.append({**r.to_dict(), "stderr_efficiency": r.stderr_pairs / n,
                         "wall_s": time.perf_counter() - t0})
    return rows


def plot(rows: list[dict[str, Any]], path: Path) -> None:
    """Measured efficiency (points with 2-sigma bars) against the exact derivation (lines) and
    the paper's Table 1 average (dashed), log-scaled N."""
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib import pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.5), constrained_layout=True)
    for i, method in enumerate(METHODS):
        mine = [r for r in rows if r["method"] == method]
        if not mine:
            continue
        n = [r["feedback"] for r in mine]
        colour = f"C{i}"
        ax.errorbar(n, [r["efficiency"] for r in mine], yerr=[2 * r["stderr_efficiency"] for r in mine],
                    fmt="o", color=colour, capsize=3, label=f"{method}: measured (comparison code)")
        ax.plot(n, [r["expected_efficiency"] for r in mine], "-", color=colour, lw=1.5,
                label=f"{method}: exact, random total order")
        if method in ("sequential", "root"):
            ax.plot(n, [r["paper_efficiency"] for r in mine], "--", color=colour, lw=1, alpha=0.7,
                    label=f"{method}: paper's Table 1")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("answers N")
    ax.set_ylabel("labelled pairs per answer")
    ax.set_title("Table 1: feedback efficiency")
    ax.legend(fontsize=7, loc="upper left")
    fig.savefig(path, dpi=100)
    plt.close(fig)


def measure_burden(feedback: list[int], trials: int, seed: int,
                   methods: tuple[str, ...] = METHODS) -> list[dict[str, Any]]:
    """One row per (method, N) of ``simulate_burden`` over windows of 10 answers."""
    return [simulate_burden(method, n, trials, np.random.default_rng([seed, 1000 + i, METHODS.index(method)]),
                            WINDOW).to_dict()
            for method in methods for i, n in enumerate(feedback)]


def print_burden(rows: list[dict[str, Any]], trials: int) -> None:
    print(f"\noperator burden per {WINDOW} consecutive answers of one session of N answers "
          f"({trials} random total orders per cell, noiseless oracle)")
    head = (f"{'method':<11} {'N':>4} {'defenders':>15} {'changes':>8} {'challengers':>12} "
            f"{'segments':>9} {'new':>6}   defenders by window")
    print(head)
    print("-" * len(head))
    for r in rows:
        by_window = " ".join(f"{x:.2f}" for x in r["defenders_by_window"][:5])
        more = " ..." if len(r["defenders_by_window"]) > 5 else ""
        print(f"{r['method']:<11} {r['feedback']:>4} {r['defenders']:>7.3f} ± {r['defenders_stderr']:.3f} "
              f"{r['defender_changes']:>8.2f} {r['challengers']:>12.2f} {r['segments']:>9.2f} "
              f"{r['new_segments']:>6.2f}   {by_window}{more}")


def _paper(row: dict[str, Any]) -> str:
    value = row["paper_efficiency"]
    return "-" if value is None else f"{value:.4f}"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--feedback", type=int, nargs="+", default=list(FEEDBACK), metavar="N")
    parser.add_argument("--trials", type=int, default=5000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--methods", nargs="+", choices=METHODS, default=list(METHODS))
    parser.add_argument("--results", type=Path, default=Path(__file__).resolve().parent / "results")
    parser.add_argument("--burden-feedback", type=int, nargs="+", default=list(BURDEN_FEEDBACK), metavar="N",
                        help=f"session lengths of the operator-burden measurement (each >= {WINDOW})")
    parser.add_argument("--burden-trials", type=int, default=None,
                        help="random orders per burden cell (default: --trials, at most 1000)")
    parser.add_argument("--burden-only", action="store_true", help="measure the operator's burden only")
    args = parser.parse_args(argv)
    if args.trials < 2 or min(args.feedback) < 1:
        parser.error("--trials must be >= 2 and every N >= 1")
    burden_trials = args.burden_trials if args.burden_trials is not None else min(args.trials, 1000)
    if burden_trials < 2 or min(args.burden_feedback) < WINDOW:
        parser.error(f"--burden-trials must be >= 2 and every --burden-feedback N >= {WINDOW}")
    t0 = time.perf_counter()
    methods = tuple(m for m in METHODS if m in args.methods)
    args.results.mkdir(parents=True, exist_ok=True)
    burden = measure_burden(sorted(args.burden_feedback), burden_trials, args.seed, methods)
    print_burden(burden, burden_trials)
    (args.results / "operator_burden.json").write_text(json.dumps(
        {"trials": burden_trials, "seed": args.seed, "window": WINDOW, "rows": burden,
         "note": "per window of 10 consecutive answers of one session (noiseless oracle, random total "
                 "orders, no skips): distinct defenders (pairwise: the first segment of each pair), defender "
                 "changes between consecutive queries, distinct challengers, distinct segments shown, "
                 "segments new to the session"}, indent=1))
    print(f"wrote {args.results / 'operator_burden.json'}")
    if args.burden_only:
        return 0
    rows = measure(sorted(args.feedback), args.trials, args.seed, methods)
    print(f"feedback efficiency = labelled pairs / answers; {args.trials} random total orders per cell, seed {args.seed}")
    head = (f"{'method':<11} {'N':>5} {'measured':>16} {'paper':>8} {'exact (ours)':>13} "
            f"{'best':>7} {'worst':>6}")
    print(head)
    print("-" * len(head))
    for r in rows:
        print(f"{r['method']:<11} {r['feedback']:>5} {r['efficiency']:>9.4f} ± {r['stderr_efficiency']:.4f} "
              f"{_paper(r):>8} {r['expected_efficiency']:>13.4f} "
              f"{r['best_efficiency']:>7.2f} {r['worst_efficiency']:>6.2f}")
    off = [r for r in rows if abs(r["efficiency"] - r["expected_efficiency"]) > 4 * r["stderr_efficiency"] + 1e-9]
    print(f"measured vs exact: {len(rows) - len(off)} of {len(rows)} cells within 4 standard errors"
          + (f"; off: {[(r['method'], r['feedback']) for r in off]}" if off else ""))
    print(f"wall {time.perf_counter() - t0:.1f} s")
    payload = {"trials": args.trials, "seed": args.seed, "rows": rows,
               "note": "paper: the paper's Table 1 average (sequential 1.392 (N - 0.324), root 2 (N + 1 - H_{N+1})); "
                       "exact: our derivation for a random total order, docs/seqrank.md; coin_model: every "
                       "answer an independent fair coin (not a total order)"}
    (args.results / "table1.json").write_text(json.dumps(payload, indent=1))
    plot(rows, args.results / "table1.png")
    print(f"wrote {args.results / 'table1.json'} and {args.results / 'table1.png'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
