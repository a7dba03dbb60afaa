"""Benchmark: the paper's Table 1, feedback efficiency (labelled pairs per answer) of each method.

Run: ``.venv/bin/python tests/benchmarks/bench_efficiency.py [--feedback 10 50 100 200 800]
[--trials 5000] [--seed 0]`` (also ``seqrank bench efficiency``).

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

Writes ``table1.json`` and ``table1.png`` into ``--results``. Printed figures, no asserts.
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

from seqrank_core.efficiency import simulate_efficiency  # noqa: E402

METHODS = ("pairwise", "sequential", "root", "insertion")
FEEDBACK = (10, 50, 100, 200, 800)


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
    args = parser.parse_args(argv)
    if args.trials < 2 or min(args.feedback) < 1:
        parser.error("--trials must be >= 2 and every N >= 1")
    t0 = time.perf_counter()
    methods = tuple(m for m in METHODS if m in args.methods)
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
    args.results.mkdir(parents=True, exist_ok=True)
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
