"""Adam's kernel: torch's fused one (``seqrank_core.optim.adam``) against the plain Python loop.

Times, alternating the two in every round, in one process with one torch thread (what
``seqrank train`` runs with):

- one ``DQNAgent.update`` (default DQNConfig, a full 20,000-transition replay);
- one ``RewardModel.train`` of the shipped transition model on ``--pairs`` random pairs over
  ``--segments`` segments, ``--epochs`` epochs (no early stop).

Prints the medians over ``--rounds`` and the ratio fused / plain, and checks that the two agree:
the largest weight difference after 50 DQN updates from the same state and batches.

    .venv/bin/python tests/benchmarks/bench_optim.py [--rounds 5] [--updates 500] [--pairs 2000]

Asserts nothing; prints the figures and a RESULT line of JSON.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))


def _plain(params, lr: float, weight_decay: float = 0.0):
    import torch

    return torch.optim.Adam(list(params), lr=lr, weight_decay=weight_decay, foreach=False)


def _agent(kind: str, seed: int = 0):
    from seqrank_core.dqn import DQNAgent, DQNConfig

    agent = DQNAgent(10, 8, DQNConfig(), rng=np.random.default_rng(seed))
    if kind == "plain":
        agent.optimizer = _plain(agent.q_network.parameters(), agent.config.learning_rate)
    rng = np.random.default_rng(1)
    for _ in range(agent.config.buffer_size):
        agent.buffer.add(rng.normal(size=10).astype(np.float32), int(rng.integers(8)),
                         rng.normal(size=10).astype(np.float32), bool(rng.random() < 0.05), float(rng.normal()))
    return agent


def _pairs(segments: int, pairs: int, seed: int = 2):
    from seqrank_core.reward_model import PairDataset

    rng = np.random.default_rng(seed)
    states = rng.normal(size=(segments, 11, 10)).astype(np.float32)
    left = rng.integers(segments, size=pairs)
    right = (left + 1 + rng.integers(segments - 1, size=pairs)) % segments
    score = states[:, -1, 0] - states[:, 0, 0]
    return PairDataset(states[:, :-1], rng.integers(8, size=(segments, 10)), left, right,
                       (score[left] > score[right]).astype(np.float32), np.ones((segments, 10), np.float32),
                       states[:, 1:].copy())


def _train_seconds(kind: str, data, epochs: int) -> float:
    import contextlib
    from unittest import mock

    import seqrank_core.reward_model as rm

    model = rm.RewardModel(10, 8, rm.RewardModelConfig(inputs="potential", target_accuracy=2.0), seed=0)
    with mock.patch.object(rm, "adam", _plain) if kind == "plain" else contextlib.nullcontext():
        t0 = time.perf_counter()
        model.train(data, np.random.default_rng(3), epochs=epochs)
        return time.perf_counter() - t0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--updates", type=int, default=500, help="DQN updates timed per round and kind")
    parser.add_argument("--segments", type=int, default=800)
    parser.add_argument("--pairs", type=int, default=2000)
    parser.add_argument("--epochs", type=int, default=3)
    args = parser.parse_args(argv)

    import torch

    torch.set_num_threads(1)
    kinds = ("plain", "fused")
    agents = {k: _agent(k) for k in kinds}
    for agent in agents.values():
        for _ in range(50):  # warm-up: the Adam state exists, the allocator is warm
            agent.update()
    data = _pairs(args.segments, args.pairs)
    dqn = {k: [] for k in kinds}
    reward = {k: [] for k in kinds}
    for _ in range(args.rounds):
        for kind in kinds:
            t0 = time.perf_counter()
            for _ in range(args.updates):
                agents[kind].update()
            dqn[kind].append((time.perf_counter() - t0) / args.updates * 1e3)
            reward[kind].append(_train_seconds(kind, data, args.epochs))

    # Agreement: the same start, the same batches, 50 updates each.
    a, b = _agent("plain", seed=5), _agent("fused", seed=5)
    b.q_network.load_state_dict(a.q_network.state_dict())
    b.target_network.load_state_dict(a.target_network.state_dict())
    a.rng, b.rng = np.random.default_rng(7), np.random.default_rng(7)
    for _ in range(50):
        a.update()
        b.update()
    diff = max(float((p.detach() - q.detach()).abs().max()) for p, q in zip(a.q_network.parameters(), b.q_network.parameters()))

    med = {f"{part}_{k}": float(np.median(v)) for part, d in (("dqn_update_ms", dqn), ("reward_train_s", reward))
           for k, v in d.items()}
    fused_kernel = bool(agents["fused"].optimizer.param_groups[0].get("fused"))
    print(f"Adam kernel, {args.rounds} rounds alternating, 1 torch thread (fused kernel available: {fused_kernel})")
    print(f"  DQN update:          plain {med['dqn_update_ms_plain']:.3f} ms  fused {med['dqn_update_ms_fused']:.3f} ms"
          f"  ratio {med['dqn_update_ms_fused'] / med['dqn_update_ms_plain']:.2f}")
    print(f"  reward-model train:  plain {med['reward_train_s_plain']:.3f} s   fused {med['reward_train_s_fused']:.3f} s"
          f"   ratio {med['reward_train_s_fused'] / med['reward_train_s_plain']:.2f}"
          f"  ({args.pairs} pairs, {args.segments} segments, {args.epochs} epochs)")
    print(f"  largest weight difference after 50 DQN updates: {diff:.2e}")
    print("RESULT " + json.dumps({**med, "max_weight_diff": diff, "fused_kernel": fused_kernel,
                                  "rounds": {"dqn_update_ms": dqn, "reward_train_s": reward}}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
