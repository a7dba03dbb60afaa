"""What the operator console shows: its config, the query it holds, and the top-down geometry.

ROS-free on purpose (message objects are read by attribute only), so the web server, the
terminal UI and the clip renderer share one view of a query whatever transport filled it:
``ConsoleQuery.from_msg`` accepts a ``seqrank_interfaces/Query`` message and a
``GetQuery`` response alike (they carry the same fields).
"""

from __future__ import annotations

import ipaddress
import math
import threading
import time
from dataclasses import dataclass, field

import numpy as np

from seqrank_core.robot import WORKSPACE_CENTER
# Column indices of the task's observation (positions relative to WORKSPACE_CENTER, axes of
# `base`); seqrank_core.task is pure numpy, so reading a row loads no MuJoCo.
from seqrank_core.task import BLOCK_COS4YAW, BLOCK_SIN4YAW, BLOCK_XY, OBS_DIM, TARGET_XY, TOOL_XY  # noqa: F401

#: Answer labels as SubmitPreference numbers them (0 is never valid).
LABELS: dict[int, str] = {1: "left", 2: "right", 3: "equal", 4: "skip"}
#: Query.DEFENDER_* -> side name.
DEFENDER_SIDES: dict[int, str] = {0: "none", 1: "left", 2: "right"}

def is_loopback_host(name: str) -> bool:
    """Whether a host name or address (``[::1]`` form included) means this machine only:
    ``localhost``, any 127.0.0.0/8 address, or ::1. The bind check and the Host-header check
    both use this one rule."""
    name = name.strip().lower()
    if name == "localhost":
        return True
    try:
        return ipaddress.ip_address(name.strip("[]")).is_loopback
    except ValueError:
        return False


@dataclass(frozen=True)
class ConsoleConfig:
    """Settings of the operator console (ROS parameters of the console node, CLI flags)."""

    host: str = "127.0.0.1"
    """Address the web server binds. Only loopback by default: expose it with an SSH
    port-forward; another address needs allow_remote (docs/console.md)."""
    allow_remote: bool = False
    """Allow a non-loopback ``host`` (plain HTTP on the network; answers need the URL's token)."""
    port: int = 8765
    """TCP port of the web server (0: any free port, printed at start)."""
    token: str = ""
    """Secret that POST /api/answer requires; empty: a fresh random one per run, printed at start."""
    plot: bool = False
    """Draw top-down plots of block, target and tool paths instead of MuJoCo renders (the
    real-arm mode; also used automatically when off-screen rendering is unavailable)."""
    width: int = 240
    """Width of a rendered frame in pixels."""
    height: int = 180
    """Height of a rendered frame in pixels."""
    frame_ms: int = 450
    """Milliseconds each segment step is shown in the animation."""
    cache_size: int = 64
    """Rendered segments kept (LRU by segment_id); the defender stays hot across queries."""
    profile: str = "nominal"
    """Sim profile whose block size the renderer draws."""
    poll_period: float = 1.0
    """Seconds between GetStatus / GetQuery polls (the latched pending_query topic does the rest)."""
    service_timeout: float = 5.0
    """Seconds to wait for the preference node to answer a service call."""
    source: str = "console"
    """`source` of submitted answers (":web" or ":cli" is appended)."""

    def __post_init__(self) -> None:
        if not self.host or any(c.isspace() for c in self.host):
            raise ValueError(f"host must be a non-empty address without spaces, got {self.host!r}")
        if not self.loopback_only and not self.allow_remote:
            raise ValueError(
                f"host {self.host!r} is not a loopback address: the console would be reachable from the "
                "network over plain HTTP. Use an SSH tunnel (ssh -L 8765:127.0.0.1:8765 robot-pc), or "
                "pass --allow-remote (ROS parameter allow_remote: true) on a trusted network; see "
                "docs/console.md")
        if not 0 <= self.port <= 65535:
            raise ValueError(f"port must be in 0..65535, got {self.port}")
        if self.token and (len(self.token) < 8 or not self.token.isascii() or not self.token.isprintable()):
            raise ValueError("token must be at least 8 printable ASCII characters (or empty)")
        if not (16 <= self.width <= 640 and 16 <= self.height <= 480):
            raise ValueError(f"frame size must be within 16..640 x 16..480, got {self.width}x{self.height}")
        if not 50 <= self.frame_ms <= 5000:
            raise ValueError(f"frame_ms must be in 50..5000, got {self.frame_ms}")
        if self.cache_size < 2:
            raise ValueError(f"cache_size must be >= 2 (both segments of a query), got {self.cache_size}")
        for name in ("poll_period", "service_timeout"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be > 0, got {value}")

    @property
    def loopback_only(self) -> bool:
        """True when the server is reachable from this machine only."""
        return is_loopback_host(self.host)


@dataclass(frozen=True)
class ShownSegment:
    """One side of a query as the console shows it."""

    segment_id: int
    episode: int
    start_step: int
    actions: np.ndarray
    """int64[H] heading bins."""
    states: np.ndarray
    """float32[H (+1), obs_dim]: the observation before each action, then the outcome when known."""
    joint_positions: np.ndarray | None = None
    """float64[H, 6] recorded joints, or None (the renderer then places the arm by IK)."""

    @property
    def length(self) -> int:
        return int(self.actions.shape[0])

    @classmethod
    def from_msg(cls, msg) -> "ShownSegment":
        """From a ``seqrank_interfaces/Segment``; raises ValueError on inconsistent sizes."""
        length, obs_dim = int(msg.length), int(msg.obs_dim)
        if not 0 < length <= 10_000 or not 0 < obs_dim <= 1_000:
            raise ValueError(f"segment {msg.segment_id}: bad length {length} or obs_dim {obs_dim}")
        obs = np.asarray(msg.observations, dtype=np.float32)
        actions = np.asarray(msg.actions, dtype=np.int64)
        if obs.size != length * obs_dim or actions.size != length:
            raise ValueError(f"segment {msg.segment_id}: {obs.size} observation values and "
                             f"{actions.size} actions for length {length} x obs_dim {obs_dim}")
        states = obs.reshape(length, obs_dim)
        outcome = np.asarray(msg.next_observation, dtype=np.float32)
        if outcome.size == obs_dim:
            states = np.vstack([states, outcome[None]])
        if not np.all(np.isfinite(states)):
            raise ValueError(f"segment {msg.segment_id}: non-finite observations")
        joints = np.asarray(msg.joint_positions, dtype=np.float64)
        joints_ok = joints.size == length * 6 and np.all(np.isfinite(joints))
        return cls(int(msg.segment_id), int(msg.episode), int(msg.start_step), actions, states,
                   joints.reshape(length, 6) if joints_ok else None)

    def paths(self, center: tuple[float, float] = WORKSPACE_CENTER) -> dict[str, np.ndarray] | None:
        """Block, target and tool xy paths ``float64[N, 2]`` in ``base`` (None: not the env's layout)."""
        if self.states.shape[1] != OBS_DIM:
            return None
        c = np.asarray(center, dtype=np.float64)
        s = self.states.astype(np.float64)
        return {"block": s[:, BLOCK_XY] + c, "target": s[:, TARGET_XY] + c, "tool": s[:, TOOL_XY] + c}

    def to_json(self, clip: dict | None) -> dict:
        """The page's view of the segment (no true rewards: the operator judges by eye);
        ``clip`` is where and how its rendered clip is laid out (None: plot only)."""
        paths = self.paths()
        out: dict = {"segment_id": self.segment_id, "episode": self.episode,
                     "start_step": self.start_step, "length": self.length,
                     "actions": [int(a) for a in self.actions], "clip": clip, "paths": None}
        if paths is not None:
            out["paths"] = {k: np.round(v, 4).tolist() for k, v in paths.items()}
            dist = np.linalg.norm(paths["target"] - paths["block"], axis=1)
            out["distance"] = [round(float(dist[0]), 4), round(float(dist[-1]), 4)]
        return out


@dataclass(frozen=True)
class ConsoleQuery:
    """A pending query: the two segments, which side defends, and when the console learnt of it."""

    query_id: int
    left: ShownSegment
    right: ShownSegment
    defender: int
    """Query.DEFENDER_NONE (0), DEFENDER_LEFT (1) or DEFENDER_RIGHT (2)."""
    method: str
    session: int
    received: float = field(default_factory=time.time, compare=False)
    """Wall time (s since the epoch) the console received it; the page reports its latency."""

    @classmethod
    def from_msg(cls, msg) -> "ConsoleQuery | None":
        """From a Query message or a GetQuery response; None when ``available`` is false."""
        if not msg.available or int(msg.query_id) == 0:
            return None
        defender = int(msg.defender)
        if defender not in DEFENDER_SIDES:
            raise ValueError(f"query {msg.query_id}: unknown defender {defender}")
        return cls(int(msg.query_id), ShownSegment.from_msg(msg.left), ShownSegment.from_msg(msg.right),
                   defender, str(msg.method), int(msg.session))

    def to_json(self, clip) -> dict:
        """``clip(segment) -> dict | None`` says where the page finds each clip and its layout."""
        return {"available": True, "query_id": self.query_id, "method": self.method,
                "session": self.session, "defender": DEFENDER_SIDES[self.defender],
                "received": self.received,
                "left": self.left.to_json(clip(self.left)),
                "right": self.right.to_json(clip(self.right))}


class QueryBoard:
    """The query on show, shared by the ROS callbacks and the web/terminal threads.

    ``wait_newer`` blocks (long-poll) until a query other than ``after`` is pending.
    """

    def __init__(self) -> None:
        self._cond = threading.Condition()
        self._query: ConsoleQuery | None = None
        self._message = "waiting for the preference node"
        self._closed = False
        self._retired = 0  # highest answered id: a late poll result must not bring it back

    def update(self, query: ConsoleQuery | None, message: str = "") -> bool:
        """Show ``query`` (None: nothing to answer, with ``message``); True when it changed."""
        with self._cond:
            if query is not None and query.query_id <= self._retired:
                return False
            same = (query is None and self._query is None) or (
                query is not None and self._query is not None and query.query_id == self._query.query_id)
            if same and message == self._message:
                return False
            if not same or query is None:
                self._query = query
            self._message = message
            self._cond.notify_all()
            return not same

    def retire(self, query_id: int) -> None:
        """An answer to ``query_id`` was accepted: stop showing it until the next one arrives."""
        with self._cond:
            self._retired = max(self._retired, query_id)
            if self._query is not None and self._query.query_id == query_id:
                self._query = None
                self._message = "waiting for the next query"
                self._cond.notify_all()

    def current(self) -> tuple[ConsoleQuery | None, str]:
        with self._cond:
            return self._query, self._message

    def wait_newer(self, after: int, timeout: float) -> tuple[ConsoleQuery | None, str]:
        """The pending query once its id differs from ``after``, or the state at ``timeout``."""
        deadline = time.monotonic() + timeout
        with self._cond:
            while not self._closed:
                if self._query is not None and self._query.query_id != after:
                    break
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    break
                self._cond.wait(remaining)
            return self._query, self._message

    def close(self) -> None:
        """Wake every waiter (shutdown)."""
        with self._cond:
            self._closed = True
            self._cond.notify_all()


@dataclass(frozen=True)
class AnswerResult:
    """What the preference node said to a submitted answer."""

    accepted: bool
    message: str
    feedback_count: int
    pair_count: int


class ConsoleUnavailable(RuntimeError):
    """The preference node did not answer (not running, or too slow)."""
