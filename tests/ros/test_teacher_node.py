"""The teacher node gives up a request that gets no response and asks again.

A preference node killed while it holds the teacher's request is respawned without it: no
response ever comes, and a teacher that waited for one would never answer again (the chaos test
caught it). Here a stand-in /preference/get_query holds its first request until the test ends;
the teacher must ask again after ``request_timeout`` and get the next response.
"""

from __future__ import annotations

import subprocess
import sys
import threading
import time

from tests import processes
from tests.ros.suite import Probe


def test_a_request_without_response_is_given_up_and_asked_again(ros_env, tmp_path) -> None:
    from rclpy.callback_groups import ReentrantCallbackGroup
    from seqrank_interfaces.srv import GetQuery, SubmitPreference

    probe = Probe("teacher_timeout_probe")
    release = threading.Event()
    calls: list[float] = []
    lock = threading.Lock()

    def on_get_query(_req, res):
        with lock:
            calls.append(time.monotonic())
            first = len(calls) == 1
        if first:
            release.wait(120)  # the lost request: no response while the teacher waits
        res.available, res.message = False, "no query yet"
        return res

    group = ReentrantCallbackGroup()
    probe.node.create_service(GetQuery, "/preference/get_query", on_get_query, callback_group=group)
    probe.node.create_service(SubmitPreference, "/preference/submit",
                              lambda _req, res: res, callback_group=group)
    log = open(tmp_path / "teacher.log", "w")
    proc = processes.start([sys.executable, "-m", "seqrank_ros.nodes.teacher_node", "--ros-args",
                            "-p", "request_timeout:=1.0", "-p", "period:=0.05"],
                           env=ros_env, stdout=log, stderr=subprocess.STDOUT)
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and len(calls) < 3:
            assert proc.poll() is None, (tmp_path / "teacher.log").read_text()
            time.sleep(0.05)
        with lock:
            got = list(calls)
        assert len(got) >= 3, f"the teacher asked {len(got)} time(s):\n{(tmp_path / 'teacher.log').read_text()}"
        assert got[1] - got[0] >= 0.9  # it waited request_timeout for the first response
        assert "no response from /preference/get_query within 1 s" in (tmp_path / "teacher.log").read_text()
    finally:
        release.set()
        processes.stop(proc)
        log.close()
        probe.close()
