"""player node: ``ros2 bag play`` without rosbag2.

Republishes the recorded CDR bytes with the recorded timing (log time = receive time), scaled
by ``rate``; optionally loops, filters topics, starts at an offset, and publishes ``/clock`` from
bag time. Each topic is offered with the QoS its publishers offered when recorded, so latched
topics stay latched. Control services carry rosbag2's player names but std_srvs types
(rosbag2_interfaces is not available as a wheel):

| service | type | rosbag2 |
|---|---|---|
| ``/rosbag2_player/pause`` | std_srvs/Trigger | rosbag2_interfaces/Pause |
| ``/rosbag2_player/resume`` | std_srvs/Trigger | rosbag2_interfaces/Resume |
| ``/rosbag2_player/toggle_paused`` | std_srvs/Trigger | rosbag2_interfaces/TogglePaused |
| ``/rosbag2_player/is_paused`` | std_srvs/Trigger (message "true"/"false") | IsPaused |
| ``/rosbag2_player/play_next`` | std_srvs/Trigger (only while paused) | PlayNext |
"""

from __future__ import annotations

import math
import re
import sys
import threading
import time
from dataclasses import dataclass

from builtin_interfaces.msg import Time
from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.qos import QoSProfile
from rosgraph_msgs.msg import Clock
from std_srvs.srv import Trigger

from seqrank_ros.bags.bag_ros import message_class, qos_from_offers
from seqrank_ros.bags.bagfile import BagMessage, BagReader
from seqrank_ros.node_utils import run_node
from seqrank_ros.params import declare_config

SERVICE_PREFIX = "/rosbag2_player"
#: Seconds the player waits, after the last message, for reliable readers to acknowledge it all.
ACK_TIMEOUT = 2.0
#: Longest single wait for acknowledgements (s): rclpy holds the GIL while it waits.
ACK_SLICE = 0.02
#: Seconds close() waits for the playback thread.
JOIN_TIMEOUT = 10.0


@dataclass(frozen=True)
class PlayerConfig:
    """Parameters of the player node."""

    bag: str = ""
    """Bag directory or .mcap file to play (required)."""
    rate: float = 1.0
    """Playback speed factor (2.0 = twice as fast)."""
    loop: bool = False
    """Start again from the beginning at the end."""
    topics: str = ""
    """Comma-separated topics to play; empty: all."""
    exclude: str = ""
    """Regular expression of topics not to play (full match)."""
    start_offset: float = 0.0
    """Seconds into the bag to start from."""
    clock: float = 0.0
    """Publish /clock from bag time at this rate in Hz (0 = no /clock)."""
    start_paused: bool = False
    """Wait for /rosbag2_player/resume before the first message."""
    delay: float = 0.0
    """Wall seconds to wait before playing (lets subscribers discover the publishers)."""
    allow_truncated: bool = False
    """Play the intact part of a bag whose recorder was killed."""
    exit_when_done: bool = True
    """Shut the node down after the last message (unless looping)."""

    def __post_init__(self) -> None:
        if not (math.isfinite(self.rate) and self.rate > 0):
            raise ValueError(f"rate must be > 0, got {self.rate}")
        if not (math.isfinite(self.start_offset) and self.start_offset >= 0):
            raise ValueError(f"start_offset must be >= 0, got {self.start_offset}")
        if not (math.isfinite(self.clock) and 0 <= self.clock <= 10_000):
            raise ValueError(f"clock must be in [0, 10000] Hz, got {self.clock}")
        if not (math.isfinite(self.delay) and self.delay >= 0):
            raise ValueError(f"delay must be >= 0, got {self.delay}")
        try:
            re.compile(self.exclude)
        except re.error as exc:
            raise ValueError(f"exclude {self.exclude!r} is not a valid regex: {exc}") from None


class PlayerNode(Node):
    def __init__(self) -> None:
        super().__init__("rosbag2_player")
        self.config = declare_config(self, PlayerConfig)
        if not self.config.bag:
            raise ValueError("parameter 'bag' is required (a bag directory or .mcap file)")
        self.reader = BagReader(self.config.bag, allow_truncated=self.config.allow_truncated)
        wanted = {t.strip() for t in self.config.topics.split(",") if t.strip()}
        self._pubs = {}
        for topic in self.reader.topics:
            if wanted and topic.name not in wanted:
                continue
            if self.config.exclude and re.fullmatch(self.config.exclude, topic.name):
                continue
            qos: QoSProfile = qos_from_offers(topic.offered_qos_profiles, depth=1000)
            self._pubs[topic.name] = self.create_publisher(message_class(topic.type), topic.name, qos)
        self._clock_pub = self.create_publisher(Clock, "/clock", 10) if self.config.clock > 0 else None
        self._cond = threading.Condition()
        self._paused = self.config.start_paused
        self._steps = 0  # play_next requests waiting to be served
        self._stop = False
        self._wall0, self._bag0 = time.monotonic(), 0
        self._last_clock = 0
        self.published = 0
        for name, handler in (("pause", self._on_pause), ("resume", self._on_resume),
                              ("toggle_paused", self._on_toggle), ("is_paused", self._on_is_paused),
                              ("play_next", self._on_play_next)):
            self.create_service(Trigger, f"{SERVICE_PREFIX}/{name}", handler)
        # Playback ends the node through the executor that spins it: this guard condition's
        # callback stops the spin, and run_node's main thread then closes, destroys and shuts
        # down, in that order, alone. (The playback thread used to shut the context down itself
        # while the main thread spun, and close() gave up joining it after 2 s, destroying the
        # node under a thread still publishing or waiting for acks.)
        self._done = self.create_guard_condition(self._on_done)
        self._thread = threading.Thread(target=self._play, name="playback", daemon=True)
        self._thread.start()
        self.get_logger().info(f"playing {self.reader.path}: {len(self._pubs)} topics, "
                               f"{self.reader.message_count} messages, rate {self.config.rate}")

    # ------------------------------------------------------------------ playback
    def _play(self) -> None:
        try:
            with self._cond:  # a stop (Ctrl-C) ends the delay at once
                self._cond.wait_for(lambda: self._stop, timeout=self.config.delay)
            start = self.reader.start_time + int(self.config.start_offset * 1e9)
            while not self._stop:
                self._play_once(start)
                if not self.config.loop:
                    break
            if not self._stop:
                self.get_logger().info(f"playback finished: {self.published} messages published")
                self._wait_for_acks(ACK_TIMEOUT)
        except Exception as exc:  # noqa: BLE001 - report, do not die silently in a thread
            # A Ctrl-C can shut the context down (rclpy's signal handler) before close() sets
            # _stop: a wait or publish then fails on the invalid context. That is a stop, not a
            # failure of the playback.
            if not self._stop and self.context.ok():
                self.get_logger().error(f"playback failed: {exc}")
        if self.config.exit_when_done and not self._stop:
            self._done.trigger()

    def _wait_for_acks(self, timeout: float) -> None:
        """Let reliable readers catch up before the node goes away: at most ``timeout`` s for all
        topics together, in short slices. rclpy's ``wait_for_all_acked`` holds the GIL for as long
        as it waits (measured: a 3 s wait froze every other thread for 3 s), so one long wait per
        topic kept the process from handling Ctrl-C for up to 2 s per topic whose reader had
        stalled or died without a goodbye; a stop request ends the wait at once."""
        deadline = time.monotonic() + timeout
        pending = list(self._pubs.values())
        while pending and not self._stop:
            pending = [p for p in pending if not p.wait_for_all_acked(Duration(seconds=ACK_SLICE))]
            if time.monotonic() >= deadline:
                if pending:
                    self.get_logger().warning(
                        f"{len(pending)} topic(s) not acknowledged by every reader within {timeout} s: "
                        "a reader may have stalled or died", throttle_duration_sec=1.0)
                return

    def _on_done(self) -> None:
        """Playback is over (guard condition, in the executor): stop spinning; run_node closes."""
        self.get_logger().info("playback done: shutting down")
        executor = self.executor
        if executor is not None:
            executor.shutdown(timeout_sec=0)

    def _play_once(self, start: int) -> None:
        topics = set(self._pubs)
        # Bag time `start` maps to wall time `wall0`; pausing shifts wall0 by the paused time.
        # The anchor is taken once the first message is in hand, so opening the file does not
        # make the first message late and the rest early.
        first, self._last_clock = True, 0
        for msg in self.reader.messages(topics, start_time=start):
            if first:
                self._wall0, self._bag0, first = time.monotonic(), start, False
            if not self._wait_until(msg):
                return
            self._pubs[msg.topic].publish(msg.data)
            self.published += 1

    def _bag_now(self) -> int:
        return self._bag0 + int((time.monotonic() - self._wall0) * self.config.rate * 1e9)

    def _wait_until(self, msg: BagMessage) -> bool:
        """Sleep until the message is due (publishing /clock meanwhile); False when stopping."""
        clock_period = 1.0 / self.config.clock if self._clock_pub else math.inf
        with self._cond:
            while True:
                if self._stop:
                    return False
                if self._paused:
                    if self._steps:
                        self._steps -= 1
                        self._bag0, self._wall0 = msg.log_time, time.monotonic()
                        self._publish_clock(msg.log_time)
                        return True
                    paused_at = time.monotonic()
                    self._cond.wait(timeout=min(clock_period, 0.1))
                    self._wall0 += time.monotonic() - paused_at  # bag time stands still
                    if self._clock_pub:  # the clock never passes a message not yet published
                        self._publish_clock(min(self._bag_now(), msg.log_time))
                    continue
                due = self._wall0 + (msg.log_time - self._bag0) / (self.config.rate * 1e9)
                wait = due - time.monotonic()
                if wait <= 0:
                    self._publish_clock(msg.log_time)
                    return True
                self._cond.wait(timeout=min(wait, clock_period))
                if self._clock_pub and not self._paused:
                    self._publish_clock(min(self._bag_now(), msg.log_time))

    def _publish_clock(self, bag_ns: int) -> None:
        if self._clock_pub is None:
            return
        bag_ns = max(bag_ns, self._last_clock)  # monotonic within a pass (a loop jumps back)
        self._last_clock = bag_ns
        self._clock_pub.publish(Clock(clock=Time(sec=bag_ns // 1_000_000_000, nanosec=bag_ns % 1_000_000_000)))

    # ------------------------------------------------------------------ services
    def _on_pause(self, _req, res: Trigger.Response) -> Trigger.Response:
        with self._cond:
            self._paused = True
            self._cond.notify_all()
        res.success, res.message = True, "paused"
        return res

    def _on_resume(self, _req, res: Trigger.Response) -> Trigger.Response:
        with self._cond:
            self._paused = False
            self._cond.notify_all()
        res.success, res.message = True, "resumed"
        return res

    def _on_toggle(self, _req, res: Trigger.Response) -> Trigger.Response:
        with self._cond:
            self._paused = not self._paused
            self._cond.notify_all()
            res.success, res.message = True, "paused" if self._paused else "resumed"
        return res

    def _on_is_paused(self, _req, res: Trigger.Response) -> Trigger.Response:
        res.success, res.message = True, "true" if self._paused else "false"
        return res

    def _on_play_next(self, _req, res: Trigger.Response) -> Trigger.Response:
        with self._cond:
            if not self._paused:
                res.success, res.message = False, "play_next works only while paused"
                return res
            self._steps += 1
            self._cond.notify_all()
        res.success, res.message = True, "publishing the next message"
        return res

    def close(self) -> None:
        """Stop playback and wait for the playback thread, before run_node destroys the node.

        Every wait in that thread ends on ``_stop`` or within ACK_SLICE (a publish blocks at
        most Fast DDS's max_blocking_time), so the join is short; its timeout only guards against
        a middleware that never returns, which is then logged rather than hung on."""
        with self._cond:
            self._stop = True
            self._cond.notify_all()
        self._thread.join(timeout=JOIN_TIMEOUT)
        if self._thread.is_alive():
            print(f"[rosbag2_player] the playback thread did not stop within {JOIN_TIMEOUT} s", file=sys.stderr)


def main(args: list[str] | None = None) -> int:
    # One thread spins: the services answer at once, and the guard condition that ends
    # playback then stops the spin from that same thread (no executor worker racing it).
    return run_node(PlayerNode, args=args, executor="single")  # its end stops the executor from a callback


if __name__ == "__main__":
    raise SystemExit(main())
