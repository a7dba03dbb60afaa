"""`seqrank bench NAME [ARGS...]`: run one benchmark script of ``tests/benchmarks/``.

Each benchmark is a script ``tests/benchmarks/bench_<name>.py`` that prints its figures and
writes JSON/PNG under ``tests/benchmarks/results/``; this command runs it with the project's
Python and passes the remaining arguments through (``seqrank bench table4 --help``).
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
from pathlib import Path

HELP = "run a benchmark (efficiency = Table 1, table4 = sim-to-real, throughput, ...)"
BENCH_DIR = Path(__file__).resolve().parents[1] / "tests" / "benchmarks"

#: One line per benchmark for `seqrank bench --help` (scripts not listed still run).
SUMMARIES = {
    "efficiency": "Table 1: pairs per answer for N in 10..800, measured vs formulas (seconds to minutes)",
    "table4": "Table 4 in sim-to-real: pre-train on nominal, fine-tune on real, 3 methods x 2 teachers x 5 "
              "seeds (hours on 2 cores; --reuse resumes)",
    "throughput": "actions/s in-process and over ROS, planning, reward-model and DQN updates, peak memory per node",
    "train": "true reward vs RLHF (root) over seeds, 20k steps each",
    "gap": "zero-shot success of a pre-trained policy under 13 candidate sim-to-real shifts (a few minutes)",
    "finetune": "fine-tuning settings (gate, epsilon, lr, warm start, ensemble, pessimism) on the demo policy, "
                "which has a gap on real (5 seeds, ~15 min)",
    "reward_learning": "what 200/400/800 answers buy the reward model: accuracy, ordinary pairs, bits per answer, "
                       "wrong pairs, by method, teacher and protocol (5 seeds)",
    "ranking": "time per answer of the incremental closure at 10k segments",
    "motion": "push planning time (IK + Ruckig)",
    "sim": "push actions/s of the MuJoCo env; --node-slices: a push's physics as the sim node steps it",
    "ros_loop": ("ROS loop vs in-process env throughput, push latency; --arms 1 2 ... for several arms; "
                 "--full for the six-node loop"),
    "optim": "Adam's fused kernel against the plain loop: DQN update and reward-model training (a minute)",
    "executors": "CPU per message of rclpy's EventsExecutor, SingleThreaded and MultiThreaded executors",
    "bags": "recorder loss and throughput, player timing",
    "console": "console latency from pending query to page",
    "label_store": "cost of the durable label store per answer, resume time, file size",
    "soak": "30 min of `seqrank up` with the teacher: memory, threads, descriptors and message lag per node",
}


def available() -> list[str]:
    """Benchmark names present in this checkout."""
    return sorted(p.stem[len("bench_"):] for p in BENCH_DIR.glob("bench_*.py"))


def _epilog() -> str:
    names = available() or list(SUMMARIES)
    width = max(len(n) for n in names)
    return "benchmarks:\n" + "\n".join(f"  {n:<{width}}  {SUMMARIES.get(n, '')}" for n in names)


DESCRIPTION = __doc__.splitlines()[0].strip("`")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """``NAME`` and everything after it, passed to the script."""
    parser.formatter_class = argparse.RawDescriptionHelpFormatter
    parser.epilog = _epilog()
    parser.add_argument("name", metavar="NAME", help="benchmark to run (listed below)")
    parser.add_argument("args", nargs=argparse.REMAINDER, help="arguments for the benchmark script")


def run(args: argparse.Namespace) -> int:
    """Run ``bench_<name>.py`` and return its exit code."""
    name = args.name.replace("-", "_")
    script = BENCH_DIR / f"bench_{name}.py"
    if not script.exists():
        names = ", ".join(available()) or f"none (no {BENCH_DIR})"
        print(f"seqrank bench: unknown benchmark {args.name!r}; available: {names}", file=sys.stderr)
        return 2
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, [str(BENCH_DIR.parents[1]),
                                                                      os.environ.get("PYTHONPATH")]))}
    return subprocess.call([sys.executable, str(script), *args.args], cwd=BENCH_DIR.parents[1], env=env)
