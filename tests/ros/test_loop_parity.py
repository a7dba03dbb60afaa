"""One loop for both transports: ``seqrank train`` and the core loop as the nodes drive it agree.

The node-style run calls the core objects exactly as the nodes do, through the nodes' own
message conversions (``/policy/transition``, ``Segment``, ``/reward_model``), the durable label
store of the preference node, B-Pref's margin from episode summaries as the teacher node keeps
it, the reward model taken between pushes as the policy node takes it, and each DQN step taken
once the next push is under way, as the policy node takes it and ``seqrank train`` does with its
env in a worker (its default); only DDS is left out (in process, so the two runs are
deterministic and comparable step by step).

Also: every node's declared parameter defaults are the core dataclasses' defaults, and the
preference node's shipped schedule (defaults.yaml) is ``seqrank train``'s.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml

from seqrank_core.dqn import DQNConfig
from seqrank_core.learner import ActingLearner
from seqrank_core.preference_service import PreferenceService
from seqrank_core.reward_model import RewardModelConfig
from seqrank_core.teachers import RecentReturns, make_teacher
from seqrank_core.training import TrainConfig, train
from tests.core.test_dqn import PointPushEnv

ROOT = Path(__file__).resolve().parents[2]
torch.set_num_threads(1)


def _config(tmp_path: Path, method: str, min_reward_answers: int = 0) -> TrainConfig:
    return TrainConfig(
        steps=700, method=method, min_reward_answers=min_reward_answers, out_dir=str(tmp_path / "train"), feedback_start=120, feedback_interval=90,
        answers_per_session=6, feedback_budget=30, segment_length=5, eval_interval=0, final_eval_episodes=2,
        checkpoint_interval=0, save_replay=False, eval_workers=0, env_worker=True, envs=1,
        dqn=DQNConfig(hidden_sizes=(32,), batch_size=32, learning_starts=100, target_update_interval=100),
        reward_model=RewardModelConfig(hidden=16, max_epochs=20))


def _node_style_run(config: TrainConfig, store: Path) -> tuple[list[tuple], ActingLearner]:
    """The policy, preference and teacher nodes' calls, in process (module docstring)."""
    pytest.importorskip("seqrank_interfaces.msg")
    from seqrank_interfaces.msg import RewardModel as RewardModelMsg
    from seqrank_ros.conversions import segment_from_msg, segment_to_msg, transition_from_msg, transition_to_msg
    from seqrank_ros.validation import REWARD_MODEL_FORMAT, load_reward_model

    agent_rng, collector_rng, teacher_rng = (np.random.default_rng(s) for s in
                                             np.random.SeedSequence(config.seed).spawn(3))
    env = PointPushEnv(profile=config.profile, seed=config.seed)
    obs_dim, n_actions = int(env.observation_space.shape[0]), int(env.action_space.n)
    latched: list[RewardModelMsg] = []

    class Publisher:  # the preference node's listener: what it would publish
        def on_model(self, version, model, status):
            latched.append(RewardModelMsg(version=version, format=REWARD_MODEL_FORMAT, obs_dim=obs_dim,
                                          n_actions=n_actions, ensemble_size=model.config.ensemble_size,
                                          weights=model.to_bytes(), feedback_count=service.reward_model_answers))

        def on_query(self, query):
            pass

    learner = ActingLearner(obs_dim, n_actions, config.learner_config(), config.dqn, rng=agent_rng)
    service = PreferenceService(obs_dim, n_actions, config.collector_config(), collector_rng,
                                store_path=store, background=False, listener=Publisher())
    teacher, returns = make_teacher(config.teacher), RecentReturns(10)
    trace = []
    obs, _ = env.reset(seed=config.seed)
    episode, ep_step, ep_return = 0, 0, 0.0
    updates_due = 0
    for step in range(1, config.steps + 1):
        action = learner.act(obs)  # policy node
        while updates_due:  # policy node: the last transition's DQN step, once the push is under way
            learner.learn()
            updates_due -= 1
        next_obs, _, terminated, truncated, info = env.step(action)  # the arm
        reward = float(info["true_reward"])
        got = learner.observe(obs, action, next_obs, terminated, reward, defer_update=True)
        learned, updates_due = got.learned_reward, updates_due + got.update_due
        msg = transition_to_msg(episode, ep_step, obs, action, next_obs, reward, learned, terminated,
                                truncated, bool(info["success"]), True, None)
        service.add_transition(**transition_from_msg(msg, obs_dim, n_actions))  # preference node
        ep_step, ep_return, obs = ep_step + 1, ep_return + reward, next_obs
        if terminated or truncated:
            returns.add(ep_return)  # /policy/episode -> teacher node
            episode, ep_step, ep_return = episode + 1, 0, 0.0
            obs, _ = env.reset()
        while (query := service.collector.pending_query) is not None:  # teacher node
            left, right = segment_from_msg(segment_to_msg(query.left)), segment_from_msg(segment_to_msg(query.right))
            returns.apply(teacher, left.length, config.max_episode_steps)
            result = service.submit(query.query_id, int(teacher.answer(left, right, teacher_rng)), "teacher:oracle")
            assert result.accepted, result.message
        if latched and latched[-1].version != learner.reward_model_version:  # policy node, between pushes
            load_reward_model(latched[-1], obs_dim, n_actions)
            learner.set_reward_model_bytes(bytes(latched[-1].weights), latched[-1].version,
                                           latched[-1].feedback_count)
        s = service.status()
        trace.append((step, s.feedback_count, s.pair_count, learner.reward_model_version))
    while updates_due:  # policy node: at max_steps
        learner.learn()
        updates_due -= 1
    service.close()
    return trace, learner


@pytest.mark.parametrize("method,gate", [("root", 0), ("pairwise", 0), ("root", 18)])
def test_train_and_the_node_loop_make_the_same_decisions(tmp_path: Path, method: str, gate: int) -> None:
    config = _config(tmp_path, method, gate)
    trace: list[tuple] = []
    seen: dict[str, ActingLearner] = {}

    def on_step(step, learner, service):
        s = service.status()
        trace.append((step, s.feedback_count, s.pair_count, learner.reward_model_version))
        seen["learner"] = learner

    train(config, env_factory=PointPushEnv, progress=False, on_step=on_step)
    node_trace, node_learner = _node_style_run(config, tmp_path / "labels.sqlite")

    assert trace[-1][1] == config.feedback_budget and trace[-1][3] == config.feedback_budget // config.answers_per_session
    assert node_trace == trace  # the same schedule decisions, pair counts and model versions, step by step
    ours, theirs = seen["learner"].agent.buffer, node_learner.agent.buffer
    assert len(ours) == len(theirs) == config.steps
    np.testing.assert_array_equal(theirs.rewards[: len(theirs)], ours.rewards[: len(ours)])  # relabelled alike
    assert (seen["learner"].reward_mean, seen["learner"].reward_std) == (node_learner.reward_mean,
                                                                        node_learner.reward_std)
    for a, b in zip(seen["learner"].agent.q_network.parameters(), node_learner.agent.q_network.parameters()):
        assert torch.equal(a, b)  # the same gradient steps on the same batches


def test_node_parameter_defaults_are_the_core_defaults() -> None:
    """Each node declares its parameters from core dataclasses; the declared defaults must be
    those dataclasses' defaults, and the shipped defaults.yaml schedule must be the trainer's."""
    pytest.importorskip("seqrank_interfaces.msg")
    from seqrank_core.learner import LearnerConfig
    from seqrank_core.preferences import CollectorConfig
    from seqrank_core.segments import SegmentConfig
    from seqrank_core.task import N_ACTIONS, OBS_DIM, TaskConfig
    from seqrank_ros.nodes.policy_node import PolicyNodeConfig
    from seqrank_ros.nodes.preference_node import PreferenceNodeConfig

    assert (PreferenceNodeConfig().obs_dim, PreferenceNodeConfig().n_actions) == (OBS_DIM, N_ACTIONS)
    train_cfg = TrainConfig()
    learner = train_cfg.learner_config()
    assert learner == dataclasses.replace(LearnerConfig(), total_steps=train_cfg.steps)
    assert TaskConfig().max_steps == train_cfg.max_episode_steps
    names = {f.name for f in dataclasses.fields(PolicyNodeConfig)}
    assert not names & {f.name for f in dataclasses.fields(LearnerConfig)}  # one declaration each
    shipped = yaml.safe_load((ROOT / "ros2_ws/src/seqrank_ros/config/defaults.yaml").read_text())
    pref = shipped["preference"]["ros__parameters"]
    collector = train_cfg.collector_config()
    for key in ("answers_per_update", "feedback_start", "session_interval", "feedback_budget"):
        assert pref[key] == getattr(collector, key), key
    assert SegmentConfig().length == train_cfg.segment_length
    assert pref["reward.inputs"] == train_cfg.reward_model.inputs  # one reward-model form shipped
    # CollectorConfig's own defaults are what a node gets for anything defaults.yaml leaves out.
    assert CollectorConfig().method == train_cfg.method
