"""Helpers for tests that run real nodes in their own processes over real DDS."""

from __future__ import annotations

import os
import re
import select
import subprocess
import threading
import time
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator

import yaml


def start_when_ready(cmd: list[str], env: dict[str, str], what: str, timeout: float = 60.0) -> subprocess.Popen:
    """``cmd`` in a process of its own (stdout and stderr piped), once it has printed READY on
    its first line; killed, and an AssertionError with its stderr, when it prints anything else
    or nothing within ``timeout`` s: a process that hangs before it must not hang the suite."""
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    ready, _, _ = select.select([proc.stdout], [], [], timeout)
    line = proc.stdout.readline().strip() if ready else f"(nothing within {timeout:.0f} s)"
    if line != "READY":
        proc.kill()
        raise AssertionError(f"{what} did not start: {line!r} {proc.stderr.read()}")
    return proc


def current_state_qos():
    """The QoS of a test's view of the arm's current state (joints, poses, speed scaling): best
    effort, the last few. A reliable reader of the sim's streams, whose writers keep seconds of
    history for the recorder, is sent every state it has not acknowledged, and a test slowed
    down by a busy machine then works through a backlog: once a probe saw the arm start to move
    9 s after the trajectory went out, from a state 4 s old (a full run's timeline)."""
    from rclpy.qos import qos_profile_sensor_data

    return qos_profile_sensor_data


@contextmanager
def running_nodes(nodes: list[str], tmp_path: Path, params: dict | None = None,
                  profile: str = "nominal", method: str = "root", data_dir: Path | None = None,
                  arms: int = 1) -> Iterator:
    """Start ``nodes`` with the real launcher (one process each); stop them afterwards.

    Durable node state (SEQRANK_DATA_DIR) goes to ``data_dir``, by default ``tmp_path/data``:
    each run starts fresh unless a test hands the same folder to a second run.
    """
    from seqrank_ros.launcher import Launcher, _merge, build_params

    # Queries from the first transitions (the shipped schedule waits 1,000 steps); a test's own
    # params win.
    early = {"preference": {"ros__parameters": {"feedback_start": 0}}}
    tree = build_params(profile, method, None, sim_time="sim" in nodes, overrides=_merge(early, params or {}),
                        arms=arms)
    params_file = tmp_path / "params.yaml"
    params_file.write_text(yaml.safe_dump(tree))
    env = {**os.environ, "SEQRANK_DATA_DIR": str(data_dir or tmp_path / "data")}
    launcher = Launcher(nodes, params_file, tmp_path / "logs", env=env, max_restarts=0, echo=lambda _m: None,
                        arms=arms)
    launcher.start()
    try:
        yield launcher
    finally:
        launcher.stop()


def logs(tmp_path: Path) -> str:
    return "\n".join(f"--- {p.name}\n{p.read_text(errors='replace')[-3000:]}"
                     for p in sorted((tmp_path / "logs").glob("*.log")))


def console_port(log: Path, timeout: float = 60.0) -> int:
    """The port of a console node started with ``port: 0``, from the URL it prints to its log:
    the console binds a free port itself, so no other process can take it in between."""
    deadline = time.monotonic() + timeout
    while True:
        text = log.read_text(errors="replace") if log.exists() else ""
        m = re.search(r"\[console\] open http://127\.0\.0\.1:(\d+)/", text)
        if m:
            return int(m.group(1))
        assert time.monotonic() < deadline, f"the console printed no URL within {timeout} s:\n{text[-3000:]}"
        time.sleep(0.1)


class Probe:
    """An rclpy node in the test process, spun in a background thread."""

    def __init__(self, name: str = "test_probe", executor: str = "multi") -> None:
        """``executor``: rclpy's MultiThreadedExecutor with 2 threads (``multi``), or the nodes'
        EventsExecutor (``events``) for a probe that must keep up with a fast sim's topics
        (bench_ros_loop's push latency: on ``multi`` the probe fell behind the sim's /clock and
        trajectories, and some pushes seemed to take seconds that the nodes had done in 25 ms)."""
        import rclpy

        from seqrank_ros.node_utils import make_executor

        rclpy.init()
        self.node = rclpy.create_node(name)
        self.executor = make_executor(executor, threads=2)
        self.executor.add_node(self.node)
        self._running = True
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()

    def _spin(self) -> None:
        """``executor.spin`` that survives an entity destroyed while the executor waits on it
        (rclpy raises InvalidHandle from the wait-set build; the next wait set no longer has it).
        Without this, one ``destroy_client`` racing the spin thread silenced the probe."""
        from rclpy._rclpy_pybind11 import InvalidHandle
        from rclpy.executors import ExternalShutdownException, ShutdownException

        while self._running:
            try:
                self.executor.spin_once(timeout_sec=0.1)
            except InvalidHandle:
                continue
            except (ExternalShutdownException, ShutdownException):
                return

    def call(self, srv_type, name: str, request, timeout: float = 30.0):
        client = self.node.create_client(srv_type, name)
        assert client.wait_for_service(timeout_sec=timeout), f"service {name} not available"
        future = client.call_async(request)
        deadline = time.monotonic() + timeout
        while not future.done() and time.monotonic() < deadline:
            time.sleep(0.01)
        assert future.done(), f"no response from {name} within {timeout} s"
        self.node.destroy_client(client)
        return future.result()

    def wait_for(self, predicate, timeout: float, what: str) -> None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if predicate():
                return
            time.sleep(0.05)
        raise AssertionError(f"timed out after {timeout} s waiting for {what}")

    def close(self) -> None:
        import rclpy

        self._running = False
        self.executor.shutdown(timeout_sec=2)
        self._thread.join(timeout=2)
        self.node.destroy_node()
        rclpy.shutdown()
