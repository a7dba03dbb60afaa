"""Fast DDS's shared memory of dead processes is removed, and live processes keep theirs
(``seqrank_ros.shared_memory.clean_zombies``, which the launcher and the test session run)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from tests.ros.suite import start_when_ready

SHM = Path("/dev/shm")

#: A process with a DDS participant and a publisher (whose ports and segments go to /dev/shm):
#: it prints READY and then waits to be killed.
PARTICIPANT = """
import sys, time, rclpy
from std_msgs.msg import String
rclpy.init()
node = rclpy.create_node(sys.argv[1])
pub = node.create_publisher(String, "/shm_test", 10)
pub.publish(String(data="x"))
print("READY", flush=True)
time.sleep(600)
"""


def _start(ros_env: dict[str, str], name: str) -> subprocess.Popen:
    return start_when_ready([sys.executable, "-c", PARTICIPANT, name], ros_env, "participant")


def _files() -> set[str]:
    return {p.name for p in SHM.iterdir() if p.name.startswith(("fastrtps_", "fast_datasharing", "sem.fastrtps_"))}


def _held(files: set[str]) -> set[str]:
    """Of the files that came while a participant started, those it holds: every exclusive lock
    (``_el``) it took, and the segment or port, and a port's mutex, of each. A participant that
    writes to a port can create that port's file and mutex without holding its lock, and whose
    they are then depends on the other participants on the host. One full run failed on that:
    a port file and its mutex (``fastrtps_port7003``) that had come while the live participant
    started were removed by the clean after the other one's death. Which process held that
    port's lock was not recorded; if it was the live one, this check still fails."""
    locked = {f[: -len("_el")] for f in files if f.endswith("_el")}
    return {f for f in files
            if f.endswith("_el") or f in locked or (f.startswith("sem.") and f[4:].removesuffix("_mutex") in locked)}


@pytest.mark.skipif(not SHM.is_dir(), reason="no /dev/shm")
def test_a_killed_participants_shared_memory_is_removed_and_a_live_ones_kept(ros_env) -> None:
    from seqrank_ros.shared_memory import clean_zombies

    before = _files()
    live = _start(ros_env, "shm_live")
    try:
        with_live = _files()
        live_files = _held(with_live - before)
        killed = _start(ros_env, "shm_killed")
        killed_files = _files() - with_live
        os.kill(killed.pid, signal.SIGKILL)
        killed.wait(timeout=30)
        assert live_files and killed_files, "the participants made no shared memory: is SHM transport on?"
        assert killed_files <= _files(), "the killed process's files went by themselves"
        cleaned = clean_zombies()
        assert cleaned, f"clean_zombies reported nothing ({cleaned!r})"
        left = _files()
        assert not (killed_files & left), f"zombie files stayed: {sorted(killed_files & left)}"
        assert live_files <= left, f"a live process's files were removed: {sorted(live_files - left)}"
        # A second clean leaves the live participant's files be, and it is still running.
        clean_zombies()
        assert live_files <= _files()
        assert live.poll() is None
    finally:
        live.kill()
        live.wait(timeout=30)
        clean_zombies()


def test_without_the_tool_nothing_happens(monkeypatch) -> None:
    from seqrank_ros import shared_memory

    monkeypatch.setattr(shared_memory, "_fastdds", lambda: None)
    assert shared_memory.clean_zombies() is None
