"""`seqrank train-reward --from-bag BAG`: retrain the reward model offline from a bag's answers."""

from __future__ import annotations

import argparse
import json
import math
import sys

HELP = "rebuild the preference pairs from a bag's /preference/answers and retrain the reward model"
DESCRIPTION = (
    "Reads /preference/answers (each answer carries both segments), replays the answers through "
    "the SeqRank comparison code to rebuild the augmented pairs, trains a fresh RewardModel and "
    "reports train and held-out pair accuracy."
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--from-bag", required=True, metavar="BAG", help="bag directory or .mcap file")
    parser.add_argument("--method", choices=["auto", "pairwise", "sequential", "root", "insertion"], default="auto",
                        help="comparison method the answers were collected with (auto: detect)")
    parser.add_argument("--carry-ranking", action="store_true",
                        help="the session kept its ranking across reward updates (CollectorConfig)")
    parser.add_argument("--holdout-fraction", type=float, default=0.2, help="pairs held out for accuracy")
    parser.add_argument("--epochs", type=int, default=200, help="maximum training epochs")
    parser.add_argument("--hidden", type=int, default=256, help="encoder width")
    parser.add_argument("--inputs", choices=["auto", "state_action", "potential"], default="auto",
                        help="reward-model form (RewardModelConfig.inputs); auto: potential, the system's "
                             "default, when every recorded segment carries its next state, else state_action "
                             "(bags recorded by an older seqrank)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("-o", "--output", default="", help="write the trained model (RewardModel.to_bytes)")
    parser.add_argument("--json", action="store_true", help="print the report as JSON")
    parser.add_argument("--allow-truncated", action="store_true",
                        help="use the intact part of a bag whose recorder was killed")


def run(args: argparse.Namespace) -> int:
    import numpy as np
    import torch

    from seqrank_core.reward_model import RewardModel, RewardModelConfig
    from seqrank_core.task import N_ACTIONS
    from seqrank_ros.bags.bag_preferences import load_answers, rebuild_pairs
    from seqrank_ros.bags.bagfile import BagError

    if not 0.0 <= args.holdout_fraction < 1.0:
        print(f"--holdout-fraction must be in [0, 1), got {args.holdout_fraction}", file=sys.stderr)
        return 2
    torch.set_num_threads(1)
    try:
        prefs = rebuild_pairs(load_answers(args.from_bag, args.allow_truncated), args.method,
                              args.carry_ranking)
        data = prefs.pair_dataset()
    except (BagError, ValueError) as exc:
        print(f"seqrank train-reward: {exc}", file=sys.stderr)
        return 1
    rng = np.random.default_rng(args.seed)
    order = rng.permutation(data.n_pairs)
    n_hold = min(int(round(args.holdout_fraction * data.n_pairs)), data.n_pairs - 1)
    obs_dim = int(data.observations.shape[-1])
    inputs = args.inputs
    if inputs == "auto":
        known = data.next_observations is not None and bool(np.isfinite(data.next_observations).all())
        inputs = "potential" if known else "state_action"
        if not known and not args.json:
            print("segments without their next state (an older bag): training the state_action model")
    model = RewardModel(obs_dim, N_ACTIONS, RewardModelConfig(hidden=args.hidden, max_epochs=args.epochs,
                                                              inputs=inputs), seed=args.seed)
    held = data.subset(order[:n_hold]) if n_hold else None
    try:
        report = model.train(data.subset(order[n_hold:]), rng, held)
    except ValueError as exc:  # e.g. a bag recorded before segments carried their next state
        print(f"seqrank train-reward: {args.from_bag}: {exc}", file=sys.stderr)
        return 1
    if args.output:
        with open(args.output, "wb") as f:
            f.write(model.to_bytes())
    n_answers = len(prefs.answers)
    result = {
        "bag": str(args.from_bag), "method": prefs.method, "answers": n_answers,
        "duplicate_answers_ignored": prefs.duplicates, "sessions": prefs.sessions,
        "segments": int(data.observations.shape[0]), "pairs": data.n_pairs, "inputs": inputs,
        "efficiency": data.n_pairs / n_answers, "train_pairs": report.n_train,
        "heldout_pairs": report.n_heldout, "epochs": report.epochs,
        "train_accuracy": report.train_accuracy, "heldout_accuracy": report.heldout_accuracy,
    }
    if args.json:
        print(json.dumps({k: (None if isinstance(v, float) and math.isnan(v) else v)
                          for k, v in result.items()}))
    else:
        print(f"{n_answers} answers ({prefs.duplicates} repeated ids ignored), method {prefs.method}, "
              f"{prefs.sessions} sessions -> {data.n_pairs} pairs over "
              f"{data.observations.shape[0]} segments (efficiency {data.n_pairs / n_answers:.2f})")
        print(f"trained {report.epochs} epochs on {report.n_train} pairs: train accuracy "
              f"{report.train_accuracy:.3f}, held-out accuracy {report.heldout_accuracy:.3f} "
              f"on {report.n_heldout} pairs" + (f"; model written to {args.output}" if args.output else ""))
    return 0
