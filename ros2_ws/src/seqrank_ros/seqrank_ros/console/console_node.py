"""console node: the operator's preference console (web page, or a terminal UI with --cli).

A client of the preference node's public interface only: it listens to the latched
/preference/pending_query (and polls /preference/get_query as a fallback), answers through
/preference/submit and reads /preference/status, exactly like the scripted teacher. As soon as
a query is announced both segments are queued for rendering, so the page can show it at once.

Run alone as ``seqrank console`` or in the suite as ``seqrank up --nodes ...,console``; its ROS
parameters are the fields of :class:`~seqrank_ros.console.console_model.ConsoleConfig`.
"""

from __future__ import annotations

import math
import secrets
import threading
import time
from collections import deque

from diagnostic_msgs.msg import DiagnosticStatus
from rclpy.node import Node

from seqrank_interfaces.msg import Query
from seqrank_interfaces.srv import GetQuery, GetStatus, SubmitPreference
from seqrank_ros.console.console_clips import ClipStore
from seqrank_ros.console.console_model import AnswerResult, ConsoleConfig, ConsoleQuery, ConsoleUnavailable, QueryBoard
from seqrank_ros import names
from seqrank_ros.node_utils import LATCHED, Diagnostics, create_wall_timer, run_node
from seqrank_ros.params import declare_config
from seqrank_ros.validation import check_shown_query

#: GetStatus fields copied to the page (NaN accuracies become null).
STATUS_FIELDS = ("method", "feedback_count", "pair_count", "efficiency", "segment_count",
                 "reward_model_version", "conflict_count", "skip_count", "equal_count", "session",
                 "answers_per_session", "session_feedback", "query_pending", "pending_query_id",
                 "reward_train_accuracy", "reward_heldout_accuracy", "root_segment_id", "tree_size",
                 "message")


def _jsonable(value):
    if isinstance(value, float):
        return round(value, 4) if math.isfinite(value) else None
    return value


#: Seconds since a page's last /api/query for the console to count it as open (ConsoleNode.page_open).
PAGE_OPEN_S = 60.0
#: How often an answer given before discovery matched the submit service looks again.
DISCOVERY_POLL_S = 0.02


class ConsoleNode(Node):
    """Holds the pending query and the status for the web server or the terminal UI."""

    def __init__(self, config: ConsoleConfig | None = None, web: bool = True, name: str = "console") -> None:
        super().__init__(name)
        self.config = config if config is not None else declare_config(self, ConsoleConfig)
        self.token = self.config.token or secrets.token_urlsafe(24)
        self.board = QueryBoard()
        self.clips = ClipStore(self.config)
        self._status: dict = {}
        self._status_lock = threading.Lock()
        #: (wall time, feedback_count, pair_count) once per poll: the page's efficiency sparkline.
        self.history: deque[tuple[float, int, int]] = deque(maxlen=300)
        self._get = self.create_client(GetQuery, names.GET_QUERY)
        self._submit = self.create_client(SubmitPreference, names.SUBMIT)
        self._status_client = self.create_client(GetStatus, names.STATUS)
        self.create_subscription(Query, names.PENDING_QUERY, self._on_pending, LATCHED)
        self._polls_in_flight: set[str] = set()
        self._counts = {"queries_shown": 0, "queries_dropped": 0}
        # Wall clock: on the node clock, under a sim far faster than real time, the poll fired
        # on every /clock message (two service calls each, up to 100 times a wall second).
        create_wall_timer(self, self.config.poll_period, self._poll)
        Diagnostics(self, lambda: (DiagnosticStatus.OK, "console", dict(self._counts)))
        self.server = None
        #: time.monotonic() of the last /api/query request of a page (None: no page yet).
        self.page_seen_at: float | None = None
        if web:
            from seqrank_ros.console.console_web import ConsoleServer

            self.server = ConsoleServer(self, self.token)
            self.server.serve_in_thread()
            local, remote = self.server.urls()
            # Printed as well as logged: the operator copies the URL from the terminal or the log.
            print(f"[console] open {local}  (token {self.token})", flush=True)
            if not self.config.loopback_only:
                warning = (f"bound to {self.config.host}: reachable from the network over plain HTTP; "
                           "anyone who sees the token can answer. Prefer an SSH tunnel (docs/console.md)")
                print(f"[console] WARNING: {warning}", flush=True)
                print(f"[console] from another machine open {remote}", flush=True)
                self.get_logger().warning(warning)
            self.get_logger().info(f"console at {local}; "
                                   f"{'plot mode' if self.config.plot else 'rendered clips'}")

    def page_open(self, within_s: float = PAGE_OPEN_S) -> bool:
        """A console page asked for a query in the last ``within_s`` seconds (a page long-polls
        /api/query all the time it is open); the terminal UI (no web server) always counts."""
        if self.server is None:
            return True
        seen = self.page_seen_at
        return seen is not None and time.monotonic() - seen < within_s

    # -- from the preference node ----------------------------------------------------------------
    def _on_pending(self, msg: Query) -> None:
        self._show(msg, "waiting for segments" if not msg.available else "")

    def _show(self, msg, message: str) -> None:
        try:
            check_shown_query(msg)
            query = ConsoleQuery.from_msg(msg)
        except ValueError as exc:
            self._counts["queries_dropped"] += 1
            self.get_logger().error(f"query not shown: {exc}", throttle_duration_sec=5.0)
            return
        self._counts["queries_shown"] += query is not None
        if query is not None and self.page_open():
            # Pre-render both sides while the operator still looks at the last one. With no page
            # open (a scripted teacher answers, nobody watches) nothing is rendered ahead: that
            # cost a third of a core under `seqrank demo`; a page that opens renders on request.
            self.clips.prefetch(query.left)
            self.clips.prefetch(query.right)
        self.board.update(query, message)

    def _poll(self) -> None:
        if "status" not in self._polls_in_flight and self._status_client.service_is_ready():
            self._polls_in_flight.add("status")
            self._status_client.call_async(GetStatus.Request()).add_done_callback(self._on_status)
        current, _ = self.board.current()
        if current is None and "query" not in self._polls_in_flight and self._get.service_is_ready():
            self._polls_in_flight.add("query")
            self._get.call_async(GetQuery.Request()).add_done_callback(self._on_query)
        if current is None and not self._status_client.service_is_ready():
            self.board.update(None, "waiting for the preference node (/preference/status)")

    def _on_query(self, future) -> None:
        self._polls_in_flight.discard("query")
        try:
            res: GetQuery.Response = future.result()
        except Exception as exc:
            self.get_logger().warning(f"get_query failed: {exc}", throttle_duration_sec=10.0)
            return
        self._show(res, res.message)

    def _on_status(self, future) -> None:
        self._polls_in_flight.discard("status")
        try:
            res: GetStatus.Response = future.result()
        except Exception as exc:
            self.get_logger().warning(f"status failed: {exc}", throttle_duration_sec=10.0)
            return
        status = {name: _jsonable(getattr(res, name)) for name in STATUS_FIELDS}
        status["received"] = time.time()
        with self._status_lock:
            self._status = status
            if not self.history or self.history[-1][1:] != (res.feedback_count, res.pair_count):
                self.history.append((time.time(), int(res.feedback_count), int(res.pair_count)))

    # -- to the preference node (called from HTTP / terminal threads) ------------------------------
    def submit(self, query_id: int, label: int, source: str) -> AnswerResult:
        """SubmitPreference, waiting for the reply; ConsoleUnavailable if none comes in time."""
        # A fresh console can show a query (latched topic) before DDS discovery has matched the
        # submit service; an answer given in that moment waits for the match, not fails.
        deadline = time.monotonic() + self.config.service_timeout
        while not self._submit.service_is_ready():
            if time.monotonic() >= deadline or not self.context.ok():
                raise ConsoleUnavailable("the preference node is not running (/preference/submit)")
            time.sleep(DISCOVERY_POLL_S)
        done = threading.Event()
        future = self._submit.call_async(SubmitPreference.Request(query_id=query_id, label=label,
                                                                  source=source))
        future.add_done_callback(lambda _f: done.set())
        if not done.wait(max(deadline - time.monotonic(), 0.5)):
            future.cancel()
            raise ConsoleUnavailable(f"no answer from /preference/submit in {self.config.service_timeout} s")
        res: SubmitPreference.Response = future.result()
        if res.accepted:
            self.board.retire(query_id)
            with self._status_lock:
                self._status.update(feedback_count=int(res.feedback_count), pair_count=int(res.pair_count))
        return AnswerResult(bool(res.accepted), str(res.message), int(res.feedback_count), int(res.pair_count))

    def status(self) -> dict:
        """The last GetStatus (JSON-ready), with the answer history for the sparkline."""
        with self._status_lock:
            status = dict(self._status)
            status["history"] = [[round(t, 2), f, p] for t, f, p in self.history]
        return status

    def close(self) -> None:
        """Stop the web server and the render worker (run_node calls this before destroy)."""
        self.board.close()
        if self.server is not None:
            self.server.close()
            self.server = None
        self.clips.close()


def main(args: list[str] | None = None) -> int:
    return run_node(ConsoleNode, threads=4, args=args)


if __name__ == "__main__":
    raise SystemExit(main())
