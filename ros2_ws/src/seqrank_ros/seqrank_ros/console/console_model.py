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
    """Wall seconds between GetStatus / GetQuery polls (the latched pending_query topic does the rest)."""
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
class ShownRanking:
    """Insertion's ranked list as the console's strip shows it, before the pending answer.

    ``classes`` are the tie classes, best first (segment ids); the challenger can still be
    placed at the positions ``lo..hi``: it ranks below every class before ``lo`` and above
    every class from ``hi`` on. The defender is the first segment of class ``(lo + hi) // 2``.
    """

    classes: tuple[tuple[int, ...], ...]
    lo: int
    hi: int

    MAX_ENTRIES = 100_000

    @classmethod
    def from_msg(cls, msg) -> "ShownRanking | None":
        """From a Query message or GetQuery response (``ranking``, ``ranking_rank``,
        ``bracket_lo``, ``bracket_hi``); None when it carries no list (every method but
        insertion); raises ValueError when the fields do not describe a ranked list."""
        ids = [int(i) for i in getattr(msg, "ranking", ())]
        ranks = [int(r) for r in getattr(msg, "ranking_rank", ())]
        lo, hi = int(getattr(msg, "bracket_lo", 0)), int(getattr(msg, "bracket_hi", 0))
        if not ids and str(msg.method) != "insertion":
            return None
        if len(ids) > cls.MAX_ENTRIES or len(ranks) != len(ids):
            raise ValueError(f"query {msg.query_id}: {len(ids)} ranked segments with {len(ranks)} ranks")
        classes: list[list[int]] = []
        for sid, rank in zip(ids, ranks):
            if rank == len(classes):
                classes.append([sid])
            elif rank == len(classes) - 1:
                classes[-1].append(sid)
            else:
                raise ValueError(f"query {msg.query_id}: ranks must count up from 0 in steps of one, got {ranks[:20]}")
        if len(set(ids)) != len(ids) or not 0 <= lo <= hi <= len(classes):
            raise ValueError(f"query {msg.query_id}: bracket {lo}..{hi} of a list of {len(classes)} ranks "
                             "(or a segment listed twice)")
        return cls(tuple(tuple(c) for c in classes), lo, hi)

    @property
    def defender_rank(self) -> int | None:
        return (self.lo + self.hi) // 2 if self.classes else None

    def to_json(self, challenger: int) -> dict:
        """The page's strip: ranks as lists of segment ids, the bracket, defender and challenger."""
        return {"classes": [list(c) for c in self.classes], "lo": self.lo, "hi": self.hi,
                "defender_rank": self.defender_rank, "challenger": challenger}

    def strip_text(self, max_cells: int = 15) -> str:
        """One line for the terminal UI: ``[1] [2] |[3] <D> [5]| [6]`` with the open bracket
        between bars and the defender's rank in angle brackets; long lists are cut with '...'."""
        n = len(self.classes)
        if n == 0:
            return "ranking: empty; this answer starts the list"
        mid = self.defender_rank
        keep = set(range(0, 2)) | set(range(n - 2, n)) | set(range(self.lo - 1, self.lo + 2)) \
            | set(range(mid - 1, mid + 2)) | set(range(self.hi - 2, self.hi + 1))
        if n <= max_cells:
            keep = set(range(n))
        cells, last = [], -1
        for k in range(n + 1):
            if k == self.lo:
                cells.append("|")
            if k == self.hi:
                cells.append("|")
            if k == n or k not in keep:
                continue
            if last >= 0 and k > last + 1:
                cells.append("...")
            cells.append(f"<{k + 1}>" if k == mid else f"[{k + 1}]")
            last = k
        return f"ranking: {' '.join(cells)}   challenger {self.position_text()}"

    def position_text(self) -> str:
        """Where the challenger stands, in ranks counted from 1 (the page says the same)."""
        n, lo, hi = len(self.classes), self.lo, self.hi
        if n == 0:
            return "starts the list"
        where = ("anywhere in the list" if (lo, hi) == (0, n) else f"above rank {hi + 1}" if lo == 0
                 else f"below rank {lo}" if hi == n else f"below rank {lo}, above rank {hi + 1}")
        return f"{where}: {hi - lo + 1} of {n + 1} places left"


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
    confirms: int = 0
    """Not 0: the query asks the pair of that query again, to confirm its held answer."""
    ranking: ShownRanking | None = None
    """Insertion's ranked list and the challenger's open bracket (None for the other methods)."""

    @classmethod
    def from_msg(cls, msg) -> "ConsoleQuery | None":
        """From a Query message or a GetQuery response; None when ``available`` is false."""
        if not msg.available or int(msg.query_id) == 0:
            return None
        defender = int(msg.defender)
        if defender not in DEFENDER_SIDES:
            raise ValueError(f"query {msg.query_id}: unknown defender {defender}")
        return cls(int(msg.query_id), ShownSegment.from_msg(msg.left), ShownSegment.from_msg(msg.right),
                   defender, str(msg.method), int(msg.session),
                   confirms=int(getattr(msg, "confirms_query_id", 0)), ranking=ShownRanking.from_msg(msg))

    @property
    def challenger(self) -> ShownSegment:
        """The side that is not the defender (the right one when there is none)."""
        return self.left if DEFENDER_SIDES[self.defender] == "right" else self.right

    def to_json(self, clip) -> dict:
        """``clip(segment) -> dict | None`` says where the page finds each clip and its layout."""
        return {"available": True, "query_id": self.query_id, "method": self.method,
                "session": self.session, "defender": DEFENDER_SIDES[self.defender],
                "received": self.received, "confirms": self.confirms,
                "ranking": None if self.ranking is None else self.ranking.to_json(self.challenger.segment_id),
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
