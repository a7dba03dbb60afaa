"""The in-process RLHF loop: artefacts, PEBBLE relabelling, oracle learning, fine-tuning, CLI.

In-process runs use the toy :class:`PointPushEnv` (no MuJoCo); the CLI test runs
``python -m seqrank_cli.main train`` as a subprocess on the real sim.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch

from seqrank_core.dqn import DQNAgent, DQNConfig
from seqrank_core.reward_model import RewardModel, RewardModelConfig
from seqrank_core.preferences import CollectorConfig, PreferenceCollector
from seqrank_core.teachers import make_teacher
from seqrank_core.training import TrainConfig, load_checkpoint, reward_accuracy, train
from tests.core.test_dqn import PointPushEnv

torch.set_num_threads(1)
ROOT = Path(__file__).resolve().parents[2]

_SMALL_DQN = DQNConfig(hidden_sizes=(64, 64), learning_rate=1e-3, batch_size=64, learning_starts=300,
                       target_update_interval=200, exploration_fraction=0.5)


def _config(tmp_path: Path, **changes: Any) -> TrainConfig:
    base: dict[str, Any] = dict(
        steps=600, out_dir=str(tmp_path / "run"), feedback_start=100, feedback_interval=100,
        answers_per_session=5, feedback_budget=25, eval_interval=300, eval_episodes=5,
        final_eval_episodes=10, checkpoint_interval=300, success_window=10, dqn=_SMALL_DQN,
        reward_model=RewardModelConfig(hidden=32, max_epochs=50), eval_workers=0, env_worker=False, envs=1,
    )
    base.update(changes)
    return TrainConfig(**base)


def _strict_json(path: Path) -> dict[str, Any]:
    def refuse(name: str) -> None:
        raise ValueError(f"metrics.json contains {name}")

    return json.loads(path.read_text(), parse_constant=refuse)


def test_learned_run_writes_artefacts_and_relabels_replay_with_reward_model(tmp_path: Path) -> None:
    config = _config(tmp_path)
    metrics = train(config, env_factory=PointPushEnv, progress=False)
    out = Path(config.out_dir)

    assert _strict_json(out / "metrics.json")["summary"] == metrics["summary"]
    assert (out / "learning_curve.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert (out / "checkpoints" / "step_000300.pt").exists()

    s = metrics["summary"]
    # Sessions at steps 100..500 of 5 answers each exhaust the budget of 25.
    assert s["answers"] == 25 and s["reward_model_version"] == 5
    assert s["pairs"] >= s["answers"]  # root: every strict answer yields at least one pair
    assert [u["step"] for u in metrics["reward_updates"]] == [100, 200, 300, 400, 500]
    episodes = metrics["episodes"]
    assert len({len(v) for v in episodes.values()}) == 1 and s["episodes"] == len(episodes["step"])
    assert sum(episodes["length"]) <= config.steps and episodes["answers"] == sorted(episodes["answers"])
    assert [e["step"] for e in metrics["evaluations"]] == [300, 600]
    assert 0.0 <= s["reward_accuracy"] <= 1.0 and s["final_mean_length"] >= 1

    # PEBBLE: every stored training reward equals the final reward model's r_hat(s, a) divided by
    # its std over the replay (default ``scale``: no shift, the absorbing padding pins the zero),
    # while the true rewards are kept alongside.
    ckpt = load_checkpoint(out / "checkpoint.pt")
    model = RewardModel.from_bytes(ckpt["reward_model"])
    replay = ckpt["dqn"]["replay"]
    obs, actions = replay["observations"].numpy(), replay["actions"].numpy()
    last = metrics["reward_updates"][-1]
    assert last["reward_mean"] == 0.0 and last["reward_std"] > 0 and math.isfinite(last["reward_raw_mean"])
    expected = (model.step_rewards(obs, actions) - last["reward_mean"]) / last["reward_std"]
    np.testing.assert_allclose(replay["rewards"].numpy(), expected, atol=1e-4)
    assert len(actions) == config.steps and np.isfinite(replay["true_rewards"].numpy()).all()
    assert not np.allclose(replay["rewards"].numpy(), replay["true_rewards"].numpy())


def test_reward_accuracy_measures_agreement_with_the_true_return() -> None:
    env = PointPushEnv(seed=3)
    rng = np.random.default_rng(3)
    # The toy task needs a few hundred answers before r_hat generalises beyond its labelled windows.
    config = CollectorConfig(method="pairwise", answers_per_update=300,
                             reward=RewardModelConfig(hidden=32, max_epochs=100))
    collector = PreferenceCollector(6, 8, config, rng=np.random.default_rng(0))
    assert math.isnan(reward_accuracy(collector, rng))  # no reward model yet
    for episode in range(40):
        obs, _ = env.reset(seed=episode)
        for step in range(50):
            action = int(rng.integers(8))
            nxt, _, terminated, truncated, info = env.step(action)
            collector.add_transition(episode, step, obs, action, float(info["true_reward"]))
            obs = nxt
            if terminated or truncated:
                collector.end_episode(episode, terminated, nxt)
                break
    teacher = make_teacher("oracle")
    for _ in range(300):
        assert collector.answer_with(teacher, rng).accepted
    assert collector.reward_model_version == 1
    trained = reward_accuracy(collector, np.random.default_rng(1), n_pairs=500)
    assert trained > 0.6
    # The same model with its sign flipped orders (almost) every pair the other way.
    with torch.no_grad():
        for member in collector.reward_model.members:
            member.head.weight.neg_()
            member.head.bias.neg_()
    flipped = reward_accuracy(collector, np.random.default_rng(1), n_pairs=500)
    assert flipped < 0.4 and abs(trained + flipped - 1.0) < 0.05


def test_oracle_reward_dqn_learns_toy_push(tmp_path: Path) -> None:
    config = _config(tmp_path, steps=3000, reward="true", eval_interval=0, checkpoint_interval=0,
                     final_eval_episodes=50)
    metrics = train(config, env_factory=PointPushEnv, progress=False)
    assert metrics["summary"]["answers"] == 0 and metrics["reward_updates"] == []
    # A uniform-random policy succeeds in about 18 % of these episodes.
    assert metrics["summary"]["final_success_rate"] >= 0.7


def test_init_fine_tunes_pretrained_dqn_with_fresh_reward_model(tmp_path: Path) -> None:
    pre = train(_config(tmp_path / "pre", steps=400, reward="true"), env_factory=PointPushEnv, progress=False)
    assert pre["summary"]["steps"] == 400
    init = tmp_path / "pre" / "run" / "checkpoint.pt"
    # Feedback starts after the run ends: no reward model ever exists, so no gradient step may
    # touch the pre-trained network (learned mode trains only on a trained reward model).
    for init_replay, replay_size in ((False, 200), (True, 600)):
        config = _config(tmp_path / f"ft{init_replay}", steps=200, init=str(init), init_replay=init_replay,
                         feedback_start=10_000, profile="real")
        metrics = train(config, env_factory=PointPushEnv, progress=False)
        assert metrics["summary"]["reward_model_version"] == 0
        before = DQNAgent.from_checkpoint(init)
        after = load_checkpoint(Path(config.out_dir) / "checkpoint.pt")["dqn"]
        probe = np.random.default_rng(0).normal(size=(16, 6)).astype(np.float32)
        tuned = DQNAgent(6, 8, _SMALL_DQN)
        tuned.load_state_dict(after)
        np.testing.assert_allclose(tuned.q_values(probe), before.q_values(probe))
        assert len(tuned.buffer) == replay_size


def test_init_reward_model_warm_starts_the_reward_model_and_the_learner_acts_on_it(tmp_path: Path) -> None:
    """--init-reward-model: the fine-tuning run's first reward model is the pre-training's (v1,
    the same per-step rewards), the learner relabels with it from the first push, and the
    sessions continue it; without the flag the run starts from a fresh model, as the paper's
    fine-tuning does. A true-reward checkpoint has no model to warm-start from: a clear error."""
    from seqrank_core.training import init_reward_model

    pre = train(_config(tmp_path / "pre", steps=300, feedback_start=50, feedback_interval=50,
                        answers_per_session=10, feedback_budget=40), env_factory=PointPushEnv, progress=False)
    assert pre["summary"]["reward_model_version"] >= 1
    init = tmp_path / "pre" / "run" / "checkpoint.pt"
    warm = init_reward_model(init)
    seen: list[tuple[int, int]] = []
    probe = np.random.default_rng(0).normal(size=(32, 6)).astype(np.float32)
    actions = np.arange(32) % 8

    def on_step(step, learner, service):
        if step == 1:
            np.testing.assert_allclose(service.reward_model.step_rewards(probe, actions, probe + 0.01),
                                       warm.step_rewards(probe, actions, probe + 0.01))
        seen.append((learner.reward_model_version, service.collector.feedback_count))

    config = _config(tmp_path / "ft", steps=120, init=str(init), init_reward_model=True, feedback_start=60,
                     feedback_interval=50, answers_per_session=10, feedback_budget=20, profile="real")
    metrics = train(config, env_factory=PointPushEnv, on_step=on_step, progress=False)
    assert seen[0] == (1, 0)  # the pre-training's model before any answer of this run
    assert metrics["summary"]["reward_model_version"] >= 2  # sessions trained on top of it
    fresh_seen: list[int] = []
    fresh = _config(tmp_path / "fresh", steps=40, init=str(init), feedback_start=10_000, profile="real")
    train(fresh, env_factory=PointPushEnv, on_step=lambda s, l, v: fresh_seen.append(l.reward_model_version),
          progress=False)
    assert set(fresh_seen) == {0}
    true_run = train(_config(tmp_path / "true", steps=50, reward="true"), env_factory=PointPushEnv, progress=False)
    assert true_run["summary"]["steps"] == 50
    with pytest.raises(ValueError, match="holds no reward model"):
        init_reward_model(tmp_path / "true" / "run" / "checkpoint.pt")
    with pytest.raises(ValueError, match="needs init"):
        TrainConfig(init_reward_model=True)


@pytest.mark.parametrize(
    "changes, bad",
    [({"reward": "oracle"}, "oracle"), ({"method": "tree"}, "tree"), ({"teacher": "sage"}, "sage"),
     ({"teacher_gamma": 0.0}, "0.0"), ({"segment_length": 0}, "0"), ({"steps": 0}, "0"),
     ({"reward_normalization": "minmax"}, "minmax")],
)
def test_config_rejects_bad_values(changes: dict[str, Any], bad: str) -> None:
    with pytest.raises(ValueError, match=bad):
        TrainConfig(**changes)


def test_config_round_trips_and_warns_on_partial_session() -> None:
    config = TrainConfig(dqn=DQNConfig(hidden_sizes=(32,)), teacher="stochastic", teacher_beta=2.0)
    assert TrainConfig.from_dict(json.loads(json.dumps(config.to_dict()))) == config
    assert config.teacher_config().teacher_beta == 2.0
    with pytest.warns(UserWarning, match="multiple"):
        TrainConfig(feedback_budget=30, answers_per_session=20)


def test_cli_parser_does_not_import_torch() -> None:
    code = ("import sys; from seqrank_cli.main import build_parser; build_parser(); "
            "assert 'torch' not in sys.modules, 'seqrank --help would import torch'")
    subprocess.run([sys.executable, "-c", code], cwd=ROOT, check=True, timeout=60)


def test_cli_train_runs_end_to_end_on_the_sim(tmp_path: Path) -> None:
    """~300 steps of RLHF with root comparison on the MuJoCo sim, through `seqrank train`."""
    pytest.importorskip("mujoco")
    out = tmp_path / "cli"
    cmd = [sys.executable, "-m", "seqrank_cli.main", "train", "--steps", "300", "--method", "root",
           "--teacher", "oracle", "--profile", "nominal", "--out", str(out), "--feedback-start", "100",
           "--feedback-interval", "100", "--answers-per-session", "5", "--feedback-budget", "15",
           "--eval-interval", "0", "--final-eval-episodes", "2", "--checkpoint-interval", "0",
           "--dqn-learning-starts", "50", "--dqn-hidden-sizes", "64", "64", "--reward-model-hidden", "64",
           "--no-progress", "--json"]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    summary = json.loads(proc.stdout.strip().splitlines()[-1])
    assert summary["steps"] == 300 and summary["answers"] == 15 and summary["reward_model_version"] == 3
    metrics = _strict_json(out / "metrics.json")
    assert metrics["config"]["dqn"]["hidden_sizes"] == [64, 64]
    assert len(metrics["episodes"]["step"]) == summary["episodes"] > 0
    assert (out / "learning_curve.png").stat().st_size > 0 and (out / "checkpoint.pt").exists()
    assert math.isfinite(metrics["summary"]["wall_time_s"])


def test_cli_refuses_bad_flag_value_with_message(tmp_path: Path) -> None:
    proc = subprocess.run([sys.executable, "-m", "seqrank_cli.main", "train", "--reward", "oracle",
                           "--out", str(tmp_path)], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and "'oracle'" in proc.stderr


def test_evaluations_beside_training_equal_inline_ones(tmp_path: Path) -> None:
    """The evaluation worker (a second core) sees the policy as it was at each evaluation step:
    the same figures as evaluating inline, and the training itself is untouched by it."""
    inline = train(_config(tmp_path / "a", reward="true", steps=500, eval_interval=200, eval_workers=0),
                   env_factory=PointPushEnv, progress=False)
    beside = train(_config(tmp_path / "b", reward="true", steps=500, eval_interval=200, eval_workers=1),
                   env_factory=PointPushEnv, progress=False)
    assert [e["step"] for e in beside["evaluations"]] == [200, 400, 500]
    assert beside["evaluations"] == inline["evaluations"]
    assert beside["episodes"] == inline["episodes"]


def test_a_run_with_the_potential_reward_model_relabels_with_next_states(tmp_path: Path) -> None:
    """inputs='potential': segments carry next states, the replay is relabelled with
    r_hat(s, a, s'), and a closed loop in the replay earns no more than the step bound."""
    cfg = _config(tmp_path, reward_model=RewardModelConfig(hidden=32, max_epochs=50, inputs="potential",
                                                            step_bound=0.1))
    seen = {}
    train(cfg, env_factory=PointPushEnv, progress=False,
          on_step=lambda step, learner, service: seen.update(learner=learner))
    learner = seen["learner"]
    assert learner.reward_model_version == 5 and learner.reward_model.needs_next_observations
    buf = learner.agent.buffer
    n = len(buf)
    raw = learner.reward_model.step_rewards(buf.observations[:n], buf.actions[:n], buf.next_observations[:n])
    np.testing.assert_allclose(buf.rewards[:n], (raw - learner.reward_mean) / learner.reward_std, rtol=1e-5, atol=1e-5)
    # There and back again: pushes k and k+4 cancel in position, and so do their potentials.
    s0 = buf.observations[0]
    there = s0.copy()
    there[:2] += 0.05
    there[4:6] -= 0.05
    loop = learner.reward_model.step_rewards(np.stack([s0, there]), np.array([1, 5]), np.stack([there, s0]))
    assert abs(float(loop.sum())) <= 2 * 0.1 + 1e-5


def test_the_env_worker_runs_the_same_pushes(tmp_path: Path) -> None:
    """With no gradient step in the run the overlap changes nothing: the env in its worker
    process makes exactly the episodes of the env in process (same seeds, same actions)."""
    common = dict(reward="true", steps=300, eval_interval=0, dqn=dataclasses.replace(_SMALL_DQN, learning_starts=10_000))
    inline = train(_config(tmp_path / "a", env_worker=False, **common), env_factory=PointPushEnv, progress=False)
    worker = train(_config(tmp_path / "b", env_worker=True, **common), env_factory=PointPushEnv, progress=False)
    assert worker["episodes"] == inline["episodes"] and len(inline["episodes"]["step"]) > 3
    # With gradient steps it still learns (one step of policy lag).
    learning = train(_config(tmp_path / "c", env_worker=True, reward="true", steps=900), env_factory=PointPushEnv,
                     progress=False)
    assert learning["summary"]["final_success_rate"] >= 0.5


def test_two_envs_side_by_side_run_the_same_pushes_in_workers_and_in_process(tmp_path: Path) -> None:
    """``envs=2``: the two envs in their workers make exactly the episodes of the two envs in
    process; both envs' episodes reach the metrics and the preference replay, interleaved, under
    ids of their own; ``steps`` counts the transitions of both."""
    common = dict(steps=301, envs=2, eval_interval=0, checkpoint_interval=0,
                  dqn=dataclasses.replace(_SMALL_DQN, learning_starts=10_000))
    seen: dict[str, Any] = {}

    def look(step: int, learner: Any, service: Any) -> None:
        seen["steps"], seen["episodes"] = step, set(service.collector.replay._episodes)

    inline = train(_config(tmp_path / "a", env_worker=False, **common), env_factory=PointPushEnv,
                   progress=False, on_step=look)
    worker = train(_config(tmp_path / "b", env_worker=True, **common), env_factory=PointPushEnv, progress=False)
    assert worker["episodes"] == inline["episodes"]
    ends = inline["episodes"]["step"]
    assert seen["steps"] == 301 and len(ends) >= 6 and ends == sorted(ends)
    # Both envs ran, side by side: their 50-step episodes end one transition apart, and the
    # 301st transition (a last round of one env) opened episode 6 of env 0. The replay holds every
    # episode under the id of its start.
    assert ends[:2] == [99, 100] and sum(inline["episodes"]["length"]) == 300
    assert seen["episodes"] == set(range(len(ends) + 1))
    # Sessions follow the transitions of both envs: at 100, 200 and 300, 5 answers each.
    assert inline["summary"]["answers"] == 15


def test_two_envs_learn_the_task(tmp_path: Path) -> None:
    learning = train(_config(tmp_path, env_worker=True, envs=2, reward="true", steps=900), env_factory=PointPushEnv,
                     progress=False)
    assert learning["summary"]["final_success_rate"] >= 0.5
    with pytest.raises(ValueError, match="envs"):
        _config(tmp_path, envs=0)


def test_a_run_with_confirming_re_asks_and_a_carried_bounded_list(tmp_path: Path) -> None:
    """``--confirm-fraction`` and ``--insertion-max-list`` reach the collector; the loop answers
    the confirming queries like any other, sessions keep their N answers and the budget holds."""
    config = _config(tmp_path, steps=400, method="insertion", carry_ranking=True, insertion_max_list=6,
                     confirm_fraction=1.0, answers_per_session=6, feedback_budget=18, teacher="mistake",
                     teacher_eps_mistake=0.3, eval_interval=0, checkpoint_interval=0, final_eval_episodes=2)
    collector = config.collector_config()
    assert (collector.confirm_fraction, collector.insertion_max_list, collector.carry_ranking) == (1.0, 6, True)
    seen = {}
    metrics = train(config, env_factory=PointPushEnv, progress=False,
                    on_step=lambda step, learner, service: seen.update(status=service.status(),
                                                                       order=service.collector.method.order()))
    s = seen["status"]
    assert metrics["summary"]["answers"] == s.feedback_count == 18 and s.session_index == 3
    assert s.confirm_count == 3 * 3 and s.held_query_id == 0  # 6 answers a session: 3 held, 3 confirming
    assert s.conflict_count == s.confirm_count - s.confirmed_count  # a 0.3 flip rate disagrees often
    assert len(seen["order"]) <= 6


def test_a_run_with_an_ensemble_disagreement_and_pessimism(tmp_path: Path) -> None:
    """``--challenger-selection``, ``--pessimism-beta`` and the reward model's optimiser and
    normalisation options reach the collector and the learner; the replay is relabelled with
    mean - beta * std over the members."""
    rm = RewardModelConfig(hidden=32, max_epochs=20, ensemble_size=3, keep_optimizer=True, normalization="first_train")
    config = _config(tmp_path, steps=400, reward_model=rm, challenger_selection="disagreement",
                     disagreement_candidates=4, pessimism_beta=1.0, feedback_budget=15, eval_interval=0,
                     checkpoint_interval=0, final_eval_episodes=2)
    collector = config.collector_config()
    assert (collector.challenger_selection, collector.disagreement_candidates) == ("disagreement", 4)
    assert config.learner_config().pessimism_beta == 1.0
    seen = {}
    train(config, env_factory=PointPushEnv, progress=False,
          on_step=lambda step, learner, service: seen.update(learner=learner, service=service))
    learner, service = seen["learner"], seen["service"]
    assert learner.reward_model_version == 3 and service.reward_model.optimizer_states is not None
    buf = learner.agent.buffer
    n = len(buf)
    members = learner.reward_model.member_step_rewards(buf.observations[:n], buf.actions[:n], buf.next_observations[:n])
    raw = members.mean(0) - members.std(0)
    np.testing.assert_allclose(buf.rewards[:n], (raw - learner.reward_mean) / learner.reward_std, rtol=1e-4, atol=1e-5)
    with pytest.raises(ValueError, match="ensemble_size must be >= 2"):
        _config(tmp_path, challenger_selection="disagreement")
    with pytest.raises(ValueError, match="pessimism_beta"):
        _config(tmp_path, pessimism_beta=-1.0)
