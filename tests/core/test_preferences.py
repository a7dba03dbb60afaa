"""PreferenceCollector: queries, validation, sessions, training, persistence by replay."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch

from seqrank_core.preferences import CollectorConfig, PreferenceCollector
from seqrank_core.reward_model import RewardModelConfig
from seqrank_core.segments import Label, SegmentConfig
from seqrank_core.teachers import make_teacher

torch.set_num_threads(1)
OBS_DIM = 4


def _collector(method: str = "root", n: int = 10, seed: int = 0, **kw) -> PreferenceCollector:
    cfg = CollectorConfig(
        method=method, answers_per_update=n, segment=SegmentConfig(length=4),
        reward=kw.pop("reward", RewardModelConfig(hidden=16, max_epochs=5)), **kw,
    )
    c = PreferenceCollector(OBS_DIM, 8, cfg, np.random.default_rng(seed))
    rng = np.random.default_rng(100 + seed)
    w = np.arange(1, OBS_DIM + 1, dtype=np.float64)
    for ep in range(20):
        obs = rng.normal(size=(12, OBS_DIM)).astype(np.float32)
        c.add_episode(ep, obs, rng.integers(8, size=12), (obs @ w).astype(np.float32))
    return c


def test_no_query_until_a_segment_fits() -> None:
    c = PreferenceCollector(OBS_DIM, 8, CollectorConfig(segment=SegmentConfig(length=4)))
    c.add_transition(0, 0, np.zeros(OBS_DIM), 0, 0.0)
    assert c.get_query() is None and "4 steps" in c.query_unavailable_reason()


def test_same_pending_query_until_answered_and_ids_monotonic() -> None:
    c = _collector()
    q = c.get_query()
    assert q is not None and q.query_id == 1 and c.get_query() is q
    assert c.submit(q.query_id, Label.LEFT).accepted
    q2 = c.get_query()
    assert q2.query_id == 2
    # root/sequential: the defender of the next query is a segment already shown
    shown = {q.left.segment_id, q.right.segment_id}
    assert {q2.left.segment_id, q2.right.segment_id} & shown


@pytest.mark.parametrize(
    "qid_offset,label,match",
    [(0, 0, "not one of"), (0, 5, "not one of"), (0, "x", "not one of"),
     (-1, 1, "already answered"), (7, 1, "unknown query id"), (None, 1, "unknown query id")],
)
def test_refused_answers_change_nothing(qid_offset, label, match) -> None:
    c = _collector()
    q = c.get_query()
    c.submit(q.query_id, Label.RIGHT)
    q = c.get_query()
    before = (c.status(), c.labelled_pairs(), len(c.answers))
    qid = 0 if qid_offset is None else q.query_id + qid_offset
    res = c.submit(qid, label)
    assert not res.accepted and match in res.message
    assert (c.status(), c.labelled_pairs(), len(c.answers)) == before
    assert c.get_query() is q
    assert c.submit(q.query_id, Label.LEFT).accepted
    assert not c.submit(q.query_id, Label.LEFT).accepted  # repeated id


def test_labels_are_mapped_through_the_defender_side() -> None:
    c = _collector(method="root")
    seen_sides = set()
    for _ in range(30):
        q = c.get_query()
        seen_sides.add(q.defender_side)
        c.submit(q.query_id, Label.LEFT)  # left always wins
        assert c.method.graph.relation(q.left.segment_id, q.right.segment_id) in (1.0, None)
        if c.method.graph.pair_count:  # unless the session just rolled over
            assert c.method.graph.relation(q.left.segment_id, q.right.segment_id) == 1.0
    assert seen_sides == {Label.LEFT, Label.RIGHT}


@pytest.mark.parametrize("method", ["pairwise", "sequential", "root"])
def test_sessions_train_every_n_answers(method: str) -> None:
    c = _collector(method=method, n=8)
    teacher, rng = make_teacher("oracle"), np.random.default_rng(1)
    for i in range(1, 17):
        c.answer_with(teacher, rng)
        assert c.status().reward_model_version == i // 8
    s = c.status()
    assert s.feedback_count == 16 and s.session_index == 2 and s.session_answers == 0
    assert s.segment_count == (32 if method == "pairwise" else 18)  # 2N, or M = N+1 per session
    assert s.efficiency == pytest.approx(s.pair_count / 16)
    assert not math.isnan(s.train_accuracy)
    if method == "pairwise":
        assert s.pair_count == 16
    # pairs agree with the true returns (oracle)
    for a, b, t in c.labelled_pairs():
        assert c.segment(a).true_return() >= c.segment(b).true_return()


def test_reward_fn_zero_before_training_then_model() -> None:
    c = _collector(n=5)
    obs, act = np.ones((3, OBS_DIM), np.float32), np.zeros(3, np.int64)
    np.testing.assert_array_equal(c.reward_fn(obs, act), np.zeros(3, np.float32))
    teacher, rng = make_teacher("oracle"), np.random.default_rng(2)
    for _ in range(5):
        c.answer_with(teacher, rng)
    out = c.reward_fn(obs, act)
    assert out.dtype == np.float32 and out.shape == (3,)
    np.testing.assert_array_equal(out, c.reward_model.step_rewards(obs, act))


def test_skip_and_equal_counted() -> None:
    c = _collector(n=100)
    q = c.get_query()
    c.submit(q.query_id, Label.SKIP)
    q2 = c.get_query()
    c.submit(q2.query_id, Label.EQUAL)
    s = c.status()
    assert s.skip_count == 1 and s.equal_count == 1 and s.feedback_count == 2
    assert s.pair_count == 1 and c.labelled_pairs()[0][2] == 0.5


@pytest.mark.parametrize("method", ["sequential", "root"])
def test_state_round_trip_rebuilds_everything(method: str) -> None:
    c = _collector(method=method, n=6)
    teacher, rng = make_teacher("stochastic"), np.random.default_rng(3)
    for _ in range(15):
        c.answer_with(teacher, rng)
    pending = c.get_query()
    state = json.loads(json.dumps(c.state_dict()))
    r = PreferenceCollector.from_state_dict(state, np.random.default_rng(9))
    assert r.labelled_pairs() == c.labelled_pairs()
    a, b = c.status(), r.status()
    for name in ("feedback_count", "pair_count", "segment_count", "conflict_count",
                 "reward_model_version", "session_index", "session_answers", "pending_query_id"):
        assert getattr(a, name) == getattr(b, name), name
    assert r.get_query().query_id == pending.query_id
    assert r.method.defender() == c.method.defender()
    obs, act = np.ones((2, OBS_DIM), np.float32), np.zeros(2, np.int64)
    np.testing.assert_array_equal(r.reward_fn(obs, act), c.reward_fn(obs, act))
    # both continue identically from the same answer
    assert r.submit(pending.query_id, Label.RIGHT).pair_count == c.submit(pending.query_id, Label.RIGHT).pair_count


def test_config_validation() -> None:
    with pytest.raises(ValueError, match="answers_per_update"):
        CollectorConfig(answers_per_update=0)
    with pytest.raises(ValueError, match="method"):
        CollectorConfig(method="tournament")
    with pytest.raises(ValueError, match="length"):
        SegmentConfig(length=0)


def test_never_asks_to_compare_a_window_with_itself() -> None:
    """With one window in the replay there is nothing to compare: no query until a second one."""
    col = PreferenceCollector(OBS_DIM, 8, CollectorConfig(segment=SegmentConfig(length=3)),
                              np.random.default_rng(0))
    for step in range(3):
        col.add_transition(0, step, np.full(OBS_DIM, step, np.float32), step, float(step))
    assert col.get_query() is None
    assert "new to this session" in col.query_unavailable_reason()
    col.add_transition(0, 3, np.full(OBS_DIM, 3, np.float32), 3, 3.0)
    query = col.get_query()
    assert query is not None
    assert (query.left.episode, query.left.start_step) != (query.right.episode, query.right.start_step)
    # Every answer brings a window new to the session: M = N + 1 segments for N answers.
    for step in range(4, 12):
        col.add_transition(0, step, np.full(OBS_DIM, step, np.float32), step % 8, float(step))
    windows = set()
    for _ in range(5):
        q = col.get_query()
        windows |= {(q.left.episode, q.left.start_step), (q.right.episode, q.right.start_step)}
        assert col.submit(q.query_id, Label.LEFT).accepted
    assert len(windows) == 6


def test_terminated_episodes_reach_the_teacher_with_absorbing_padding_masked_in_training() -> None:
    """Episodes shorter than H are only queryable once ended as terminated; the padding is 0
    reward for the teacher and masked for the reward model, and survives the state round trip."""
    cfg = CollectorConfig(answers_per_update=3, segment=SegmentConfig(length=6),
                          reward=RewardModelConfig(hidden=16, max_epochs=5))
    col = PreferenceCollector(OBS_DIM, 8, cfg, np.random.default_rng(0))
    rng = np.random.default_rng(1)
    for ep in range(6):
        for t in range(3):
            col.add_transition(ep, t, rng.normal(size=OBS_DIM), t, 1.0)
        if ep == 0:
            assert col.get_query() is None  # 3 steps < H = 6 and not ended yet
        col.end_episode(ep, terminated=True, final_obs=np.zeros(OBS_DIM))
    teacher = make_teacher("oracle")
    for _ in range(3):
        assert col.answer_with(teacher, rng).accepted
    assert col.reward_model_version == 1
    data = col.pair_dataset()
    assert data.mask is not None and data.mask.shape == data.actions.shape
    for a, b, _ in col.labelled_pairs():
        for sid in (a, b):
            seg = col.segment(sid)
            # 3 real steps of reward 1 from start_step on, the rest of the 6 absorbing (reward 0)
            assert seg.n_absorbing == 3 + seg.start_step and seg.true_return() == 6 - seg.n_absorbing
    np.testing.assert_array_equal(data.mask.sum(1), 6 - np.array([col.segment(i).n_absorbing for i in
                                                                  sorted({i for p in col.labelled_pairs() for i in p[:2]})]))
    back = PreferenceCollector.from_state_dict(json.loads(json.dumps(col.state_dict())), np.random.default_rng(0))
    np.testing.assert_array_equal(back.pair_dataset().mask, data.mask)


def test_feedback_schedule_start_interval_and_budget() -> None:
    """Sessions wait for fresh transitions, and the budget ends the questions."""
    cfg = CollectorConfig(answers_per_update=2, feedback_start=6, session_interval=5, feedback_budget=4,
                          segment=SegmentConfig(length=2), train_reward_model=False)
    col = PreferenceCollector(OBS_DIM, 8, cfg, np.random.default_rng(0))
    step = 0

    def feed(n: int) -> None:
        nonlocal step
        for _ in range(n):
            col.add_transition(0, step, np.full(OBS_DIM, step, np.float32), step % 8, float(step))
            step += 1

    feed(5)
    assert col.get_query() is None and "feedback starts after 6" in col.query_unavailable_reason()
    feed(1)
    for _ in range(2):  # a whole session, without waiting
        q = col.get_query()
        assert q is not None
        assert col.submit(q.query_id, Label.LEFT).accepted
    assert col.get_query() is None and "next session after 5" in col.query_unavailable_reason()
    feed(5)
    for _ in range(2):
        q = col.get_query()
        assert q is not None and col.submit(q.query_id, Label.RIGHT).accepted
    feed(20)
    assert col.get_query() is None and "budget of 4 answers" in col.query_unavailable_reason()
    assert col.feedback_count == 4


def _answer_all(c: PreferenceCollector, answers: int) -> None:
    teacher, rng = make_teacher("oracle"), np.random.default_rng(7)
    for _ in range(answers):
        assert c.answer_with(teacher, rng).accepted


@pytest.mark.parametrize("method", ["root", "pairwise"])
def test_session_holdout_shares_no_segment_with_training(method: str) -> None:
    c = _collector(method, n=5, train_reward_model=False, holdout_by="session", holdout_fraction=0.3)
    _answer_all(c, 30)  # 6 sessions
    job = c.start_training()
    ids = sorted({i for a, b, _ in c.labelled_pairs() for i in (a, b)})

    def segments(d):
        return {ids[int(i)] for i in np.concatenate([d.left, d.right])}

    assert job.heldout is not None and job.heldout.n_pairs > 0
    assert not segments(job.heldout) & segments(job.train)
    assert job.train.n_pairs + job.heldout.n_pairs == c.pair_count


def test_early_stop_can_measure_direct_answers_only() -> None:
    c = _collector("root", n=10, train_reward_model=False, stop_on="answers", holdout_fraction=0.0)
    _answer_all(c, 20)
    job = c.start_training()
    direct = {(r.defender_id, r.challenger_id) for r in c.answers if r.label != 4}
    direct |= {(b, a) for a, b in direct}
    ids = sorted({i for a, b, _ in c.labelled_pairs() for i in (a, b)})
    got = {(ids[int(a)], ids[int(b)]) for a, b in zip(job.stop_data.left, job.stop_data.right)}
    assert got and got <= direct
    assert job.stop_data.n_pairs < job.train.n_pairs  # root's closure adds implied pairs
    with pytest.raises(ValueError, match="stop_on"):
        CollectorConfig(stop_on="closure")
    with pytest.raises(ValueError, match="carry_ranking"):
        CollectorConfig(holdout_by="session", carry_ranking=True)


def _disputed(method: str, selection: str, seed: int = 0, **kw) -> PreferenceCollector:
    cfg = CollectorConfig(
        method=method, answers_per_update=5, challenger_selection=selection, disagreement_candidates=4,
        segment=SegmentConfig(length=4), reward=RewardModelConfig(hidden=16, max_epochs=5, ensemble_size=3), **kw,
    )
    c = PreferenceCollector(OBS_DIM, 8, cfg, np.random.default_rng(seed))
    rng = np.random.default_rng(100 + seed)
    w = np.arange(1, OBS_DIM + 1, dtype=np.float64)
    for ep in range(30):
        obs = rng.normal(size=(12, OBS_DIM)).astype(np.float32)
        c.add_episode(ep, obs, rng.integers(8, size=12), (obs @ w).astype(np.float32))
    return c


def _return_std(c: PreferenceCollector, segments) -> np.ndarray:
    returns = c.reward_model.member_segment_returns(
        np.stack([s.observations for s in segments]), np.stack([s.actions for s in segments]),
        np.stack([s.mask for s in segments]))
    return returns


def test_disagreement_needs_an_ensemble_and_valid_counts() -> None:
    lone = CollectorConfig(challenger_selection="disagreement")  # a node sets reward.* after the rest
    with pytest.raises(ValueError, match="ensemble_size must be >= 2, got 1"):
        PreferenceCollector(OBS_DIM, 8, lone)
    with pytest.raises(ValueError, match="'disagreement_pref' needs an ensemble"):
        PreferenceCollector(OBS_DIM, 8, CollectorConfig(challenger_selection="disagreement_pref"))
    PreferenceCollector(OBS_DIM, 8, CollectorConfig(challenger_selection="disagreement",
                                                    reward=RewardModelConfig(hidden=8, ensemble_size=2)))
    with pytest.raises(ValueError, match="challenger_selection must be one of"):
        CollectorConfig(challenger_selection="entropy")
    with pytest.raises(ValueError, match="disagreement_candidates"):
        CollectorConfig(challenger_selection="disagreement", disagreement_candidates=0,
                        reward=RewardModelConfig(ensemble_size=2))


@pytest.mark.parametrize("selection", ["disagreement", "disagreement_pref", "disagreement_logit"])
@pytest.mark.parametrize("method", ["pairwise", "sequential", "root", "insertion"])
def test_disagreement_picks_the_most_disputed_challenger_and_is_uniform_before_a_model(
        method: str, selection: str) -> None:
    uniform, disputed = _disputed(method, "uniform"), _disputed(method, selection)
    teacher, rng_u, rng_d = make_teacher("oracle"), np.random.default_rng(7), np.random.default_rng(7)
    for _ in range(5):  # the first session: no model yet, so the very same queries
        qu, qd = uniform.get_query(), disputed.get_query()
        assert (qu.left.segment_id, qu.right.segment_id) == (qd.left.segment_id, qd.right.segment_id)
        uniform.submit(qu.query_id, teacher.answer(qu.left, qu.right, rng_u))
        disputed.submit(qd.query_id, teacher.answer(qd.left, qd.right, rng_d))
    assert disputed.reward_model_version == 1
    drawn: list[list] = []
    candidates = disputed._candidates

    def spy(taken, count):
        found = candidates(taken, count)
        drawn.append(found)
        return found

    disputed._candidates = spy  # type: ignore[method-assign]
    for _ in range(10):
        before = len(drawn)
        q = disputed.get_query()
        d, ch = (q.left, q.right) if q.defender_side == Label.LEFT else (q.right, q.left)
        if len(drawn) > before:
            found = drawn[-1]
            returns = _return_std(disputed, found)
            if disputed.method.defender() is None:
                # two fresh segments: the pair whose preference probability is most disputed
                assert len(found) == 8
                diff = returns[:, 0::2] - returns[:, 1::2]
                score = diff if selection == "disagreement_logit" else 1 / (1 + np.exp(-diff))
                best = int(np.argmax(score.std(0)))
                assert {d.segment_id, ch.segment_id} == {found[2 * best].segment_id, found[2 * best + 1].segment_id}
            else:
                assert len(found) == 4
                if selection == "disagreement":  # the challenger's own return
                    score = returns.std(0)
                else:  # the comparison it is asked: against its defender d
                    diff = returns - _return_std(disputed, [d])
                    score = (diff if selection == "disagreement_logit" else 1 / (1 + np.exp(-diff))).std(0)
                assert ch.segment_id == found[int(np.argmax(score))].segment_id
        else:
            assert method == "insertion"  # only a pinned challenger is not drawn
        disputed.submit(q.query_id, teacher.answer(q.left, q.right, rng_d))
    assert len(drawn) >= (2 if method == "insertion" else 10)


def test_disagreement_selection_survives_restore_without_drawing(monkeypatch) -> None:
    c = _disputed("root", "disagreement")
    _answer_all(c, 12)  # two sessions trained, the third under way
    assert c.reward_model_version == 2 and c.get_query() is not None
    state = json.loads(json.dumps(c.state_dict()))

    def no_draw(self, taken, count):
        raise AssertionError("restoring must replay the answer log, not draw")

    monkeypatch.setattr(PreferenceCollector, "_candidates", no_draw)
    back = PreferenceCollector.from_state_dict(state, np.random.default_rng(1))
    assert back.labelled_pairs() == c.labelled_pairs()
    assert back.get_query().query_id == c.get_query().query_id
    assert (back.get_query().left.segment_id, back.get_query().right.segment_id) == \
        (c.get_query().left.segment_id, c.get_query().right.segment_id)


def test_keep_optimizer_carries_through_the_collector_training_jobs() -> None:
    c = _collector("root", n=5, reward=RewardModelConfig(hidden=16, max_epochs=3, target_accuracy=2.0,
                                                         keep_optimizer=True, batch_size=1024))
    _answer_all(c, 5)
    steps = int(c.reward_model.optimizer_states[0]["state"][0]["step"])
    assert steps == 3  # one batch per epoch
    _answer_all(c, 5)
    assert int(c.reward_model.optimizer_states[0]["state"][0]["step"]) == 6
