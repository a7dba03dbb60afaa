"""Reward model: learns a known linear reward; EQUAL soft targets; bytes round trip."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
import torch

from seqrank_core.reward_model import PairDataset, RewardModel, RewardModelConfig

torch.set_num_threads(1)
OBS_DIM, N_ACTIONS, H = 6, 8, 5


def _linear_dataset(rng: np.random.Generator, n_segments: int, n_pairs: int):
    w_obs = rng.normal(size=OBS_DIM)
    w_act = rng.normal(size=N_ACTIONS)
    obs = rng.normal(size=(n_segments, H, OBS_DIM)).astype(np.float32)
    act = rng.integers(N_ACTIONS, size=(n_segments, H))
    returns = (obs @ w_obs + w_act[act]).sum(-1)
    left = rng.integers(n_segments, size=n_pairs)
    right = (left + 1 + rng.integers(n_segments - 1, size=n_pairs)) % n_segments
    target = (returns[left] > returns[right]).astype(np.float32)
    return PairDataset(obs, act, left, right, target), returns


def test_learns_linear_reward_to_90_percent_heldout_quickly() -> None:
    rng = np.random.default_rng(0)
    data, _ = _linear_dataset(rng, 400, 1200)
    train, held = data.subset(np.arange(1000)), data.subset(np.arange(1000, 1200))
    model = RewardModel(OBS_DIM, N_ACTIONS, RewardModelConfig(hidden=64, max_epochs=60), seed=0)
    assert model.pair_accuracy(held) < 0.8  # untrained: near chance
    t0 = time.perf_counter()
    report = model.train(train, rng, heldout=held)
    elapsed = time.perf_counter() - t0
    assert report.heldout_accuracy > 0.9, report
    assert report.n_train == 1000 and report.n_heldout == 200
    assert elapsed < 30.0


def test_equal_target_pulls_returns_together() -> None:
    rng = np.random.default_rng(1)
    obs = rng.normal(size=(2, H, OBS_DIM)).astype(np.float32)
    act = rng.integers(N_ACTIONS, size=(2, H))
    tie = PairDataset(obs, act, np.array([0]), np.array([1]), np.array([0.5], np.float32))
    model = RewardModel(OBS_DIM, N_ACTIONS, RewardModelConfig(hidden=32, target_accuracy=2.0), seed=3)
    before = np.abs(np.diff(model.segment_returns(obs, act)))[0]
    model.train(tie, rng, epochs=200)
    after = np.abs(np.diff(model.segment_returns(obs, act)))[0]
    assert after < 0.1 * before + 1e-3
    assert np.isnan(model.pair_accuracy(tie))  # ties are excluded from accuracy


def test_ensemble_bytes_round_trip_and_step_rewards() -> None:
    rng = np.random.default_rng(2)
    model = RewardModel(OBS_DIM, N_ACTIONS, RewardModelConfig(hidden=16, ensemble_size=3), seed=7)
    blob = model.to_bytes()
    clone = RewardModel.from_bytes(blob)
    obs = rng.normal(size=(11, OBS_DIM)).astype(np.float32)
    act = rng.integers(N_ACTIONS, size=11)
    r = model.step_rewards(obs, act)
    assert r.dtype == np.float32 and r.shape == (11,)
    np.testing.assert_array_equal(r, clone.step_rewards(obs, act))
    assert len(clone.members) == 3
    # same seed, same weights; other seed, other weights
    again = RewardModel(OBS_DIM, N_ACTIONS, RewardModelConfig(hidden=16, ensemble_size=3), seed=7)
    np.testing.assert_array_equal(r, again.step_rewards(obs, act))
    other = RewardModel(OBS_DIM, N_ACTIONS, RewardModelConfig(hidden=16, ensemble_size=3), seed=8)
    assert not np.allclose(r, other.step_rewards(obs, act))


def test_input_validation() -> None:
    model = RewardModel(OBS_DIM, N_ACTIONS, RewardModelConfig(hidden=8))
    with pytest.raises(ValueError, match="obs_dim"):
        model.step_rewards(np.zeros((2, OBS_DIM + 1), np.float32), np.zeros(2, np.int64))
    with pytest.raises(ValueError, match="actions must lie"):
        model.step_rewards(np.zeros((2, OBS_DIM), np.float32), np.array([0, N_ACTIONS]))
    with pytest.raises(ValueError, match="ensemble_size"):
        RewardModelConfig(ensemble_size=0)


def test_absorbing_steps_are_masked_to_zero_reward_and_pin_the_offset() -> None:
    rng = np.random.default_rng(4)
    obs = rng.normal(size=(3, H, OBS_DIM)).astype(np.float32)
    act = rng.integers(N_ACTIONS, size=(3, H))
    mask = np.ones((3, H), np.float32)
    mask[1, 2:] = 0.0  # segment 1: 2 real steps, then the absorbing state
    model = RewardModel(OBS_DIM, N_ACTIONS, RewardModelConfig(hidden=16), seed=0)
    step = model.step_rewards(obs.reshape(-1, OBS_DIM), act.reshape(-1)).reshape(3, H)
    np.testing.assert_allclose(model.segment_returns(obs, act, mask), (step * mask).sum(-1), rtol=1e-5, atol=1e-5)
    # "Ending now" (all absorbing: return 0) preferred over a segment of real steps forces
    # those steps negative; with no mask the same pair says nothing about the sign.
    mask[2, :] = 0.0
    data = PairDataset(obs, act, np.array([2]), np.array([0]), np.array([1.0], np.float32), mask)
    model.train(data, rng, epochs=50)
    assert model.segment_returns(obs, act, mask)[0] < 0.0
    np.testing.assert_array_equal(data.subset(np.array([0])).mask, mask)


def test_inputs_are_standardised_on_training_statistics_and_saved() -> None:
    rng = np.random.default_rng(5)
    data, _ = _linear_dataset(rng, 300, 900)
    scale, shift = 0.01, 0.3  # the push task's observations: centimetres around an offset
    tiny = data._replace(observations=(data.observations * scale + shift).astype(np.float32))
    train, held = tiny.subset(np.arange(800)), tiny.subset(np.arange(800, 900))
    model = RewardModel(OBS_DIM, N_ACTIONS, RewardModelConfig(hidden=64, max_epochs=40), seed=0)
    report = model.train(train, rng, heldout=held)
    np.testing.assert_allclose(model.obs_mean, shift, atol=0.01 * scale * 10)
    np.testing.assert_allclose(model.obs_std, scale, rtol=0.1)
    assert report.heldout_accuracy > 0.85, report
    clone = RewardModel.from_bytes(model.to_bytes())
    np.testing.assert_array_equal(clone.obs_std, model.obs_std)
    flat_obs, flat_act = tiny.observations.reshape(-1, OBS_DIM), tiny.actions.reshape(-1)
    np.testing.assert_array_equal(clone.step_rewards(flat_obs, flat_act), model.step_rewards(flat_obs, flat_act))
    raw = RewardModel(OBS_DIM, N_ACTIONS, RewardModelConfig(hidden=64, max_epochs=40, normalize_inputs=False), seed=0)
    raw.train(train, np.random.default_rng(5), epochs=1)
    np.testing.assert_array_equal(raw.obs_std, np.ones(OBS_DIM, np.float32))


def _walks(rng: np.random.Generator, n_segments: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Random walks of H steps (8 headings, 5 cm) of a point toward or away from the origin, as
    [obs, next_obs]: the true reward is the decrease in distance, which telescopes."""
    start = rng.uniform(-0.3, 0.3, size=(n_segments, 1, 2))
    act = rng.integers(N_ACTIONS, size=(n_segments, H))
    angle = act * (2 * np.pi / N_ACTIONS)
    steps = 0.05 * np.stack([np.cos(angle), np.sin(angle)], -1)
    pos = start + np.concatenate([np.zeros((n_segments, 1, 2)), np.cumsum(steps, 1)], 1)  # [S, H+1, 2]
    obs = np.concatenate([pos, np.zeros(pos.shape[:-1] + (OBS_DIM - 2,))], -1).astype(np.float32)
    return obs[:, :-1], act, obs[:, 1:]


def test_potential_model_learns_a_telescoping_reward_and_no_loop_earns() -> None:
    rng = np.random.default_rng(4)
    obs, act, nxt = _walks(rng, 400)
    true = np.linalg.norm(obs[:, 0, :2], axis=-1) - np.linalg.norm(nxt[:, -1, :2], axis=-1)
    left = rng.integers(400, size=1500)
    right = (left + 1 + rng.integers(399, size=1500)) % 400
    data = PairDataset(obs, act, left, right, (true[left] > true[right]).astype(np.float32),
                       next_observations=nxt)
    cfg = RewardModelConfig(hidden=64, max_epochs=60, inputs="potential", step_bound=0.05)
    model = RewardModel(OBS_DIM, N_ACTIONS, cfg, seed=0)
    report = model.train(data.subset(np.arange(1200)), rng, heldout=data.subset(np.arange(1200, 1500)))
    assert report.heldout_accuracy > 0.9, report
    # A closed loop of the 8 headings (back to its start): the potential part cancels exactly, so
    # the loop earns at most step_bound per step, whatever was learned.
    start = np.zeros((1, 2))
    loop_act = np.array([0, 2, 4, 6, 1, 3, 5, 7])
    angle = loop_act * (2 * np.pi / N_ACTIONS)
    pos = start + np.concatenate([np.zeros((1, 2)), np.cumsum(0.05 * np.stack([np.cos(angle), np.sin(angle)], -1), 0)])
    assert np.allclose(pos[-1], pos[0], atol=1e-9)
    loop = np.concatenate([pos, np.zeros((9, OBS_DIM - 2))], -1).astype(np.float32)
    earned = float(model.step_rewards(loop[:-1], loop_act, loop[1:]).sum())
    assert abs(earned) <= 8 * cfg.step_bound + 1e-4
    one_push = float(np.abs(model.step_rewards(loop[:1], loop_act[:1], loop[1:2])).max())
    assert abs(earned) < 8 * one_push or one_push < cfg.step_bound  # a loop earns no more than its steps' bound
    clone = RewardModel.from_bytes(model.to_bytes())
    assert clone.config.inputs == "potential"
    np.testing.assert_array_equal(clone.step_rewards(loop[:-1], loop_act, loop[1:]),
                                  model.step_rewards(loop[:-1], loop_act, loop[1:]))


def test_potential_model_computes_phi_once_per_state_of_chained_segments_with_the_same_values() -> None:
    rng = np.random.default_rng(6)
    obs, act, nxt = _walks(rng, 12)
    assert np.array_equal(nxt[:, :-1], obs[:, 1:])  # the steps of a segment chain
    model = RewardModel(OBS_DIM, N_ACTIONS, RewardModelConfig(hidden=16, inputs="potential"), seed=1)
    member = model.members[0]
    calls = []
    member.potential.register_forward_hook(lambda _m, inputs, _out: calls.append(inputs[0].shape[:-1]))
    per_step = model.step_rewards(obs.reshape(-1, OBS_DIM), act.reshape(-1), nxt.reshape(-1, OBS_DIM))
    assert calls == [(12 * H,), (12 * H,)]  # steps one by one: Phi(s') and Phi(s)
    calls.clear()
    returns = model.segment_returns(obs, act, next_observations=nxt)
    assert calls == [(12, H + 1)]  # chained: Phi once over the H + 1 states
    np.testing.assert_allclose(returns, per_step.reshape(12, H).sum(-1), rtol=0, atol=1e-5)
    broken = nxt.copy()
    broken[3, 1] += 0.01  # not a chain any more: the general form, still right
    calls.clear()
    returns = model.segment_returns(obs, act, next_observations=broken)
    assert calls == [(12, H), (12, H)]
    expected = model.step_rewards(obs.reshape(-1, OBS_DIM), act.reshape(-1), broken.reshape(-1, OBS_DIM))
    np.testing.assert_allclose(returns, expected.reshape(12, H).sum(-1), rtol=0, atol=1e-5)


def test_potential_model_refuses_segments_without_next_observations() -> None:
    rng = np.random.default_rng(5)
    obs, act, nxt = _walks(rng, 4)
    model = RewardModel(OBS_DIM, N_ACTIONS, RewardModelConfig(hidden=8, inputs="potential"))
    with pytest.raises(ValueError, match="next observations"):
        model.step_rewards(obs[0], act[0])
    nxt[0, -1] = np.nan  # a segment stored without its next_observation
    data = PairDataset(obs, act, np.array([0]), np.array([1]), np.array([1.0], np.float32), next_observations=nxt)
    with pytest.raises(ValueError, match="next_observation"):
        model.train(data, rng, epochs=1)
    with pytest.raises(ValueError, match="inputs"):
        RewardModelConfig(inputs="state")


def test_label_noise_zero_is_the_plain_loss_and_eps_follows_its_formula() -> None:
    from seqrank_core.reward_model import bradley_terry_loss

    logits = torch.tensor([-30.0, -2.0, 0.0, 0.7, 5.0, 40.0])
    target = torch.tensor([1.0, 0.0, 0.5, 1.0, 0.0, 0.5])
    plain = torch.nn.functional.binary_cross_entropy_with_logits(logits, target)
    assert torch.equal(bradley_terry_loss(logits, target), plain)
    assert torch.equal(bradley_terry_loss(logits, target, 0.0), plain)
    eps = 0.2
    p = (1 - eps) * torch.sigmoid(logits.double()) + eps / 2
    direct = -(target * torch.log(p) + (1 - target) * torch.log(1 - p)).mean()
    assert float(bradley_terry_loss(logits, target, eps)) == pytest.approx(float(direct), rel=1e-5)
    with pytest.raises(ValueError, match="label_noise"):
        RewardModelConfig(label_noise=1.0)
    with pytest.raises(ValueError, match="label_noise"):
        RewardModelConfig(label_noise=-0.1)


def test_label_noise_bounds_what_one_confidently_wrong_answer_costs() -> None:
    from seqrank_core.reward_model import bradley_terry_loss

    eps = 0.1
    wrong = torch.tensor([-5.0, -20.0, -80.0], requires_grad=True)  # the model says right, label says left
    loss = bradley_terry_loss(wrong, torch.ones(3), eps) * 3
    loss.backward()
    assert float(loss.detach()) / 3 < -math.log(eps / 2)  # at most -log(eps/2) per pair
    assert abs(float(wrong.grad[2])) < 1e-20 < abs(float(wrong.grad[0]))  # influence vanishes
    plain = torch.tensor([-80.0], requires_grad=True)
    torch.nn.functional.binary_cross_entropy_with_logits(plain, torch.ones(1)).backward()
    assert float(plain.grad[0]) == pytest.approx(-1.0)  # plain BCE: full pull, unbounded cost


def test_label_noise_option_trains() -> None:
    rng = np.random.default_rng(4)
    data, _ = _linear_dataset(rng, 200, 600)
    flipped = data.target.copy()
    flip = rng.random(600) < 0.2
    flipped[flip] = 1.0 - flipped[flip]
    noisy = data._replace(target=flipped)
    model = RewardModel(OBS_DIM, N_ACTIONS, RewardModelConfig(hidden=32, max_epochs=30, label_noise=0.2), seed=0)
    report = model.train(noisy.subset(np.arange(500)), rng, heldout=data.subset(np.arange(500, 600)))
    assert math.isfinite(report.loss) and report.heldout_accuracy > 0.8, report
    clone = RewardModel.from_bytes(model.to_bytes())
    assert clone.config.label_noise == 0.2


def _adam_steps(model: RewardModel) -> list[int]:
    """Adam's step count of each member's first parameter, from the kept optimiser state."""
    assert model.optimizer_states is not None
    return [int(state["state"][0]["step"]) for state in model.optimizer_states]


def test_keep_optimizer_continues_adam_across_trainings_and_copies() -> None:
    rng = np.random.default_rng(9)
    data, _ = _linear_dataset(rng, 60, 100)  # 100 pairs, batches of 32: 4 steps per epoch
    cfg = RewardModelConfig(hidden=16, ensemble_size=2, batch_size=32, target_accuracy=2.0, keep_optimizer=True)
    model = RewardModel(OBS_DIM, N_ACTIONS, cfg, seed=0)
    model.train(data, rng, epochs=3)
    assert _adam_steps(model) == [12, 12]
    job = model.copy()  # what PreferenceCollector.start_training trains
    job.train(data, rng, epochs=2)
    assert _adam_steps(job) == [20, 20]  # the second training continued the first's optimiser
    assert _adam_steps(model) == [12, 12]  # and the copy's state is its own
    exp_avg = job.optimizer_states[0]["state"][0]["exp_avg"]
    assert exp_avg is not model.optimizer_states[0]["state"][0]["exp_avg"]
    # Not in the bytes: a model rebuilt from them (a restart, the policy's copy) starts afresh.
    assert RewardModel.from_bytes(job.to_bytes()).optimizer_states is None
    fresh = RewardModel(OBS_DIM, N_ACTIONS, RewardModelConfig(hidden=16, batch_size=32, target_accuracy=2.0), seed=0)
    fresh.train(data, rng, epochs=3)
    fresh.train(data, rng, epochs=2)
    assert fresh.optimizer_states is None  # keep_optimizer off: nothing is kept


def test_keep_optimizer_off_trains_exactly_as_before() -> None:
    """The default schedule is unchanged by the option's existence: same weights bit for bit."""
    data, _ = _linear_dataset(np.random.default_rng(10), 40, 60)
    out = []
    for keep in (False, True):
        model = RewardModel(OBS_DIM, N_ACTIONS, RewardModelConfig(hidden=16, target_accuracy=2.0,
                                                                  keep_optimizer=keep), seed=1)
        model.train(data, np.random.default_rng(3), epochs=2)  # one training: nothing to carry yet
        out.append(model.segment_returns(data.observations, data.actions))
    np.testing.assert_array_equal(out[0], out[1])


def test_first_train_normalization_is_fitted_once_frozen_and_saved() -> None:
    rng = np.random.default_rng(11)
    data, _ = _linear_dataset(rng, 80, 120)
    shifted = data._replace(observations=(data.observations * 3.0 + 1.0).astype(np.float32))
    for mode, refits in (("first_train", False), ("every_train", True)):
        model = RewardModel(OBS_DIM, N_ACTIONS, RewardModelConfig(hidden=16, normalization=mode), seed=0)
        assert not model.normalization_fitted
        model.train(data, rng, epochs=1)
        mean, std = model.obs_mean.copy(), model.obs_std.copy()
        assert model.normalization_fitted
        clone = RewardModel.from_bytes(model.to_bytes())  # the collector trains such a copy next
        assert clone.normalization_fitted
        clone.train(shifted, rng, epochs=1)
        assert (not np.allclose(clone.obs_mean, mean)) == refits, mode
        assert (not np.allclose(clone.obs_std, std)) == refits, mode
        if not refits:
            np.testing.assert_array_equal(clone.obs_mean, mean)
            np.testing.assert_array_equal(clone.obs_std, std)
    with pytest.raises(ValueError, match="normalization must be one of"):
        RewardModelConfig(normalization="running")


def test_pessimistic_step_rewards_are_mean_minus_beta_std_of_the_members() -> None:
    rng = np.random.default_rng(12)
    model = RewardModel(OBS_DIM, N_ACTIONS, RewardModelConfig(hidden=16, ensemble_size=3), seed=2)
    obs = rng.normal(size=(9, OBS_DIM)).astype(np.float32)
    act = rng.integers(N_ACTIONS, size=9)
    members = model.member_step_rewards(obs, act)
    assert members.shape == (3, 9)
    np.testing.assert_allclose(model.step_rewards(obs, act), members.mean(0), rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(model.step_rewards(obs, act, pessimism=1.5),
                               members.mean(0) - 1.5 * members.std(0), rtol=1e-5, atol=1e-6)
    np.testing.assert_array_equal(model.step_rewards(obs, act, pessimism=0.0), model.step_rewards(obs, act))
    seg_obs, seg_act = obs[:8].reshape(2, 4, OBS_DIM), act[:8].reshape(2, 4)
    np.testing.assert_allclose(model.member_segment_returns(seg_obs, seg_act).mean(0),
                               model.segment_returns(seg_obs, seg_act), rtol=1e-6, atol=1e-6)
