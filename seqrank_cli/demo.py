"""`seqrank demo`: the main job of the quick start, a few minutes of the whole system."""

from __future__ import annotations

import argparse
from datetime import datetime

HELP = "run the full node suite on the MuJoCo UR-5 with the scripted teacher for a few minutes"
DESCRIPTION = (
    "The first quick-start command: `seqrank up` with every node (sim arm, motion, DQN policy, "
    "preference service, scripted oracle teacher, recorder) for --duration seconds, printing "
    "progress and a summary, and recording a bag under bags/demo-<time>/."
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--duration", type=float, default=180.0, help="wall seconds to run (default 180)")
    parser.add_argument("--method", choices=("root", "sequential", "pairwise", "insertion"), default="root")
    parser.add_argument("--profile", choices=("nominal", "shifted", "real"), default="nominal")
    parser.add_argument("--teacher", default="oracle", help="scripted teacher preset (default oracle)")


def run(args: argparse.Namespace) -> int:
    from seqrank_cli import up

    parser = argparse.ArgumentParser()
    up.add_arguments(parser)
    up_args = parser.parse_args([
        "--duration", str(args.duration), "--method", args.method, "--profile", args.profile,
        "--teacher", args.teacher, "--name", datetime.now().strftime("demo-%Y%m%d-%H%M%S"),
        "--status-period", "10",
        # A few minutes hold a few hundred pushes: the first queries come at once instead of after
        # the paper's 1,000 exploration steps, so the demo shows answers and reward models.
        "--feedback-start", "0",
    ])
    return up.run(up_args)
