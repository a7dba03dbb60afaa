"""The preference node's label store over real processes and real DDS: SIGKILLed and restarted,
it resumes every acknowledged answer exactly once, the same session and the same pending query."""

from __future__ import annotations

import os
import signal
import sqlite3
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from tests.ros.suite import Probe

OBS_DIM = 10
STATUS_FIELDS = ("feedback_count", "pair_count", "segment_count", "conflict_count", "skip_count",
                 "equal_count", "session", "session_feedback", "pending_query_id", "root_segment_id",
                 "tree_size", "reward_model_version")


def _start(ros_env: dict[str, str], data_dir: Path, log: Path, **params) -> subprocess.Popen:
    """A preference node in its own process (as the launcher starts it), data in ``data_dir``."""
    args = {"use_sim_time": "false", "segment.length": "3", "answers_per_update": "3",
            "reward.hidden": "16", "reward.max_epochs": "5", "data_dir": str(data_dir), **params}
    cmd = [sys.executable, "-m", "seqrank_ros.nodes.preference_node", "--ros-args", "-r", "__node:=preference"]
    for name, value in args.items():
        cmd += ["-p", f"{name}:={value}"]
    with open(log, "ab") as out:
        return subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT, env=ros_env,
                                stdin=subprocess.DEVNULL)


def _kill(proc: subprocess.Popen) -> None:
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=10)


def _stop(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=15)
        except subprocess.TimeoutExpired:
            _kill(proc)


class _Client:
    """Service clients and a transition feeder on one probe; calls time out instead of failing,
    because the node on the other side gets killed."""

    def __init__(self, probe: Probe) -> None:
        from seqrank_interfaces.msg import Transition
        from seqrank_interfaces.srv import GetQuery, GetStatus, SubmitPreference

        self.probe, self._Transition = probe, Transition
        self.GetQuery, self.GetStatus, self.Submit = GetQuery, GetStatus, SubmitPreference
        node = probe.node
        self._query = node.create_client(GetQuery, "/preference/get_query")
        self._submit = node.create_client(SubmitPreference, "/preference/submit")
        self._status = node.create_client(GetStatus, "/preference/status")
        self._pub = node.create_publisher(Transition, "/policy/transition", 100)
        self._episode = 0
        self._feeding = threading.Event()
        self._feeder: threading.Thread | None = None

    def _call(self, client, request, timeout: float):
        if not client.wait_for_service(timeout_sec=timeout):
            return None
        future = client.call_async(request)
        deadline = time.monotonic() + timeout
        while not future.done() and time.monotonic() < deadline:
            time.sleep(0.005)
        if not future.done():
            client.remove_pending_request(future)
            return None
        return future.result()

    def status(self, timeout: float = 2.0):
        return self._call(self._status, self.GetStatus.Request(), timeout)

    def query(self, timeout: float = 2.0):
        return self._call(self._query, self.GetQuery.Request(), timeout)

    def submit(self, query_id: int, label: int, timeout: float = 2.0):
        return self._call(self._submit, self.Submit.Request(query_id=query_id, label=label,
                                                            source="test"), timeout)

    def wait_up(self, timeout: float = 90.0):
        """The status of a node that answers (a freshly started one)."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            s = self.status()
            if s is not None:
                return s
        raise AssertionError(f"no preference node answered /preference/status within {timeout} s")

    def episode(self, steps: int = 6) -> None:
        """One terminated episode with true rewards, next observations and joints."""
        ep, self._episode = self._episode, self._episode + 1
        for t in range(steps):
            obs = [0.01 * ep + 0.1 * t + 0.001 * i for i in range(OBS_DIM)]
            self._pub.publish(self._Transition(
                episode=ep, step=t, observation=obs, action=(ep + t) % 8,
                next_observation=[x + 0.05 for x in obs], has_true_reward=True,
                true_reward=float((ep * 7 + t * 3) % 11), terminated=t == steps - 1,
                joint_positions=[0.1 * t, -1.0, 1.0, 0.0, 0.5, float(ep % 5)]))

    def feed_until_query(self, timeout: float = 60.0):
        """Publish episodes until the node offers a query (the new node's subscription may
        take a moment to match)."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            q = self.query()
            if q is not None and q.available:
                return q
            self.episode()
            time.sleep(0.1)
        raise AssertionError(f"no query within {timeout} s")

    def start_feeding(self, period: float = 0.1) -> None:
        def run() -> None:
            while self._feeding.is_set():
                self.episode()
                time.sleep(period)

        self._feeding.set()
        self._feeder = threading.Thread(target=run, daemon=True)
        self._feeder.start()

    def stop_feeding(self) -> None:
        self._feeding.clear()
        if self._feeder is not None:
            self._feeder.join(timeout=5)


def _status_tuple(s) -> tuple:
    return tuple(getattr(s, name) for name in STATUS_FIELDS)


def _stored(data_dir: Path) -> list[tuple[int, int]]:
    """(query_id, label) of every stored answer, read with plain sqlite3."""
    db = sqlite3.connect(f"file:{data_dir / 'preference' / 'labels.sqlite'}?mode=ro", uri=True)
    try:
        return db.execute("SELECT query_id, label FROM answers ORDER BY seq").fetchall()
    finally:
        db.close()


def _logs(tmp_path: Path) -> str:
    return "\n".join(f"--- {p.name}\n{p.read_text(errors='replace')[-3000:]}"
                     for p in sorted(tmp_path.glob("*.log")))


@pytest.fixture()
def client(ros_env):
    probe = Probe("label_store_probe")
    c = _Client(probe)
    yield c
    c.stop_feeding()
    probe.close()


def test_a_sigkilled_node_resumes_answers_session_query_and_model(ros_env, tmp_path, client) -> None:
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from seqrank_interfaces.msg import RewardModel

    models: list = []
    latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
    client.probe.node.create_subscription(RewardModel, "/reward_model", models.append, latched)
    data = tmp_path / "data"
    node = _start(ros_env, data, tmp_path / "preference.log")
    try:
        client.wait_up()
        for _ in range(4):
            client.episode()
        labels = [1, 2, 3, 4, 1, 2, 1]  # K = 7: sessions of 3 end twice; equal and skip included
        acked = []
        for label in labels:
            q = client.feed_until_query()
            res = client.submit(q.query_id, label, timeout=30)
            assert res is not None and res.accepted, res
            acked.append((q.query_id, label))
        client.probe.wait_for(
            lambda: (client.status() or client.GetStatus.Response()).reward_model_version == 2,
            120, "the second reward model")
        pending = client.feed_until_query()
        before = client.status(timeout=30)
        assert before.feedback_count == 7 and before.session == 2 and before.session_feedback == 1
        assert before.pending_query_id == pending.query_id
        client.probe.wait_for(lambda: models and models[-1].version == 2, 30, "/reward_model v2")
        weights = bytes(models[-1].weights)

        _kill(node)
        models.clear()
        node = _start(ros_env, data, tmp_path / "preference.log")
        after = client.wait_up()
        assert _status_tuple(after) == _status_tuple(before), _logs(tmp_path)
        again = client.query(timeout=30)
        assert again.available and again.query_id == pending.query_id
        for side in ("left", "right"):
            a, b = getattr(pending, side), getattr(again, side)
            assert a.segment_id == b.segment_id
            for name in ("observations", "actions", "true_rewards", "next_observation", "joint_positions"):
                np.testing.assert_array_equal(np.asarray(getattr(a, name)),
                                              np.asarray(getattr(b, name)), name)
            assert len(b.joint_positions) == 6 * b.length  # display extras survived the restart
        client.probe.wait_for(lambda: models and models[-1].version == 2, 30, "the republished model")
        assert bytes(models[-1].weights) == weights
        assert _stored(data) == acked
        # it goes on: the pending query is answered and counted once
        res = client.submit(pending.query_id, 2, timeout=30)
        assert res.accepted and res.feedback_count == 8, res
        again = client.submit(pending.query_id, 2, timeout=30)
        assert not again.accepted and "already answered" in again.message
        log = (tmp_path / "preference.log").read_text(errors="replace")
        assert "resumed from" in log and "7 answers" in log
    finally:
        _stop(node)
    # The same data under another comparison method: the node refuses to start, and says why.
    node = _start(ros_env, data, tmp_path / "pairwise.log", method="pairwise")
    try:
        rc = node.wait(timeout=90)
    finally:
        if node.poll() is None:
            _kill(node)
    log = (tmp_path / "pairwise.log").read_text(errors="replace")
    assert rc != 0 and "method 'root'" in log and "'pairwise'" in log, log[-3000:]
    assert str(data / "preference" / "labels.sqlite") in log
    assert len(_stored(data)) == 8  # untouched


def _kill_loop(ros_env, tmp_path: Path, client: _Client, rounds: int) -> None:
    """Submit as fast as possible while the node is SIGKILLed ``rounds`` times; an answer whose
    ack was lost is submitted again (as a console would), which must never count it twice."""
    data = tmp_path / "data"
    params = {"answers_per_update": "5", "train_reward_model": "false"}
    acked: dict[int, int] = {}  # query id -> label, acknowledged
    stored_unacked: dict[int, int] = {}  # ack lost, the retry said "already answered"
    other_refusals: list[str] = []
    lost: list[tuple[int, int]] = []  # the submission in flight without an ack
    counts = {"ok": 0}
    stop = threading.Event()

    def hammer() -> None:
        rng = np.random.default_rng(0)
        # Run until stopped, then only until the submission in flight is resolved: an answer
        # whose ack was lost must be accounted for (acked or "already answered") before counting.
        while not stop.is_set() or lost:
            if lost:
                qid, label = lost[0]
            else:
                q = client.query(timeout=3.0)
                if q is None or not q.available:
                    continue
                qid, label = q.query_id, int(rng.integers(1, 5))
            res = client.submit(qid, label, timeout=3.0)
            if res is None:
                if not lost:
                    lost.append((qid, label))
                continue
            lost.clear()
            if res.accepted:
                acked[qid] = label
                counts["ok"] += 1
            elif "already answered" in res.message and qid not in acked and qid not in stored_unacked:
                stored_unacked[qid] = label
            else:
                other_refusals.append(res.message)

    node = _start(ros_env, data, tmp_path / "preference.log", **params)
    worker = threading.Thread(target=hammer, daemon=True)
    try:
        client.wait_up()
        client.start_feeding()
        worker.start()
        rng = np.random.default_rng(1)
        for _ in range(rounds):
            start = counts["ok"]
            client.probe.wait_for(lambda: counts["ok"] >= start + 5, 90, "answers to the running node")
            time.sleep(float(rng.uniform(0.0, 0.3)))  # mid-stream: a write is likely in flight
            _kill(node)
            node = _start(ros_env, data, tmp_path / "preference.log", **params)
        start = counts["ok"]
        client.probe.wait_for(lambda: counts["ok"] >= start + 3 and not lost, 90,
                              "answers to the last node, the lost ack resolved")
        stop.set()
        worker.join(timeout=60)
        assert not worker.is_alive() and not lost, "the last submission was never resolved"
        client.stop_feeding()
        # Transitions still on their way only add to the replay (which no restart keeps) once a
        # query is pending: with one pending, nothing in flight can change the status below.
        client.feed_until_query()
        final = client.status(timeout=30)
    finally:
        stop.set()
        client.stop_feeding()
        _stop(node)
    assert not other_refusals, other_refusals[:5]
    stored = _stored(data)
    print(f"{rounds} kills: {len(acked)} acknowledged, {len(stored_unacked)} stored without an ack, "
          f"{len(stored)} stored")
    ids = [qid for qid, _ in stored]
    assert len(ids) == len(set(ids)), "an answer was stored twice"
    assert dict(stored) == {**acked, **stored_unacked}, "stored answers differ from the acknowledged ones"
    assert final.feedback_count == len(stored) == len(acked) + len(stored_unacked)
    assert len(acked) >= 5 * rounds + 3
    # and the resumed node counted the same: a new process rebuilds the same state from the file
    node = _start(ros_env, data, tmp_path / "preference.log", **params)
    try:
        assert _status_tuple(client.wait_up()) == _status_tuple(final), _logs(tmp_path)
    finally:
        _stop(node)


def test_sigkill_during_writes_never_loses_or_doubles_an_answer(ros_env, tmp_path, client) -> None:
    _kill_loop(ros_env, tmp_path, client, rounds=1)


@pytest.mark.slow
def test_sigkill_in_a_loop_during_writes(ros_env, tmp_path, client) -> None:
    _kill_loop(ros_env, tmp_path, client, rounds=4)


def test_seqrank_up_respawns_a_killed_preference_node_that_resumes(ros_env, tmp_path, client) -> None:
    import yaml

    root = Path(__file__).resolve().parents[2]
    data = tmp_path / "data"
    params = tmp_path / "params.yaml"
    params.write_text(yaml.safe_dump({"preference": {"ros__parameters": {
        "segment.length": 3, "answers_per_update": 50, "feedback_start": 0}}}))
    env = {k: v for k, v in ros_env.items() if k != "SEQRANK_DATA_DIR"}  # --data-dir decides
    up = subprocess.Popen(
        [sys.executable, "-m", "seqrank_cli.main", "up", "--nodes", "preference", "--params", str(params),
         "--run-dir", str(tmp_path / "run"), "--data-dir", str(data), "--status-period", "1"],
        cwd=root, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)

    def node_pid() -> int | None:
        out = subprocess.run(["ps", "-o", "pid=", "--ppid", str(up.pid)], capture_output=True, text=True)
        pids = [int(p) for p in out.stdout.split()]
        return pids[0] if pids else None

    try:
        client.wait_up()
        for label in (1, 2, 4):
            q = client.feed_until_query()
            assert client.submit(q.query_id, label, timeout=30).accepted
        before = client.status(timeout=30)
        first = node_pid()
        os.kill(first, signal.SIGKILL)
        client.probe.wait_for(lambda: node_pid() not in (None, first), 60, "the respawned node")
        after = client.wait_up()  # the killed node cannot answer: this is the respawned one
        assert _status_tuple(after) == _status_tuple(before)
        assert after.feedback_count == 3 and len(_stored(data)) == 3
        up.send_signal(signal.SIGTERM)
        out, _ = up.communicate(timeout=60)
    finally:
        if up.poll() is None:
            up.kill()
            up.wait()
    assert up.returncode == 0, out
    assert f"[up] data {data}" in out and "restarting preference" in out, out
    log = (tmp_path / "run" / "logs" / "preference.log").read_text(errors="replace")
    assert "resumed from" in log and "3 answers" in log
