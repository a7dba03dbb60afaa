"""LabelStore: every accepted answer on disk before it is acknowledged, and resume after a crash.

Human answers are the most expensive data the system has, so none may be lost or counted twice.
One SQLite file (WAL journal, ``synchronous=FULL``: a commit is on disk when it returns) holds

- ``answers``: one row per accepted answer (query id, session, left/right and defender/challenger
  segment ids, the defender's side, the label as submitted, source, wall time). ``query_id`` is
  UNIQUE, so the same answer can never be stored twice;
- ``segments``: every segment an answer or the pending query refers to, all arrays included
  (observations, actions, true rewards, ``n_absorbing``; the segment's display columns, next
  observation and joint positions, when the replay was fed them);
- ``state``: what replaying the answers does not rebuild (``PreferenceCollector.session_state``:
  next query and segment ids, the schedule clock, the pending query) and the random stream;
- ``reward_model``: the latest model's bytes (``RewardModel.to_bytes``) and version;
- ``meta``: schema version, observation/action sizes and the collector config.

The answer log is the source of truth: :meth:`LabelStore.open_collector` rebuilds the ranking
trees and closure by replaying it through the comparison code
(``PreferenceCollector.from_state_dict``). :meth:`LabelStore.submit` writes the answer, its
segments and the new state in one transaction from ``PreferenceCollector.submit``'s
``before_accept`` hook: if the write fails the answer is refused and the collector is unchanged.
:meth:`LabelStore.get_query` stores a new pending query when it is created, so a restarted node
serves the same query id and segments. A lock file keeps a second process off the same store.
"""

from __future__ import annotations

import fcntl
import json
import os
import sqlite3
import threading
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np

from seqrank_core.preferences import (
    AnswerRecord, CollectorConfig, PreferenceCollector, Query, SubmitResult,
)
from seqrank_core.reward_model import RewardModel
from seqrank_core.segments import Label, Segment

__all__ = [
    "SCHEMA_VERSION",
    "ConfigMismatchError",
    "LabelStore",
    "LabelStoreError",
    "StoredAnswer",
    "inspect",
    "label_store_path",
]

SCHEMA_VERSION = 1
#: ``PRAGMA application_id`` of a label store ("SQRK"), so a foreign SQLite file is told apart.
APPLICATION_ID = 0x5351524B
#: Collector settings a resumed store must share: the answers were collected under them.
_MUST_MATCH = ("method",)

_SCHEMA = """
CREATE TABLE meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE segments (
    segment_id INTEGER PRIMARY KEY,
    episode INTEGER NOT NULL,
    start_step INTEGER NOT NULL,
    length INTEGER NOT NULL,
    obs_dim INTEGER NOT NULL,
    n_absorbing INTEGER NOT NULL,
    observations BLOB NOT NULL,      -- float32[length, obs_dim], little-endian, row-major
    actions BLOB NOT NULL,           -- int64[length]
    true_rewards BLOB NOT NULL,      -- float32[length], or empty where the scene does not know them
    next_observation BLOB,           -- float32[obs_dim] (display extra), NULL when unknown
    joint_positions BLOB             -- float32[length, 6] (display extra), NULL when unknown
);
CREATE TABLE answers (
    seq INTEGER PRIMARY KEY AUTOINCREMENT,
    query_id INTEGER NOT NULL UNIQUE,
    session INTEGER NOT NULL,
    left_id INTEGER NOT NULL REFERENCES segments(segment_id),
    right_id INTEGER NOT NULL REFERENCES segments(segment_id),
    defender_id INTEGER NOT NULL REFERENCES segments(segment_id),
    challenger_id INTEGER NOT NULL REFERENCES segments(segment_id),
    defender_side INTEGER NOT NULL CHECK (defender_side IN (1, 2)),
    label INTEGER NOT NULL CHECK (label BETWEEN 1 AND 4),
    source TEXT NOT NULL,
    wall_time REAL NOT NULL
);
CREATE TABLE state (id INTEGER PRIMARY KEY CHECK (id = 1), value TEXT NOT NULL, wall_time REAL NOT NULL);
CREATE TABLE reward_model (
    id INTEGER PRIMARY KEY CHECK (id = 1),
    version INTEGER NOT NULL,
    weights BLOB NOT NULL,
    last_train TEXT,
    trained_sessions INTEGER NOT NULL,
    wall_time REAL NOT NULL
);
"""
_TABLES = {"meta", "segments", "answers", "state", "reward_model"}


def label_store_path(data_dir: str | os.PathLike[str]) -> Path:
    """``<data_dir>/preference/labels.sqlite``."""
    return Path(data_dir) / "preference" / "labels.sqlite"


class LabelStoreError(RuntimeError):
    """A label store that cannot be opened, read or written; the message names the file."""


class ConfigMismatchError(LabelStoreError):
    """The store's answers were collected under settings this collector does not share."""


@dataclass(frozen=True)
class StoredAnswer:
    """One row of the ``answers`` table."""

    query_id: int
    session: int
    left_id: int
    right_id: int
    defender_id: int
    challenger_id: int
    defender_side: Label
    label: Label
    source: str
    wall_time: float  #: ``time.time()`` when it was stored

    def record(self) -> AnswerRecord:
        """The collector's log entry."""
        return AnswerRecord(self.query_id, self.session, self.defender_id, self.challenger_id,
                            self.defender_side, self.label, self.source)


def _blob(array: np.ndarray | None, dtype: str) -> bytes | None:
    return None if array is None else np.ascontiguousarray(array, dtype=dtype).tobytes()


def _array(blob: bytes | None, dtype: str, shape: tuple[int, ...]) -> np.ndarray | None:
    if blob is None:
        return None
    arr = np.frombuffer(blob, dtype=dtype)
    if arr.size != int(np.prod(shape)):
        raise ValueError(f"{arr.size} values where shape {shape} needs {int(np.prod(shape))}")
    return arr.reshape(shape).astype(dtype[1:], copy=True)


class LabelStore:
    """The preference node's durable answers and state (see the module docstring).

    Thread-safe (one connection behind a lock); one process at a time (a lock file).
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self._lock = threading.RLock()
        self._stored_pending = 0  # query id of the pending query last written
        self.last_error = ""  #: why the last write failed ('' once a write succeeds)
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._lock_file = open(self.path.with_name(self.path.name + ".lock"), "a+")
        except OSError as exc:
            raise LabelStoreError(f"cannot create the label store {self.path}: {exc}") from exc
        try:
            fcntl.flock(self._lock_file, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            self._lock_file.close()
            raise LabelStoreError(f"the label store {self.path} is in use by another process "
                                  f"(lock {self._lock_file.name} is held): {exc}") from exc
        try:
            self._conn = self._connect()
        except BaseException:
            self._lock_file.close()
            raise

    # ------------------------------------------------------------------ opening
    def _connect(self) -> sqlite3.Connection:
        existed = self.path.exists() and self.path.stat().st_size > 0
        try:
            conn = sqlite3.connect(self.path, isolation_level=None, check_same_thread=False)
        except sqlite3.Error as exc:
            raise LabelStoreError(f"cannot open the label store {self.path}: {exc}") from exc
        try:
            check = conn.execute("PRAGMA quick_check").fetchone()[0]
            if check != "ok":
                raise LabelStoreError(f"the label store {self.path} is corrupt (SQLite quick_check: "
                                      f"{check}); move it away to start a new one")
            app_id = conn.execute("PRAGMA application_id").fetchone()[0]
            version = conn.execute("PRAGMA user_version").fetchone()[0]
            tables = {r[0] for r in conn.execute("SELECT name FROM sqlite_master WHERE type='table'")}
            if app_id != APPLICATION_ID:
                if existed and tables:
                    raise LabelStoreError(
                        f"{self.path} is a SQLite file but not a seqrank label store (application_id "
                        f"{app_id:#x}, tables {sorted(tables)}); give the node another data_dir")
            elif version > SCHEMA_VERSION:
                raise LabelStoreError(f"the label store {self.path} has schema version {version}; "
                                      f"this seqrank reads version {SCHEMA_VERSION} (upgrade seqrank)")
            elif version != SCHEMA_VERSION or not _TABLES <= tables:
                raise LabelStoreError(f"the label store {self.path} is incomplete (schema version "
                                      f"{version}, tables {sorted(tables)}); move it away")
            conn.execute("PRAGMA journal_mode=WAL")
            conn.execute("PRAGMA synchronous=FULL")
            conn.execute("PRAGMA foreign_keys=ON")
        except LabelStoreError:
            conn.close()
            raise
        except sqlite3.Error as exc:
            conn.close()
            raise LabelStoreError(f"{self.path} is not a readable label store ({exc}); move it "
                                  "away to start a new one") from exc
        if app_id != APPLICATION_ID:
            self._create_schema(conn)
        return conn

    def _create_schema(self, conn: sqlite3.Connection) -> None:
        """Tables, schema version and application id in one transaction (a crash leaves none)."""
        try:
            conn.execute("BEGIN IMMEDIATE")
            for statement in _SCHEMA.split(";"):
                if statement.strip():
                    conn.execute(statement)
            conn.execute("INSERT OR REPLACE INTO meta VALUES ('schema_version', ?)",
                         (str(SCHEMA_VERSION),))
            conn.execute("INSERT OR REPLACE INTO meta VALUES ('created', ?)", (repr(time.time()),))
            conn.execute(f"PRAGMA user_version={SCHEMA_VERSION}")
            conn.execute(f"PRAGMA application_id={APPLICATION_ID}")
            conn.execute("COMMIT")
        except sqlite3.Error as exc:
            conn.close()
            raise LabelStoreError(f"cannot create the label store {self.path}: {exc}") from exc

    def close(self) -> None:
        """Close the database and release the lock (idempotent)."""
        with self._lock:
            try:
                self._conn.close()
            finally:
                if not self._lock_file.closed:
                    self._lock_file.close()

    def __enter__(self) -> LabelStore:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------ resume
    def has_state(self) -> bool:
        """Whether a collector's state was ever written."""
        return self._query("SELECT COUNT(*) FROM state")[0][0] > 0

    def open_collector(self, obs_dim: int, n_actions: int, config: CollectorConfig,
                       rng: np.random.Generator) -> tuple[PreferenceCollector, list[str]]:
        """The collector to run: rebuilt from the store when it holds state, else a fresh one.

        Returns it with the config fields that differ from the stored run (empty for a fresh
        store). Raises :class:`ConfigMismatchError` when the comparison method or the segment
        shapes differ. The store then records this config.
        """
        changed: list[str] = []
        if self.has_state():
            collector, changed = self._resume(obs_dim, n_actions, config, rng)
        else:
            collector = PreferenceCollector(obs_dim, n_actions, config, rng)
        meta = {"obs_dim": str(obs_dim), "n_actions": str(n_actions),
                "config": json.dumps(asdict(config), sort_keys=True)}
        self._write("record the collector config", lambda c: c.executemany(
            "INSERT OR REPLACE INTO meta VALUES (?, ?)", list(meta.items())))
        pending = collector.pending_query
        self._stored_pending = pending.query_id if pending else 0
        return collector, changed

    def _resume(self, obs_dim: int, n_actions: int, config: CollectorConfig,
                rng: np.random.Generator) -> tuple[PreferenceCollector, list[str]]:
        meta = dict(self._query("SELECT key, value FROM meta"))
        try:
            stored_cfg = json.loads(meta["config"])
            stored_dims = int(meta["obs_dim"]), int(meta["n_actions"])
            state = json.loads(self._query("SELECT value FROM state WHERE id = 1")[0][0])
        except (KeyError, ValueError, IndexError) as exc:
            raise LabelStoreError(f"the label store {self.path} has no readable config or state "
                                  f"({exc!r}); move it away to start a new one") from exc
        current = asdict(config)
        for name in _MUST_MATCH:
            if stored_cfg.get(name) != current[name]:
                raise ConfigMismatchError(
                    f"the label store {self.path} holds answers collected with {name} "
                    f"{stored_cfg.get(name)!r}, but this collector uses {current[name]!r}: resume with "
                    f"{name}:={stored_cfg.get(name)} or give the node another data_dir")
        if stored_dims != (obs_dim, n_actions) or stored_cfg.get("segment", {}).get("length") != \
                config.segment.length:
            raise ConfigMismatchError(
                f"the label store {self.path} holds segments of obs_dim, n_actions, length "
                f"{(*stored_dims, stored_cfg.get('segment', {}).get('length'))}, but this collector "
                f"uses {(obs_dim, n_actions, config.segment.length)}; give the node another data_dir")
        changed = sorted(_diff(stored_cfg, current))
        if config.reward.inputs == "potential":
            # The transition reward model needs the state after each segment's last step.
            missing = self._query("SELECT COUNT(*) FROM segments WHERE next_observation IS NULL "
                                  "AND n_absorbing = 0")[0][0]
            if missing:
                raise ConfigMismatchError(
                    f"the label store {self.path} holds {missing} segments stored without the state after "
                    "their last step (recorded by an older seqrank), which the transition reward model "
                    "(reward.inputs potential) needs: resume with reward.inputs:=state_action, or give the "
                    "node another data_dir")
        try:
            answers = self.answers()
            segments = [self._segment(row) for row in self._query("SELECT * FROM segments")]
            model = self._query("SELECT version, weights, last_train FROM reward_model")
            full = {**state, "format": 1, "obs_dim": obs_dim, "n_actions": n_actions,
                    "config": current, "segments": [s.to_dict() for s in segments],
                    "answers": [{**asdict(a.record()), "defender_side": int(a.defender_side),
                                 "label": int(a.label)} for a in answers],
                    "reward_model_version": model[0][0] if model else 0,
                    "last_train": json.loads(model[0][2]) if model and model[0][2] else None,
                    "reward_model": None}
            collector = PreferenceCollector.from_state_dict(full, rng)
            if model:
                collector.reward_model = RewardModel.from_bytes(model[0][1])
            if state.get("rng") and state["rng"].get("bit_generator") == type(rng.bit_generator).__name__:
                rng.bit_generator.state = state["rng"]
        except LabelStoreError:
            raise
        except Exception as exc:  # a damaged row or model blob: say which file, never half-resume
            raise LabelStoreError(f"the label store {self.path} cannot be replayed: {exc!r}") from exc
        if collector.feedback_count != len(answers):
            raise LabelStoreError(f"the label store {self.path} replayed {collector.feedback_count} "
                                  f"of {len(answers)} answers")
        return collector, changed

    # ------------------------------------------------------------------ writing
    def submit(self, collector: PreferenceCollector, query_id: int, label: int, source: str = "") -> SubmitResult:
        """``collector.submit`` that acknowledges an answer only once it is on disk.

        The answer, both its segments and the collector's new state go in one transaction; if
        it fails the answer is refused (with the reason) and the collector is unchanged.
        """
        pending = collector.pending_query

        def write(record: AnswerRecord) -> None:
            assert pending is not None and pending.query_id == record.query_id
            self._write(f"store the answer to query {record.query_id}", lambda c: (
                self._put_segments(c, (pending.left, pending.right)),
                c.execute("INSERT INTO answers (query_id, session, left_id, right_id, defender_id, "
                          "challenger_id, defender_side, label, source, wall_time) "
                          "VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                          (record.query_id, record.session, pending.left.segment_id,
                           pending.right.segment_id, record.defender_id, record.challenger_id,
                           int(record.defender_side), int(record.label), record.source, time.time())),
                self._put_state(c, collector)))

        return collector.submit(query_id, label, source, before_accept=write)

    def get_query(self, collector: PreferenceCollector) -> Query | None:
        """``collector.get_query``, storing a newly created query before it is returned.

        Raises :class:`LabelStoreError` when it cannot be stored; the query stays pending in
        memory and the next call tries again (an answer to it stores its segments anyway).
        """
        query = collector.get_query()
        if query is not None and query.query_id != self._stored_pending:
            self._write(f"store the pending query {query.query_id}", lambda c: (
                self._put_segments(c, (query.left, query.right)),
                self._put_state(c, collector)))
            self._stored_pending = query.query_id
        return query

    def save_reward_model(self, collector: PreferenceCollector, trained_sessions: int) -> None:
        """Store the collector's current reward model, version and last training report.
        ``trained_sessions``: sessions whose answers the model was trained on."""
        rep = collector.last_train
        # The state goes with it: training drew from the collector's rng, and a resumed node must
        # continue that stream exactly where the live one would.
        self._write(f"store reward model v{collector.reward_model_version}", lambda c: (c.execute(
            "INSERT OR REPLACE INTO reward_model VALUES (1, ?, ?, ?, ?, ?)",
            (collector.reward_model_version, collector.reward_model.to_bytes(),
             None if rep is None else json.dumps(asdict(rep)), int(trained_sessions), time.time())),
            self._put_state(c, collector)))

    def _put_segments(self, conn: sqlite3.Connection, segments: tuple[Segment, ...]) -> None:
        for seg in segments:
            next_obs, joints = seg.next_observation, seg.joint_positions
            obs = np.asarray(seg.observations)
            conn.execute(
                "INSERT OR IGNORE INTO segments VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                (seg.segment_id, seg.episode, seg.start_step, seg.length,
                 int(obs.shape[1]) if obs.ndim == 2 else 0, int(seg.n_absorbing),
                 _blob(obs, "<f4"), _blob(seg.actions, "<i8"), _blob(seg.true_rewards, "<f4"),
                 _blob(next_obs, "<f4"), _blob(joints, "<f4")))

    def _put_state(self, conn: sqlite3.Connection, collector: PreferenceCollector) -> None:
        state = {**collector.session_state(), "rng": collector.rng.bit_generator.state}
        conn.execute("INSERT OR REPLACE INTO state VALUES (1, ?, ?)", (json.dumps(state), time.time()))

    def _write(self, what: str, body: Callable[[sqlite3.Connection], Any]) -> None:
        """Run ``body`` in one transaction; any failure rolls it back and raises LabelStoreError."""
        with self._lock:
            conn = self._conn
            try:
                conn.execute("BEGIN IMMEDIATE")
                body(conn)
                conn.execute("COMMIT")
            except Exception as exc:  # noqa: BLE001 -- whatever failed, the transaction must not stay open
                try:
                    if conn.in_transaction:
                        conn.execute("ROLLBACK")
                except sqlite3.Error:
                    pass
                self.last_error = f"could not {what} in {self.path}: {exc}"
                raise LabelStoreError(self.last_error) from exc
            self.last_error = ""

    # ------------------------------------------------------------------ reading
    def _query(self, sql: str, args: tuple = ()) -> list[tuple]:
        with self._lock:
            try:
                return self._conn.execute(sql, args).fetchall()
            except sqlite3.Error as exc:
                raise LabelStoreError(f"could not read the label store {self.path}: {exc}") from exc

    def answers(self) -> list[StoredAnswer]:
        """Every stored answer, in the order they were accepted."""
        rows = self._query("SELECT query_id, session, left_id, right_id, defender_id, challenger_id, "
                           "defender_side, label, source, wall_time FROM answers ORDER BY seq")
        return [StoredAnswer(*r[:6], Label(r[6]), Label(r[7]), r[8], r[9]) for r in rows]

    def segment(self, segment_id: int) -> Segment:
        """A stored segment (KeyError when there is none)."""
        rows = self._query("SELECT * FROM segments WHERE segment_id = ?", (int(segment_id),))
        if not rows:
            raise KeyError(f"segment {segment_id} is not in {self.path}")
        return self._segment(rows[0])

    def segment_extras(self, segment_id: int) -> tuple[np.ndarray | None, np.ndarray | None]:
        """The display extras stored with a segment: (next_observation, joint_positions)."""
        rows = self._query("SELECT length, obs_dim, next_observation, joint_positions FROM segments "
                           "WHERE segment_id = ?", (int(segment_id),))
        if not rows:
            return None, None
        length, obs_dim, next_obs, joints = rows[0]
        return _array(next_obs, "<f4", (obs_dim,)), _array(joints, "<f4", (length, 6))

    def reward_model(self) -> tuple[int, bytes, int] | None:
        """(version, ``RewardModel.to_bytes()``, trained sessions) of the stored model, if any."""
        rows = self._query("SELECT version, weights, trained_sessions FROM reward_model")
        return (int(rows[0][0]), bytes(rows[0][1]), int(rows[0][2])) if rows else None

    def _segment(self, row: tuple) -> Segment:
        sid, episode, start, length, obs_dim, n_abs, obs, actions, rewards, next_obs, joints = row[:11]
        try:
            n_rewards = len(rewards) // 4
            return Segment(int(sid), int(episode), int(start), _array(obs, "<f4", (length, obs_dim)),
                           _array(actions, "<i8", (length,)), _array(rewards, "<f4", (n_rewards,)),
                           int(n_abs), _array(next_obs, "<f4", (obs_dim,)),
                           _array(joints, "<f4", (length, 6)))
        except ValueError as exc:
            raise LabelStoreError(f"segment {sid} in {self.path} is damaged: {exc}") from exc


def inspect(path: str | Path) -> tuple[dict[str, Any] | None, str | None, str]:
    """Read-only look at a label store (``seqrank doctor``): ``(summary, None, '')`` of a copy
    of the store and its WAL made in a temporary folder (deleted after), or ``(None, problem,
    kind)`` with kind 'damaged', 'foreign' or 'newer'. ``summary`` holds the answer, session
    and segment counts, the last answer's time, the method, schema version, obs_dim, reward
    model version and pending query id (``{"empty": True}`` for an empty file).

    Never opened in place: even a read-only SQLite connection may create ``-wal``/``-shm`` files
    beside a WAL database, and the live node's lock must not be touched.
    """
    import shutil
    import tempfile

    path = Path(path)
    with tempfile.TemporaryDirectory(prefix="seqrank-inspect-") as tmp:
        copy = Path(tmp) / path.name
        shutil.copyfile(path, copy)
        if copy.stat().st_size == 0:
            return {"empty": True}, None, ""
        wal = path.with_name(path.name + "-wal")
        if wal.is_file():
            shutil.copyfile(wal, Path(tmp) / wal.name)
        conn = sqlite3.connect(copy)
        try:
            check = conn.execute("PRAGMA quick_check").fetchone()[0]
            if check != "ok":
                return None, f"corrupt (SQLite quick_check: {check})", "damaged"
            app_id = conn.execute("PRAGMA application_id").fetchone()[0]
            version = conn.execute("PRAGMA user_version").fetchone()[0]
            tables = {r[0] for r in conn.execute("SELECT name FROM sqlite_master WHERE type='table'")}
            if app_id != APPLICATION_ID:
                if not tables:
                    return {"empty": True}, None, ""
                return None, (f"a SQLite file but not a seqrank label store (application_id "
                              f"{app_id:#x}, tables {sorted(tables)})"), "foreign"
            if version > SCHEMA_VERSION:
                return None, f"schema version {version}; this seqrank reads {SCHEMA_VERSION}", "newer"
            if version != SCHEMA_VERSION or not _TABLES <= tables:  # what LabelStore requires
                return None, f"incomplete (schema version {version}, tables {sorted(tables)})", "damaged"
            meta = dict(conn.execute("SELECT key, value FROM meta"))
            answers, sessions, last = conn.execute(
                "SELECT COUNT(*), COUNT(DISTINCT session), MAX(wall_time) FROM answers").fetchone()
            model = conn.execute("SELECT version FROM reward_model").fetchone()
            state = conn.execute("SELECT value FROM state").fetchone()
            pending = (json.loads(state[0]).get("pending") or {}).get("query_id") if state else None
            method = json.loads(meta["config"]).get("method") if "config" in meta else None
            return {"answers": answers, "sessions": sessions, "last_answer_time": last,
                    "segments": conn.execute("SELECT COUNT(*) FROM segments").fetchone()[0],
                    "method": method, "schema_version": version, "obs_dim": meta.get("obs_dim"),
                    "reward_model_version": model[0] if model else 0, "pending_query_id": pending}, None, ""
        except (sqlite3.Error, ValueError, KeyError, AttributeError) as exc:
            return None, f"unreadable ({type(exc).__name__}: {exc})", "damaged"
        finally:
            conn.close()


def _diff(stored: dict[str, Any], current: dict[str, Any], prefix: str = "") -> list[str]:
    """Dotted names of the config fields that differ."""
    out = []
    for key in sorted(set(stored) | set(current)):
        a, b = stored.get(key), current.get(key)
        if isinstance(a, dict) and isinstance(b, dict):
            out += _diff(a, b, f"{prefix}{key}.")
        elif a != b:
            out.append(f"{prefix}{key}")
    return out

