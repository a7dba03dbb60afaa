"""teacher node: a B-Pref scripted teacher answering through the preference services.

It is a client of /preference/get_query and /preference/submit exactly like the operator
console, and answers from ``Segment.true_rewards`` with ``seqrank_core.teachers``. The skip
and equal thresholds follow B-Pref's margin, the mean return of recent episodes (from
/policy/episode) scaled to a segment, applied once.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, fields

import numpy as np
from diagnostic_msgs.msg import DiagnosticStatus
from rclpy.node import Node

from seqrank_core.teachers import TEACHERS, RecentReturns, TeacherConfig, make_teacher
from seqrank_interfaces.msg import EpisodeSummary
from seqrank_interfaces.srv import GetQuery, SubmitPreference
from seqrank_ros.conversions import segment_from_msg
from seqrank_ros import names
from seqrank_ros.node_utils import Diagnostics, create_wall_timer, run_node
from seqrank_ros.params import declare_config
from seqrank_ros.validation import check_episode_summary


@dataclass(frozen=True)
class TeacherNodeConfig:
    """Parameters of the teacher node (the teacher_* parameters default to the preset)."""

    teacher: str = "oracle"
    """B-Pref teacher preset: oracle, stochastic, mistake, skip, equal or myopic."""
    period: float = 0.05
    """Wall seconds between attempts to fetch a query while none is pending (after each accepted
    answer the next query is fetched at once). Wall, not node, clock: under a sim far faster
    than real time a node-clock timer fired on every /clock message, up to 100 GetQuery calls a
    wall second that kept the preference node busy."""
    seed: int = 0
    """Seed of the teacher's randomness."""
    max_episode_steps: int = 50
    """Episode length used to scale the margin to a segment (B-Pref's max_episode_steps)."""
    margin_episodes: int = 10
    """Recent episodes averaged for the margin."""
    request_timeout: float = 10.0
    """Wall seconds to wait for a /preference/get_query or /preference/submit response before
    giving the request up and asking anew: a preference node that died with the request is
    respawned without it, and no response ever comes."""

    def __post_init__(self) -> None:
        if self.teacher not in TEACHERS:
            raise ValueError(f"teacher must be one of {sorted(TEACHERS)}, got {self.teacher!r}")
        for name in ("period", "request_timeout"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be > 0, got {value}")
        if self.max_episode_steps < 1 or self.margin_episodes < 1:
            raise ValueError("max_episode_steps and margin_episodes must be >= 1")


class TeacherNode(Node):
    def __init__(self) -> None:
        super().__init__("teacher")
        self.config = declare_config(self, TeacherNodeConfig)
        preset = TEACHERS[self.config.teacher]
        params = {}
        for f in fields(TeacherConfig):  # defaults from the chosen preset
            self.declare_parameter(f.name, float(getattr(preset, f.name)))
            params[f.name] = float(self.get_parameter(f.name).value)
        self.teacher = make_teacher(self.config.teacher, **params)
        self.rng = np.random.default_rng(self.config.seed)
        self._returns = RecentReturns(self.config.margin_episodes)
        self._counts = {"answered": 0, "refused": 0, "skipped_no_rewards": 0, "bad_queries": 0,
                        "dropped_summaries": 0, "timed_out": 0}
        self._get = self.create_client(GetQuery, names.GET_QUERY)
        self._submit = self.create_client(SubmitPreference, names.SUBMIT)
        self.create_subscription(EpisodeSummary, names.EPISODE, self._on_episode, 10)
        self._in_flight = False
        #: (client, future, wall time sent) of the request in flight, to give it up on a timeout
        self._request: tuple | None = None
        create_wall_timer(self, self.config.period, self._tick)
        Diagnostics(self, self._diagnostics)
        self.get_logger().info(f"teacher {self.config.teacher} ready: {self.teacher.config}")

    def _on_episode(self, msg: EpisodeSummary) -> None:
        if msg.evaluation or not msg.has_true_return:  # not part of B-Pref's margin
            return
        try:
            self._returns.add(check_episode_summary(msg))
        except ValueError as exc:  # one corrupt summary must not move the skip/equal thresholds
            self._counts["dropped_summaries"] += 1
            self.get_logger().warning(f"/policy/episode dropped: {exc}", throttle_duration_sec=5.0)

    def _tick(self) -> None:
        if self._in_flight:
            self._give_up_stale_request()
            return
        if not self._get.service_is_ready() or not self._submit.service_is_ready():
            return
        self._in_flight = True
        self._call(self._get, GetQuery.Request(), self._on_query)

    def _call(self, client, request, done) -> None:
        future = client.call_async(request)
        self._request = (client, future, time.monotonic())
        future.add_done_callback(done)

    def _give_up_stale_request(self) -> None:
        """A request without a response after ``request_timeout`` wall seconds is dropped (its
        late response, if one comes, is ignored) and the next tick asks anew. A submit whose
        answer the service stored meanwhile is not lost: the next query is simply a new one,
        and a repeated query id would be refused, never counted twice."""
        if self._request is None:
            return
        client, future, sent = self._request
        if future.done() or time.monotonic() - sent < self.config.request_timeout:
            return
        client.remove_pending_request(future)
        self._request = None
        self._in_flight = False
        self._counts["timed_out"] += 1
        self.get_logger().warning(f"no response from {client.srv_name} within {self.config.request_timeout:.0f} s "
                                  "(the preference node restarted?); asking again", throttle_duration_sec=5.0)

    def _on_query(self, future) -> None:
        try:
            res: GetQuery.Response = future.result()
            if not res.available:
                self._in_flight = False
                return
            left, right = segment_from_msg(res.left), segment_from_msg(res.right)
            if not (left.has_true_rewards and right.has_true_rewards):
                self._counts["skipped_no_rewards"] += 1
                self.get_logger().warning("query without true rewards (a real arm?): a scripted "
                                          "teacher cannot answer it", throttle_duration_sec=10.0)
                self._in_flight = False
                return
            self._returns.apply(self.teacher, left.length, self.config.max_episode_steps)
            label = self.teacher.answer(left, right, self.rng)
            req = SubmitPreference.Request(query_id=res.query_id, label=int(label),
                                           source=f"teacher:{self.config.teacher}")
            self._call(self._submit, req, self._on_submitted)
        except Exception as exc:  # a bad query must not stop the teacher
            self._counts["bad_queries"] += 1
            self.get_logger().error(f"could not answer the query: {exc}", throttle_duration_sec=5.0)
            self._in_flight = False

    def _on_submitted(self, future) -> None:
        self._in_flight = False
        try:
            res: SubmitPreference.Response = future.result()
        except Exception as exc:
            self.get_logger().error(f"submit failed: {exc}")
            return
        self._counts["answered" if res.accepted else "refused"] += 1
        if not res.accepted:
            self.get_logger().warning(f"answer refused: {res.message}")
            return
        self._tick()  # a session's next query is usually there already: no wait for the timer

    def _diagnostics(self):
        return DiagnosticStatus.OK, f"teacher {self.config.teacher}", {
            **self._counts, "thres_skip": f"{self.teacher.thres_skip:.4f}",
            "thres_equal": f"{self.teacher.thres_equal:.4f}"}


def main(args: list[str] | None = None) -> int:
    return run_node(TeacherNode, args=args)


if __name__ == "__main__":
    raise SystemExit(main())
