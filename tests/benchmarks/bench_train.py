"""Benchmark: RLHF (SeqRank root comparison, oracle teacher) against the true-reward DQN, over seeds.

Run: ``.venv/bin/python tests/benchmarks/bench_train.py [--seeds 0 1 2] [--steps 20000]
[--runs true root] [--parallel 2] [--extra-args "..."] [--reuse]``.

Each (run kind, seed) is one ``seqrank train`` subprocess (``nice``'d, ``--torch-threads 1``),
at most ``--parallel`` at a time. Prints per run and per kind the final greedy success rate
(``--final-eval-episodes`` episodes from fixed start states), its mean/std over seeds, wall
time, answers and labelled pairs, and the last correlation of r_hat with the true reward over
the replay, and the answers the reward model had when a greedy evaluation first reached 80 %
success (the learning issue's "answers needed to reach 80 %"). Writes ``bench_train.json`` and ``bench_train.png`` (greedy-evaluation curves, one
line per seed, mean in bold) into ``--results`` (default ``tests/benchmarks/results``); the
per-run artefacts (metrics.json, learning_curve.png, checkpoint.pt) stay in ``--work``.
A script with printed figures, not a timed assert (see STYLE.md).
"""

from __future__ import annotations

import argparse
import json
import math
import shlex
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from seqrank_cli.bench_jobs import ROOT, Job, run_jobs  # noqa: E402

RUN_ARGS = {
    "true": ["--reward", "true"],
    "root": ["--reward", "learned", "--method", "root", "--teacher", "oracle"],
    "sequential": ["--reward", "learned", "--method", "sequential", "--teacher", "oracle"],
    "pairwise": ["--reward", "learned", "--method", "pairwise", "--teacher", "oracle"],
}


def jobs_for(kinds: list[str], seeds: list[int], steps: int, work: Path, extra: list[str]) -> list[Job]:
    """One job per (kind, seed), writing into ``work/<kind>_s<seed>``."""
    return [Job((kind, seed), work / f"{kind}_s{seed}", ["--seed", str(seed), *RUN_ARGS[kind], *extra], steps)
            for kind in kinds for seed in seeds]


def run_all(kinds: list[str], seeds: list[int], steps: int, work: Path, parallel: int,
            extra: list[str], reuse: bool = False) -> dict[tuple[str, int], dict[str, Any]]:
    """Run every (kind, seed), ``parallel`` subprocesses at a time; their metrics.json by key.
    With ``reuse``, a finished run of the same length already in ``work`` is read, not rerun."""
    return run_jobs(jobs_for(kinds, seeds, steps, work, extra), parallel, reuse)  # type: ignore[return-value]


def answers_to_reach(metrics: dict[str, Any], level: float = 0.8) -> tuple[int | None, int | None]:
    """(step, answers) of the first greedy evaluation whose success rate reaches ``level``:
    the answers are those the reward model of that moment was trained on (the newest reward
    update at or before the evaluation's step; 0 for a run on the true reward). ``(None, None)``
    when no evaluation reaches it."""
    updates = metrics.get("reward_updates") or []
    for evaluation in metrics["evaluations"]:
        if evaluation["success_rate"] >= level:
            step = int(evaluation["step"])
            before = [u["answers"] for u in updates if u["step"] <= step]
            return step, int(before[-1]) if before else 0
    return None, None


def summarize(results: dict[tuple[str, int], dict[str, Any]]) -> dict[str, Any]:
    """Per kind: per-seed rows and mean/std of the final success rate and wall time."""
    table: dict[str, Any] = {}
    for kind in sorted({k for k, _ in results}):
        rows = []
        for (k, seed), m in sorted(results.items()):
            if k != kind:
                continue
            s, updates = m["summary"], m["reward_updates"]
            step_80, answers_80 = answers_to_reach(m, 0.8)
            rows.append({
                "seed": seed, "final_success_rate": s["final_success_rate"], "wall_time_s": s["wall_time_s"],
                "answers": s["answers"], "pairs": s["pairs"], "episodes": s["episodes"],
                "final_mean_true_return": s["final_mean_true_return"],
                "reward_true_correlation": updates[-1]["reward_true_correlation"] if updates else None,
                "evaluations": [(e["step"], e["success_rate"]) for e in m["evaluations"]],
                "step_to_80": step_80, "answers_to_80": answers_80,
            })
        success = np.array([r["final_success_rate"] for r in rows])
        wall = np.array([r["wall_time_s"] for r in rows])
        reached = [r["answers_to_80"] for r in rows if r["answers_to_80"] is not None]
        table[kind] = {"runs": rows, "success_mean": float(success.mean()), "success_std": float(success.std()),
                       "wall_mean_s": float(wall.mean()), "wall_std_s": float(wall.std()),
                       "reached_80": len(reached),
                       "answers_to_80_median": float(np.median(reached)) if reached else None}
    return table


def plot(table: dict[str, Any], path: Path) -> None:
    """Greedy-evaluation success vs step: one thin line per seed, the seed mean in bold."""
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib import pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4), constrained_layout=True)
    for i, (kind, t) in enumerate(table.items()):
        colour = f"C{i}"
        curves = [np.array(r["evaluations"], dtype=float) for r in t["runs"]]
        for c in curves:
            ax.plot(c[:, 0], c[:, 1], color=colour, alpha=0.35, lw=1)
        n = min(len(c) for c in curves)
        mean = np.mean([c[:n, 1] for c in curves], axis=0)
        ax.plot(curves[0][:n, 0], mean, color=colour, lw=2.5,
                label=f"{kind}: final {t['success_mean']:.2f} +- {t['success_std']:.2f} ({len(curves)} seeds)")
    ax.set_xlabel("environment step")
    ax.set_ylabel("greedy success rate")
    ax.set_ylim(-0.02, 1.02)
    ax.legend(loc="lower right")
    ax.set_title("seqrank train: true reward vs RLHF (root, oracle teacher)")
    fig.savefig(path, dpi=100)
    plt.close(fig)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--steps", type=int, default=20_000)
    parser.add_argument("--runs", nargs="+", default=["true", "root"], choices=sorted(RUN_ARGS))
    parser.add_argument("--parallel", type=int, default=2, help="concurrent runs (the box has 2 cores)")
    parser.add_argument("--extra-args", default="", help="more `seqrank train` flags, one string")
    parser.add_argument("--reuse", action="store_true",
                        help="keep a run whose --work/<kind>_s<seed>/metrics.json has the same steps")
    parser.add_argument("--work", type=Path, default=ROOT / "runs" / "bench_train")
    parser.add_argument("--results", type=Path, default=ROOT / "tests" / "benchmarks" / "results")
    args = parser.parse_args()
    if args.parallel < 1 or args.steps < 1:
        parser.error("--parallel and --steps must be >= 1")
    t0 = time.perf_counter()
    results = run_all(args.runs, args.seeds, args.steps, args.work, args.parallel, shlex.split(args.extra_args),
                      args.reuse)
    if not results:
        sys.exit("no run finished")
    table = summarize(results)
    print(f"\n{args.steps} steps, seeds {args.seeds}; total {time.perf_counter() - t0:.0f} s")
    print(f"{'run':<10} {'seed':>4} {'success':>8} {'wall s':>7} {'answers':>8} {'pairs':>6} {'corr':>6} "
          f"{'80% at step':>11} {'answers then':>12}")
    for kind, t in table.items():
        for r in t["runs"]:
            corr = r["reward_true_correlation"]
            print(f"{kind:<10} {r['seed']:>4} {r['final_success_rate']:>8.2f} {r['wall_time_s']:>7.0f} "
                  f"{r['answers']:>8} {r['pairs']:>6} {'-' if corr is None or math.isnan(corr) else f'{corr:.2f}':>6} "
                  f"{'never' if r['step_to_80'] is None else r['step_to_80']:>11} "
                  f"{'-' if r['answers_to_80'] is None else r['answers_to_80']:>12}")
        median_80 = t["answers_to_80_median"]
        print(f"{kind:<10} {'mean':>4} {t['success_mean']:>8.2f} {t['wall_mean_s']:>7.0f}   "
              f"(success std {t['success_std']:.2f}, wall std {t['wall_std_s']:.0f} s; 80 % success reached by "
              f"{t['reached_80']}/{len(t['runs'])} seeds, median answers then "
              f"{'-' if median_80 is None else f'{median_80:.0f}'})")
    args.results.mkdir(parents=True, exist_ok=True)
    payload = {"steps": args.steps, "seeds": args.seeds, "extra_args": args.extra_args, "table": table}
    (args.results / "bench_train.json").write_text(json.dumps(payload, indent=1))
    plot(table, args.results / "bench_train.png")
    print(f"wrote {args.results / 'bench_train.json'} and {args.results / 'bench_train.png'}")


if __name__ == "__main__":
    main()
