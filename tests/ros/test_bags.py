"""Bags: MCAP write/read round trips, independent readers (rosbags, mcap), truncation, the
recorder and the player across real processes over DDS, and offline reward learning."""

from __future__ import annotations

import io
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from tests import processes

pytestmark = pytest.mark.usefixtures("ros_env")

LATCHED_OFFER = {
    "history": "keep_last", "depth": 1, "reliability": "reliable", "durability": "transient_local",
    "deadline": {"sec": 9223372036, "nsec": 854775807}, "lifespan": {"sec": 9223372036, "nsec": 854775807},
    "liveliness": "automatic", "liveliness_lease_duration": {"sec": 9223372036, "nsec": 854775807},
    "avoid_ros_namespace_conventions": False,
}
#: What rclpy reports for std_msgs/msg/Bool on Jazzy (rosbags checks it against the schema text).
BOOL_HASH = "RIHS01_feb91e995ff9ebd09c0cb3d2aed18b11077585839fb5db80193b62d74528f6c9"
T0 = 1_700_000_000_000_000_000


def _write_demo_bag(path: Path, n: int = 200, period_ns: int = 10_000_000, close: bool = True, **cfg):
    """A bag of n JointState messages, one latched Bool and n // 10 Strings; returns (writer, sent)."""
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Bool, String

    from seqrank_ros.bags.bag_ros import message_definition
    from seqrank_ros.bags.bagfile import BagTopic, BagWriter, BagWriterConfig

    w = BagWriter(path, BagWriterConfig(**cfg))
    w.add_topic(BagTopic("/joint_states", "sensor_msgs/msg/JointState"),
                message_definition("sensor_msgs/msg/JointState"))
    w.add_topic(BagTopic("/latched", "std_msgs/msg/Bool", (LATCHED_OFFER,), BOOL_HASH),
                message_definition("std_msgs/msg/Bool"))
    w.add_topic(BagTopic("/chatter", "std_msgs/msg/String"), message_definition("std_msgs/msg/String"))
    sent = []
    data = serialize_message(Bool(data=True))
    w.write("/latched", data, T0)
    sent.append(("/latched", data, T0))
    for i in range(n):
        t = T0 + (i + 1) * period_ns
        data = serialize_message(JointState(name=["shoulder_pan_joint"], position=[0.001 * i]))
        w.write("/joint_states", data, t, publish_time=t - 1000)
        sent.append(("/joint_states", data, t))
        if i % 10 == 0:
            data = serialize_message(String(data=f"hello {i}"))
            w.write("/chatter", data, t + 1)
            sent.append(("/chatter", data, t + 1))
    if close:
        w.close()
    return w, sent


# ---------------------------------------------------------------------------- files
def test_write_read_round_trip_with_splits(tmp_path: Path) -> None:
    import yaml

    from seqrank_ros.bags.bagfile import BagReader

    bag = tmp_path / "demo"
    _, sent = _write_demo_bag(bag, n=600, chunk_size=4096, max_file_size=16_000,
                              compression="none")
    reader = BagReader(bag)
    assert len(reader.files) >= 3, "max_file_size should have split the bag"
    got = [(m.topic, m.data, m.log_time) for m in reader.messages()]
    assert got == sorted(sent, key=lambda s: s[2])
    topics = {t.name: t for t in reader.topics}
    assert topics["/joint_states"].message_count == 600
    assert topics["/latched"].is_latched() and not topics["/joint_states"].is_latched()
    assert topics["/latched"].type_hash == BOOL_HASH
    assert reader.start_time == T0 and reader.end_time == T0 + 600 * 10_000_000
    meta = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["version"] == 9 and meta["storage_identifier"] == "mcap"
    assert meta["message_count"] == len(sent)
    assert meta["relative_file_paths"] == [p.name for p in reader.files]
    assert sum(f["message_count"] for f in meta["files"]) == len(sent)
    # Filters: topic subset and start time.
    only = list(reader.messages({"/chatter"}, start_time=T0 + 300 * 10_000_000))
    assert only and all(m.topic == "/chatter" and m.log_time >= T0 + 300 * 10_000_000 for m in only)


def test_rosbags_reads_the_bag_directory(tmp_path: Path) -> None:
    from rosbags.highlevel import AnyReader
    from rosbags.rosbag2 import Reader

    bag = tmp_path / "demo"
    _, sent = _write_demo_bag(bag, n=100)
    with Reader(bag) as r:
        assert r.message_count == len(sent)
        conns = {c.topic: c for c in r.connections}
        assert conns["/latched"].ext.offered_qos_profiles[0].durability.name == "TRANSIENT_LOCAL"
        raw = [(c.topic, bytes(d), t) for c, t, d in r.messages()]
    assert raw == sorted(sent, key=lambda s: s[2])
    # AnyReader builds its types from the bag's own ros2msg schemas (with dependencies).
    with AnyReader([bag]) as ar:
        types = {c.topic: c.msgtype for c in ar.connections}
        assert types["/joint_states"] == "sensor_msgs/msg/JointState"
        texts = [ar.deserialize(d, c.msgtype).data for c, _, d in ar.messages()
                 if c.topic == "/chatter"]
        flags = [ar.deserialize(d, c.msgtype).data for c, _, d in ar.messages() if c.topic == "/latched"]
    assert texts == [f"hello {i}" for i in range(0, 100, 10)] and flags == [True]


def test_mcap_reader_sees_rosbag2_profile_schemas_and_metadata(tmp_path: Path) -> None:
    import yaml
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    bag = tmp_path / "demo"
    w, sent = _write_demo_bag(bag, n=50)
    with open(w.files[0], "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        assert reader.get_header().profile == "ros2"
        summary = reader.get_summary()
        assert {s.encoding for s in summary.schemas.values()} == {"ros2msg"}
        js_schema = next(s for s in summary.schemas.values() if s.name == "sensor_msgs/msg/JointState")
        assert b"MSG: std_msgs/Header" in js_schema.data and b"MSG: builtin_interfaces/Time" in js_schema.data
        assert {c.message_encoding for c in summary.channels.values()} == {"cdr"}
        latched = next(c for c in summary.channels.values() if c.topic == "/latched")
        assert yaml.safe_load(latched.metadata["offered_qos_profiles"])[0]["durability"] == "transient_local"
        assert "topic_type_hash" in latched.metadata
        assert summary.statistics.message_count == len(sent)
        meta = [m for m in reader.iter_metadata() if m.name == "rosbag2"]
        assert meta and meta[0].metadata["ROS_DISTRO"] == "jazzy"
        assert yaml.safe_load(meta[0].metadata["serialized_metadata"])["message_count"] == len(sent)
        positions = [d.position[0] for _, c, _, d in reader.iter_decoded_messages(topics=["/joint_states"])]
    assert positions == pytest.approx([0.001 * i for i in range(50)])


def test_truncated_bag_gives_a_clear_error_and_its_intact_part_reads(tmp_path: Path) -> None:
    from seqrank_ros.bags.bagfile import BagReader, TruncatedBagError

    bag = tmp_path / "crashed"
    w, sent = _write_demo_bag(bag, n=400, close=False, chunk_size=2048)
    w.flush()  # the recorder's periodic flush; then "the process dies" mid-chunk:
    f = w.files[0]
    full = f.read_bytes()
    f.write_bytes(full[: len(full) - 700])
    with pytest.raises(TruncatedBagError, match="truncated .*intact messages.*allow.truncated"):
        BagReader(bag)
    reader = BagReader(bag, allow_truncated=True)
    assert reader.truncated
    got = [(m.topic, m.data, m.log_time) for m in reader.messages()]
    ordered = sorted(sent, key=lambda s: s[2])
    assert 0 < len(got) < len(sent)
    assert got == ordered[: len(got)], "the intact part is an exact prefix of what was written"
    assert len(got) > len(sent) * 0.8, "only the last chunk may be lost"


def test_a_resumed_bag_goes_on_in_a_new_file_beside_the_killed_one(tmp_path: Path) -> None:
    """What a respawned recorder does (``resume``): the killed writer's files stay, a new file
    follows them, metadata.yaml names and counts them all; without ``resume`` it is refused."""
    from mcap.records import Message
    from mcap.stream_reader import StreamReader
    from rclpy.serialization import serialize_message
    from std_msgs.msg import String

    from seqrank_ros.bags.bag_ros import message_definition
    from seqrank_ros.bags.bagfile import BagError, BagReader, BagTopic, BagWriter, BagWriterConfig

    bag = tmp_path / "run"
    first, sent = _write_demo_bag(bag, n=400, close=False, chunk_size=2048)
    first.flush()
    killed = first.files[0]
    full = killed.read_bytes()
    killed.write_bytes(full[: len(full) - 700])  # the process died mid-chunk
    intact = BagReader(killed, allow_truncated=True).message_count
    assert 0 < intact < len(sent)

    with pytest.raises(BagError, match="already exists"):
        BagWriter(bag)
    w = BagWriter(bag, BagWriterConfig(), resume=True)
    assert w.earlier_files == 1 and w.files == [bag / "run_0.mcap", bag / "run_1.mcap"]
    assert w.message_count == intact
    # Named in metadata.yaml from the start: a reader finds the new file if this writer dies too.
    meta = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["relative_file_paths"] == ["run_0.mcap", "run_1.mcap"]
    w.add_topic(BagTopic("/chatter", "std_msgs/msg/String"), message_definition("std_msgs/msg/String"))
    later = [serialize_message(String(data=f"after {i}")) for i in range(5)]
    for i, data in enumerate(later):
        w.write("/chatter", data, T0 + 10**10 + i)
    w.close()

    assert killed.read_bytes() == full[: len(full) - 700], "the killed writer's file is left as it was"
    meta = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["relative_file_paths"] == ["run_0.mcap", "run_1.mcap"]
    assert meta["message_count"] == intact + len(later)
    counts = {t["topic_metadata"]["name"]: t["message_count"] for t in meta["topics_with_message_count"]}
    earlier = {t.name: t.message_count for t in BagReader(killed, allow_truncated=True).topics}
    assert counts == {**earlier, "/chatter": earlier["/chatter"] + len(later)}
    reader = BagReader(bag, allow_truncated=True)
    assert reader.files == [bag / "run_0.mcap", bag / "run_1.mcap"] and reader.message_count == intact + len(later)
    with open(bag / "run_1.mcap", "rb") as f:  # an independent reader: the new file is whole
        got = [r.data for r in StreamReader(f).records if isinstance(r, Message)]
    assert got == later

    (bag / "notes.txt").write_text("not a bag file")
    with pytest.raises(BagError, match="notes.txt is not one of its files"):
        BagWriter(bag, resume=True)


def test_a_bag_killed_after_a_split_names_its_last_file(tmp_path: Path) -> None:
    """metadata.yaml names each split's new file when it is opened, not only once it is closed:
    a reader of a bag whose writer died after a split still finds the last file."""
    from seqrank_ros.bags.bagfile import BagReader

    bag = tmp_path / "split"
    w, sent = _write_demo_bag(bag, n=400, close=False, chunk_size=2048, max_file_size=8000)
    w.flush()
    assert len(w.files) >= 2
    reader = BagReader(bag, allow_truncated=True)
    assert reader.files == w.files and reader.message_count == len(sent)


def test_bag_info_and_csv_export(tmp_path: Path) -> None:
    import csv

    from seqrank_cli.bag import export_csv, format_info
    from seqrank_ros.bags.bagfile import BagReader

    bag = tmp_path / "demo"
    _write_demo_bag(bag, n=30)
    text = format_info(BagReader(bag))
    assert "Messages:          34" in text
    assert "Topic: /joint_states | Type: sensor_msgs/msg/JointState | Count: 30" in text
    assert "/latched | Type: std_msgs/msg/Bool | Count: 1 | Serialization Format: cdr | latched" in text
    out = io.StringIO()
    assert export_csv(bag, "/joint_states", out) == 30
    rows = list(csv.DictReader(io.StringIO(out.getvalue())))
    assert float(rows[7]["position.0"]) == pytest.approx(0.007)
    assert rows[7]["name.0"] == "shoulder_pan_joint" and int(rows[7]["log_time_ns"]) == T0 + 8 * 10_000_000


# ---------------------------------------------------------------------------- processes
def _ros_python(ros_env: dict[str, str], *args: str) -> subprocess.Popen:
    """A Python process in its own process group (tests.processes), output in a pipe."""
    return processes.start([sys.executable, *args], env=ros_env, stdout=subprocess.PIPE,
                           stderr=subprocess.STDOUT, text=True)


def _stop(proc: subprocess.Popen, timeout: float = 15.0) -> str:
    """SIGINT to the process's group, then SIGKILL to the group if it is not gone in ``timeout``."""
    return processes.stop(proc, timeout=timeout) or ""


def _stop_then_destroy(node, procs: list, names: tuple[str, ...] = ("rosbag2_player", "recorder")) -> list[str]:
    """Stop ``procs``, wait (at most 30 s) until their nodes have left the ROS graph as ``node``
    sees it, then destroy ``node``; returns the processes' output.

    Destroying the test's last node deletes its DDS participant, and in this Fast DDS that
    deadlocks for good when a discovery callback is in flight (a peer going away at that very
    moment, such as a player ending its playback; see seqrank_ros.node_utils.arm_exit_watchdog).
    It hung this test process once, destroying its node as the player exited. Once the peers'
    departure has reached the graph, their discovery callbacks are over."""
    outs = [_stop(p) for p in procs]
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline and any(n in names for n in node.get_node_names()):
        time.sleep(0.05)
    node.destroy_node()
    return outs


def _resume_when_matched(node, sub, player: subprocess.Popen) -> None:
    """Resume a player started paused once ``sub`` has matched it: a volatile message published
    before the match is gone, and a loaded machine matches slowly. (The player's side of the
    match is not visible here; the answered call means it has taken this node's discovery data
    up to the client, which this node announced after the reader.)"""
    import rclpy
    from std_srvs.srv import Trigger

    deadline = time.monotonic() + 60
    while sub.get_publisher_count() < 1:
        assert time.monotonic() < deadline and player.poll() is None, "the player's topic never matched"
        rclpy.spin_once(node, timeout_sec=0.05)
    assert _call(node, node.create_client(Trigger, "/rosbag2_player/resume"), Trigger.Request()).success


def test_player_republishes_in_order_with_recorded_timing(tmp_path: Path, ros_env) -> None:
    import rclpy
    from rclpy.node import Node
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Bool

    from seqrank_ros.node_utils import LATCHED

    bag = tmp_path / "timed"
    _write_demo_bag(bag, n=60, period_ns=20_000_000)  # 50 Hz for 1.2 s
    rclpy.init()
    stamps: list[tuple[float, float]] = []
    latched: list[bool] = []
    player, out = None, ""
    try:
        node = Node("bag_test_listener")
        # The time each message left the player (its DDS source timestamp): the player's timing,
        # not how late this test process, on a loaded machine, got round to the message.
        sub = node.create_subscription(
            JointState, "/joint_states",
            lambda m, info: stamps.append((info["source_timestamp"] * 1e-9, m.position[0])), 100)
        node.create_subscription(Bool, "/latched", lambda m: latched.append(m.data), LATCHED)
        player = _ros_python(ros_env, "-m", "seqrank_ros.bags.player", "--ros-args", "-p", f"bag:={bag}",
                             "-p", "start_paused:=true", "-p", "rate:=1.0")
        _resume_when_matched(node, sub, player)
        deadline = time.monotonic() + 30
        while len(stamps) < 60 and time.monotonic() < deadline:
            rclpy.spin_once(node, timeout_sec=0.01)
        out = _stop_then_destroy(node, [player])[0]
    finally:
        rclpy.shutdown()
        if player is not None and player.returncode is None:  # the test failed before the stop
            out = _stop(player)
    assert len(stamps) == 60, f"got {len(stamps)} of 60 messages; player said: {out[-2000:]}"
    assert [p for _, p in stamps] == pytest.approx([0.001 * i for i in range(60)]), "order"
    late = np.array([t for t, _ in stamps]) - stamps[0][0] - np.arange(60) * 0.020
    # On the recorded timeline: never ahead of it, on time at the median and again at the end.
    # A stall of the player process (a GC pause, a busy machine: 0.3 s seen once in CI-like runs)
    # leaves a few messages late until it catches up; that is not its timing, so the worst one
    # is not bounded. A wrong rate, drift or bunched messages fail here.
    assert late.min() > -0.010, f"message {late.argmin()} {-late.min():.4f} s early"
    assert np.median(np.abs(late)) < 0.010 and abs(late[-1]) < 0.020, f"timing error {late.round(4)}"
    assert latched == [True]


def test_player_plays_intact_part_of_truncated_bag(tmp_path: Path, ros_env) -> None:
    import rclpy
    from rclpy.node import Node
    from sensor_msgs.msg import JointState

    bag = tmp_path / "crashed"
    w, _ = _write_demo_bag(bag, n=300, period_ns=1_000_000, close=False, chunk_size=2048)
    w.flush()
    data = w.files[0].read_bytes()
    w.files[0].write_bytes(data[: len(data) - 500])
    refused = processes.run([sys.executable, "-m", "seqrank_cli.main", "bag", "play", str(bag)],
                            env=ros_env, timeout=30)
    assert refused.returncode == 1 and "truncated" in refused.stderr and "--allow-truncated" in refused.stderr
    from seqrank_ros.bags.bagfile import BagReader
    intact = [m for m in BagReader(bag, allow_truncated=True).messages() if m.topic == "/joint_states"]
    rclpy.init()
    got: list[float] = []
    player = None
    try:
        node = Node("bag_test_truncated")
        sub = node.create_subscription(JointState, "/joint_states", lambda m: got.append(m.position[0]), 1000)
        player = _ros_python(ros_env, "-m", "seqrank_cli.main", "bag", "play", str(bag), "--allow-truncated",
                             "--start-paused", "--topics", "/joint_states")
        _resume_when_matched(node, sub, player)
        deadline = time.monotonic() + 30
        while len(got) < len(intact) and time.monotonic() < deadline:
            rclpy.spin_once(node, timeout_sec=0.01)
        _stop_then_destroy(node, [player])
    finally:
        rclpy.shutdown()
        if player is not None:
            _stop(player)
    assert 0 < len(intact) < 300 and len(got) == len(intact)


def test_recorder_records_raw_messages_and_offered_qos(tmp_path: Path, ros_env) -> None:
    import rclpy
    from rclpy.node import Node
    from rclpy.serialization import deserialize_message
    from std_msgs.msg import Bool
    from seqrank_interfaces.msg import Transition

    from seqrank_ros.bags.bagfile import BagReader
    from seqrank_ros.node_utils import LATCHED

    bag = tmp_path / "recorded"
    rclpy.init()
    try:
        node = Node("bag_test_talker")
        recorded = _recorder_count(node)
        latch = node.create_publisher(Bool, "/test_bags/latched", LATCHED)
        latch.publish(Bool(data=True))  # before the recorder exists: it must still get it
        pub = node.create_publisher(Transition, "/test_bags/transition", 100)
        recorder = _ros_python(ros_env, "-m", "seqrank_ros.bags.recorder", "--ros-args",
                               "-p", f"output:={bag}", "-p", "regex:='/test_bags/.*'",
                               "-p", "scan_period_s:=0.2")
        deadline = time.monotonic() + 60
        while pub.get_subscription_count() == 0 and time.monotonic() < deadline:
            rclpy.spin_once(node, timeout_sec=0.05)
        assert pub.get_subscription_count() == 1, "recorder did not subscribe"
        for step in range(200):
            pub.publish(Transition(episode=3, step=step, observation=[float(step)] * 12, action=step % 8))
            time.sleep(0.002)
        # Stopped once it has taken all 201 (a stop drops what still waits in its queue).
        deadline = time.monotonic() + 60
        while recorded() < 201 and time.monotonic() < deadline:
            rclpy.spin_once(node, timeout_sec=0.05)
        out = _stop_then_destroy(node, [recorder])[0]
    finally:
        rclpy.shutdown()
    assert recorder.returncode == 0, out[-2000:]
    reader = BagReader(bag)
    topics = {t.name: t for t in reader.topics}
    assert set(topics) == {"/test_bags/latched", "/test_bags/transition"}, out[-2000:]
    assert topics["/test_bags/latched"].is_latched() and topics["/test_bags/latched"].message_count == 1
    assert topics["/test_bags/transition"].type == "seqrank_interfaces/msg/Transition"
    assert topics["/test_bags/transition"].type_hash.startswith("RIHS01_")
    steps = [deserialize_message(m.data, Transition).step
             for m in reader.messages({"/test_bags/transition"})]
    assert steps == list(range(200)), "zero drops, in order"
    assert (bag / "metadata.yaml").exists()
    from rosbags.highlevel import AnyReader
    with AnyReader([bag]) as ar:  # checks each topic_type_hash against the recorded definition
        assert sum(c.msgcount for c in ar.connections) == 201


def test_stopped_recorder_writes_every_message_it_acknowledged(tmp_path: Path, ros_env) -> None:
    """A burst that the recorder lags behind, every sample acknowledged by its DDS reader, then
    SIGINT at once: the recorder drains its queue before it closes the bag (run_node's drain),
    so nothing it acknowledged is lost, and the bag is complete (summary and metadata.yaml)."""
    import rclpy
    from rclpy.duration import Duration
    from rclpy.node import Node
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import JointState

    from seqrank_ros.bags.bagfile import BagReader
    from seqrank_ros.node_utils import stream_qos

    bag = tmp_path / "drained"
    n = 9000  # within the recorder's queue depth (10,000), so only a drain can lose it
    rclpy.init()
    try:
        node = Node("bag_test_burst")
        pub = node.create_publisher(JointState, "/test_bags/burst", stream_qos(2000.0))
        recorder = _ros_python(ros_env, "-m", "seqrank_ros.bags.recorder", "--ros-args", "-p", f"output:={bag}",
                               "-p", "topics:=/test_bags/burst", "-p", "scan_period_s:=0.2")
        deadline = time.monotonic() + 60
        while pub.get_subscription_count() == 0 and time.monotonic() < deadline:
            time.sleep(0.05)
        assert pub.get_subscription_count() == 1, "recorder did not subscribe"
        msg = JointState(name=[f"j{i}" for i in range(6)], velocity=[0.0] * 6, effort=[0.0] * 6)
        for i in range(n):  # as fast as Python publishes: far faster than the recorder writes
            msg.position = [float(i)] * 6
            pub.publish(msg)
        assert pub.wait_for_all_acked(Duration(seconds=60)), "the recorder never acknowledged the burst"
        out = _stop_then_destroy(node, [recorder])[0]
    finally:
        rclpy.shutdown()
    assert recorder.returncode == 0, out[-2000:]
    assert (bag / "metadata.yaml").exists(), out[-2000:]
    got = [int(deserialize_message(m.data, JointState).position[0]) for m in BagReader(bag).messages()]
    assert got == list(range(n)), f"{n - len(got)} acknowledged messages lost; output:\n{out[-2000:]}"


def test_recorder_flushes_by_wall_time_under_a_fast_sim_clock(tmp_path: Path, ros_env) -> None:
    """Under use_sim_time (as `seqrank up` runs it) the recorder closes a chunk once a wall
    second, not once a sim second: with its timers on the sim clock, a sim 50x faster than real
    time made it flush 50 times a second, and the writer keeps every chunk's index until the
    file closes, so its memory grew by some 2 MiB a minute in the soak (bench_soak.py). Here
    /clock runs 1000x faster than real time while a topic gets a message with every tick (at
    most 100 a second) for 3 s."""
    import rclpy
    from builtin_interfaces.msg import Time as TimeMsg
    from mcap.reader import make_reader
    from rclpy.duration import Duration
    from rclpy.node import Node
    from rosgraph_msgs.msg import Clock
    from std_msgs.msg import String

    bag = tmp_path / "simclock"
    rclpy.init()
    try:
        node = Node("bag_test_sim_clock")
        clock = node.create_publisher(Clock, "/clock", 10)
        pub = node.create_publisher(String, "/test_bags/sim_clock", 1000)
        recorder = _ros_python(ros_env, "-m", "seqrank_ros.bags.recorder", "--ros-args", "-p", f"output:={bag}",
                               "-p", "use_sim_time:=true", "-p", "topics:=/test_bags/sim_clock",
                               "-p", "scan_period_s:=0.2", "-p", "flush_interval_s:=1.0")
        sim_ns = [1_000_000_000]

        def tick() -> None:  # 10 sim seconds every 10 ms of wall time
            sim_ns[0] += 10_000_000_000
            clock.publish(Clock(clock=TimeMsg(sec=sim_ns[0] // 1_000_000_000, nanosec=sim_ns[0] % 1_000_000_000)))
            time.sleep(0.01)

        deadline = time.monotonic() + 60
        while pub.get_subscription_count() == 0 and time.monotonic() < deadline:
            tick()
        assert pub.get_subscription_count() == 1, "recorder did not subscribe"
        n, start = 0, time.monotonic()
        while time.monotonic() - start < 3.0:
            pub.publish(String(data=f"m{n}"))
            n += 1
            tick()
        wall_s = time.monotonic() - start
        assert pub.wait_for_all_acked(Duration(seconds=60)), "the recorder never acknowledged"
        out = _stop_then_destroy(node, [recorder])[0]
    finally:
        rclpy.shutdown()
    assert recorder.returncode == 0, out[-2000:]
    with open(bag / "simclock_0.mcap", "rb") as f:
        stats = make_reader(f).get_summary().statistics
    assert stats.message_count == n, out[-2000:]
    # About one chunk a wall second (the flush timer, or a write a second after the last flush),
    # at most two, and the last one at close; with the timers on the sim clock it was 94 chunks
    # for 134 messages here.
    assert stats.chunk_count <= 2 * wall_s / 1.0 + 2, f"{stats.chunk_count} chunks for {n} messages in {wall_s:.1f} s"


def _recorder_count(node):
    """A function giving the message count of the recorder's latest /diagnostics (spin ``node``)."""
    from diagnostic_msgs.msg import DiagnosticArray

    seen = {"messages": 0}

    def on_diag(msg) -> None:
        for status in msg.status:
            if status.name == "/recorder":
                seen["messages"] = int({kv.key: kv.value for kv in status.values}["messages"])

    node.create_subscription(DiagnosticArray, "/diagnostics", on_diag, 10)
    return lambda: seen["messages"]


def _readable(bag: Path, topic: str) -> list:
    """What a reader gets from the intact part of a bag still being written (or [] for now)."""
    from seqrank_ros.bags.bagfile import BagReader

    try:
        return list(BagReader(bag, allow_truncated=True).messages({topic}))
    except Exception:  # noqa: BLE001 - no file or no complete chunk yet: poll again
        return []


def test_killed_recorder_leaves_a_bag_whose_intact_part_reads(tmp_path: Path, ros_env) -> None:
    import rclpy
    from rclpy.node import Node
    from rclpy.serialization import deserialize_message
    from std_msgs.msg import String

    from seqrank_ros.bags.bagfile import BagReader, TruncatedBagError

    bag = tmp_path / "killed"
    rclpy.init()
    try:
        node = Node("bag_test_crash")
        pub = node.create_publisher(String, "/test_bags/crash", 100)
        recorder = _ros_python(ros_env, "-m", "seqrank_ros.bags.recorder", "--ros-args", "-p", f"output:={bag}",
                               "-p", "topics:=/test_bags/crash", "-p", "scan_period_s:=0.2",
                               "-p", "flush_interval_s:=0.2")
        deadline = time.monotonic() + 60
        while pub.get_subscription_count() == 0 and time.monotonic() < deadline:
            time.sleep(0.05)
        assert pub.get_subscription_count() == 1, "recorder did not subscribe"
        for i in range(100):
            pub.publish(String(data=f"m{i}"))
            time.sleep(0.002)
        # Killed once everything sent is in a flushed chunk (flush every 0.2 s), not after a guess.
        deadline = time.monotonic() + 60
        while len(_readable(bag, "/test_bags/crash")) < 100:
            assert time.monotonic() < deadline and recorder.poll() is None, "the recorder never flushed 100 messages"
            time.sleep(0.1)
        recorder.kill()  # SIGKILL: no chance to write the summary or metadata.yaml
        recorder.communicate(timeout=10)
        node.destroy_node()
    finally:
        rclpy.shutdown()
    assert not (bag / "metadata.yaml").exists()
    with pytest.raises(TruncatedBagError, match="allow.truncated"):
        BagReader(bag)
    reader = BagReader(bag, allow_truncated=True)
    got = [deserialize_message(m.data, String).data for m in reader.messages({"/test_bags/crash"})]
    assert got == [f"m{i}" for i in range(100)]


# ---------------------------------------------------------------------------- offline learning
def _answers_bag(path: Path, method: str, n_answers: int, rng: np.random.Generator, duplicate: bool = True):
    """Run the core PreferenceCollector with an oracle teacher and record every accepted answer as
    the preference node publishes it; returns the collector."""
    from rclpy.serialization import serialize_message
    from seqrank_interfaces.msg import Preference, Query

    from seqrank_core.preferences import CollectorConfig, PreferenceCollector
    from seqrank_core.reward_model import RewardModelConfig
    from seqrank_core.segments import Label, SegmentConfig
    from seqrank_core.teachers import make_teacher
    from seqrank_ros.bags.bag_preferences import ANSWERS_TOPIC
    from seqrank_ros.bags.bag_ros import message_definition
    from seqrank_ros.bags.bagfile import BagTopic, BagWriter
    from seqrank_ros.conversions import segment_to_msg

    obs_dim, horizon = 6, 5
    cfg = CollectorConfig(method=method, answers_per_update=8, train_reward_model=False,
                          segment=SegmentConfig(length=horizon), reward=RewardModelConfig(hidden=16))
    collector = PreferenceCollector(obs_dim, 8, cfg, rng)
    for episode in range(30):
        obs = rng.normal(size=(20, obs_dim)).astype(np.float32)
        actions = rng.integers(0, 8, size=20)
        collector.add_episode(episode, obs, actions, (obs[:, 0] + 0.1 * actions).astype(np.float32))
    teacher = make_teacher("oracle")
    with BagWriter(path) as bag:
        bag.add_topic(BagTopic(ANSWERS_TOPIC, "seqrank_interfaces/msg/Preference"),
                      message_definition("seqrank_interfaces/msg/Preference"))
        for k in range(n_answers):
            query = collector.get_query()
            result = collector.answer_with(teacher, rng)
            assert result.accepted
            msg = Preference(query_id=query.query_id, label=int(collector.answers[-1].label),
                             source="teacher:oracle", left=segment_to_msg(query.left),
                             right=segment_to_msg(query.right), session=query.session,
                             feedback_count=result.feedback_count, pair_count=result.pair_count)
            msg.defender = Query.DEFENDER_NONE if method == "pairwise" else (
                Query.DEFENDER_LEFT if query.defender_side == Label.LEFT else Query.DEFENDER_RIGHT)
            data = serialize_message(msg)
            bag.write(ANSWERS_TOPIC, data, T0 + k * 1_000_000)
            if duplicate and k == 3:  # the same answer again (e.g. a replay recorded as well)
                bag.write(ANSWERS_TOPIC, data, T0 + k * 1_000_000 + 1)
    return collector


@pytest.mark.parametrize("method", ["root", "sequential", "pairwise"])
def test_pairs_rebuilt_from_bag_match_the_online_collector(tmp_path: Path, method: str) -> None:
    from seqrank_ros.bags.bag_preferences import load_answers, rebuild_pairs

    collector = _answers_bag(tmp_path / "answers", method, 20, np.random.default_rng(1))
    prefs = rebuild_pairs(load_answers(tmp_path / "answers"))
    assert prefs.method == method or (method != "pairwise" and prefs.method in ("root", "sequential"))
    assert prefs.duplicates == 1 and len(prefs.answers) == 20
    assert sorted(prefs.pairs) == sorted(collector.labelled_pairs())
    assert len(prefs.pairs) == collector.pair_count


def test_train_reward_from_bag_reports_heldout_accuracy(tmp_path: Path, capsys) -> None:
    import json

    import torch

    from seqrank_cli.main import main

    torch.set_num_threads(1)
    _answers_bag(tmp_path / "answers", "root", 40, np.random.default_rng(2))
    model_path = tmp_path / "model.pt"
    assert main(["train-reward", "--from-bag", str(tmp_path / "answers"), "--epochs", "30",
                 "--hidden", "32", "--json", "-o", str(model_path)]) == 0
    report = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert report["answers"] == 40 and report["duplicate_answers_ignored"] == 1
    assert report["pairs"] > 40 and report["heldout_pairs"] > 0
    assert report["heldout_accuracy"] is not None and report["heldout_accuracy"] > 0.6
    from seqrank_core.reward_model import RewardModel
    assert RewardModel.from_bytes(model_path.read_bytes()).obs_dim == 6
    # These segments carry no next state (as bags of older releases): auto falls back to the
    # state-action model, and asking for the transition model is refused with the reason.
    assert report["inputs"] == "state_action"
    assert main(["train-reward", "--from-bag", str(tmp_path / "answers"), "--epochs", "2", "--hidden", "8",
                 "--inputs", "potential"]) == 1
    assert "next observation" in capsys.readouterr().err


def test_sample_bag_holds_the_suite_topics() -> None:
    from seqrank_ros.bags.bagfile import BagReader

    sample = Path(__file__).resolve().parents[2] / "bags" / "sample"
    if not (sample / "metadata.yaml").exists():
        pytest.skip("bags/sample not recorded in this checkout")
    reader = BagReader(sample)
    counts = {t.name: t.message_count for t in reader.topics}
    for topic in ("/joint_states", "/policy/transition", "/preference/answers", "/reward_model"):
        assert counts.get(topic, 0) > 0, f"{topic} missing from the sample bag: {counts}"
    assert reader.size_bytes < 5 * 2**20
    from rosbags.highlevel import AnyReader
    with AnyReader([sample]) as ar:  # the independent reader decodes the suite's own types
        conns = [c for c in ar.connections if c.topic == "/preference/answers"]
        answers = [ar.deserialize(d, c.msgtype) for c, _, d in ar.messages(connections=conns)]
    assert len(answers) == counts["/preference/answers"]
    assert all(a.label in (1, 2, 3, 4) and a.left.length > 0 for a in answers)


def _call(node, client, request, timeout: float = 30.0, resend_s: float = 0.0):
    """One service call, answered within ``timeout``. ``resend_s`` > 0, for a request that may
    be sent twice (a query): sent again every ``resend_s`` until answered. A first call can be
    lost: a server may take the request before it has matched the client's response reader, and
    then DDS drops the reply ("failed to send response (timeout)"); it did in a load round."""
    import rclpy

    assert client.wait_for_service(timeout_sec=timeout), f"{client.srv_name} not available"
    deadline = time.monotonic() + timeout
    future = client.call_async(request)
    while True:
        left = deadline - time.monotonic()
        rclpy.spin_until_future_complete(node, future, timeout_sec=min(left, resend_s) if resend_s else left)
        if future.done() or time.monotonic() >= deadline:
            break
        future = client.call_async(request)
    assert future.done(), f"{client.srv_name} did not answer"
    return future.result()


def test_replaying_answers_into_a_preference_node_never_counts_them(tmp_path: Path, ros_env) -> None:
    """The node counts /preference/submit calls only; replayed answers and their ids change nothing."""
    import rclpy
    from rclpy.node import Node
    from seqrank_interfaces.srv import GetStatus, SubmitPreference

    from seqrank_ros.bags.bag_preferences import load_answers

    try:
        import seqrank_ros.nodes.preference_node  # noqa: F401
    except ImportError:
        pytest.skip("preference node not in this checkout")
    bag = tmp_path / "answers"
    _answers_bag(bag, "root", 12, np.random.default_rng(3), duplicate=False)
    replayed_ids = [a.query_id for a in load_answers(bag).answers]
    pref = _ros_python(ros_env, "-m", "seqrank_ros.nodes.preference_node", "--ros-args", "-p", "obs_dim:=6",
                       "-p", "segment.length:=5", "-p", f"data_dir:={tmp_path / 'data'}")
    player = _ros_python(ros_env, "-m", "seqrank_cli.main", "bag", "play", str(bag), "--rate", "20",
                         "--delay", "3.0")
    rclpy.init()
    try:
        node = Node("bag_test_double_count")
        status = node.create_client(GetStatus, "/preference/status")
        submit = node.create_client(SubmitPreference, "/preference/submit")
        player.wait(timeout=40)
        s = _call(node, status, GetStatus.Request(), resend_s=5.0)
        refused = _call(node, submit, SubmitPreference.Request(query_id=replayed_ids[0], label=1,
                                                               source="replay"))
        s2 = _call(node, status, GetStatus.Request())
        out = _stop_then_destroy(node, [pref, player], ("preference", "rosbag2_player"))[0]
    finally:
        rclpy.shutdown()
        _stop(pref)  # no-ops once stopped above
        _stop(player)
    assert player.returncode == 0
    assert (s.feedback_count, s.pair_count) == (0, 0), out[-2000:]
    assert not refused.accepted and "query" in refused.message
    assert (s2.feedback_count, s2.pair_count) == (0, 0)


def test_player_services_pause_step_resume_and_clock(tmp_path: Path, ros_env) -> None:
    import rclpy
    from rclpy.node import Node
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import JointState
    from std_srvs.srv import Trigger

    bag = tmp_path / "paused"
    _write_demo_bag(bag, n=20, period_ns=10_000_000)
    player = _ros_python(ros_env, "-m", "seqrank_cli.main", "bag", "play", str(bag), "--start-paused",
                         "--clock", "50", "--topics", "/joint_states", "--delay", "0")
    rclpy.init()
    got: list[float] = []
    clock: list[int] = []
    try:
        node = Node("bag_test_services")
        node.create_subscription(JointState, "/joint_states", lambda m: got.append(m.position[0]), 100)
        node.create_subscription(Clock, "/clock", lambda m: clock.append(m.clock.sec * 10**9 + m.clock.nanosec), 100)
        srv = {n: node.create_client(Trigger, f"/rosbag2_player/{n}")
               for n in ("is_paused", "play_next", "resume", "pause")}
        assert _call(node, srv["is_paused"], Trigger.Request(), resend_s=5.0).message == "true"
        # Stepped messages reach only matched subscribers: wait for discovery, not a fixed time.
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline and (node.count_publishers("/joint_states") < 1
                                               or node.count_publishers("/clock") < 1):
            rclpy.spin_once(node, timeout_sec=0.05)
        end = time.monotonic() + 0.5
        while time.monotonic() < end:
            rclpy.spin_once(node, timeout_sec=0.02)
        for _ in range(3):
            assert _call(node, srv["play_next"], Trigger.Request()).success
        deadline = time.monotonic() + 30
        while len(got) < 3 and time.monotonic() < deadline:
            rclpy.spin_once(node, timeout_sec=0.02)
        # A fourth message would have gone out with the calls above; nothing marks "all sent",
        # so give it a moment to show before taking the stepped ones.
        end = time.monotonic() + 0.5
        while time.monotonic() < end:
            rclpy.spin_once(node, timeout_sec=0.02)
        stepped = list(got)
        assert _call(node, srv["resume"], Trigger.Request()).success
        assert not _call(node, srv["play_next"], Trigger.Request()).success  # only while paused
        deadline = time.monotonic() + 30
        while len(got) < 20 and time.monotonic() < deadline:
            rclpy.spin_once(node, timeout_sec=0.02)
        _stop_then_destroy(node, [player])
    finally:
        rclpy.shutdown()
        _stop(player)
    assert stepped == pytest.approx([0.0, 0.001, 0.002])
    assert got == pytest.approx([0.001 * i for i in range(20)])
    assert clock and all(T0 <= c <= T0 + 20 * 10_000_000 for c in clock), "/clock follows bag time"
    assert clock == sorted(clock)


#: A reliable reader of the demo bag's topics in its own process: resumes the paused player once
#: every topic has matched, says "first" at its first message (then the test stops it: SIGSTOP).
_STALLING_READER = """
import sys, rclpy
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool, String
from std_srvs.srv import Trigger
from seqrank_ros.node_utils import LATCHED
rclpy.init()
node = Node('bag_test_stalling_reader')
got = []
def on_msg(_m):
    if not got:
        print('first', flush=True)
    got.append(1)
subs = [node.create_subscription(JointState, '/joint_states', on_msg, 1000),
        node.create_subscription(String, '/chatter', on_msg, 1000),
        node.create_subscription(Bool, '/latched', on_msg, LATCHED)]
while not all(s.get_publisher_count() for s in subs):
    rclpy.spin_once(node, timeout_sec=0.05)
client = node.create_client(Trigger, '/rosbag2_player/resume')
client.wait_for_service()
future = client.call_async(Trigger.Request())
rclpy.spin_until_future_complete(node, future)
rclpy.spin(node)
"""


def test_player_stops_cleanly_on_sigint_while_a_stalled_reader_holds_its_acks(tmp_path: Path, ros_env) -> None:
    """Ctrl-C while the player waits, after its last message, for a reader that stopped
    acknowledging: the playback thread ends before the node is destroyed, so the player exits 0
    with nothing failing in that thread. (It used to wait 2 s per topic holding the GIL, give up
    joining that thread after 2 s, and destroy the node under it: 'playback failed: ...'.)"""
    import os
    import signal
    import threading

    bag = tmp_path / "stalled"
    _write_demo_bag(bag, n=100, period_ns=10_000_000)
    reader = _ros_python(ros_env, "-c", _STALLING_READER)
    player = _ros_python(ros_env, "-m", "seqrank_cli.main", "bag", "play", str(bag), "--start-paused", "--delay", "0")
    lines: list[str] = []
    finished = threading.Event()

    def collect() -> None:
        for line in player.stdout:
            lines.append(line)
            if "playback finished" in line:
                finished.set()

    collector = threading.Thread(target=collect, daemon=True)
    collector.start()
    try:
        assert reader.stdout.readline().strip() == "first", "the reader got no message"
        os.kill(reader.pid, signal.SIGSTOP)  # matched, and from now on acknowledging nothing
        assert finished.wait(60), "the player never finished:\n" + "".join(lines)
        player.send_signal(signal.SIGINT)
        player.wait(timeout=60)
        collector.join(timeout=10)
    finally:
        os.kill(reader.pid, signal.SIGCONT)
        _stop(reader)
        _stop(player)
    out = "".join(lines)
    assert player.returncode == 0, out[-3000:]
    for bad in ("playback failed", "Traceback", "did not stop"):
        assert bad not in out, out[-3000:]
