"""Benchmark: what 200, 400 and 800 answers buy the reward model, by method, teacher and protocol.

Run: ``.venv/bin/python tests/benchmarks/bench_reward_learning.py [--replay CKPT] [--seeds 0 1 2]``
(also ``seqrank bench reward_learning``). It takes out the RL loop to see the labelling alone:
every method answers over the same fixed set of transitions, so a difference in the reward model
comes from the pairs the method produces, not from the policy that produced the segments.

Data: the DQN replay of a ``seqrank train`` checkpoint (default: the root pre-training of seed 0
from ``bench_table4.py``/``bench_train.py``, 20,000 pushes on ``nominal``), or ``--collect N``
pushes of a random policy when there is no checkpoint.

Part A (``methods``): for pairwise, sequential, root and insertion, with the oracle teacher and
B-Pref's mistake teacher (10 % flipped), the real :class:`~seqrank_core.preferences.PreferenceCollector`
answers 800 queries in sessions of 40 (a fresh ranking per session, the reward model retrained
after each, as in the Table 4 fine-tuning). At 200, 400 and 800 answers (``--checkpoints``) it
reports, for the model trained on exactly those answers:

- **reward accuracy**: over 2,000 fixed random pairs of H-step windows of the data whose true
  returns differ (the same windows for every method and teacher of a seed), how often r_hat
  orders them as the true return does;
- **ordinary accuracy**: the same over the pairs where neither window holds a terminal step
  (no success, no block off the table), the pairs that say something about pushing well
  rather than "a success beats no success";
- **bits per answer**: the entropy of the answer (defender wins / challenger wins / equal)
  given its position in the session, estimated from the answer frequencies at each position
  pooled over the run's sessions. A pairwise answer over random windows is close to 1 bit;
  root's defender is the running best, so a challenger wins at position i with probability
  about 1/(i+1) and its answers are predictable;
- **wrong-pair rate**: the labelled pairs (answers and closure) that contradict the true return;
- **pairs per answer** and **distinct defenders per 10 answers** (the operator's burden: root
  keeps one defender, insertion moves it every answer);
- the held-out accuracy and the per-step correlation of r_hat with the true reward.

``--protocol`` picks the training protocol, the same for every method: ``default`` (the
shipped ``CollectorConfig``: early stop on the accuracy over all training pairs, held-out pairs
drawn from the closure) or ``fair`` (early stop on the teacher's direct answers,
``stop_on='answers'``, and whole sessions held out, ``holdout_by='session'``, so a method with
many implied pairs neither stops sooner nor scores its held-out accuracy on pairs that share
segments with its training pairs).

``--variants`` names reward-model and collector settings compared on the same protocol
(``VARIANTS``): ``base`` (the shipped: one model, uniform challengers, a fresh Adam and a refitted
normalisation per training), ``ens3`` (an ensemble of 3), ``ens3_disagree`` (3 members and the
challenger chosen by their disagreement, ``challenger_selection='disagreement'``), ``ens3_pref``
and ``ens3_logit`` (the same, scored on the comparison against the defender: B-Pref's std of the
preference probability, imitation's std of the return difference), ``keepopt``
(``keep_optimizer``: one Adam over the run), ``norm_first`` (``normalization='first_train'``),
``confirm25``/``confirm50`` (a quarter or half of the answers held and re-asked,
``confirm_fraction``; the confirmations count against the same answer budget), ``robust10``
(the noise-robust Bradley-Terry loss, ``label_noise=0.1``), ``carry`` (``carry_ranking``: one
ranking over the run instead of a fresh one per session; not with the ``fair`` protocol, whose
held-out sessions need fresh rankings), ``carry_max200`` and ``carry_max40`` (insertion only: the
carried list bounded to 200 or 40 segments, the oldest evicted; in 800 answers an unbounded list
reaches about 140, so only the bound of 40 evicts).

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
METHODS = ("pairwise", "sequential", "root", "insertion")
PROTOCOLS = {"default": {}, "fair": {"stop_on": "answers", "holdout_by": "session"}}
#: name -> (CollectorConfig fields, RewardModelConfig fields)
VARIANTS: dict[str, tuple[dict[str, Any], dict[str, Any]]] = {
    "base": ({}, {}),
    "ens3": ({}, {"ensemble_size": 3}),
    "ens3_disagree": ({"challenger_selection": "disagreement"}, {"ensemble_size": 3}),
    "ens3_pref": ({"challenger_selection": "disagreement_pref"}, {"ensemble_size": 3}),
    "ens3_logit": ({"challenger_selection": "disagreement_logit"}, {"ensemble_size": 3}),
    "keepopt": ({}, {"keep_optimizer": True}),
    "norm_first": ({}, {"normalization": "first_train"}),
    "ens3_keep_norm": ({}, {"ensemble_size": 3, "keep_optimizer": True, "normalization": "first_train"}),
    "confirm25": ({"confirm_fraction": 0.25}, {}),
    "confirm50": ({"confirm_fraction": 0.5}, {}),
    "robust10": ({}, {"label_noise": 0.1}),
    "carry": ({"carry_ranking": True}, {}),
    "carry_max200": ({"carry_ranking": True, "insertion_max_list": 200}, {}),
    "carry_max40": ({"carry_ranking": True, "insertion_max_list": 40}, {}),
}
N_EVAL_PAIRS = 2000


def eval_windows(data: dict[str, np.ndarray], episode: np.ndarray, seed: int) -> dict[str, np.ndarray]:
    """Fixed evaluation pairs for a seed: 2 x N_EVAL_PAIRS random H-step windows inside one
    episode each (pairs with equal true returns dropped), and whether each pair is ordinary."""
    n = len(data["actions"])
    starts = np.flatnonzero(episode[: n - H + 1] == episode[H - 1:])
    rng = np.random.default_rng([seed, 7])
    idx = rng.choice(starts, 4 * N_EVAL_PAIRS)
    rows = idx[:, None] + np.arange(H)[None]
    ret = data["true_rewards"][rows].sum(1)
    terminal = data["dones"][rows].astype(bool).any(1)
    left, right = np.arange(0, len(idx), 2), np.arange(1, len(idx), 2)
    keep = np.flatnonzero(np.abs(ret[left] - ret[right]) > 1e-9)[:N_EVAL_PAIRS]
    left, right = left[keep], right[keep]
    return {"obs": data["observations"][rows].astype(np.float32), "act": data["actions"][rows].astype(np.int64),
            "nxt": data["next_observations"][rows].astype(np.float32), "ret": ret, "left": left, "right": right,
            "ordinary": ~(terminal[left] | terminal[right])}


def window_accuracy(collector: PreferenceCollector, ev: dict[str, np.ndarray]) -> tuple[float, float]:
    """(accuracy over all eval pairs, over the ordinary ones) of the collector's reward model."""
    pred = collector.reward_model.segment_returns(ev["obs"], ev["act"], None, ev["nxt"])
    ok = np.sign(pred[ev["left"]] - pred[ev["right"]]) == np.sign(ev["ret"][ev["left"]] - ev["ret"][ev["right"]])
    return float(ok.mean()), float(ok[ev["ordinary"]].mean()) if ev["ordinary"].any() else math.nan


def answer_entropy_bits(outcomes: dict[int, list[int]]) -> float:
    """Mean over answers of the entropy (bits) of the answer at its session position, from the
    outcome frequencies at each position (``outcomes[position] = [outcome, ...]``)."""
    total, n = 0.0, 0
    for values in outcomes.values():
        counts = np.bincount(values, minlength=3).astype(float)
        p = counts[counts > 0] / counts.sum()
        total += float(-(p * np.log2(p)).sum()) * len(values)
        n += len(values)
    return total / n if n else math.nan


def answer_outcomes(collector: PreferenceCollector) -> dict[int, list[int]]:
    """Outcome of every non-skip answer by its position in its session: 0 the defender won,
    1 the challenger won, 2 equal."""
    from seqrank_core.segments import Label

    by_pos: dict[int, list[int]] = {}
    position: dict[int, int] = {}
    for record in collector.answers:
        k = position.get(record.session, 0)
        position[record.session] = k + 1
        label = record.relative_label()
        if label == Label.SKIP:
            continue
        by_pos.setdefault(k, []).append({Label.LEFT: 0, Label.RIGHT: 1}.get(label, 2))
    return by_pos


def distinct_defenders_per_10(collector: PreferenceCollector) -> float:
    """Mean number of distinct defender segments over consecutive blocks of 10 answers."""
    defenders = [r.defender_id for r in collector.answers]
    blocks = [len(set(defenders[i:i + 10])) for i in range(0, len(defenders) - 9, 10)]
    return float(np.mean(blocks)) if blocks else math.nan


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
               answers: int, per_session: int, inputs: str = "potential", protocol: str = "default",
               checkpoints: tuple[int, ...] = (200, 400, 800), ev: dict[str, np.ndarray] | None = None,
               extra: dict[str, Any] | None = None, variant: str = "base") -> list[dict[str, Any]]:
    """One collector over the data; a result row at every checkpoint (answers) reached.
    ``extra``: more CollectorConfig fields; ``variant``: a name of ``VARIANTS``."""
    collector_extra, reward_extra = VARIANTS[variant]
    config = CollectorConfig(method=method, answers_per_update=per_session, reward_seed=seed,
                             segment=SegmentConfig(length=H, capacity_steps=len(data["actions"]), pad_terminal=True),
                             reward=RewardModelConfig(inputs=inputs, **reward_extra), **PROTOCOLS[protocol],
                             **{**collector_extra, **(extra or {})})
    collector = PreferenceCollector(data["observations"].shape[1], 8, config, rng=np.random.default_rng(seed))
    feed(collector, data, episode)
    teacher = make_teacher(teacher_name)
    teacher.update_margin(collector.replay.mean_episode_return(), H, 50)
    rng = np.random.default_rng([seed, 1])
    ev = eval_windows(data, episode, seed) if ev is None else ev
    wanted = sorted(c for c in checkpoints if c <= answers)
    rows: list[dict[str, Any]] = []
    t0 = time.perf_counter()
    while wanted:
        result = collector.answer_with(teacher, rng)
        if result is None or not result.accepted:
            break
        if collector.feedback_count != wanted[0]:
            continue
        wanted.pop(0)
        if collector.status().session_answers != 0:  # a checkpoint must fall on a session end
            raise ValueError(f"checkpoint {collector.feedback_count} is not a multiple of --per-session")
        status = collector.status()
        pairs = collector.labelled_pairs()
        ret = {sid: collector.segment(sid).true_return() for a, b, _ in pairs for sid in (a, b)}
        wrong = sum(1 for a, b, target in pairs
                    if target != 0.5 and ret[a] != ret[b] and (ret[a] > ret[b]) != (target > 0.5))
        acc, ordinary = window_accuracy(collector, ev)
        r_hat = collector.reward_fn(data["observations"], data["actions"].astype(np.int64), data["next_observations"])
        rows.append({"method": method, "teacher": teacher_name, "inputs": inputs, "protocol": protocol,
                     "variant": variant, "seed": seed, "answers": status.feedback_count, "pairs": status.pair_count,
                     "pairs_per_answer": status.pair_count / max(status.feedback_count, 1),
                     "wrong_pair_fraction": wrong / max(len(pairs), 1), "conflicts": status.conflict_count,
                     "heldout_accuracy": status.heldout_accuracy, "reward_accuracy": acc,
                     "ordinary_accuracy": ordinary, "bits_per_answer": answer_entropy_bits(answer_outcomes(collector)),
                     "distinct_defenders_per_10": distinct_defenders_per_10(collector),
                     "step_correlation": float(np.corrcoef(r_hat, data["true_rewards"])[0, 1]),
                     "wall_s": time.perf_counter() - t0, **(extra or {})})
    return rows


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


def _job(payload: tuple) -> list[dict[str, Any]]:
    data, episode, combo, seed, args = payload
    protocol, inputs, variant, teacher, method = combo
    torch.set_num_threads(1)
    return run_method(data, episode, method, teacher, seed, args.answers, args.per_session, inputs, protocol,
                      tuple(args.checkpoints), variant=variant)


def _job_key(combo: tuple, seed: int, args: argparse.Namespace) -> str:
    return json.dumps([list(combo), seed, args.answers, args.per_session, sorted(args.checkpoints),
                       str(args.replay) if args.replay.exists() else f"collect {args.collect}"])


def _run_jobs(data: dict[str, np.ndarray], episode: np.ndarray, jobs: list, args: argparse.Namespace) -> list:
    """Every job's rows, in job order. Each finished job is appended to ``args.cache`` (JSON
    lines) at once, and a job found there is not run again: an interrupted grid resumes."""
    done: dict[str, list[dict[str, Any]]] = {}
    if args.cache and args.cache.exists():
        for line in args.cache.read_text().splitlines():
            if line.strip():
                entry = json.loads(line)
                done[entry["key"]] = entry["rows"]
    keys = [_job_key(combo, seed, args) for combo, seed in jobs]
    todo = [(i, (data, episode, combo, seed, args)) for i, ((combo, seed), key) in enumerate(zip(jobs, keys))
            if key not in done]
    print(f"{len(jobs) - len(todo)} of {len(jobs)} runs from {args.cache}, {len(todo)} to run", flush=True)

    def record(i: int, rows: list[dict[str, Any]]) -> None:
        done[keys[i]] = rows
        if args.cache:
            args.cache.parent.mkdir(parents=True, exist_ok=True)
            with args.cache.open("a") as f:
                f.write(json.dumps({"key": keys[i], "rows": rows}) + "\n")
        print(f"  done {len(done)}/{len(jobs)}: {jobs[i][0]} seed {jobs[i][1]}", flush=True)

    if args.parallel <= 1:
        for i, payload in todo:
            record(i, _job(payload))
    else:
        import multiprocessing

        with multiprocessing.get_context("spawn").Pool(args.parallel) as pool:
            for i, rows in pool.imap_unordered(_indexed_job, todo, chunksize=1):
                record(i, rows)
    return [done[k] for k in keys]


def _indexed_job(item: tuple) -> tuple[int, list[dict[str, Any]]]:
    i, payload = item
    return i, _job(payload)


def _mean_std(rows: list[dict[str, Any]], key: str) -> str:
    v = np.array([r[key] for r in rows if r[key] is not None and math.isfinite(r[key])])
    return f"{v.mean():.3f} ± {v.std():.3f}" if len(v) else "-"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--replay", type=Path, default=ROOT / "runs" / "bench_train" / "true_s0" / "checkpoint.pt",
                        help="a `seqrank train --save-replay true` checkpoint whose DQN replay is the data "
                             "(default: the true-reward pre-training of seed 0 of bench_train.py)")
    parser.add_argument("--collect", type=int, default=5000, help="random pushes when --replay does not exist")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    parser.add_argument("--answers", type=int, default=800)
    parser.add_argument("--checkpoints", type=int, nargs="+", default=[200, 400, 800],
                        help="answer counts to report at (multiples of --per-session)")
    parser.add_argument("--per-session", type=int, default=40)
    parser.add_argument("--methods", nargs="+", default=list(METHODS), choices=METHODS)
    parser.add_argument("--teachers", nargs="+", default=["oracle", "mistake"])
    parser.add_argument("--protocols", nargs="+", default=["default"], choices=list(PROTOCOLS))
    parser.add_argument("--parts", nargs="+", default=["methods", "features"], choices=["methods", "features"])
    parser.add_argument("--inputs", nargs="+", default=["potential"], choices=["state_action", "potential"],
                        help="reward-model input forms of part A (RewardModelConfig.inputs)")
    parser.add_argument("--variants", nargs="+", default=["base"], choices=list(VARIANTS),
                        help="reward-model / collector settings of part A (VARIANTS in this file)")
    parser.add_argument("--parallel", type=int, default=1, help="runs at once (worker processes)")
    parser.add_argument("--results", type=Path, default=ROOT / "tests" / "benchmarks" / "results")
    parser.add_argument("--tag", default="", help="suffix of the JSON file name")
    parser.add_argument("--cache", type=Path, default=None,
                        help="JSON-lines file of finished runs, appended as they end and reused "
                             "(default: <results>/reward_learning[_TAG].runs.jsonl; 'none' disables)")
    args = parser.parse_args(argv)
    if args.cache is None:
        args.cache = args.results / f"reward_learning{'_' + args.tag if args.tag else ''}.runs.jsonl"
    elif str(args.cache) == "none":
        args.cache = None
    torch.set_num_threads(1)
    if args.replay.exists():
        data, source = load_replay(args.replay), str(args.replay)
    else:
        data, source = collect_random(args.collect, 0), f"{args.collect} random pushes (no {args.replay})"
    episode = episodes_of(data)
    print(f"data: {source}: {len(data['actions'])} transitions, {episode[-1] + 1} episodes")
    out: dict[str, Any] = {"source": source, "transitions": len(data["actions"]), "answers": args.answers,
                           "per_session": args.per_session, "checkpoints": args.checkpoints,
                           "methods": [], "features": []}
    if "methods" in args.parts:
        print(f"\nA. answers in sessions of {args.per_session}, over the same transitions; mean ± std over "
              f"seeds {args.seeds}")
        print(f"{'protocol':<8} {'inputs':<10} {'variant':<15} {'teacher':<8} {'method':<10} {'answers':>7} {'pairs/ans':>9} "
              f"{'wrong pairs':>13} {'bits/ans':>8} {'defenders/10':>12} {'reward acc.':>13} {'ordinary acc.':>13}")
        combos = list(itertools.product(args.protocols, args.inputs, args.variants, args.teachers, args.methods))
        jobs = [(c, s) for c in combos for s in args.seeds]
        results = _run_jobs(data, episode, jobs, args)
        for combo in combos:
            rows = [r for (c, _), rs in zip(jobs, results) if c == combo for r in rs]
            out["methods"].extend(rows)
            protocol, inputs, variant, teacher, method = combo
            for n in args.checkpoints:
                at = [r for r in rows if r["answers"] == n]
                if not at:
                    continue
                print(f"{protocol:<8} {inputs:<10} {variant:<15} {teacher:<8} {method:<10} {n:>7} "
                      f"{np.mean([r['pairs_per_answer'] for r in at]):>9.2f} "
                      f"{_mean_std(at, 'wrong_pair_fraction'):>13} {np.mean([r['bits_per_answer'] for r in at]):>8.2f} "
                      f"{np.mean([r['distinct_defenders_per_10'] for r in at]):>12.1f} "
                      f"{_mean_std(at, 'reward_accuracy'):>13} {_mean_std(at, 'ordinary_accuracy'):>13}", flush=True)
    if "features" in args.parts:
        print(f"\nB. {args.answers} pairwise answers over random windows: reward-model inputs")
        for features in ("s,a", "s,a,s'-s"):
            rows = [run_features(data, episode, features, s, args.answers) for s in args.seeds]
            out["features"].extend(rows)
            print(f"{features:<10} reward acc. {_mean_std(rows, 'reward_accuracy')}   "
                  f"step corr. {_mean_std(rows, 'step_correlation')}", flush=True)
    args.results.mkdir(parents=True, exist_ok=True)
    name = f"reward_learning{'_' + args.tag if args.tag else ''}.json"
    (args.results / name).write_text(json.dumps(out, indent=1))
    print(f"wrote {args.results / name}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
