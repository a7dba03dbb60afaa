"""`seqrank train`: the in-process RLHF loop (env, DQN, SeqRank sessions, scripted teacher).

Every field of ``seqrank_core.training.TrainConfig`` is a flag (``--field-name``), the DQN's as
``--dqn-*`` and the reward model's as ``--reward-model-*``; an unset flag keeps the dataclass
default, so defaults live in one place.
"""

from __future__ import annotations

import argparse
import importlib
import json
import sys
from typing import Any

HELP = "train the DQN from scripted preferences (or the true reward) in the MuJoCo sim"
DESCRIPTION = (
    "Run the in-process RLHF loop: a DQN pushes the block in the sim, a scripted B-Pref\n"
    "teacher answers SeqRank queries in sessions of N answers every K steps, the reward model\n"
    "is trained after each session and the replay relabelled (PEBBLE). Writes checkpoints,\n"
    "metrics.json and learning_curve.png into --out. Examples:\n"
    "  seqrank train --steps 20000 --method root --teacher oracle --profile nominal --out runs/root\n"
    "  seqrank train --steps 20000 --reward true --out runs/oracle\n"
    "  seqrank train --steps 3000 --profile real --init runs/root/checkpoint.pt --out runs/finetune"
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Register the flags; the config-derived ones are added on first use of this parser.

    They come from dataclasses that live beside torch, and ``seqrank --help`` builds every
    subcommand's parser: deferring them keeps torch out of every other command's start-up.
    """
    parser.formatter_class = argparse.RawDescriptionHelpFormatter
    parse_known_args = parser.parse_known_args

    def parse_known_args_with_flags(args: Any = None, namespace: Any = None) -> Any:
        if not getattr(parser, "_train_flags_added", False):
            add_config_arguments(parser)
        return parse_known_args(args, namespace)

    parser.parse_known_args = parse_known_args_with_flags  # type: ignore[method-assign]


def add_config_arguments(parser: argparse.ArgumentParser) -> None:
    """All flags of ``seqrank train`` (imports torch via the config dataclasses)."""
    from seqrank_core.config import add_dataclass_arguments
    from seqrank_core.dqn import DQNConfig
    from seqrank_core.reward_model import RewardModelConfig
    from seqrank_core.training import TrainConfig

    parser._train_flags_added = True  # type: ignore[attr-defined]
    add_dataclass_arguments(parser, TrainConfig, skip=("out_dir",), group_title="run")
    parser.add_argument("--out", "--out-dir", dest="out_dir", default=None, metavar="DIR",
                        help=f"output directory (default: {TrainConfig.out_dir!r})")
    add_dataclass_arguments(parser, DQNConfig, prefix="dqn_", group_title="DQN")
    add_dataclass_arguments(parser, RewardModelConfig, prefix="reward_model_", group_title="reward model",
                            defaults=TrainConfig().reward_model)
    parser.add_argument("--env-factory", default="sim:make_env", metavar="MODULE:CALLABLE",
                        help="env factory called as factory(profile=..., seed=...) (default: sim:make_env)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument("--json", action="store_true", help="print the summary as JSON on the last line")


def _resolve_factory(spec: str) -> Any:
    module_name, _, attr = spec.partition(":")
    if not module_name or not attr:
        raise ValueError(f"--env-factory must look like MODULE:CALLABLE, got {spec!r}")
    return getattr(importlib.import_module(module_name), attr)


def run(args: argparse.Namespace) -> int:
    """Build the configs from the flags, train, and print the summary."""
    from seqrank_core.config import dataclass_from_namespace
    from seqrank_core.dqn import DQNConfig
    from seqrank_core.reward_model import RewardModelConfig
    from seqrank_core.training import TrainConfig, train

    try:
        config = dataclass_from_namespace(
            TrainConfig, args,
            dqn=dataclass_from_namespace(DQNConfig, args, prefix="dqn_"),
            reward_model=dataclass_from_namespace(RewardModelConfig, args, prefix="reward_model_",
                                                  base=TrainConfig().reward_model),
        )
        factory = _resolve_factory(args.env_factory)
    except (ValueError, ImportError, AttributeError) as err:
        print(f"seqrank train: error: {err}", file=sys.stderr)
        return 2
    metrics = train(config, env_factory=factory, progress=not args.no_progress)
    s = metrics["summary"]
    print(f"steps {s['steps']}  episodes {s['episodes']}  wall time {s['wall_time_s']:.1f} s")
    print(f"final greedy success rate {s['final_success_rate']:.3f} "
          f"({config.final_eval_episodes} episodes), mean true return {s['final_mean_true_return']:.2f}")
    if config.reward == "learned":
        eff = s["efficiency"] or 0.0
        acc = s["reward_heldout_accuracy"]
        print(f"answers {s['answers']}  pairs {s['pairs']}  efficiency {eff:.2f}  "
              f"reward model v{s['reward_model_version']} held-out accuracy "
              f"{'n/a' if acc is None else f'{acc:.3f}'}")
    print(f"wrote {config.out_dir}/metrics.json, learning_curve.png, checkpoint.pt")
    if args.json:
        print(json.dumps(s, sort_keys=True))
    return 0
