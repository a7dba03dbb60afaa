"""Benchmark: sustained recording and player timing, over real DDS between real processes.

    python tests/benchmarks/bench_bags.py --duration 600      # the issue's 10 minutes
    python tests/benchmarks/bench_bags.py --duration 30       # a quick run

1. A publisher process sends /joint_states at ``--rate`` (1 kHz) plus the suite's topics at
   their usual rates (poses and speed scaling at 125 Hz, /clock at 250 Hz, /policy/transition,
   /preference/answers with two 10-step segments, a latched /reward_model of ~300 kB weights).
   The recorder runs as its own process (``python -m seqrank_ros.bags.recorder``), zstd compressed.
   Drops = published - recorded, per topic. Messages/s and MB/s are over the publishing time.
2. The player replays ``--play-seconds`` of that bag into a subscriber in this process; the
   timing error is |arrival - first arrival - (log_time - first log_time)| per /joint_states
   message (the recorded stamps are receive times).
Prints figures; asserts nothing (benchmarks are scripts, STYLE.md principle 9).
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

SUITE_RATES = {  # topic: Hz (besides /joint_states)
    "/tcp_pose_broadcaster/pose": 125.0, "/block_pose": 125.0, "/target_pose": 125.0,
    "/speed_scaling_state_broadcaster/speed_scaling": 125.0, "/clock": 250.0,
    "/policy/transition": 5.0, "/preference/answers": 0.5, "/reward_model": 0.1,
}


def _publisher(duration: float, rate: float) -> int:
    """Publish for ``duration`` s; print {topic: count} as JSON."""
    import rclpy
    from geometry_msgs.msg import PoseStamped
    from rclpy.node import Node
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64
    from seqrank_interfaces.msg import Preference, RewardModel, Segment, Transition

    from seqrank_ros.node_utils import LATCHED, stream_qos

    rclpy.init()
    node = Node("bench_publisher")
    # The stream topics with the sim node's QoS (a history of node_utils.STREAM_COVER_S seconds
    # of the stream); the event topics with the depth their nodes give them.
    pubs = {"/joint_states": node.create_publisher(JointState, "/joint_states", stream_qos(rate)),
            "/policy/transition": node.create_publisher(Transition, "/policy/transition", 100),
            "/preference/answers": node.create_publisher(Preference, "/preference/answers", 100),
            "/reward_model": node.create_publisher(RewardModel, "/reward_model", LATCHED)}
    pubs["/clock"] = node.create_publisher(Clock, "/clock", stream_qos(SUITE_RATES["/clock"]))
    for t in ("/tcp_pose_broadcaster/pose", "/block_pose", "/target_pose"):
        pubs[t] = node.create_publisher(PoseStamped, t, stream_qos(SUITE_RATES[t]))
    pubs["/speed_scaling_state_broadcaster/speed_scaling"] = node.create_publisher(
        Float64, "/speed_scaling_state_broadcaster/speed_scaling",
        stream_qos(SUITE_RATES["/speed_scaling_state_broadcaster/speed_scaling"]))
    rng = np.random.default_rng(0)
    seg = Segment(segment_id=1, length=10, obs_dim=12, observations=rng.normal(size=120).astype(np.float32).tolist(),
                  actions=[1] * 10, true_rewards=[0.0] * 10)
    msgs = {"/clock": Clock(), "/speed_scaling_state_broadcaster/speed_scaling": Float64(data=100.0),
            "/policy/transition": Transition(observation=[0.1] * 12, next_observation=[0.2] * 12),
            "/preference/answers": Preference(left=seg, right=seg, label=1),
            "/reward_model": RewardModel(weights=rng.integers(0, 255, 300_000, dtype=np.uint8).tobytes())}
    for t in ("/tcp_pose_broadcaster/pose", "/block_pose", "/target_pose"):
        msgs[t] = PoseStamped()
    js = JointState(name=[f"joint_{i}" for i in range(6)], position=[0.0] * 6, velocity=[0.0] * 6, effort=[0.0] * 6)
    periods = {"/joint_states": 1.0 / rate, **{t: 1.0 / hz for t, hz in SUITE_RATES.items()}}
    counts = dict.fromkeys(periods, 0)
    # Count from when the recorder has subscribed to every topic (it re-scans once a second).
    wait_until = time.monotonic() + 20.0
    while any(p.get_subscription_count() == 0 for p in pubs.values()) and time.monotonic() < wait_until:
        time.sleep(0.05)
    t0 = time.monotonic()
    due = dict.fromkeys(periods, t0)
    print("READY", flush=True)
    while (now := time.monotonic()) - t0 < duration:
        for topic, when in due.items():
            if now >= when:
                if topic == "/joint_states":
                    js.header.stamp = node.get_clock().now().to_msg()
                    js.position = [float(counts[topic])] * 6
                    pubs[topic].publish(js)
                else:
                    pubs[topic].publish(msgs[topic])
                counts[topic] += 1
                due[topic] = when + periods[topic]
        time.sleep(max(0.0, min(due.values()) - time.monotonic()))
    # A publisher's history is gone with its process: wait until the recorder has acknowledged
    # every sample (a slow recorder may lag by seconds), as a node that stops cleanly would.
    from rclpy.duration import Duration

    unacked = [t for t, p in pubs.items() if not p.wait_for_all_acked(Duration(seconds=30))]
    if unacked:
        print(f"not acknowledged within 30 s: {unacked}", file=sys.stderr, flush=True)
    print(json.dumps(counts), flush=True)
    node.destroy_node()
    rclpy.shutdown()
    return 0


def _record(duration: float, rate: float, bag: Path) -> dict:
    from seqrank_ros.bags.bagfile import BagReader

    env = dict(os.environ)
    rec = subprocess.Popen([sys.executable, "-m", "seqrank_ros.bags.recorder", "--ros-args", "-p", f"output:={bag}",
                            "-p", "regex:='(/joint_states|/clock|/block_pose|/target_pose|/tcp_pose.*|/speed_scaling.*|/policy/.*|/preference/.*|/reward_model)'"],
                           env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    time.sleep(3.0)
    pub = subprocess.Popen([sys.executable, __file__, "--role", "publisher", "--duration", str(duration),
                            "--rate", str(rate)], env=env, stdout=subprocess.PIPE, text=True)
    assert pub.stdout is not None and pub.stdout.readline().strip() == "READY"
    out = pub.communicate(timeout=duration + 120)[0]
    published = json.loads(out.strip().splitlines()[-1])
    rec.send_signal(signal.SIGINT)
    rec_out = rec.communicate(timeout=60)[0]
    if rec.returncode != 0:
        print(f"recorder exited {rec.returncode}:\n{rec_out[-3000:]}")
    reader = BagReader(bag)
    recorded = {t.name: t.message_count for t in reader.topics}
    payload = sum(len(m.data) for m in reader.messages())
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import JointState
    seen = {int(deserialize_message(m.data, JointState).position[0]) for m in reader.messages({"/joint_states"})}
    missing = sorted(set(range(published["/joint_states"])) - seen)
    if missing:  # where the drops are: start-up, bursts, or spread out
        print(f"/joint_states missing indices: {len(missing)}, first {missing[:5]}, last {missing[-5:]}")
    return {"published": published, "recorded": recorded, "payload_bytes": payload,
            "file_bytes": reader.size_bytes, "duration": duration}


def _play_timing(bag: Path, seconds: float) -> np.ndarray:
    import rclpy
    import rclpy.executors
    from rclpy.node import Node
    from sensor_msgs.msg import JointState

    from seqrank_ros.bags.bagfile import BagReader

    reader = BagReader(bag)
    stamps = [m.log_time for m in reader.messages({"/joint_states"})
              if m.log_time < reader.start_time + seconds * 1e9]
    player = subprocess.Popen([sys.executable, "-m", "seqrank_cli.main", "bag", "play", str(bag), "--topics",
                               "/joint_states", "--delay", "2.0"], env=dict(os.environ),
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    rclpy.init()
    node = Node("bench_listener")
    arrivals: list[int] = []
    # The DDS reception stamp (system clock) of raw (undecoded) messages: the listener's own
    # Python overhead should not count as player error.
    node.create_subscription(JointState, "/joint_states",
                             lambda _m, info: arrivals.append(int(info["received_timestamp"])), 10000,
                             raw=True)
    executor = rclpy.executors.SingleThreadedExecutor()
    executor.add_node(node)
    spinner = threading.Thread(target=executor.spin, daemon=True)
    spinner.start()
    deadline = time.monotonic() + seconds + 20
    while len(arrivals) < len(stamps) and time.monotonic() < deadline:
        time.sleep(0.05)
    player.send_signal(signal.SIGINT)
    player.wait(timeout=30)
    executor.shutdown()
    node.destroy_node()
    rclpy.shutdown()
    n = min(len(arrivals), len(stamps))
    a = (np.array(arrivals[:n]) - arrivals[0]) * 1e-9
    s = (np.array(stamps[:n]) - stamps[0]) * 1e-9
    print(f"player: {len(arrivals)} of {len(stamps)} /joint_states messages received")
    return np.abs(a - s)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--duration", type=float, default=600.0, help="seconds of publishing")
    parser.add_argument("--rate", type=float, default=1000.0, help="/joint_states rate (Hz)")
    parser.add_argument("--play-seconds", type=float, default=10.0, help="seconds of the bag to replay")
    parser.add_argument("--role", default="bench", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.role == "publisher":
        return _publisher(args.duration, args.rate)
    with tempfile.TemporaryDirectory() as tmp:
        bag = Path(tmp) / "bench"
        r = _record(args.duration, args.rate, bag)
        total_pub = sum(r["published"].values())
        total_rec = sum(r["recorded"].get(t, 0) for t in r["published"])
        print(f"recording {args.duration:.0f} s, /joint_states at {args.rate:.0f} Hz + suite topics:")
        for topic, n in r["published"].items():
            got = r["recorded"].get(topic, 0)
            print(f"  {topic:<50} published {n:>8}  recorded {got:>8}  drops {n - got}")
        print(f"  total drops {total_pub - total_rec} of {total_pub}; {total_rec / args.duration:.0f} msg/s, "
              f"{r['payload_bytes'] / args.duration / 1e6:.3f} MB/s payload, "
              f"{r['file_bytes'] / args.duration / 1e6:.3f} MB/s on disk (zstd)")
        err = _play_timing(bag, min(args.play_seconds, args.duration))
        if err.size:
            print(f"player timing error over {err.size} messages: median {np.median(err) * 1e3:.2f} ms, "
                  f"p99 {np.percentile(err, 99) * 1e3:.2f} ms, max {err.max() * 1e3:.2f} ms")
    return 0


if __name__ == "__main__":
    sys.exit(main())
