"""Benchmark: the paper's Table 4 in sim-to-real: pre-train on `nominal`, fine-tune on `real`.

Run: ``.venv/bin/python tests/benchmarks/bench_table4.py [--seeds 0 1 2 3 4] [--parallel 2]
[--reuse]`` (also ``seqrank bench table4``). The grid, per seed:

1. **Pre-training**, 20,000 steps on the ``nominal`` profile, shared by every method of that
   seed (documented in docs/training.md): RLHF with root comparison and an oracle teacher
   (``bench_train.py``'s ``root`` run) and, for the upper bound, the DQN on the true reward
   (its ``true`` run). Both live in ``--pretrain`` (default ``runs/bench_train``), so the runs
   of ``bench_train.py`` are reused.
2. **Zero-shot**: each pre-trained policy evaluated greedily on ``real`` before fine-tuning
   (the sim-to-real gap).
3. **Fine-tuning**, 3,000 steps on the ``real`` profile with 800 answers from a scripted
   teacher, the reward model re-initialised, the replay fresh (``--init``, no ``--init-replay``):
   for pairwise, sequential, root and insertion (ours), with the ``oracle`` teacher and with B-Pref's
   ``mistake`` teacher (10 % of answers flipped). Feedback comes in sessions of 40 answers every
   100 steps from step 200 (so the 800 answers are spent by step 2,100), exploration restarts at
   epsilon 0.3. The upper bound fine-tunes the true-reward DQN on the true reward.

Columns as the paper's Table 4 reports them, mean and std over seeds: greedy success rate (50
fixed start states), true return and episode length of those episodes, and reward accuracy
(``seqrank_core.training.reward_accuracy``: agreement of the reward model with the true return
over 2,000 random window pairs of the fine-tuning run's replay). Writes ``table4.json`` and
``table4.png`` into ``--results``; prints the table and the wall time the grid took.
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
from bench_train import jobs_for  # noqa: E402

METHODS = ("pairwise", "sequential", "root", "insertion")
TEACHERS = ("oracle", "mistake")
FINETUNE_ARGS = [
    "--profile", "real", "--feedback-budget", "800", "--feedback-start", "200", "--feedback-interval", "100",
    "--answers-per-session", "40", "--dqn-start-epsilon", "0.3", "--dqn-learning-starts", "200",
    "--eval-interval", "1000", "--checkpoint-interval", "0", "--envs", "1",
]
METRICS = ("final_success_rate", "final_mean_true_return", "final_mean_length", "reward_accuracy")


def finetune_jobs(seeds: list[int], methods: list[str], teachers: list[str], steps: int, pretrain: Path,
                  work: Path, extra: list[str]) -> list[Job]:
    """Fine-tuning runs: (teacher, method, seed) from the root pre-training, and ("true", seed)
    from the true-reward pre-training."""
    jobs = []
    for teacher in teachers:
        for method in methods:
            for seed in seeds:
                init = pretrain / f"root_s{seed}" / "checkpoint.pt"
                jobs.append(Job((teacher, method, seed), work / f"{teacher}_{method}_s{seed}",
                                ["--seed", str(seed), "--init", str(init), "--reward", "learned", "--method", method,
                                 "--teacher", teacher, *FINETUNE_ARGS, *extra], steps))
    for seed in seeds:
        init = pretrain / f"true_s{seed}" / "checkpoint.pt"
        jobs.append(Job(("true", "true", seed), work / f"true_s{seed}",
                        ["--seed", str(seed), "--init", str(init), "--reward", "true", *FINETUNE_ARGS, *extra], steps))
    return jobs


def collect_finished(jobs: list[Job]) -> dict[tuple[Any, ...], dict[str, Any]]:
    """The metrics of the jobs that have finished (same steps and envs), without running any."""
    done = {}
    for job in jobs:
        if (m := job.finished()) is not None:
            done[job.key] = m
    missing = len(jobs) - len(done)
    print(f"collected {len(done)} finished runs" + (f"; {missing} not finished, left out" if missing else ""))
    return done


def zero_shot(checkpoint: Path, seed: int, episodes: int) -> dict[str, float]:
    """Greedy evaluation of a pre-trained policy on ``real``, from the fixed start states that
    the fine-tuning run of the same seed is evaluated on."""
    import torch

    from seqrank_core.dqn import DQNAgent, DQNConfig, read_dqn_state
    from seqrank_core.training import eval_base_seed, evaluate
    from sim import make_env

    torch.set_num_threads(1)
    state = read_dqn_state(checkpoint)
    config = DQNConfig(hidden_sizes=tuple(state["config"]["hidden_sizes"]))
    env = make_env(profile="real", seed=seed + 1)
    agent = DQNAgent(int(env.observation_space.shape[0]), int(env.action_space.n), config)
    agent.load_state_dict(state, load_replay=False, load_optimizer=False)
    try:
        return evaluate(agent, env, episodes, eval_base_seed(seed))
    finally:
        env.close()


def _stats(values: list[float]) -> dict[str, float | None]:
    v = np.array([x for x in values if x is not None and math.isfinite(x)], dtype=float)
    if not len(v):
        return {"mean": None, "std": None, "n": 0}
    return {"mean": float(v.mean()), "std": float(v.std()), "n": int(len(v))}


def summarize(results: dict[tuple[Any, ...], dict[str, Any]], zero: dict[str, dict[int, dict[str, float]]]
              ) -> list[dict[str, Any]]:
    """Table rows: zero-shot rows, then (teacher, method) rows, then the upper bound."""
    rows: list[dict[str, Any]] = []
    for kind, label in (("root", "pre-trained RLHF (root), no fine-tuning"),
                        ("true", "pre-trained true-reward DQN, no fine-tuning")):
        if zero.get(kind):
            evals = list(zero[kind].values())
            rows.append({"row": label, "teacher": "-", "method": f"zero-shot {kind}", "seeds": sorted(zero[kind]),
                         "final_success_rate": _stats([e["success_rate"] for e in evals]),
                         "final_mean_true_return": _stats([e["mean_true_return"] for e in evals]),
                         "final_mean_length": _stats([e["mean_length"] for e in evals]),
                         "reward_accuracy": _stats([]), "pairs": _stats([]), "answers": _stats([]),
                         "wall_time_s": _stats([])})
    groups: dict[tuple[str, str], list[dict[str, Any]]] = {}
    for (teacher, method, _seed), m in sorted(results.items(), key=lambda kv: str(kv[0])):
        groups.setdefault((teacher, method), []).append(m)
    order = [(t, m) for t in TEACHERS for m in METHODS] + [("true", "true")]
    for key in order + sorted(set(groups) - set(order)):
        if key not in groups:
            continue
        runs = groups[key]
        teacher, method = key
        label = "true-reward DQN fine-tuned (upper bound)" if teacher == "true" else f"{method}, {teacher} teacher"
        summaries = [r["summary"] for r in runs]
        row = {"row": label, "teacher": teacher, "method": method,
               "seeds": sorted(r["config"]["seed"] for r in runs)}
        for name in (*METRICS, "pairs", "answers", "wall_time_s"):
            row[name] = _stats([s.get(name) for s in summaries])
        if teacher == "true":  # no feedback: no pairs to report
            row["pairs"] = row["answers"] = _stats([])
        rows.append(row)
    return rows


def _fmt(stat: dict[str, float | None], digits: int = 2) -> str:
    if stat["mean"] is None:
        return "-"
    return f"{stat['mean']:.{digits}f} ± {stat['std']:.{digits}f}"


def print_table(rows: list[dict[str, Any]]) -> None:
    head = f"{'row':<46} {'success':>12} {'true return':>14} {'ep. length':>13} {'reward acc.':>12} {'pairs':>10}"
    print(head)
    print("-" * len(head))
    for r in rows:
        print(f"{r['row']:<46} {_fmt(r['final_success_rate']):>12} {_fmt(r['final_mean_true_return']):>14} "
              f"{_fmt(r['final_mean_length'], 1):>13} {_fmt(r['reward_accuracy']):>12} {_fmt(r['pairs'], 0):>10}")


def plot(rows: list[dict[str, Any]], path: Path) -> None:
    """Success rate and reward accuracy per method, one bar group per teacher; the zero-shot
    and upper-bound rows as horizontal lines."""
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib import pyplot as plt

    fig, (ax_s, ax_a) = plt.subplots(1, 2, figsize=(11, 4), constrained_layout=True)
    width = 0.38
    for t_i, teacher in enumerate(TEACHERS):
        for ax, metric in ((ax_s, "final_success_rate"), (ax_a, "reward_accuracy")):
            xs, means, stds = [], [], []
            for m_i, method in enumerate(METHODS):
                row = next((r for r in rows if r["teacher"] == teacher and r["method"] == method), None)
                if row is None or row[metric]["mean"] is None:
                    continue
                xs.append(m_i + (t_i - 0.5) * width)
                means.append(row[metric]["mean"])
                stds.append(row[metric]["std"])
            ax.bar(xs, means, width, yerr=stds, capsize=3, color=f"C{t_i}", label=f"{teacher} teacher")
    for row, style in ((next((r for r in rows if r["teacher"] == "true"), None), "k--"),
                       (next((r for r in rows if r["method"] == "zero-shot root"), None), "r:")):
        if row is not None and row["final_success_rate"]["mean"] is not None:
            ax_s.axhline(row["final_success_rate"]["mean"], color=style[0], ls=style[1:], label=row["row"])
    for ax, title in ((ax_s, "greedy success on `real` after fine-tuning"),
                      (ax_a, "reward accuracy (random replay pairs)")):
        ax.set_xticks(range(len(METHODS)), METHODS)
        ax.set_ylim(0, 1.35)  # headroom for the legend above the bars and the upper bound
        ax.set_yticks([0, 0.2, 0.4, 0.6, 0.8, 1.0])
        ax.set_title(title)
        ax.legend(loc="upper left", ncol=2, fontsize=7)
    fig.savefig(path, dpi=100)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    parser.add_argument("--methods", nargs="+", default=list(METHODS), choices=METHODS)
    parser.add_argument("--teachers", nargs="+", default=list(TEACHERS))
    parser.add_argument("--pretrain-steps", type=int, default=20_000)
    parser.add_argument("--finetune-steps", type=int, default=3_000)
    parser.add_argument("--zero-shot-episodes", type=int, default=50)
    parser.add_argument("--parallel", type=int, default=2, help="concurrent runs (the box has 2 cores)")
    parser.add_argument("--reuse", action="store_true", help="keep finished runs of the same length")
    parser.add_argument("--collect-only", action="store_true",
                        help="run nothing: build the table from the finished runs in --pretrain and --work")
    parser.add_argument("--extra-args", default="", help="more `seqrank train` flags for every run, one string")
    parser.add_argument("--pretrain", type=Path, default=ROOT / "runs" / "bench_train")
    parser.add_argument("--work", type=Path, default=ROOT / "runs" / "bench_table4")
    parser.add_argument("--results", type=Path, default=ROOT / "tests" / "benchmarks" / "results")
    args = parser.parse_args(argv)
    if args.parallel < 1 or args.pretrain_steps < 1 or args.finetune_steps < 1:
        parser.error("--parallel and the step counts must be >= 1")
    extra = shlex.split(args.extra_args)
    t0 = time.perf_counter()
    run = (lambda jobs: collect_finished(jobs)) if args.collect_only else (
        lambda jobs: run_jobs(jobs, args.parallel, args.reuse))
    # One env, pre-training and fine-tuning: the protocol the documented table was measured with.
    pre = run(jobs_for(["root", "true"], args.seeds, args.pretrain_steps, args.pretrain, ["--envs", "1", *extra]))
    seeds = [s for s in args.seeds if ("root", s) in pre and ("true", s) in pre]
    if not seeds:
        print("no pre-training finished", file=sys.stderr)
        return 1
    t_pre = time.perf_counter() - t0
    fine = run(finetune_jobs(seeds, args.methods, args.teachers, args.finetune_steps, args.pretrain,
                             args.work, extra))
    t_fine = time.perf_counter() - t0 - t_pre
    zero: dict[str, dict[int, dict[str, float]]] = {"root": {}, "true": {}}
    cache_path = args.work / "zero_shot.json"  # keyed by checkpoint, its mtime and the episodes
    cache = json.loads(cache_path.read_text()) if (args.reuse or args.collect_only) and cache_path.exists() else {}
    for kind in zero:
        for seed in seeds:
            ckpt = args.pretrain / f"{kind}_s{seed}" / "checkpoint.pt"
            key = f"{ckpt}|{ckpt.stat().st_mtime_ns}|{args.zero_shot_episodes}"
            if key not in cache:
                cache[key] = zero_shot(ckpt, seed, args.zero_shot_episodes)
            zero[kind][seed] = cache[key]
    args.work.mkdir(parents=True, exist_ok=True)
    cache_path.write_text(json.dumps(cache, indent=1))
    rows = summarize(fine, zero)
    wall = {"pretrain_s": t_pre, "finetune_s": t_fine, "total_s": time.perf_counter() - t0,
            "pretrain_run_s": _stats([m["summary"]["wall_time_s"] for m in pre.values()]),
            "finetune_run_s": _stats([m["summary"]["wall_time_s"] for m in fine.values()]),
            "parallel": args.parallel, "reused": args.reuse or args.collect_only}
    print(f"\nseeds {seeds}; pre-training {args.pretrain_steps} steps on nominal, fine-tuning "
          f"{args.finetune_steps} steps on real with 800 answers")
    print_table(rows)
    print(f"wall time: pre-training {t_pre:.0f} s, fine-tuning {t_fine:.0f} s, total {wall['total_s']:.0f} s "
          f"({args.parallel} in parallel{'; finished runs reused' if args.reuse else ''})")
    args.results.mkdir(parents=True, exist_ok=True)
    payload = {"seeds": seeds, "pretrain_steps": args.pretrain_steps, "finetune_steps": args.finetune_steps,
               "finetune_args": FINETUNE_ARGS, "extra_args": args.extra_args, "rows": rows, "wall": wall,
               "zero_shot": {k: {str(s): v for s, v in d.items()} for k, d in zero.items()}}
    (args.results / "table4.json").write_text(json.dumps(payload, indent=1))
    plot(rows, args.results / "table4.png")
    print(f"wrote {args.results / 'table4.json'} and {args.results / 'table4.png'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
