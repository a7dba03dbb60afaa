"""Chaos: `seqrank up` with the scripted teacher keeps its loop and its data through node crashes.

One real `seqrank up` (six processes over real DDS: sim, motion, policy, preference, teacher,
recorder). The test SIGKILLs nodes one after another; after each kill it waits (barriers with
generous deadlines, never fixed sleeps) until the launcher has respawned the node and the loop
makes progress again: new transitions on /policy/transition and new accepted answers on
/preference/answers. Then it SIGSTOPs one node for 10 s, SIGCONTs it and waits for progress
again. Afterwards:

- no acknowledged answer is lost: every answer announced on /preference/answers (the node
  announces an answer once it is stored, before the submit response acknowledges it) is in the
  label store, read after the run, and the status count never drops across a preference respawn;
- the bag stays readable up to the recorder's kill: its MCAP files are read by an independent
  reader (mcap's StreamReader, which needs no footer, and mcap_ros2's decoder), the file the
  killed recorder left holds the transitions the probe saw until shortly before the kill, and
  the respawned recorder records on in the same bag;
- the launcher stops cleanly on Ctrl-C (exit 0 within a deadline) and leaves no process behind.

The default variant (about a minute on a busy 2-core machine) kills the preference
node, the teacher and the recorder, the nodes that hold or make the data the checks are about,
and SIGSTOPs the preference node (a stalled service its clients wait on). The slow variant
(``-m slow``) kills all six in turn, then all six again in the reverse order, and SIGSTOPs the
motion node (mid-push) and the preference node; a kill of sim, motion or policy loses the push in
flight, which costs up to the policy's ``push_timeout`` (PUSH_TIMEOUT here) before the loop goes on.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import pytest
import yaml

from tests import processes
from tests.ros.suite import Probe

ROOT = Path(__file__).resolve().parents[2]
ALL_NODES = ("sim", "motion", "policy", "preference", "teacher", "recorder")
#: Seconds a node is left stopped (the issue's 10 s).
STOP_SECONDS = 10.0
#: The recorder closes its chunk in progress this often (its ``flush_interval_s``): a kill loses
#: at most about this much. What the probe saw BAG_MARGIN s before the kill (the flush interval
#: plus DDS and scheduling latency on a loaded machine) must be in the killed recorder's file.
FLUSH_INTERVAL = 1.0
BAG_MARGIN = 5.0
#: Generous deadlines: a loaded 2-core machine starts a torch-importing node in many seconds.
START_DEADLINE = 180.0
RECOVER_DEADLINE = 150.0
STOP_DEADLINE = 60.0
#: The policy gives up a push whose result never comes after this long (wall s; 60 by default):
#: a push in flight when the motion node dies is lost with it.
PUSH_TIMEOUT = 20.0
#: The teacher asks anew when a request has no response after this long (wall s; 10 by
#: default): a request the killed preference node took with it.
REQUEST_TIMEOUT = 5.0

PARAMS = {
    # Queries from the first transitions, short sessions back to back, cheap reward training.
    "preference": {"ros__parameters": {"feedback_start": 0, "session_interval": 4, "answers_per_update": 4,
                                       "feedback_budget": 0, "segment.length": 3, "reward.max_epochs": 10}},
    # Short episodes: a respawned preference node takes transitions from the next episode's start.
    "policy": {"ros__parameters": {"dqn.learning_starts": 8, "dqn.batch_size": 8, "task.max_steps": 10,
                                   "checkpoint_interval_steps": 4, "push_timeout": PUSH_TIMEOUT}},
    "teacher": {"ros__parameters": {"period": 0.05, "request_timeout": REQUEST_TIMEOUT}},
    "recorder": {"ros__parameters": {"flush_interval_s": FLUSH_INTERVAL}},
}


@dataclass
class _Seen:
    lock: threading.Lock = field(default_factory=threading.Lock)
    transitions: list = field(default_factory=list)  # (wall time, episode, step)
    answers: list = field(default_factory=list)  # (wall time, query id, feedback count)

    def counts(self) -> tuple[int, int]:
        with self.lock:
            return len(self.transitions), len(self.answers)


def _node_pid(up_pid: int, name: str) -> int | None:
    """The live process of node ``name`` among the launcher's children."""
    module = f"seqrank_ros.{'bags.recorder' if name == 'recorder' else f'nodes.{name}_node'}".encode()
    for info in processes.descendants(up_pid).values():
        if info.ppid == up_pid and module in info.cmdline.encode().split(b" "):
            return info.pid
    return None


def _gone(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return True
    return state in ("Z", "X")


class _Chaos:
    """One `seqrank up` under test, the probe that watches it, and the checks."""

    def __init__(self, tmp: Path, env: dict[str, str]) -> None:
        self.tmp, self.run, self.data, self.bag = tmp, tmp / "run", tmp / "data", tmp / "bag"
        params = tmp / "chaos.yaml"
        tree = {k: {"ros__parameters": dict(v["ros__parameters"])} for k, v in PARAMS.items()}
        tree["recorder"]["ros__parameters"]["output"] = str(self.bag)
        params.write_text(yaml.safe_dump(tree))
        self.out_path = tmp / "up.out"
        self._out = open(self.out_path, "w")
        self.proc = processes.start(
            [sys.executable, "-m", "seqrank_cli.main", "up", "--teacher", "oracle", "--params", str(params),
             "--run-dir", str(self.run), "--data-dir", str(self.data), "--status-period", "5"],
            cwd=ROOT, env={**env, "PYTHONUNBUFFERED": "1"}, stdout=self._out, stderr=subprocess.STDOUT)
        self.seen = _Seen()
        self.max_acked = 0  # the highest feedback count an acknowledged answer carried
        self.kills: list[tuple[str, float]] = []  # (node, wall time of the kill)
        self.node_pids: set[int] = set()
        self.probe: Probe | None = Probe("chaos_probe")
        from seqrank_interfaces.msg import Preference, Transition

        def on_transition(msg: Transition) -> None:
            with self.seen.lock:
                self.seen.transitions.append((time.time(), int(msg.episode), int(msg.step)))

        def on_answer(msg: Preference) -> None:
            with self.seen.lock:
                self.seen.answers.append((time.time(), int(msg.query_id), int(msg.feedback_count)))
                self.max_acked = max(self.max_acked, int(msg.feedback_count))

        self.probe.node.create_subscription(Transition, "/policy/transition", on_transition, 1000)
        self.probe.node.create_subscription(Preference, "/preference/answers", on_answer, 1000)

    # ------------------------------------------------------------------ waiting
    def report(self) -> str:
        logs = "\n".join(f"--- {p.name}\n{p.read_text(errors='replace')[-4000:]}"
                         for p in sorted((self.run / "logs").glob("*.log")))
        return f"--- seqrank up\n{self.out_path.read_text(errors='replace')[-4000:]}\n{logs}"

    def wait(self, predicate, timeout: float, what: str) -> None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise AssertionError(f"seqrank up exited ({self.proc.returncode}) while waiting for {what}\n"
                                     f"{self.report()}")
            if predicate():
                return
            time.sleep(0.05)
        raise AssertionError(f"timed out after {timeout} s waiting for {what}\n{self.report()}")

    def wait_progress(self, what: str, transitions: int = 3, answers: int = 2,
                      timeout: float = RECOVER_DEADLINE) -> str:
        """Until ``transitions`` new transitions and ``answers`` new accepted answers arrive;
        returns when each came (seconds from now)."""
        start, (t0, a0) = time.monotonic(), self.seen.counts()
        came: dict[str, float] = {}

        def moved() -> bool:
            t, a = self.seen.counts()
            for key, ok in (("transitions", t - t0 >= transitions), ("answers", a - a0 >= answers)):
                if ok and key not in came:
                    came[key] = time.monotonic() - start
            return len(came) == 2

        self.wait(moved, timeout, f"the loop to make progress {what} ({transitions} transitions, "
                                  f"{answers} answers)")
        return f"transitions +{came['transitions']:.0f} s, answers +{came['answers']:.0f} s"

    def pid(self, name: str, other_than: int = 0, timeout: float = START_DEADLINE) -> int:
        """The live process of node ``name`` (one other than ``other_than``: a respawned one)."""
        found = [0]

        def running() -> bool:
            found[0] = _node_pid(self.proc.pid, name) or 0
            return found[0] not in (0, other_than)

        self.wait(running, timeout, f"a {name} process" + (f" other than {other_than}" if other_than else ""))
        self.node_pids.add(found[0])
        return found[0]

    # ------------------------------------------------------------------ chaos
    def started(self) -> None:
        for name in ALL_NODES:
            self.pid(name)
        self.wait(lambda: self.seen.counts()[0] >= 5 and self.seen.counts()[1] >= 3, START_DEADLINE,
                  "the first transitions and answers")

    def kill(self, name: str) -> str:
        from seqrank_interfaces.srv import GetStatus

        old = self.pid(name)
        t_kill = time.monotonic()
        recording = self._recording_lines() if name == "recorder" else 0
        self.kills.append((name, time.time()))  # wall time: the probe stamps what it sees so too
        os.kill(old, signal.SIGKILL)
        self.wait(lambda: _gone(old), 30, f"the killed {name} process to die")
        with self.seen.lock:
            acked = self.max_acked
        self.pid(name, other_than=old, timeout=RECOVER_DEADLINE)  # the launcher respawned it
        respawned = time.monotonic() - t_kill
        if name == "recorder":  # recording again: it subscribed to the loop's topics anew
            self.wait(lambda: self._recording_lines() > recording, RECOVER_DEADLINE,
                      "the respawned recorder to record /policy/transition")
        progress = self.wait_progress(f"after the {name} kill")
        if name == "preference":
            status = self.probe.call(GetStatus, "/preference/status", GetStatus.Request(), timeout=60)
            assert status.feedback_count >= acked, (
                f"the respawned preference node counts {status.feedback_count} answers; "
                f"{acked} were acknowledged before the kill\n{self.report()}")
        return f"{name}: respawned +{respawned:.0f} s, {progress}"

    def stop_for(self, name: str, seconds: float = STOP_SECONDS) -> str:
        pid = self.pid(name)
        os.kill(pid, signal.SIGSTOP)
        try:
            time.sleep(seconds)  # the fault itself lasts this long: not a wait for a condition
        finally:
            os.kill(pid, signal.SIGCONT)
        progress = self.wait_progress(f"after {name} was stopped for {seconds:.0f} s")
        assert _node_pid(self.proc.pid, name) == pid, f"{name} was restarted, not resumed\n{self.report()}"
        return f"{name} stopped {seconds:.0f} s: {progress}"

    def _recording_lines(self) -> int:
        log = self.run / "logs" / "recorder.log"
        return log.read_text(errors="replace").count("recording /policy/transition") if log.exists() else 0

    # ------------------------------------------------------------------ the end
    def close_probe(self) -> None:
        if self.probe is not None:
            self.probe.close()
            self.probe = None

    def shutdown(self) -> None:
        """Ctrl-C: every node stops by itself, the launcher exits 0 and nothing is left behind."""
        self.close_probe()
        running = processes.descendants(self.proc.pid)
        self.proc.send_signal(signal.SIGINT)
        try:
            rc = self.proc.wait(timeout=STOP_DEADLINE)
        except subprocess.TimeoutExpired:
            raise AssertionError(f"seqrank up did not stop within {STOP_DEADLINE} s of Ctrl-C\n"
                                 f"{self.report()}") from None
        finally:
            self._out.close()
        out = self.out_path.read_text(errors="replace")
        assert rc == 0, f"seqrank up exited {rc} after Ctrl-C\n{self.report()}"
        assert "did not stop in" not in out, f"a node had to be killed at the end\n{self.report()}"
        left = processes.wait_gone(running, 5.0)
        assert not left, f"processes outlived the launcher:\n{processes.describe(left)}"
        assert all(_gone(p) for p in self.node_pids)

    def close(self) -> None:
        """Teardown whatever happened: probe, launcher and its nodes."""
        try:
            self.close_probe()
        finally:
            if self.proc.poll() is None:
                processes.stop(self.proc, timeout=30)
            for pid in self.node_pids:
                for sig in (signal.SIGCONT, signal.SIGKILL):  # a node left stopped by a failed test
                    try:
                        os.kill(pid, sig)
                    except ProcessLookupError:
                        pass
            if not self._out.closed:
                self._out.close()

    def check_answers(self) -> str:
        """Every acknowledged answer is in the label store (read after the run), once."""
        from seqrank_core.label_store import LabelStore, label_store_path

        with LabelStore(label_store_path(self.data)) as store:
            stored = [a.query_id for a in store.answers()]
        assert len(stored) == len(set(stored)), "an answer stored twice"
        with self.seen.lock:
            acked = {q for _t, q, _n in self.seen.answers}
            top = self.max_acked
        lost = sorted(acked - set(stored))
        assert not lost, f"acknowledged answers missing from the label store: {lost}"
        assert len(stored) >= top, (len(stored), top)
        return f"{len(acked)} acknowledged answers seen, {len(stored)} stored"

    def check_bag(self) -> str:
        """Each MCAP file of the bag read by mcap's own stream reader (it needs no footer) and
        its transitions decoded by mcap_ros2: the file each killed recorder left holds every
        transition the probe saw from that file's first one until ``BAG_MARGIN`` s before the
        kill, the respawned recorder wrote on in a new file of the same bag, and the last file,
        closed on Ctrl-C, is complete (mcap's seeking reader takes its summary)."""
        from mcap.reader import make_reader
        from mcap.records import Channel, Message, Schema
        from mcap.stream_reader import StreamReader
        from mcap_ros2.decoder import DecoderFactory

        files = sorted(self.bag.glob("*.mcap"), key=lambda p: int(p.stem.rsplit("_", 1)[1]))
        recorder_kills = [t for n, t in self.kills if n == "recorder"]
        assert len(files) == len(recorder_kills) + 1, [p.name for p in self.bag.iterdir()]
        per_file = []
        for path in files:
            schemas, channels, steps = {}, {}, []
            decoders = DecoderFactory()
            with open(path, "rb") as f:
                try:
                    for record in StreamReader(f, skip_magic=False).records:
                        if isinstance(record, Schema):
                            schemas[record.id] = record
                        elif isinstance(record, Channel):
                            channels[record.id] = record
                        elif isinstance(record, Message):
                            ch = channels[record.channel_id]
                            if ch.topic == "/policy/transition":
                                msg = decoders.decoder_for(ch.message_encoding, schemas[ch.schema_id])(record.data)
                                steps.append((int(msg.episode), int(msg.step)))
                except Exception:  # noqa: BLE001 - the torn last chunk of a killed recorder's file
                    pass
            assert steps, f"{path.name} holds no transition"
            per_file.append((path, steps))
        with open(files[-1], "rb") as f:
            summary = make_reader(f).get_summary()
        assert summary is not None and summary.statistics.message_count > 0, f"{files[-1].name} was not finished"
        with self.seen.lock:
            seen = list(self.seen.transitions)
        measured = []
        for (path, steps), kill_time in zip(per_file, recorder_kills):
            in_bag = set(steps)
            first = steps[0]  # from when that recorder had subscribed
            # (None is expected of a recorder killed again within BAG_MARGIN of its start.)
            expected = [(e, k) for t, e, k in seen if t <= kill_time - BAG_MARGIN and (e, k) >= first]
            missing = [k for k in expected if k not in in_bag]
            assert not missing, (
                f"{path.name}: {len(missing)} of {len(expected)} transitions seen more than {BAG_MARGIN} s "
                f"before the recorder's kill are not in it: {missing[:10]}")
            last = max((t for t, e, k in seen if (e, k) in in_bag), default=0.0)
            lost = sum(1 for t, e, k in seen if last < t <= kill_time)
            measured.append(f"{path.name}: {len(steps)} transitions, the last seen {kill_time - last:.1f} s "
                            f"before the kill, {lost} seen after it lost")
        return "; ".join(measured)


def _chaos(ros_env, tmp_path: Path, kills: list[str], stops: list[str]) -> None:
    chaos = _Chaos(tmp_path, ros_env)
    t0 = time.monotonic()
    timeline = []

    def note(text: str) -> None:
        timeline.append(f"{text} (at {time.monotonic() - t0:.0f} s)")
        print(f"[chaos] {timeline[-1]}", flush=True)

    try:
        chaos.started()
        note("loop running")
        for name in kills:
            note(chaos.kill(name))
        for name in stops:
            note(chaos.stop_for(name))
        chaos.shutdown()
        note("seqrank up stopped")
    finally:
        chaos.close()
    print(f"[chaos] {chaos.check_answers()}", flush=True)
    print(f"[chaos] bag: {chaos.check_bag()}", flush=True)


#: The default run's share: the nodes holding the data the issue names (answers, the bag) and
#: the teacher that produces them; the slow run adds sim, motion and policy (each costs a push
#: in flight, up to PUSH_TIMEOUT) and repeats every kill.
QUICK_KILLS = ["preference", "teacher", "recorder"]


def test_chaos_kill_preference_teacher_recorder_and_stop_preference(ros_env, tmp_path) -> None:
    _chaos(ros_env, tmp_path, QUICK_KILLS, ["preference"])


@pytest.mark.slow
def test_chaos_kill_every_node_twice_and_stop_motion_and_preference(ros_env, tmp_path) -> None:
    _chaos(ros_env, tmp_path, list(ALL_NODES) + list(reversed(ALL_NODES)), ["motion", "preference"])
