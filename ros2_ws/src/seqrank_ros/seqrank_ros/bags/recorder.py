"""recorder node: ``ros2 bag record -s mcap`` without rosbag2.

Subscribes to every topic (or a list, or a regex) with generic raw subscriptions, so messages
are written as the CDR bytes that arrived, never decoded. QoS follows each topic's publishers
(transient local for latched topics, best effort when a publisher is), and their offers are
stored as ``offered_qos_profiles`` so that the player can offer the same. New topics are picked
up by a periodic re-scan. File handling lives in :mod:`seqrank_ros.bags.bagfile`.
"""

from __future__ import annotations

import math
import re
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

from diagnostic_msgs.msg import DiagnosticStatus
from rclpy.node import Node

from seqrank_ros.bags.bag_ros import message_class, message_definition, qos_from_offers, qos_to_dict
from seqrank_ros.bags.bagfile import BagTopic, BagWriter, BagWriterConfig
from seqrank_ros.node_utils import Diagnostics, create_wall_timer, run_node
from seqrank_ros.params import declare_config


def default_bag_dir(root: str | Path = "bags") -> Path:
    """``bags/rosbag2_YYYY_MM_DD-HH_MM_SS`` (rosbag2's default name)."""
    return Path(root) / time.strftime("rosbag2_%Y_%m_%d-%H_%M_%S")


@dataclass(frozen=True)
class RecorderConfig:
    """Parameters of the recorder node."""

    output: str = ""
    """Bag directory to create; empty: ``bags/rosbag2_<date>-<time>``."""
    resume: bool = False
    """Continue a bag directory that already holds this bag's files (a killed recorder's) in a
    new file, as after a split, instead of refusing it. ``seqrank up`` sets it (defaults.yaml),
    so a recorder the launcher respawns records on in the run's bag."""
    topics: str = ""
    """Comma-separated topic names to record; empty: all topics (subject to regex/exclude)."""
    regex: str = ""
    """Record only topics matching this regular expression (full match); empty: no filter."""
    exclude: str = ""
    """Never record topics matching this regular expression (full match)."""
    compression: str = "zstd"
    """Chunk compression: zstd, lz4 or none."""
    chunk_size: int = 1024 * 1024
    """Uncompressed bytes per MCAP chunk (a crash loses at most one chunk)."""
    flush_interval_s: float = 1.0
    """Close the chunk in progress at least this often (wall seconds, also under use_sim_time),
    so a crash loses at most ~this long."""
    max_bag_size_mb: float = 0.0
    """Split into a new file after this many MB (0 = never)."""
    max_bag_duration_s: float = 0.0
    """Split into a new file after this many seconds (0 = never)."""
    scan_period_s: float = 1.0
    """How often to look for new topics (wall seconds, also under use_sim_time)."""
    queue_depth: int = 10000
    """Subscription history depth: how many messages of one topic DDS holds while the recorder
    is busy (10 s of a 1 kHz topic)."""

    def __post_init__(self) -> None:
        for name in ("regex", "exclude"):
            try:
                re.compile(getattr(self, name))
            except re.error as exc:
                raise ValueError(f"{name} {getattr(self, name)!r} is not a valid regex: {exc}") from None
        if not (math.isfinite(self.scan_period_s) and self.scan_period_s > 0):
            raise ValueError(f"scan_period_s must be > 0, got {self.scan_period_s}")
        if self.queue_depth < 1:
            raise ValueError(f"queue_depth must be >= 1, got {self.queue_depth}")
        if not (math.isfinite(self.max_bag_size_mb) and self.max_bag_size_mb >= 0):
            raise ValueError(f"max_bag_size_mb must be >= 0, got {self.max_bag_size_mb}")
        self.writer_config()  # validates compression, chunk size and intervals

    def writer_config(self) -> BagWriterConfig:
        return BagWriterConfig(compression=self.compression, chunk_size=self.chunk_size,
                               flush_interval_s=self.flush_interval_s,
                               max_file_size=int(self.max_bag_size_mb * 1e6),
                               max_file_duration_s=self.max_bag_duration_s)

    def wants(self, topic: str) -> bool:
        """Whether a topic is to be recorded."""
        names = [t.strip() for t in self.topics.split(",") if t.strip()]
        if names and topic not in names:
            return False
        if self.regex and not re.fullmatch(self.regex, topic):
            return False
        return not (self.exclude and re.fullmatch(self.exclude, topic))


#: Seconds the recorder may spend, once told to stop, writing the messages it already received
#: (its queue of up to ``queue_depth`` acknowledged samples per topic: 9,000 took over 5 s on a
#: loaded 2-core machine). The launcher waits this long for it (registry.STOP_GRACE_S).
DRAIN_S = 30.0


class RecorderNode(Node):
    def __init__(self) -> None:
        super().__init__("recorder")
        self.config = declare_config(self, RecorderConfig)
        out = Path(self.config.output) if self.config.output else default_bag_dir()
        self.bag = BagWriter(out, self.config.writer_config(), resume=self.config.resume)
        if self.bag.earlier_files:
            self.get_logger().info(f"continuing the bag {out}: {self.bag.earlier_files} earlier file(s), "
                                   f"{self.bag.message_count} messages; now writing {self.bag.files[-1].name}")
        self._lock = threading.Lock()
        self._closed = False
        self._subs: dict[str, object] = {}
        self._skipped: set[str] = set()
        self.received: dict[str, int] = {}
        self._scan()
        # Both periods are wall time, also under use_sim_time (which `seqrank up` sets for every
        # node): on the sim clock, a sim running 50x faster than real time made these timers
        # fire 50 times a wall second, and each flush closes an MCAP chunk whose ChunkIndex
        # (some 700 bytes) the writer keeps until the file is closed, for its summary: 52,000
        # chunks and +36 MiB in a 20-minute soak; and while no /clock came (a sim not started
        # or paused) they never fired, so no new topic was picked up. (Messages are still
        # stamped with the node clock, i.e. sim time under use_sim_time, as
        # `ros2 bag record --use-sim-time`.)
        create_wall_timer(self, self.config.scan_period_s, self._scan)
        if self.config.flush_interval_s > 0:  # also when no message arrives to trigger it
            create_wall_timer(self, self.config.flush_interval_s, self._flush)
        Diagnostics(self, self._diagnostics)
        self.get_logger().info(f"recording to {out}")

    def _scan(self) -> None:
        for topic, types in self.get_topic_names_and_types():
            if topic in self._subs or topic in self._skipped or not self.config.wants(topic):
                continue
            if len(types) != 1:
                self._skip(topic, f"has several types {types}")
                continue
            try:
                cls = message_class(types[0])
                definition = message_definition(types[0])
            except (ImportError, ValueError, FileNotFoundError) as exc:
                self._skip(topic, str(exc))
                continue
            infos = self.get_publishers_info_by_topic(topic)
            if not infos:
                continue  # only subscribers so far: nothing to record, look again later
            offers = tuple(qos_to_dict(i.qos_profile) for i in infos)
            type_hash = str(getattr(infos[0], "topic_type_hash", "") or "")
            with self._lock:
                self.bag.add_topic(BagTopic(topic, types[0], offers, type_hash), definition)
            self.received[topic] = 0
            qos = qos_from_offers(offers, depth=self.config.queue_depth, latched_depth=self.config.queue_depth)
            self._subs[topic] = self.create_subscription(
                cls, topic, lambda data, info, t=topic: self._on_message(t, data, info), qos, raw=True)
            self.get_logger().info(f"recording {topic} ({types[0]})")

    def _skip(self, topic: str, reason: str) -> None:
        self._skipped.add(topic)
        self.get_logger().warning(f"not recording {topic}: {reason}")

    def _on_message(self, topic: str, data: bytes, info: dict) -> None:
        now = self.get_clock().now().nanoseconds
        sent = int(info.get("source_timestamp", 0) or 0) if isinstance(info, dict) else 0
        with self._lock:
            if self._closed:
                return  # a callback still running while the node shuts down
            self.bag.write(topic, data, now, sent or now)
        self.received[topic] += 1

    def progress(self) -> int:
        """Messages written so far (run_node drains until this stops moving)."""
        return self.bag.message_count

    def _flush(self) -> None:
        with self._lock:
            if not self._closed:
                self.bag.flush()

    def _diagnostics(self):
        return (DiagnosticStatus.OK, "recording", {
            "bag": str(self.bag.directory), "topics": len(self._subs),
            "messages": self.bag.message_count, "files": len(self.bag.files)})

    def close(self) -> None:
        """Finish the bag (summary, statistics, metadata.yaml)."""
        with self._lock:
            self._closed = True
            self.bag.close()
        text = f"bag {self.bag.directory}: {self.bag.message_count} messages"
        if self.context.ok():
            self.get_logger().info(text)
        else:  # after Ctrl-C the logger's /rosout publisher is gone
            print(f"[recorder] {text}", file=sys.stderr)


def main(args: list[str] | None = None) -> int:
    # rclpy's single-threaded executor: less overhead per message than the multi-threaded one,
    # which a 1 kHz topic needs. Not the EventsExecutor of the other nodes: with it the recorder
    # lost the latched message of a topic it subscribed to after start (tests/ros/test_bags.py),
    # and an earlier try failed with SystemError on its raw subscriptions.
    # On Ctrl-C it first writes what DDS has already acknowledged for it (run_node's drain).
    return run_node(RecorderNode, args=args, drain_s=DRAIN_S, executor="single")


if __name__ == "__main__":
    raise SystemExit(main())
