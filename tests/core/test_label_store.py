"""LabelStore: real SQLite files; a collector rebuilt from one is the collector that wrote it, and
a failed write refuses the answer and changes nothing."""

from __future__ import annotations

import sqlite3
import tempfile
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from seqrank_core.label_store import (
    SCHEMA_VERSION, ConfigMismatchError, LabelStore, LabelStoreError, label_store_path,
)
from seqrank_core.preferences import CollectorConfig, PreferenceCollector
from seqrank_core.reward_model import RewardModelConfig
from seqrank_core.segments import Label, SegmentConfig

torch.set_num_threads(1)
OBS_DIM = 4
STATUS_FIELDS = ("feedback_count", "pair_count", "segment_count", "conflict_count", "skip_count",
                 "equal_count", "reward_model_version", "session_index", "session_answers",
                 "pending_query_id")


def _config(method: str = "root", n: int = 3) -> CollectorConfig:
    return CollectorConfig(method=method, answers_per_update=n, segment=SegmentConfig(length=4),
                           reward=RewardModelConfig(hidden=8, max_epochs=3))


def _feed(c: PreferenceCollector, seed: int = 1, episodes: int = 12) -> None:
    """Episodes with true rewards; every third one terminates early (absorbing padding)."""
    rng = np.random.default_rng(seed)
    for ep in range(episodes):
        n = 3 if ep % 3 == 0 else 9
        obs = rng.normal(size=(n, OBS_DIM)).astype(np.float32)
        c.add_episode(ep, obs, rng.integers(8, size=n), obs.sum(1).astype(np.float32))
        c.end_episode(ep, terminated=ep % 3 == 0, final_obs=obs[-1] + 1)


def _answer(store: LabelStore, c: PreferenceCollector, labels: list[int], trained: list[int]):
    """Answer with ``labels`` through the store; store the model each time the collector trains."""
    for label in labels:
        q = store.get_query(c)
        assert q is not None
        version = c.reward_model_version
        res = store.submit(c, q.query_id, label, "test")
        assert res.accepted, res.message
        if c.reward_model_version != version:
            trained.append(c.status().session_index)
            store.save_reward_model(c, trained[-1])


def _same_state(a: PreferenceCollector, b: PreferenceCollector) -> None:
    assert b.labelled_pairs() == a.labelled_pairs()
    sa, sb = a.status(), b.status()
    for name in STATUS_FIELDS:
        assert getattr(sb, name) == getattr(sa, name), name
    assert b.method.defender() == a.method.defender()
    assert b.method.challenger() == a.method.challenger()  # insertion: the open bracket's segment
    assert [r for r in b.answers] == [r for r in a.answers]


def _same_segment(x, y) -> None:
    assert (x.segment_id, x.episode, x.start_step, x.n_absorbing) == (
        y.segment_id, y.episode, y.start_step, y.n_absorbing)
    for name in ("observations", "actions", "true_rewards"):
        ax, ay = getattr(x, name), getattr(y, name)
        assert ax.dtype == ay.dtype and ax.shape == ay.shape, name
        np.testing.assert_array_equal(ax, ay)


@pytest.mark.parametrize("method", ["root", "sequential", "pairwise", "insertion"])
def test_round_trip_rebuilds_the_collector(tmp_path: Path, method: str) -> None:
    path = label_store_path(tmp_path)
    labels = [1, 2, 4, 3, 1, 1, 2, 2]  # skip and equal included; 8 answers = 2 sessions of 3 + 2
    with LabelStore(path) as store:
        c, changed = store.open_collector(OBS_DIM, 8, _config(method), np.random.default_rng(0))
        assert changed == [] and not store.has_state()
        _feed(c)
        trained: list[int] = []
        _answer(store, c, labels, trained)
        pending = store.get_query(c)
        assert c.reward_model_version == 2 and pending is not None
    with LabelStore(path) as store:
        r, changed = store.open_collector(OBS_DIM, 8, _config(method), np.random.default_rng(5))
        assert changed == []
        assert store.reward_model()[0] == 2 and store.reward_model()[2] == trained[-1]
    _same_state(c, r)
    assert r.status().feedback_count == len(labels) and r.status().session_index == 2
    q = r.pending_query
    assert (q.query_id, q.defender_side, q.session) == (
        pending.query_id, pending.defender_side, pending.session)
    _same_segment(q.left, pending.left)
    _same_segment(q.right, pending.right)
    for a, b in zip(c.answers, r.answers):
        for sid in (a.defender_id, a.challenger_id):
            _same_segment(c.segment(sid), r.segment(sid))
    assert r.rng.bit_generator.state == c.rng.bit_generator.state  # the random stream goes on
    obs, act = np.ones((3, OBS_DIM), np.float32), np.zeros(3, np.int64)
    np.testing.assert_array_equal(r.reward_fn(obs, act), c.reward_fn(obs, act))
    # both go on identically from the same answer
    assert r.submit(q.query_id, Label.RIGHT).pair_count == c.submit(q.query_id, Label.RIGHT).pair_count


def test_the_file_holds_every_answer_once_with_its_segments(tmp_path: Path) -> None:
    """Read back with plain sqlite3, not the store: what another tool would see."""
    path = label_store_path(tmp_path)
    with LabelStore(path) as store:
        c, _ = store.open_collector(OBS_DIM, 8, _config(n=50), np.random.default_rng(0))
        _feed(c)
        _answer(store, c, [1, 2, 3, 4, 1], [])
        # An episode fed with the optional display columns: its segments carry them to the file.
        rng = np.random.default_rng(9)
        for t in range(6):
            c.add_transition(100, t, rng.normal(size=OBS_DIM), t % 8, 1.0,
                             next_obs=np.full(OBS_DIM, t, np.float32), joints=np.full(6, 0.1 * t, np.float32))
        shown = []
        while not any(s.episode == 100 for s in shown):
            pending = store.get_query(c)
            shown = [pending.left, pending.right]
            store.submit(c, pending.query_id, 2, "console:web")
        for seg in shown:
            got = store.segment_extras(seg.segment_id)
            if seg.episode == 100:
                np.testing.assert_array_equal(got[0], np.full(OBS_DIM, seg.start_step + 3, np.float32))
                np.testing.assert_array_equal(got[1][:, 0], 0.1 * np.arange(seg.start_step, seg.start_step + 4,
                                                                             dtype=np.float32))
                again = store.segment(seg.segment_id)  # read back into the segment's own columns
                np.testing.assert_array_equal(again.joint_positions, got[1])
            else:
                assert got == (None, None)
    db = sqlite3.connect(path)
    assert db.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
    assert db.execute("PRAGMA user_version").fetchone()[0] == SCHEMA_VERSION
    rows = db.execute("SELECT query_id, label, source, left_id, right_id, defender_id, challenger_id "
                      "FROM answers ORDER BY seq").fetchall()
    n = len(rows)
    assert [r[0] for r in rows] == [a.query_id for a in c.answers] == list(range(1, n + 1)) and n >= 6
    assert [r[1] for r in rows] == [1, 2, 3, 4, 1] + [2] * (n - 5) and rows[-1][2] == "console:web"
    for r in rows:
        assert {r[3], r[4]} == {r[5], r[6]}
    referenced = {i for r in rows for i in r[3:]}
    stored = {r[0] for r in db.execute("SELECT segment_id FROM segments")}
    assert referenced <= stored
    assert db.execute("PRAGMA foreign_key_check").fetchall() == []
    db.close()


@given(method=st.sampled_from(["root", "sequential", "pairwise", "insertion"]),
       labels=st.lists(st.sampled_from([1, 2, 3, 4]), min_size=1, max_size=14),
       n=st.integers(1, 5), resume_n=st.integers(1, 6))
@settings(max_examples=20, deadline=None)
def test_any_answer_sequence_resumes_to_the_same_pairs(method, labels, n, resume_n) -> None:
    """Even under another answers_per_update: the log's sessions are replayed, not regrouped."""
    cfg = replace(_config(method, n), train_reward_model=False)
    with tempfile.TemporaryDirectory() as tmp:
        path = label_store_path(tmp)
        with LabelStore(path) as store:
            c, _ = store.open_collector(OBS_DIM, 8, cfg, np.random.default_rng(0))
            _feed(c, episodes=20)
            _answer(store, c, labels, [])
        with LabelStore(path) as store:
            r, changed = store.open_collector(OBS_DIM, 8, replace(cfg, answers_per_update=resume_n),
                                              np.random.default_rng(0))
        assert ("answers_per_update" in changed) == (resume_n != n)
    assert r.labelled_pairs() == c.labelled_pairs()
    assert (r.feedback_count, r.status().session_index) == (c.feedback_count, c.status().session_index)
    assert (r.method.defender(), r.method.challenger()) == (c.method.defender(), c.method.challenger())


def test_a_failed_write_refuses_the_answer_and_changes_nothing(tmp_path: Path) -> None:
    """Another connection holding SQLite's write lock (a real SQLITE_BUSY) on the answer that
    ends a session."""
    path = label_store_path(tmp_path)
    store = LabelStore(path)
    c, _ = store.open_collector(OBS_DIM, 8, replace(_config(n=3), train_reward_model=False),
                                np.random.default_rng(0))
    _feed(c)
    _answer(store, c, [1, 2], [])
    q = store.get_query(c)
    before = (c.labelled_pairs(), c.status(), c.answers, c.pending_query, set(c._session_windows),
              c.rng.bit_generator.state, store.answers())
    store._conn.execute("PRAGMA busy_timeout=0")  # fail at once instead of waiting 5 s
    other = sqlite3.connect(path, isolation_level=None)
    other.execute("BEGIN IMMEDIATE")
    res = store.submit(c, q.query_id, Label.LEFT, "test")
    assert not res.accepted
    assert str(path) in res.message and "locked" in res.message, res.message
    assert (res.feedback_count, res.pair_count) == (2, before[1].pair_count)
    assert store.last_error
    after = (c.labelled_pairs(), c.status(), c.answers, c.pending_query, set(c._session_windows),
             c.rng.bit_generator.state, store.answers())
    assert after == before
    # Once the lock is released the same answer goes in, once.
    other.execute("ROLLBACK")
    other.close()
    res = store.submit(c, q.query_id, Label.LEFT, "test")
    assert res.accepted and res.feedback_count == 3 and c.status().session_index == 1
    assert [a.query_id for a in store.answers()] == [1, 2, 3] and store.last_error == ""
    store.close()
    with LabelStore(path) as again:
        r, _ = again.open_collector(OBS_DIM, 8, replace(_config(n=3), train_reward_model=False),
                                    np.random.default_rng(0))
    _same_state(c, r)


def test_an_unexpected_error_inside_a_write_rolls_it_back(tmp_path: Path) -> None:
    """Not an SQLite error (here writing the session state raising): the transaction is
    rolled back, the answer refused, and the very next submission is stored normally."""
    store = LabelStore(label_store_path(tmp_path))
    c, _ = store.open_collector(OBS_DIM, 8, replace(_config(n=3), train_reward_model=False),
                                np.random.default_rng(0))
    _feed(c)
    q = store.get_query(c)

    def broken(_conn, _collector):
        raise RuntimeError("state exploded")

    store._put_state = broken
    res = store.submit(c, q.query_id, Label.LEFT, "test")
    del store._put_state
    assert not res.accepted and "state exploded" in res.message, res.message
    assert not store._conn.in_transaction and store.answers() == [] and c.feedback_count == 0
    res = store.submit(c, q.query_id, Label.LEFT, "test")
    assert res.accepted, res.message
    assert [a.query_id for a in store.answers()] == [q.query_id]
    store.close()


def test_a_closed_store_refuses_answers_and_queries(tmp_path: Path) -> None:
    store = LabelStore(label_store_path(tmp_path))
    c, _ = store.open_collector(OBS_DIM, 8, _config(), np.random.default_rng(0))
    _feed(c)
    q = store.get_query(c)
    store.close()
    before = (c.labelled_pairs(), c.status(), c.answers)
    res = store.submit(c, q.query_id, Label.RIGHT)
    assert not res.accepted and "closed" in res.message, res.message
    assert (c.labelled_pairs(), c.status(), c.answers) == before
    assert c.pending_query is q
    # a new query that cannot be stored is not handed out, and stays pending in memory
    c.submit(q.query_id, Label.RIGHT)
    with pytest.raises(LabelStoreError, match="pending query 2"):
        store.get_query(c)
    assert c.pending_query.query_id == 2


def test_a_query_is_stored_when_created_and_served_again_after_a_restart(tmp_path: Path) -> None:
    path = label_store_path(tmp_path)
    with LabelStore(path) as store:
        c, _ = store.open_collector(OBS_DIM, 8, _config(), np.random.default_rng(0))
        _feed(c)
        q = store.get_query(c)  # nothing answered yet: a crash now must not lose the query
    with LabelStore(path) as store:
        r, _ = store.open_collector(OBS_DIM, 8, _config(), np.random.default_rng(0))
        assert store.get_query(r) is r.pending_query
    assert r.pending_query.query_id == q.query_id and r.feedback_count == 0
    _same_segment(r.pending_query.left, q.left)
    assert r.submit(q.query_id, Label.LEFT).accepted


def test_method_or_shape_mismatch_is_refused_with_a_clear_error(tmp_path: Path) -> None:
    path = label_store_path(tmp_path)
    with LabelStore(path) as store:
        c, _ = store.open_collector(OBS_DIM, 8, _config("root"), np.random.default_rng(0))
        _feed(c)
        _answer(store, c, [1], [])
    with LabelStore(path) as store:
        with pytest.raises(ConfigMismatchError, match=r"method 'root'.*'pairwise'") as err:
            store.open_collector(OBS_DIM, 8, _config("pairwise"), np.random.default_rng(0))
        assert str(path) in str(err.value)
        with pytest.raises(ConfigMismatchError, match="obs_dim"):
            store.open_collector(OBS_DIM + 1, 8, _config("root"), np.random.default_rng(0))
        with pytest.raises(ConfigMismatchError, match="length"):
            store.open_collector(OBS_DIM, 8, replace(_config("root"), segment=SegmentConfig(length=5)),
                                 np.random.default_rng(0))
        # nothing was changed by the refusals
        r, _ = store.open_collector(OBS_DIM, 8, _config("root"), np.random.default_rng(0))
    assert r.feedback_count == 1


def _corrupt(path: Path) -> None:
    data = bytearray(path.read_bytes())
    data[100:2100] = b"\xa5" * 2000  # the schema page (first page after the header)
    path.write_bytes(bytes(data))


@pytest.mark.parametrize("damage,match", [
    (lambda p: p.write_bytes(b"not a database at all, just some text\n" * 200), "not a database"),
    (_corrupt, "malformed|corrupt"),
    (lambda p: p.write_bytes(p.read_bytes()[:1500]), "malformed|corrupt"),  # truncated
])
def test_a_corrupt_file_gives_a_clear_error_naming_it(tmp_path: Path, damage, match) -> None:
    path = label_store_path(tmp_path)
    with LabelStore(path) as store:
        c, _ = store.open_collector(OBS_DIM, 8, _config(), np.random.default_rng(0))
        _feed(c)
        _answer(store, c, [1, 2, 1, 2], [])
    damage(path)
    with pytest.raises(LabelStoreError, match=match) as err:
        with LabelStore(path) as store:
            store.open_collector(OBS_DIM, 8, _config(), np.random.default_rng(0))
    assert str(path) in str(err.value)


def test_a_foreign_or_newer_file_is_refused(tmp_path: Path) -> None:
    foreign = tmp_path / "foreign.sqlite"
    db = sqlite3.connect(foreign)
    db.execute("CREATE TABLE songs (title TEXT)")
    db.commit()
    db.close()
    with pytest.raises(LabelStoreError, match="not a seqrank label store") as err:
        LabelStore(foreign)
    assert str(foreign) in str(err.value)
    newer = tmp_path / "newer.sqlite"
    LabelStore(newer).close()
    db = sqlite3.connect(newer)
    db.execute(f"PRAGMA user_version={SCHEMA_VERSION + 1}")
    db.close()
    with pytest.raises(LabelStoreError, match="schema version"):
        LabelStore(newer)


def test_one_process_at_a_time(tmp_path: Path) -> None:
    path = label_store_path(tmp_path)
    with LabelStore(path):
        with pytest.raises(LabelStoreError, match="in use"):
            LabelStore(path)
    LabelStore(path).close()  # released on close (and by the kernel when a process dies)


def test_a_store_without_next_states_is_refused_for_the_transition_model(tmp_path: Path) -> None:
    """Segments stored without the state after their last step (an older seqrank) cannot train
    the potential reward model: resuming with it is refused with the reason, nothing changes."""
    path = label_store_path(tmp_path)
    with LabelStore(path) as store:
        c, _ = store.open_collector(OBS_DIM, 8, replace(_config(n=3), train_reward_model=False),
                                    np.random.default_rng(0))
        _feed(c)  # add_episode: no next states
        _answer(store, c, [1, 2, 1], [])
    before = path.read_bytes()
    potential = replace(_config(n=3), reward=RewardModelConfig(hidden=8, max_epochs=3, inputs="potential"))
    with LabelStore(path) as store:
        with pytest.raises(ConfigMismatchError, match="reward.inputs:=state_action"):
            store.open_collector(OBS_DIM, 8, potential, np.random.default_rng(0))
    assert path.read_bytes() == before


def _confirm_config(method: str = "root", n: int = 6, fraction: float = 1.0) -> CollectorConfig:
    return replace(_config(method, n), confirm_fraction=fraction, train_reward_model=False)


@pytest.mark.parametrize("method", ["root", "insertion"])
def test_a_held_answer_waits_for_its_confirmation_across_restarts(tmp_path: Path, method: str) -> None:
    """Crash after the held answer (no confirming query yet), then after the confirming query was
    stored: the same query is asked, and the answer enters only once it is confirmed."""
    path = label_store_path(tmp_path)
    with LabelStore(path) as store:
        c, _ = store.open_collector(OBS_DIM, 8, _confirm_config(method), np.random.default_rng(0))
        _feed(c)
        _answer(store, c, [Label.LEFT, Label.RIGHT], [])  # the first answer, confirmed
        q = store.get_query(c)
        assert store.submit(c, q.query_id, Label.LEFT, "test").accepted  # held
        pairs = c.labelled_pairs()
    with LabelStore(path) as store:  # restart 1: nothing pending, one answer held
        r, _ = store.open_collector(OBS_DIM, 8, _confirm_config(method), np.random.default_rng(0))
        assert r.status().held_query_id == q.query_id and r.labelled_pairs() == pairs
        again = store.get_query(r)
        assert again.confirms == q.query_id
        assert (again.left.segment_id, again.right.segment_id) == (q.right.segment_id, q.left.segment_id)
    with LabelStore(path) as store:  # restart 2: the confirming query itself is served again
        r, changed = store.open_collector(OBS_DIM, 8, _confirm_config(method, fraction=0.0),
                                          np.random.default_rng(0))
        assert changed == ["confirm_fraction"]  # a new fraction does not reinterpret the log
        served = store.get_query(r)
        assert (served.query_id, served.confirms, served.defender_side) == (
            again.query_id, q.query_id, again.defender_side)
        assert served.ranking == again.ranking
        assert store.submit(r, served.query_id, Label.RIGHT, "test").accepted  # agrees (sides swapped)
        assert r.status().held_query_id == 0 and r.status().confirmed_count == 2
        confirmed = r.labelled_pairs()
    assert len(confirmed) > len(pairs)
    with LabelStore(path) as store:  # and the resolved answer replays the same
        back, _ = store.open_collector(OBS_DIM, 8, _confirm_config(method), np.random.default_rng(0))
    assert back.labelled_pairs() == confirmed and back.status().held_query_id == 0


@given(method=st.sampled_from(["root", "sequential", "pairwise", "insertion"]),
       labels=st.lists(st.sampled_from([1, 2, 3, 4]), min_size=1, max_size=16),
       fraction=st.sampled_from([0.5, 1.0]), resume_fraction=st.sampled_from([0.0, 0.5, 1.0]))
@settings(max_examples=20, deadline=None)
def test_any_answer_sequence_with_confirmation_resumes_the_same(method, labels, fraction, resume_fraction) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        path = label_store_path(tmp)
        with LabelStore(path) as store:
            c, _ = store.open_collector(OBS_DIM, 8, _confirm_config(method, 5, fraction), np.random.default_rng(0))
            _feed(c, episodes=20)
            _answer(store, c, labels, [])
        with LabelStore(path) as store:
            r, _ = store.open_collector(OBS_DIM, 8, _confirm_config(method, 5, resume_fraction),
                                        np.random.default_rng(0))
            _same_state(c, r)
            for name in ("confirm_count", "confirmed_count", "held_query_id"):
                assert getattr(r.status(), name) == getattr(c.status(), name), name
            if c.status().held_query_id:  # the confirming query comes next, after the restart too
                mine, theirs = c.get_query(), store.get_query(r)
                assert (theirs.query_id, theirs.confirms, theirs.left.segment_id) == (
                    mine.query_id, mine.confirms, mine.left.segment_id)


def test_a_failed_write_of_a_held_or_confirming_answer_changes_nothing(tmp_path: Path) -> None:
    """The write fails for the held answer, then for its confirmation: each time the collector is
    exactly as before (held answer, pending confirming query), and the retry goes in once."""
    store = LabelStore(label_store_path(tmp_path))
    c, _ = store.open_collector(OBS_DIM, 8, _confirm_config(), np.random.default_rng(0))
    _feed(c)

    def broken(_conn, _collector):
        raise RuntimeError("state exploded")

    for label in (Label.LEFT, Label.RIGHT):  # held, then its agreeing confirmation
        q = store.get_query(c)
        before = (c.labelled_pairs(), c.status(), c.answers, c.pending_query, set(c._session_windows))
        store._put_state = broken
        assert not store.submit(c, q.query_id, label, "test").accepted
        del store._put_state
        assert (c.labelled_pairs(), c.status(), c.answers, c.pending_query, set(c._session_windows)) == before
        assert store.submit(c, q.query_id, label, "test").accepted
    s = c.status()
    assert (s.feedback_count, s.confirmed_count, s.held_query_id, s.pair_count) == (2, 1, 0, 1)
    store.close()
