"""`seqrank eval`: greedy success of a policy checkpoint on a profile, from fixed start states.

What a user runs before and after fine-tuning, and what the benchmarks call: the DQN of any
checkpoint (a `seqrank train` run's ``checkpoint.pt``, a policy node's resume checkpoint, a
``DQNAgent.save`` file) acts greedily for N episodes on the MuJoCo env of profile P, episode i
starting from ``reset(seed=S + i)``, so two checkpoints evaluated with the same ``--seed`` face
the same start states.
"""

from __future__ import annotations

import argparse
import json
import math
import sys

HELP = "greedy success, true return and episode length of a policy checkpoint on a profile"
DESCRIPTION = (
    "Load the DQN of CHECKPOINT (seqrank train's checkpoint.pt, a policy node's checkpoint, or a "
    "DQNAgent.save file) and run it greedily for --episodes episodes on the sim under --profile, "
    "episode i from reset(seed=SEED + i). Prints success rate, mean true return and mean episode "
    "length (with --json, one JSON object). The same --seed gives the same start states."
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Flags of ``seqrank eval``."""
    parser.add_argument("checkpoint", metavar="CHECKPOINT", help="policy checkpoint to evaluate")
    parser.add_argument("--profile", default="nominal", help="sim profile (nominal, real, ...)")
    parser.add_argument("--episodes", type=int, default=50, help="episodes (default 50)")
    parser.add_argument("--seed", type=int, default=1_000_000,
                        help="first reset seed; episode i uses SEED + i (default 1000000)")
    parser.add_argument("--json", action="store_true", help="print one JSON object")


def evaluate_checkpoint(checkpoint, profile, episodes: int, seed: int) -> dict:
    """Greedy success rate, mean true return and mean length of the DQN in ``checkpoint`` on
    ``profile`` (a profile name or a ``sim.profiles.Profile``), episode i from ``reset(seed=seed + i)`` (what `seqrank eval` prints, and what
    `seqrank demo` runs before and after fine-tuning).

    Raises:
        FileNotFoundError: no file at ``checkpoint``.
        ValueError, KeyError, RuntimeError, TypeError: not a usable policy checkpoint or profile,
            or a policy whose observation or action size is not the env's (ValueError).
    """
    import torch

    from seqrank_core.dqn import DQNAgent
    from seqrank_core.training import evaluate
    from sim import get_profile, make_env

    torch.set_num_threads(1)
    get_profile(profile)
    agent = DQNAgent.from_checkpoint(checkpoint)
    env = make_env(profile, seed=seed)
    try:
        if (agent.obs_dim, agent.n_actions) != (env.observation_space.shape[0], env.action_space.n):
            raise ValueError(f"the checkpoint's policy has obs_dim {agent.obs_dim}, {agent.n_actions} "
                             f"actions; the env has {env.observation_space.shape[0]}, {env.action_space.n}")
        return evaluate(agent, env, episodes, seed)
    finally:
        env.close()


def run(args: argparse.Namespace) -> int:
    if args.episodes < 1:
        print(f"seqrank eval: --episodes must be >= 1, got {args.episodes}", file=sys.stderr)
        return 2
    try:
        result = evaluate_checkpoint(args.checkpoint, args.profile, args.episodes, args.seed)
    except FileNotFoundError:
        print(f"seqrank eval: no checkpoint at {args.checkpoint}", file=sys.stderr)
        return 1
    except (ValueError, KeyError, RuntimeError, TypeError) as exc:
        print(f"seqrank eval: {args.checkpoint}: not a usable policy checkpoint or profile ({exc})",
              file=sys.stderr)
        return 1
    out = {"checkpoint": str(args.checkpoint), "profile": args.profile, "episodes": args.episodes,
           "seed": args.seed, **result}
    if args.json:
        print(json.dumps({k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in out.items()}))
    else:
        print(f"{args.checkpoint} on {args.profile}: success {result['success_rate']:.2f} over "
              f"{args.episodes} episodes (seeds {args.seed}..{args.seed + args.episodes - 1}), mean true "
              f"return {result['mean_true_return']:.2f}, mean length {result['mean_length']:.1f}")
    return 0
