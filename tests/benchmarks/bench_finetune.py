"""Benchmark: the fine-tuning settings (gate, epsilon, learning rate, warm start, ensemble,
pessimism) on a policy that has a real sim-to-real gap, over seeds.

Run: ``seqrank bench finetune [--seeds 0 1 2 3 4] [--variants base gate40 ...] [--steps 800]
[--parallel 2] [--reuse]``.

Table 4's pre-trained policies transfer to ``real`` at 0.91 to 1.00 (docs/benchmarks.md), which
leaves fine-tuning nothing to gain. The demo's shipped ``checkpoints/demo_nominal.pt`` (2,000
pushes of RLHF on ``nominal``) does have a gap: about 0.57 greedy success on ``real``. Each
variant fine-tunes it on ``real`` with the demo's schedule (epsilon from 0.3, the DQN learning
from push 100, a session of 20 root answers from the oracle every 100 pushes from push 50) and
one change; every run is one ``seqrank train`` subprocess (``--init``). Success is the final
greedy evaluation over ``--episodes`` fixed start states (seed 1,000,000 + 1,000 x seed), and the
zero-shot row evaluates the checkpoint on the same start states, so each seed's gain is paired.
Prints per variant the per-seed success, mean ± std and the mean paired gain over zero-shot;
writes ``finetune.json`` (``finetune_TAG.json`` with ``--tag``) into ``--results``. A script with printed figures, not a timed assert.
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from seqrank_cli.bench_jobs import ROOT, Job, run_jobs  # noqa: E402

CHECKPOINT = ROOT / "checkpoints" / "demo_nominal.pt"
#: The demo's fine-tuning schedule (seqrank_cli/demo.py: FINETUNE_SETS), as `seqrank train` flags.
BASE_ARGS = [
    "--profile", "real", "--method", "root", "--teacher", "oracle", "--reward", "learned",
    "--feedback-start", "50", "--feedback-interval", "100", "--answers-per-session", "20",
    "--dqn-start-epsilon", "0.3", "--dqn-learning-starts", "100",
    "--eval-interval", "0", "--checkpoint-interval", "0", "--save-replay", "false",
    "--envs", "1",  # the protocol the documented figures were measured with
]
#: name -> (the one change against base, what it tests).
VARIANTS: dict[str, tuple[list[str], str]] = {
    "base": ([], "fresh reward model (the paper's), no gate, epsilon 0.3, DQN lr default"),
    "gate40": (["--min-reward-answers", "40"], "DQN learns only from a reward model of >= 40 answers"),
    "gate80": (["--min-reward-answers", "80"], "DQN learns only from a reward model of >= 80 answers"),
    "eps0.1": (["--dqn-start-epsilon", "0.1"], "exploration from 0.1 instead of 0.3"),
    "lr1e-4": (["--dqn-learning-rate", "1e-4"], "DQN learning rate 1e-4"),
    "warm": (["--init-reward-model", "true"], "reward model warm-started from the checkpoint's"),
    "ens3": (["--reward-model-ensemble-size", "3"], "a 3-member reward ensemble, mean relabelling"),
    "ens3_pess1": (["--reward-model-ensemble-size", "3", "--pessimism-beta", "1.0"],
                   "a 3-member ensemble, relabelling with mean - 1.0 std"),
    "true": (["--reward", "true"], "the true reward instead of the learned one: what 800 pushes allow at best"),
    "warm_tui100": (["--init-reward-model", "true", "--dqn-target-update-interval", "100"],
                    "warm start, and the target network copied every 100 pushes (default 500)"),
    "true_tui100": (["--reward", "true", "--dqn-target-update-interval", "100"],
                    "the true reward, the target network copied every 100 pushes"),
    "ens3_pref": (["--reward-model-ensemble-size", "3", "--challenger-selection", "disagreement_pref"],
                  "a 3-member ensemble; root's challenger the one whose win over the defender is most in doubt"),
    "warm_a40": (["--init-reward-model", "true", "--answers-per-session", "40"],
                 "warm start, and 40 answers a session instead of 20 (320 in all)"),
}

#: The variants of a plain `seqrank bench finetune` (the first table of docs/training.md).
DEFAULT_VARIANTS = ["base", "gate40", "gate80", "eps0.1", "lr1e-4", "warm", "ens3", "ens3_pess1"]


def zero_shot(seed: int, episodes: int) -> float:
    """Greedy success of the checkpoint on ``real`` from the start states seed's runs end on."""
    from bench_table4 import zero_shot as table4_zero_shot

    return float(table4_zero_shot(CHECKPOINT, seed, episodes)["success_rate"])


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    parser.add_argument("--variants", nargs="+", default=DEFAULT_VARIANTS, choices=list(VARIANTS),
                        help=f"default: {' '.join(DEFAULT_VARIANTS)} (the rest are docs/training.md's probes)")
    parser.add_argument("--steps", type=int, default=800, help="fine-tuning pushes per run")
    parser.add_argument("--episodes", type=int, default=30, help="greedy evaluation episodes")
    parser.add_argument("--parallel", type=int, default=2)
    parser.add_argument("--reuse", action="store_true", help="keep finished runs of the same length")
    parser.add_argument("--extra-args", default="", help="more `seqrank train` flags for every run")
    parser.add_argument("--work", type=Path, default=ROOT / "runs" / "bench_finetune")
    parser.add_argument("--results", type=Path, default=ROOT / "tests" / "benchmarks" / "results")
    parser.add_argument("--tag", default="", help="suffix of the JSON file name (finetune_TAG.json)")
    args = parser.parse_args(argv)
    extra = shlex.split(args.extra_args)
    t0 = time.perf_counter()
    jobs = [Job((variant, seed), args.work / f"{variant}_s{seed}",
                ["--init", str(CHECKPOINT), "--seed", str(seed), "--final-eval-episodes", str(args.episodes),
                 *BASE_ARGS, *VARIANTS[variant][0], *extra], args.steps)
            for variant in args.variants for seed in args.seeds]
    results = run_jobs(jobs, args.parallel, args.reuse)
    zero = {seed: zero_shot(seed, args.episodes) for seed in args.seeds}
    rows: list[dict[str, Any]] = [{"variant": "zero-shot", "change": "the checkpoint, not fine-tuned",
                                   "success": [zero[s] for s in args.seeds], "seeds": args.seeds}]
    for variant in args.variants:
        seeds = [s for s in args.seeds if (variant, s) in results]
        success = [float(results[(variant, s)]["summary"]["final_success_rate"]) for s in seeds]
        rows.append({"variant": variant, "change": VARIANTS[variant][1], "seeds": seeds, "success": success,
                     "gain": [x - zero[s] for x, s in zip(success, seeds)],
                     "reward_accuracy": [results[(variant, s)]["summary"].get("reward_accuracy") for s in seeds],
                     "wall_time_s": [results[(variant, s)]["summary"]["wall_time_s"] for s in seeds]})
    print(f"\nfine-tuning {CHECKPOINT.name} on real, {args.steps} pushes, {args.episodes} greedy episodes, "
          f"seeds {args.seeds}; total {time.perf_counter() - t0:.0f} s")
    print(f"{'variant':<11} {'success per seed':<34} {'mean ± std':>12} {'gain':>7}  change")
    for row in rows:
        v = np.array(row["success"], dtype=float)
        per_seed = " ".join(f"{x:.2f}" for x in v)
        gain = f"{np.mean(row['gain']):+.2f}" if row.get("gain") else "-"
        row["mean"], row["std"] = (float(v.mean()), float(v.std())) if len(v) else (None, None)
        stat = f"{v.mean():.2f} ± {v.std():.2f}" if len(v) else "-"
        print(f"{row['variant']:<11} {per_seed:<34} {stat:>12} {gain:>7}  {row['change']}")
    args.results.mkdir(parents=True, exist_ok=True)
    out = args.results / f"finetune{'_' + args.tag if args.tag else ''}.json"
    out.write_text(json.dumps({"checkpoint": CHECKPOINT.name, "steps": args.steps, "episodes": args.episodes,
                               "seeds": args.seeds, "base_args": BASE_ARGS, "extra_args": args.extra_args,
                               "rows": rows}, indent=1))
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
