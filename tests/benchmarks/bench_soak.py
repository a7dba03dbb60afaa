"""Benchmark: a long `seqrank up` with the scripted teacher; memory, threads, descriptors, backlog.

    python tests/benchmarks/bench_soak.py                      # the issue's 30 minutes
    python tests/benchmarks/bench_soak.py --duration 120 --warmup 30   # a quick look
    seqrank bench soak [...]

It starts the whole suite (sim, motion, policy, preference, teacher, recorder; sim as fast as
possible, queries from the first push) in its own ROS domain and samples, every ``--interval``
seconds, each node process's resident memory (VmRSS), thread count and open file descriptors
(/proc), plus the delivery lag of three streams to a listener in this process:
``/policy/transition`` and ``/preference/answers`` (each message's DDS source timestamp
against its reception) and ``/joint_states``. A backlog that grows anywhere on the way (a
publisher or subscriber falling behind) shows as a lag that grows. It also reads the
launcher's status lines (pushes, answers) to check the loop kept running.

Verdicts, after ``--warmup`` seconds: every node's memory stays within 10 % (max over min of
the samples after warm-up; a buffer that fills up to its capacity shows here), no thread or
descriptor count is higher at the end than at the end of warm-up (after the warm-up maximum),
and the median lag of the last fifth of the run is not above that of the first fifth after
warm-up (with 20 ms of slack for a busy machine). Figures are printed and written to
``soak.json`` in ``--results``; asserts nothing (benchmarks are scripts).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
NODES = ("sim", "motion", "policy", "preference", "teacher", "recorder")
MODULES = {"sim": "seqrank_ros.nodes.sim_node", "motion": "seqrank_ros.nodes.motion_node",
           "policy": "seqrank_ros.nodes.policy_node", "preference": "seqrank_ros.nodes.preference_node",
           "teacher": "seqrank_ros.nodes.teacher_node", "recorder": "seqrank_ros.bags.recorder"}
STREAMS = ("/policy/transition", "/preference/answers", "/joint_states")


def _children(pid: int) -> list[int]:
    """Every descendant of ``pid`` (from /proc/*/stat)."""
    parent: dict[int, int] = {}
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                fields = Path(f"/proc/{entry}/stat").read_text().rsplit(")", 1)[1].split()
                parent[int(entry)] = int(fields[1])
            except (OSError, IndexError, ValueError):
                continue
    out, todo = [], [pid]
    while todo:
        p = todo.pop()
        kids = [c for c, pp in parent.items() if pp == p]
        out.extend(kids)
        todo.extend(kids)
    return out


def node_pids(launcher_pid: int) -> dict[str, int]:
    """{node name: pid} of the launcher's node processes (by their module on the command line)."""
    found: dict[str, int] = {}
    for pid in _children(launcher_pid):
        try:
            cmd = Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
        except OSError:
            continue
        for name, module in MODULES.items():
            if f"-m {module} " in cmd + " " or cmd.rstrip().endswith(module) or f"{module} " in cmd:
                found.setdefault(name, pid)
    return found


def proc_sample(pid: int) -> dict[str, int] | None:
    """RSS (kB), threads and open descriptors of ``pid`` (None if it is gone)."""
    try:
        status = Path(f"/proc/{pid}/status").read_text()
        fds = len(os.listdir(f"/proc/{pid}/fd"))
    except OSError:
        return None
    rss = int(re.search(r"VmRSS:\s+(\d+)", status).group(1))
    threads = int(re.search(r"Threads:\s+(\d+)", status).group(1))
    return {"rss_kb": rss, "threads": threads, "fds": fds}


class LagListener:
    """Delivery lag (reception minus DDS source timestamp) of the STREAMS, in a spin thread."""

    def __init__(self) -> None:
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from sensor_msgs.msg import JointState

        from seqrank_interfaces.msg import Preference, Transition

        rclpy.init()
        self.node = rclpy.create_node("bench_soak_listener")
        self.lags: dict[str, list[tuple[float, float]]] = {s: [] for s in STREAMS}
        self._lock = threading.Lock()
        self._last_js = 0.0
        for topic, cls, depth in (("/policy/transition", Transition, 1000), ("/preference/answers", Preference, 100),
                                  ("/joint_states", JointState, 1000)):
            self.node.create_subscription(cls, topic, lambda _m, info, t=topic: self._on(t, info), depth, raw=True)
        self.executor = SingleThreadedExecutor()
        self.executor.add_node(self.node)
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()

    def _spin(self) -> None:
        import rclpy

        while rclpy.ok():
            try:
                self.executor.spin_once(timeout_sec=0.2)
            except Exception:  # noqa: BLE001 - shutting down
                return

    def _on(self, topic: str, info: dict) -> None:
        now = time.monotonic()
        if topic == "/joint_states":  # about 100 a second: keep 10 a second
            if now - self._last_js < 0.1:
                return
            self._last_js = now
        lag = (int(info["received_timestamp"]) - int(info["source_timestamp"])) * 1e-9
        with self._lock:
            self.lags[topic].append((now, lag))

    def close(self) -> None:
        import rclpy

        self.executor.shutdown(timeout_sec=2.0)
        self.node.destroy_node()
        rclpy.try_shutdown()


def _window_median(samples: list[tuple[float, float]], t0: float, t1: float) -> float:
    v = [lag for t, lag in samples if t0 <= t < t1]
    return float(np.median(v)) if v else float("nan")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=1800.0, help="seconds of `seqrank up`")
    parser.add_argument("--warmup", type=float, default=300.0, help="seconds before the verdicts start")
    parser.add_argument("--interval", type=float, default=10.0, help="seconds between samples")
    parser.add_argument("--method", default="root")
    parser.add_argument("--teacher", default="oracle")
    parser.add_argument("--domain", type=int, default=int(os.environ.get("ROS_DOMAIN_ID", "0") or 0) or 77)
    parser.add_argument("--work", type=Path, default=ROOT / "runs" / "bench_soak")
    parser.add_argument("--results", type=Path, default=ROOT / "tests" / "benchmarks" / "results")
    args = parser.parse_args(argv)
    if args.warmup >= args.duration:
        parser.error("--warmup must be shorter than --duration")
    os.environ["ROS_DOMAIN_ID"] = str(args.domain)
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    name = time.strftime("soak_%Y%m%d_%H%M%S")
    run_dir = args.work / name
    cmd = [sys.executable, "-m", "seqrank_cli.main", "up", "--teacher", args.teacher, "--method", args.method,
           "--feedback-start", "0", "--duration", str(args.duration), "--name", name, "--run-dir", str(run_dir),
           "--data-dir", str(run_dir / "data"), "--status-period", "10"]
    print(f"soak: {' '.join(cmd[2:])} (ROS_DOMAIN_ID={args.domain})", flush=True)
    listener = LagListener()
    up = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, start_new_session=True,
                          cwd=ROOT)
    status_lines: list[tuple[float, str]] = []

    def read_output() -> None:
        assert up.stdout is not None
        for line in up.stdout:
            status_lines.append((time.monotonic(), line.rstrip()))

    reader = threading.Thread(target=read_output, daemon=True)
    reader.start()
    t_start = time.monotonic()
    samples: list[dict[str, Any]] = []
    pids_seen: dict[str, set[int]] = {n: set() for n in NODES}
    try:
        while up.poll() is None:
            t = time.monotonic() - t_start
            row: dict[str, Any] = {"t": t}
            for node, pid in node_pids(up.pid).items():
                s = proc_sample(pid)
                if s is not None:
                    row[node] = {**s, "pid": pid}
                    pids_seen[node].add(pid)
            samples.append(row)
            if len(samples) % max(1, int(60 / args.interval)) == 0:
                print(f"  t={t:6.0f} s  " + "  ".join(
                    f"{n} {row[n]['rss_kb'] / 1024:.0f}M/{row[n]['threads']}t/{row[n]['fds']}fd"
                    for n in NODES if n in row), flush=True)
            time.sleep(max(0.0, args.interval - (time.monotonic() - t_start - t)))
    except KeyboardInterrupt:
        os.killpg(up.pid, signal.SIGINT)
    finally:
        try:
            up.wait(timeout=60)
        except subprocess.TimeoutExpired:
            os.killpg(up.pid, signal.SIGKILL)
            up.wait()
        reader.join(timeout=5)
        listener.close()
    end = samples[-1]["t"] if samples else 0.0
    # Verdicts over the run proper: from the end of warm-up to the launcher's stop (the samples
    # of the shutdown itself, threads ending, say nothing about growth).
    samples = [r for r in samples if r["t"] < args.duration - 1.0]
    end = samples[-1]["t"] if samples else 0.0
    after = [r for r in samples if r["t"] >= args.warmup]
    report: dict[str, Any] = {"duration_s": args.duration, "warmup_s": args.warmup, "exit_code": up.returncode,
                              "restarts": {n: len(p) - 1 for n, p in pids_seen.items() if p}, "nodes": {},
                              "lag": {}, "samples": samples}
    print(f"\nsoak of {end:.0f} s, verdicts after {args.warmup:.0f} s of warm-up; launcher exit {up.returncode}, "
          f"restarts {report['restarts']}")
    print(f"{'node':<11} {'RSS MiB warm':>13} {'end':>7} {'max/min':>8} {'threads warm/max/end':>21} "
          f"{'fds warm/max/end':>17}  verdict")
    ok_all = True
    for node in NODES:
        rows = [r[node] for r in after if node in r]
        if len(rows) < 2:
            print(f"{node:<11} not sampled")
            ok_all = False
            continue
        rss = np.array([r["rss_kb"] for r in rows]) / 1024
        thr = [r["threads"] for r in rows]
        fds = [r["fds"] for r in rows]
        warm_thr = max(r[node]["threads"] for r in samples if node in r and r["t"] < args.warmup) if any(
            node in r and r["t"] < args.warmup for r in samples) else thr[0]
        warm_fds = max(r[node]["fds"] for r in samples if node in r and r["t"] < args.warmup) if any(
            node in r and r["t"] < args.warmup for r in samples) else fds[0]
        flat = rss.max() / rss.min() <= 1.10
        no_growth = thr[-1] <= max(warm_thr, thr[0]) and fds[-1] <= max(warm_fds, fds[0])
        ok_all &= flat and no_growth
        report["nodes"][node] = {"rss_mib_warm": float(rss[0]), "rss_mib_end": float(rss[-1]),
                                 "rss_max_over_min": float(rss.max() / rss.min()),
                                 "threads": [warm_thr, max(thr), thr[-1]], "fds": [warm_fds, max(fds), fds[-1]],
                                 "memory_flat": bool(flat), "no_thread_fd_growth": bool(no_growth)}
        print(f"{node:<11} {rss[0]:>13.0f} {rss[-1]:>7.0f} {rss.max() / rss.min():>8.3f} "
              f"{f'{warm_thr}/{max(thr)}/{thr[-1]}':>21} {f'{warm_fds}/{max(fds)}/{fds[-1]}':>17}  "
              f"{'ok' if flat and no_growth else 'GROWS'}")
    span = end - args.warmup
    first = (t_start + args.warmup, t_start + args.warmup + span / 5)
    last = (t_start + end - span / 5, t_start + end)
    for topic in STREAMS:
        a, b = _window_median(listener.lags[topic], *first), _window_median(listener.lags[topic], *last)
        grows = b > a + 0.020
        ok_all &= not grows
        report["lag"][topic] = {"first_fifth_median_s": a, "last_fifth_median_s": b, "messages": len(listener.lags[topic]),
                                "grows": bool(grows)}
        print(f"lag {topic:<22} median {a * 1e3:7.2f} ms (first fifth after warm-up) -> {b * 1e3:7.2f} ms "
              f"(last fifth), {len(listener.lags[topic])} samples  {'GROWS' if grows else 'ok'}")
    statuses = [line for _, line in status_lines if line.startswith("[up]")]
    report["status_first_last"] = [statuses[0] if statuses else "", statuses[-1] if statuses else ""]
    print(f"launcher: {report['status_first_last'][1][:200]}")
    print(f"verdict: {'flat' if ok_all else 'SOMETHING GROWS'}")
    report["ok"] = bool(ok_all)
    args.results.mkdir(parents=True, exist_ok=True)
    (args.results / "soak.json").write_text(json.dumps(report, indent=1))
    print(f"wrote {args.results / 'soak.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
