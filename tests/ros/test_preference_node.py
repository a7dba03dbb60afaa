"""The preference node alone, fed by the test: every bad submission is refused and changes nothing."""

from __future__ import annotations

import pytest

from tests.ros.suite import Probe, running_nodes


@pytest.fixture()
def lone_preference_node(ros_env, tmp_path):
    """A preference node on its own, fed by the test: nothing else answers its queries."""
    params = {"preference": {"ros__parameters": {"use_sim_time": False, "segment.length": 3,
                                                 "answers_per_update": 50}}}
    with running_nodes(["preference"], tmp_path, params) as launcher:
        probe = Probe("lone_pref_probe")
        yield probe, launcher
        probe.close()


def test_bad_submissions_are_refused_and_change_nothing(lone_preference_node) -> None:
    probe, launcher = lone_preference_node
    from seqrank_interfaces.msg import Transition
    from seqrank_interfaces.srv import GetQuery, GetStatus, SubmitPreference

    pub = probe.node.create_publisher(Transition, "/policy/transition", 10)
    probe.wait_for(lambda: pub.get_subscription_count() >= 1, 30, "the preference node's subscription")
    for step in range(8):
        pub.publish(Transition(episode=0, step=step, observation=[0.01 * step] * 10, action=step % 8,
                               has_true_reward=True, true_reward=float(step)))

    def status():
        return probe.call(GetStatus, "/preference/status", GetStatus.Request())

    probe.wait_for(lambda: probe.call(GetQuery, "/preference/get_query", GetQuery.Request()).available,
                   30, "a query")
    query = probe.call(GetQuery, "/preference/get_query", GetQuery.Request())
    ok = probe.call(SubmitPreference, "/preference/submit",
                    SubmitPreference.Request(query_id=query.query_id, label=1, source="test"))
    assert ok.accepted and ok.feedback_count == 1, ok.message
    pending = probe.call(GetQuery, "/preference/get_query", GetQuery.Request())
    assert pending.query_id != query.query_id
    before = status()
    cases = [
        (pending.query_id + 10_000, SubmitPreference.Request.LEFT, "an unknown id"),
        (0, SubmitPreference.Request.LEFT, "query id 0"),
        (query.query_id, SubmitPreference.Request.LEFT, "a repeated id"),
        (pending.query_id, 0, "label 0"),
        (pending.query_id, 5, "label 5"),
        (pending.query_id, 255, "label 255"),
    ]
    for qid, label, why in cases:
        res = probe.call(SubmitPreference, "/preference/submit",
                         SubmitPreference.Request(query_id=qid, label=label, source="test"))
        assert not res.accepted, f"{why} was accepted"
        assert res.message, f"no reason given for refusing {why}"
        assert (res.feedback_count, res.pair_count) == (before.feedback_count, before.pair_count)
    after = status()
    assert (after.feedback_count, after.pair_count, after.pending_query_id) == (
        before.feedback_count, before.pair_count, before.pending_query_id)
    # The same pending query is still served, and answering it works.
    still = probe.call(GetQuery, "/preference/get_query", GetQuery.Request())
    assert still.query_id == pending.query_id
    res = probe.call(SubmitPreference, "/preference/submit",
                     SubmitPreference.Request(query_id=pending.query_id, label=4, source="test"))
    assert res.accepted and res.feedback_count == 2
    assert launcher.alive()["preference"]


_FREED_PAGES_SCRIPT = r"""
import re, threading
from seqrank_ros.nodes.preference_node import release_freed_memory

def rss_mib():
    return int(re.search(r"VmRSS:\s+(\d+)", open("/proc/self/status").read())[1]) / 1024

def training_like():  # in its own thread (its own malloc arena), as a reward-model training
    chunks = [bytearray(60_000) for _ in range(2_000)]  # ~115 MiB below the mmap threshold
    for chunk in chunks:
        chunk[::4096] = b"x" * len(range(0, 60_000, 4096))  # resident
    pin = bytearray(60_000)  # above the freed chunks: free() cannot shrink the heap's top
    del chunks
    return pin

box = []
t = threading.Thread(target=lambda: box.append(training_like()))
t.start(); t.join()
kept = rss_mib()
assert release_freed_memory()
print(kept - rss_mib())
"""


def test_release_freed_memory_gives_back_what_a_training_thread_freed() -> None:
    """The soak's preference-node growth: glibc keeps the pages a finished training freed (here
    ~115 MiB freed in a worker thread, pinned by one later allocation); ``release_freed_memory``
    (malloc_trim, called after each training) hands them back to the OS."""
    import subprocess
    import sys

    out = subprocess.run([sys.executable, "-c", _FREED_PAGES_SCRIPT], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert float(out.stdout.split()[-1]) > 80, out.stdout  # MiB returned to the OS
