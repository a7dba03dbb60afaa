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


@pytest.mark.skipif(not SHM.is_dir(), reason="no /dev/shm")
def test_nodes_stopped_cleanly_take_their_shared_memory_with_them(ros_env, tmp_path) -> None:
    """The motion node (an action server) and the policy node (an action client and a thread of
    its own), stopped with SIGINT as the launcher stops them, exit 0 and leave none of their
    shared memory: ``node_utils._finish`` releases the executor, the actions and the node, in that
    order, before the process ends at once. Before, each stop left the process's segment, its
    port and their locks (`seqrank up`'s launcher found 10 segments to clean after six nodes)."""
    from rclpy.action import ActionClient
    from std_srvs.srv import Trigger

    from seqrank_interfaces.action import Push
    from seqrank_ros import names
    from tests.ros.suite import Probe

    env = {**ros_env, "SEQRANK_DATA_DIR": str(tmp_path / "data")}
    probe = Probe("shm_clean_exit_probe")
    procs: dict[str, subprocess.Popen] = {}
    try:
        before = _files()
        for module in ("motion_node", "policy_node"):
            procs[module] = subprocess.Popen([sys.executable, "-m", f"seqrank_ros.nodes.{module}"], env=env,
                                             stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        # Both up, their entities made, before the signal (one that lands while rclpy starts is
        # another matter): the action server answers discovery, the policy's service too.
        push = ActionClient(probe.node, Push, names.PUSH_ACTION)
        assert push.wait_for_server(timeout_sec=60.0), "the motion node's action server did not come"
        start = probe.node.create_client(Trigger, names.START_EPISODE)
        assert start.wait_for_service(timeout_sec=60.0), "the policy node's service did not come"
        theirs = _held(_files() - before)
        assert theirs, "the nodes made no shared memory: is SHM transport on?"
        for proc in procs.values():
            proc.send_signal(signal.SIGINT)
        for module, proc in procs.items():
            _, err = proc.communicate(timeout=30)
            assert proc.returncode == 0, f"{module} exited {proc.returncode}: {err[-2000:]}"
            assert "Traceback" not in err, f"{module} stopped with a traceback: {err[-2000:]}"
        # Their segments and every lock they held are gone. A port's file (and mutex) stays
        # while another participant that wrote to it holds it open (the probe here).
        left = {f for f in theirs & _files() if f.endswith("_el") or "_port" not in f}
        assert not left, f"the stopped nodes left their shared memory: {sorted(left)}"
    finally:
        for proc in procs.values():
            if proc.poll() is None:
                proc.kill()
                proc.wait(timeout=30)
        probe.close()
