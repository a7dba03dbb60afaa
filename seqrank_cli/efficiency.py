"""`seqrank efficiency`: Monte Carlo feedback efficiency of a comparison method.

Runs the comparison code itself (``seqrank_core.comparison`` + the ranking graph) against a
noiseless oracle over random total orders and prints mean pairs after N answers and
efficiency = pairs / N, next to the best/worst cases and the derived expectation.
"""

from __future__ import annotations

import argparse
import json

HELP = "Monte Carlo feedback efficiency (pairs per answer) of pairwise / sequential / root / insertion"
DESCRIPTION = (
    "Simulate N answers of a noiseless oracle over random total orders (segment values a "
    "random permutation) with the real comparison code, and report mean labelled pairs and "
    "efficiency = pairs / N beside the paper's Table 1 average (pairwise, sequential, root) and our "
    "own derivations (best case, worst case, exact expectation; docs/seqrank.md). With --json the "
    "last line is a JSON object."
)

#: Where the reference values come from (printed, and put in the JSON).
REFERENCE_NOTE = (
    "paper: the average of the paper's Table 1 (sequential 1.392 (N - 0.324), root "
    "2 (N + 1 - H_{N+1}); insertion is ours, not in the paper); exact, best, worst and fair-coin "
    "values are our derivations (docs/seqrank.md)"
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Flags of ``seqrank efficiency``."""
    parser.add_argument("--method", choices=["pairwise", "sequential", "root", "insertion"], default="root",
                        help="comparison method (default: root)")
    parser.add_argument("--feedback", type=int, default=100, metavar="N",
                        help="answers per trial (default: 100)")
    parser.add_argument("--trials", type=int, default=1000, metavar="T",
                        help="random orders to average over (default: 1000)")
    parser.add_argument("--seed", type=int, default=0, metavar="S", help="RNG seed (default: 0)")
    parser.add_argument("--json", action="store_true",
                        help="print the result as one JSON object on the last line")


def run(args: argparse.Namespace) -> int:
    """Run the simulation and print the result."""
    import numpy as np

    from seqrank_core.efficiency import simulate_efficiency

    if args.feedback < 1 or args.trials < 1:
        print(f"error: --feedback ({args.feedback}) and --trials ({args.trials}) must be >= 1")
        return 2
    result = simulate_efficiency(args.method, args.feedback, args.trials, np.random.default_rng(args.seed))
    r = result.to_dict()
    print(f"method      {result.method}   N = {result.feedback}   trials = {result.trials}   seed = {args.seed}")
    print(f"mean pairs  {result.mean_pairs:.3f}  (std {result.std_pairs:.3f}, "
          f"range {result.min_pairs}..{result.max_pairs})")
    print(f"efficiency  {result.efficiency:.4f} +- {result.stderr_pairs / result.feedback:.4f} (pairs / N)")
    print(f"reference   best {result.best_efficiency:.4f}   worst {result.worst_efficiency:.4f}")
    paper = "not in the paper" if result.paper_efficiency is None else f"{result.paper_efficiency:.4f}"
    print(f"paper       Table 1 average pairs / N = {paper}")
    print(f"derived     E[pairs]/N = {result.expected_efficiency:.4f} over random total orders; "
          f"{result.coin_model_efficiency:.4f} if answers were independent fair coins")
    print(f"note        {REFERENCE_NOTE}")
    if args.json:
        r["seed"] = args.seed
        r["reference_efficiency"] = result.expected_efficiency
        r["reference_note"] = REFERENCE_NOTE
        print(json.dumps(r, sort_keys=True))
    return 0
