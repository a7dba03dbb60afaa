"""ActingLearner: the learned reward it relabels with (ensemble mean, pessimistic), and the gate on its first steps."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from seqrank_core.dqn import DQNConfig
from seqrank_core.learner import ActingLearner, LearnerConfig
from seqrank_core.reward_model import RewardModel, RewardModelConfig

torch.set_num_threads(1)
OBS_DIM, N_ACTIONS = 4, 8


def _filled(beta: float, rng: np.random.Generator) -> tuple[ActingLearner, np.ndarray, np.ndarray, np.ndarray]:
    learner = ActingLearner(OBS_DIM, N_ACTIONS, LearnerConfig(reward_normalization="none", pessimism_beta=beta),
                            DQNConfig(buffer_size=64, batch_size=16, learning_starts=10_000), rng=np.random.default_rng(0))
    obs = rng.normal(size=(30, OBS_DIM)).astype(np.float32)
    nxt = rng.normal(size=(30, OBS_DIM)).astype(np.float32)
    act = rng.integers(N_ACTIONS, size=30)
    for o, a, n in zip(obs, act, nxt):
        learner.observe(o, int(a), n, False, 0.0)
    return learner, obs, act, nxt


@pytest.mark.parametrize("beta", [0.0, 1.0, 2.5])
def test_relabelling_is_the_ensemble_mean_minus_beta_std_per_step(beta: float) -> None:
    rng = np.random.default_rng(3)
    learner, obs, act, nxt = _filled(beta, rng)
    model = RewardModel(OBS_DIM, N_ACTIONS, RewardModelConfig(hidden=16, ensemble_size=3,
                                                              inputs="potential"), seed=1)
    learner.set_reward_model(model, version=1)
    members = model.member_step_rewards(obs, act, nxt)
    want = members.mean(0) - beta * members.std(0)
    np.testing.assert_allclose(learner.agent.buffer.rewards[:30], want, rtol=1e-5, atol=1e-6)
    # a transition stored after the relabelling gets the same r_hat
    assert learner.learned_reward(obs[4], int(act[4]), nxt[4]) == pytest.approx(float(want[4]), rel=1e-5, abs=1e-6)
    if beta:
        assert np.all(learner.agent.buffer.rewards[:30] <= members.mean(0) + 1e-6)


def test_pessimism_validation_and_a_single_model_warns() -> None:
    with pytest.raises(ValueError, match="pessimism_beta"):
        LearnerConfig(pessimism_beta=-0.5)
    learner, obs, act, nxt = _filled(1.0, np.random.default_rng(4))
    single = RewardModel(OBS_DIM, N_ACTIONS, RewardModelConfig(hidden=16), seed=1)
    with pytest.warns(UserWarning, match="no spread"):
        learner.set_reward_model(single, version=1)
    np.testing.assert_allclose(learner.agent.buffer.rewards[:30], single.step_rewards(obs, act, nxt), rtol=1e-6)


def test_the_dqn_takes_no_step_before_a_reward_model_on_enough_answers() -> None:
    """The fine-tuning gate: with a learned reward the DQN's weights do not move until a reward
    model trained on at least ``min_reward_answers`` answers is installed; then they do."""
    rng = np.random.default_rng(5)
    learner = ActingLearner(OBS_DIM, N_ACTIONS, LearnerConfig(min_reward_answers=40),
                            DQNConfig(buffer_size=256, batch_size=8, learning_starts=5, train_frequency=1),
                            rng=np.random.default_rng(0))
    weights = lambda: [p.detach().clone() for p in learner.agent.q_network.parameters()]  # noqa: E731
    start = weights()

    def push(n: int) -> list[bool]:
        return [learner.observe(rng.normal(size=OBS_DIM).astype(np.float32), int(rng.integers(N_ACTIONS)),
                                rng.normal(size=OBS_DIM).astype(np.float32), False, 1.0).updated
                for _ in range(n)]

    assert not any(push(20))  # no reward model yet
    model = RewardModel(OBS_DIM, N_ACTIONS, RewardModelConfig(hidden=16, inputs="potential"), seed=1)
    learner.set_reward_model(model, version=1, answers=20)
    assert not any(push(20))  # a model of 20 answers: below the gate
    assert all(torch.equal(a, b) for a, b in zip(start, weights()))
    learner.set_reward_model(model, version=2, answers=40)
    assert all(push(5))  # at the gate: every transition takes its step
    assert not all(torch.equal(a, b) for a, b in zip(start, weights()))
    # With the true reward the gate does not apply.
    true = ActingLearner(OBS_DIM, N_ACTIONS, LearnerConfig(reward_source="true", min_reward_answers=40),
                         DQNConfig(buffer_size=64, batch_size=8, learning_starts=5), rng=np.random.default_rng(0))
    updated = [true.observe(rng.normal(size=OBS_DIM).astype(np.float32), 0, rng.normal(size=OBS_DIM).astype(np.float32),
                            False, 1.0).updated for _ in range(10)]
    assert updated[-1]
