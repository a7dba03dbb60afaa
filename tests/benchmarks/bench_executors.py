"""CPU per message of rclpy's executors: what one node pays to take a stream of messages.

A publisher process sends JointState and Clock messages (the sim's two busiest topics) at
``--rate`` pairs a second over real DDS; a subscriber process spins one executor and counts
them. Printed per executor: the subscriber process's CPU time (utime + stime from /proc, every
thread: Fast DDS's receive threads too) per message taken, and the messages lost (none should
be: the QoS is reliable with a deep queue). ``events`` is rclpy's EventsExecutor, what
``seqrank_ros.node_utils.run_node`` spins the nodes with; ``single`` and ``multi`` (4 threads)
are rclpy's Python executors, the recorder's and the console's.

    .venv/bin/python tests/benchmarks/bench_executors.py [--messages 4000] [--rate 500] [--rounds 2]

Asserts nothing; prints the figures (medians over the rounds) and a RESULT line of JSON.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
KINDS = ("events", "single", "multi")


def _subscriber(kind: str, expected: int) -> None:
    import rclpy
    from rclpy.node import Node
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import JointState

    sys.path.insert(0, str(ROOT / "ros2_ws" / "src" / "seqrank_ros"))
    from seqrank_ros.node_utils import make_executor

    rclpy.init()
    node = Node(f"bench_executor_{kind}")
    count = [0]

    def take(_msg) -> None:
        count[0] += 1

    qos = QoSProfile(depth=2000, reliability=ReliabilityPolicy.RELIABLE)
    node.create_subscription(JointState, "/bench_executors/joint_states", take, qos)
    node.create_subscription(Clock, "/bench_executors/clock", take, qos)
    node.create_timer(1.0, lambda: None)  # every node has one (diagnostics)
    executor = make_executor(kind, threads=4)
    executor.add_node(node)
    print("READY", flush=True)
    started = cpu0 = None
    first = 0
    deadline = time.monotonic() + 120
    while count[0] < expected and time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.1)
        if started is None and count[0]:
            started, first = time.monotonic(), count[0]
            cpu0 = time.process_time()
    cpu = time.process_time() - cpu0 if cpu0 is not None else float("nan")
    taken = count[0] - first
    print("RESULT " + json.dumps({"kind": kind, "taken": count[0], "cpu_ms_per_message": 1e3 * cpu / max(1, taken),
                                  "wall_s": time.monotonic() - (started or time.monotonic())}), flush=True)
    os._exit(0)


def _publisher(rate: float, messages: int) -> None:
    import rclpy
    from rclpy.node import Node
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import JointState

    rclpy.init()
    node = Node("bench_executors_talker")
    qos = QoSProfile(depth=2000, reliability=ReliabilityPolicy.RELIABLE)
    joints = node.create_publisher(JointState, "/bench_executors/joint_states", qos)
    clock = node.create_publisher(Clock, "/bench_executors/clock", qos)
    deadline = time.monotonic() + 60
    while (joints.get_subscription_count() < 1 or clock.get_subscription_count() < 1) and time.monotonic() < deadline:
        time.sleep(0.05)
    time.sleep(0.5)  # both readers matched on the subscriber's side too
    msg = JointState(name=[f"j{i}" for i in range(6)], position=[0.1] * 6, velocity=[0.0] * 6, effort=[0.0] * 6)
    period = 1.0 / rate
    next_at = time.monotonic()
    for _ in range(messages // 2):
        joints.publish(msg)
        clock.publish(Clock())
        next_at += period
        time.sleep(max(0.0, next_at - time.monotonic()))
    time.sleep(2.0)
    os._exit(0)


def measure(kind: str, messages: int, rate: float) -> dict:
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    env.setdefault("ROS_DOMAIN_ID", "92")
    sub = subprocess.Popen([sys.executable, __file__, "--role", "subscriber", "--kind", kind,
                            "--messages", str(messages)], stdout=subprocess.PIPE, text=True, env=env)
    try:
        assert sub.stdout.readline().strip() == "READY", "the subscriber did not start"
        subprocess.run([sys.executable, __file__, "--role", "publisher", "--rate", str(rate),
                        "--messages", str(messages)], env=env, check=True, timeout=180)
        out, _ = sub.communicate(timeout=180)
    finally:
        if sub.poll() is None:
            sub.kill()
    line = next(l for l in out.splitlines() if l.startswith("RESULT "))
    return json.loads(line[7:])


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--messages", type=int, default=4000, help="messages per run (half JointState, half Clock)")
    ap.add_argument("--rate", type=float, default=500.0, help="JointState + Clock pairs a second")
    ap.add_argument("--rounds", type=int, default=2, help="passes over the executors, alternating")
    ap.add_argument("--kinds", nargs="+", choices=KINDS, default=list(KINDS))
    ap.add_argument("--role", choices=("subscriber", "publisher"), default=None, help=argparse.SUPPRESS)
    ap.add_argument("--kind", default="events", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.role == "subscriber":
        _subscriber(args.kind, args.messages)
    if args.role == "publisher":
        _publisher(args.rate, args.messages)
    runs: dict[str, list[dict]] = {k: [] for k in args.kinds}
    for _ in range(args.rounds):
        for kind in args.kinds:
            runs[kind].append(measure(kind, args.messages, args.rate))
    print(f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cpus; {args.messages} messages at "
          f"{2 * args.rate:.0f}/s per run, {args.rounds} rounds")
    result = {}
    for kind, rows in runs.items():
        cpu = float(np.median([r["cpu_ms_per_message"] for r in rows]))
        lost = max(args.messages - r["taken"] for r in rows)
        result[kind] = {"cpu_ms_per_message": cpu, "lost_max": lost}
        print(f"  {kind:7s} CPU per message (median): {cpu:.3f} ms   lost (most in a run): {lost}")
    base = result.get("single", {}).get("cpu_ms_per_message")
    if base:
        for kind in result:
            result[kind]["against_single"] = result[kind]["cpu_ms_per_message"] / base
    print("RESULT " + json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
