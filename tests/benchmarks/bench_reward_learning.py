"""Benchmark: what 800 answers buy the reward model, by comparison method, teacher and features.

Run: ``.venv/bin/python tests/benchmarks/bench_reward_learning.py [--replay CKPT] [--seeds 0 1 2]``
(also ``seqrank bench reward_learning``). It takes out the RL loop to see the labelling alone:
every method answers over the same fixed set of transitions, so a difference in the reward model
comes from the pairs the method produces, not from the policy that produced the segments.

Data: the DQN replay of a ``seqrank train`` checkpoint (default: the root pre-training of seed 0
from ``bench_table4.py``/``bench_train.py``, 20,000 pushes on ``nominal``), or ``--collect N``
pushes of a random policy when there is no checkpoint.

Part A (``methods``): for pairwise, sequential and root, with the oracle teacher and B-Pref's
mistake teacher (10 % flipped), the real :class:`~seqrank_core.preferences.PreferenceCollector`
answers 800 queries in sessions of 40 (a fresh ranking tree per session, the reward model
retrained after each, as in the Table 4 fine-tuning). Reported: labelled pairs, the fraction of
those pairs that are wrong about the true return, the held-out accuracy, reward accuracy over
random window pairs (``seqrank_core.training.reward_accuracy``) and the per-step correlation of
r_hat with the true reward over the whole replay.

Part B (``features``): 800 pairwise answers over random windows, the reward model on (s, a)
as in the system, against the same model given (s, a, s' - s): how much of the gap is the model
having to predict the push's outcome.

Writes ``reward_learning.json`` into ``--results``. Printed figures, no asserts.
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from seqrank_core.preferences import CollectorConfig, PreferenceCollector  # noqa: E402
from seqrank_core.reward_model import PairDataset, RewardModel, RewardModelConfig  # noqa: E402
from seqrank_core.segments import SegmentConfig  # noqa: E402
from seqrank_core.teachers import make_teacher  # noqa: E402
from seqrank_core.training import reward_accuracy  # noqa: E402

H = 10
METHODS = ("pairwise", "sequential", "root")


def load_replay(path: Path) -> dict[str, np.ndarray]:
    """The transitions of a train checkpoint's DQN replay, in insertion order."""
    replay = torch.load(path, weights_only=True)["dqn"]["replay"]
    return {k: replay[k].numpy() for k in ("observations", "next_observations", "actions", "dones",
                                           "true_rewards")}


def collect_random(steps: int, seed: int) -> dict[str, np.ndarray]:
    """``steps`` pushes of a uniform-random policy in the sim (when no checkpoint is given)."""
    from sim import make_env

    env = make_env(profile="nominal", seed=seed)
    rng = np.random.default_rng(seed)
    rows: dict[str, list[Any]] = {k: [] for k in ("observations", "next_observations", "actions", "dones",
                                                  "true_rewards")}
    obs, _ = env.reset(seed=seed)
    for _ in range(steps):
        action = int(rng.integers(env.action_space.n))
        nxt, _, terminated, truncated, info = env.step(action)
        for key, value in (("observations", obs), ("next_observations", nxt), ("actions", action),
                           ("dones", terminated), ("true_rewards", info["true_reward"])):
            rows[key].append(value)
        obs = env.reset()[0] if terminated or truncated else nxt
    env.close()
    return {k: np.asarray(v) for k, v in rows.items()}


def episodes_of(data: dict[str, np.ndarray]) -> np.ndarray:
    """Episode index of every transition: a new episode starts where the next observation of a
    transition is not the observation of the following one."""
    obs, nxt = data["observations"], data["next_observations"]
    breaks = np.r_[np.any(np.abs(nxt[:-1] - obs[1:]) > 1e-6, axis=1) | data["dones"][:-1].astype(bool), True]
    return np.r_[0, np.cumsum(breaks[:-1])]


def feed(collector: PreferenceCollector, data: dict[str, np.ndarray], episode: np.ndarray) -> None:
    """Every transition into the collector's segment replay, episodes closed as they ended."""
    n = len(data["actions"])
    step = 0
    for t in range(n):
        collector.add_transition(int(episode[t]), step, data["observations"][t], int(data["actions"][t]),
                                 float(data["true_rewards"][t]), next_obs=data["next_observations"][t])
        step += 1
        if t == n - 1 or episode[t + 1] != episode[t]:
            collector.end_episode(int(episode[t]), bool(data["dones"][t]), data["next_observations"][t])
            step = 0


def run_method(data: dict[str, np.ndarray], episode: np.ndarray, method: str, teacher_name: str, seed: int,
               answers: int, per_session: int, inputs: str = "state_action") -> dict[str, Any]:
    config = CollectorConfig(method=method, answers_per_update=per_session, reward_seed=seed,
                             segment=SegmentConfig(length=H, capacity_steps=len(data["actions"]), pad_terminal=True),
                             reward=RewardModelConfig(inputs=inputs))
    collector = PreferenceCollector(data["observations"].shape[1], 8, config, rng=np.random.default_rng(seed))
    feed(collector, data, episode)
    teacher = make_teacher(teacher_name)
    teacher.update_margin(collector.replay.mean_episode_return(), H, 50)
    rng = np.random.default_rng([seed, 1])
    t0 = time.perf_counter()
    for _ in range(answers):
        result = collector.answer_with(teacher, rng)
        if result is None or not result.accepted:
            break
    wall = time.perf_counter() - t0
    status = collector.status()
    pairs = collector.labelled_pairs()
    wrong = sum(1 for a, b, target in pairs if target != 0.5
                and (collector.segment(a).true_return() > collector.segment(b).true_return()) != (target > 0.5)
                and collector.segment(a).true_return() != collector.segment(b).true_return())
    r_hat = collector.reward_fn(data["observations"], data["actions"].astype(np.int64), data["next_observations"])
    return {"method": method, "teacher": teacher_name, "inputs": inputs, "seed": seed, "answers": status.feedback_count,
            "pairs": status.pair_count, "wrong_pair_fraction": wrong / max(len(pairs), 1),
            "heldout_accuracy": status.heldout_accuracy,
            "reward_accuracy": reward_accuracy(collector, np.random.default_rng([seed, 2])),
            "step_correlation": float(np.corrcoef(r_hat, data["true_rewards"])[0, 1]), "wall_s": wall}


def run_features(data: dict[str, np.ndarray], episode: np.ndarray, features: str, seed: int,
                 answers: int) -> dict[str, Any]:
    """Pairwise answers over random windows, r_hat on (s, a) or on (s, a, s' - s)."""
    obs, nxt, act, rew = (data[k] for k in ("observations", "next_observations", "actions", "true_rewards"))
    starts = np.array([t for t in range(len(act) - H + 1) if episode[t] == episode[t + H - 1]])
    x = obs if features == "s,a" else np.concatenate([obs, nxt - obs], axis=1)

    def windows(idx: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        rows = idx[:, None] + np.arange(H)[None]
        return x[rows].astype(np.float32), act[rows].astype(np.int64), rew[rows].sum(1)

    rng = np.random.default_rng([seed, 3])
    xs, acts, returns = windows(rng.choice(starts, 2 * answers))
    left = np.arange(0, 2 * answers, 2)
    data_pairs = PairDataset(xs, acts, left, left + 1, (returns[left] > returns[left + 1]).astype(np.float32),
                             np.ones(acts.shape, np.float32))
    model = RewardModel(x.shape[1], 8, RewardModelConfig(), seed=seed)
    model.train(data_pairs, np.random.default_rng(seed))
    xe, ae, te = windows(rng.choice(starts, 4000))
    pred = model.segment_returns(xe, ae)
    d_pred, d_true = pred[0::2] - pred[1::2], te[0::2] - te[1::2]
    strict = np.abs(d_true) > 1e-9
    return {"features": features, "seed": seed, "answers": answers,
            "reward_accuracy": float(np.mean(np.sign(d_pred[strict]) == np.sign(d_true[strict]))),
            "step_correlation": float(np.corrcoef(model.step_rewards(x.astype(np.float32), act.astype(np.int64)),
                                                  rew)[0, 1])}


def _mean_std(rows: list[dict[str, Any]], key: str) -> str:
    v = np.array([r[key] for r in rows if r[key] is not None and math.isfinite(r[key])])
    return f"{v.mean():.3f} ± {v.std():.3f}" if len(v) else "-"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--replay", type=Path, default=ROOT / "runs" / "bench_train" / "root_s0" / "checkpoint.pt")
    parser.add_argument("--collect", type=int, default=5000, help="random pushes when --replay does not exist")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--answers", type=int, default=800)
    parser.add_argument("--per-session", type=int, default=40)
    parser.add_argument("--methods", nargs="+", default=list(METHODS), choices=METHODS)
    parser.add_argument("--teachers", nargs="+", default=["oracle", "mistake"])
    parser.add_argument("--parts", nargs="+", default=["methods", "features"], choices=["methods", "features"])
    parser.add_argument("--inputs", nargs="+", default=["state_action"], choices=["state_action", "potential"],
                        help="reward-model input forms of part A (RewardModelConfig.inputs)")
    parser.add_argument("--results", type=Path, default=ROOT / "tests" / "benchmarks" / "results")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    if args.replay.exists():
        data, source = load_replay(args.replay), str(args.replay)
    else:
        data, source = collect_random(args.collect, 0), f"{args.collect} random pushes (no {args.replay})"
    episode = episodes_of(data)
    print(f"data: {source}: {len(data['actions'])} transitions, {episode[-1] + 1} episodes")
    out: dict[str, Any] = {"source": source, "transitions": len(data["actions"]), "answers": args.answers,
                           "per_session": args.per_session, "methods": [], "features": []}
    if "methods" in args.parts:
        print(f"\nA. {args.answers} answers in sessions of {args.per_session}, over the same transitions")
        print(f"{'inputs':<13} {'teacher':<8} {'method':<11} {'pairs':>7} {'wrong pairs':>12} {'held-out acc.':>15} "
              f"{'reward acc.':>15} {'step corr.':>15}")
        for inputs, teacher, method in itertools.product(args.inputs, args.teachers, args.methods):
            rows = [run_method(data, episode, method, teacher, s, args.answers, args.per_session, inputs)
                    for s in args.seeds]
            out["methods"].extend(rows)
            print(f"{inputs:<13} {teacher:<8} {method:<11} {np.mean([r['pairs'] for r in rows]):>7.0f} "
                  f"{_mean_std(rows, 'wrong_pair_fraction'):>12} {_mean_std(rows, 'heldout_accuracy'):>15} "
                  f"{_mean_std(rows, 'reward_accuracy'):>15} {_mean_std(rows, 'step_correlation'):>15}",
                  flush=True)
    if "features" in args.parts:
        print(f"\nB. {args.answers} pairwise answers over random windows: reward-model inputs")
        for features in ("s,a", "s,a,s'-s"):
            rows = [run_features(data, episode, features, s, args.answers) for s in args.seeds]
            out["features"].extend(rows)
            print(f"{features:<10} reward acc. {_mean_std(rows, 'reward_accuracy')}   "
                  f"step corr. {_mean_std(rows, 'step_correlation')}", flush=True)
    args.results.mkdir(parents=True, exist_ok=True)
    name = "reward_learning.json" if args.inputs == ["state_action"] else f"reward_learning_{'_'.join(args.inputs)}.json"
    (args.results / name).write_text(json.dumps(out, indent=1))
    print(f"wrote {args.results / name}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
