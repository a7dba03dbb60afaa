"""Rendered clips of segments for the console: off-screen MuJoCo frames, cached by segment_id.

One worker thread owns the :class:`sim.render.SegmentRenderer` (a GL context belongs to the
thread that made it current), renders the segments it is asked for in order, and keeps the
results in an LRU cache. A clip is one JPEG sprite sheet, ``columns`` frames per row, so the page
gets a whole animation in one request and steps both sides in lockstep on a ``<canvas>``.

If the renderer cannot start (no OSMesa, no MuJoCo), the store says so in ``error`` and the
console falls back to the top-down plot drawn in the page from the observations.
"""

from __future__ import annotations

import io
import logging
import queue
import statistics
import threading
import time
from collections import OrderedDict
from dataclasses import dataclass

import numpy as np

from seqrank_ros.console.console_model import OBS_DIM, ConsoleConfig, ShownSegment

_LOG = logging.getLogger("seqrank.console")

#: Frames per row of a sprite sheet (keeps long segments within image size limits).
MAX_COLUMNS = 10


@dataclass(frozen=True)
class ClipLayout:
    """Where frame i lies in a sprite sheet: tile (i % columns, i // columns) of pitch_w x pitch_h.

    Tiles are padded to multiples of 8 pixels so JPEG blocks never straddle two frames.
    """

    frames: int
    columns: int
    width: int
    height: int
    pitch_w: int
    pitch_h: int

    @classmethod
    def of(cls, frames: int, width: int, height: int) -> "ClipLayout":
        return cls(frames, max(1, min(frames, MAX_COLUMNS)), width, height,
                   -(-width // 8) * 8, -(-height // 8) * 8)

    def to_json(self) -> dict[str, int]:
        return {"frames": self.frames, "columns": self.columns, "width": self.width,
                "height": self.height, "pitch_w": self.pitch_w, "pitch_h": self.pitch_h}


@dataclass(frozen=True)
class Clip:
    """A rendered segment."""

    segment_id: int
    jpeg: bytes
    """JPEG sprite sheet of the frames, laid out as ``layout`` says."""
    layout: ClipLayout
    render_s: float
    """Seconds the render (frames + JPEG encoding) took."""


def sprite_sheet(frames: np.ndarray, quality: int = 85) -> tuple[bytes, ClipLayout]:
    """``uint8[N, H, W, 3]`` -> (JPEG bytes of the tiles in rows, their layout).

    JPEG rather than PNG: these are shaded renders, and encoding is ~25x faster (about 2 ms
    against 36 ms for ten 240x180 frames here) at a quarter of the size; no chroma subsampling,
    so the thin coloured paths stay crisp.
    """
    from PIL import Image

    n, h, w, _ = frames.shape
    layout = ClipLayout.of(n, w, h)
    rows = -(-n // layout.columns)
    sheet = np.full((rows * layout.pitch_h, layout.columns * layout.pitch_w, 3), 255, dtype=np.uint8)
    for i, frame in enumerate(frames):
        r, c = divmod(i, layout.columns)
        sheet[r * layout.pitch_h:r * layout.pitch_h + h, c * layout.pitch_w:c * layout.pitch_w + w] = frame
    buf = io.BytesIO()
    Image.fromarray(sheet).save(buf, format="JPEG", quality=quality, subsampling=0)
    return buf.getvalue(), layout


class ClipStore:
    """Renders segments on a worker thread and caches the clips (LRU by segment_id)."""

    def __init__(self, config: ConsoleConfig) -> None:
        self.config = config
        self.error: str | None = "plot mode (--plot)" if config.plot else None
        self._cache: OrderedDict[int, Clip] = OrderedDict()
        self._cond = threading.Condition()
        self._queued: set[int] = set()
        self._failed: set[int] = set()  # segments whose render raised: answered None at once
        self._jobs: queue.Queue[ShownSegment | None] = queue.Queue()
        self.render_times: list[float] = []
        self.hits = 0
        self.misses = 0
        self._thread: threading.Thread | None = None
        if not config.plot:
            self._thread = threading.Thread(target=self._work, name="console-render", daemon=True)
            self._thread.start()

    @property
    def rendering(self) -> bool:
        """False in plot mode (asked for, or because the renderer failed)."""
        return self.error is None

    def prefetch(self, segment: ShownSegment) -> None:
        """Queue ``segment`` for rendering unless it is cached or queued already."""
        if not self.rendering or segment.states.shape[1] != OBS_DIM:
            return
        with self._cond:
            if segment.segment_id in self._cache or segment.segment_id in self._queued | self._failed:
                return
            self._queued.add(segment.segment_id)
        self._jobs.put(segment)

    def get(self, segment: ShownSegment, timeout: float) -> Clip | None:
        """The clip of ``segment``, rendering it first if needed; None if it cannot be rendered."""
        if not self.rendering or segment.states.shape[1] != OBS_DIM:
            return None
        with self._cond:
            clip = self._cache.get(segment.segment_id)
            if clip is not None:
                self._cache.move_to_end(segment.segment_id)
                self.hits += 1
                return clip
        self.prefetch(segment)
        deadline = time.monotonic() + timeout
        with self._cond:
            while (self.rendering and segment.segment_id not in self._cache
                   and segment.segment_id not in self._failed):
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    return None
                self._cond.wait(remaining)
            clip = self._cache.get(segment.segment_id)
            if clip is not None:
                self._cache.move_to_end(segment.segment_id)
            return clip

    def layout(self, segment: ShownSegment) -> ClipLayout | None:
        """The sprite layout the clip of ``segment`` will have (None: it will not be rendered)."""
        if not self.rendering or segment.states.shape[1] != OBS_DIM:
            return None
        return ClipLayout.of(segment.states.shape[0], self.config.width, self.config.height)

    def cached(self, segment_id: int) -> bool:
        with self._cond:
            return segment_id in self._cache

    def stats(self) -> dict[str, object]:
        """Render mode, cache fill and render times (for /api/status and the benchmark)."""
        with self._cond:
            times = list(self.render_times)
            return {"rendering": self.rendering, "error": self.error, "cached": len(self._cache),
                    "hits": self.hits, "renders": len(times),
                    "render_median_s": round(statistics.median(times), 4) if times else None}

    def close(self) -> None:
        """Stop the worker and free the GL context."""
        if self._thread is not None:
            self._jobs.put(None)
            self._thread.join(timeout=10)
            self._thread = None

    # -- worker thread --------------------------------------------------------------------------
    def _work(self) -> None:
        try:
            from sim.render import SegmentRenderer

            renderer = SegmentRenderer(self.config.width, self.config.height, self.config.profile)
        except Exception as exc:  # no OSMesa / MuJoCo here: the page draws plots instead
            with self._cond:
                self.error = f"off-screen rendering unavailable ({type(exc).__name__}: {exc})"
                self._cond.notify_all()
            return
        try:
            while True:
                segment = self._jobs.get()
                if segment is None:
                    return
                self._render_one(renderer, segment)
        finally:
            renderer.close()

    def _render_one(self, renderer, segment: ShownSegment) -> None:
        t0 = time.perf_counter()
        try:
            joints = segment.joint_positions
            if joints is not None and joints.shape[0] != segment.states.shape[0]:
                # Joints are known for the H observed steps, not for the outcome row: IK for all.
                joints = None
            frames = renderer.render_observations(segment.states, joints)
            jpeg, layout = sprite_sheet(frames)
        except Exception as exc:  # one bad segment must not stop the worker
            with self._cond:
                self._queued.discard(segment.segment_id)
                self._failed.add(segment.segment_id)
                self._cond.notify_all()
            _LOG.error(f"render of segment {segment.segment_id} failed: {exc}")
            return
        clip = Clip(segment.segment_id, jpeg, layout, time.perf_counter() - t0)
        with self._cond:
            self._queued.discard(segment.segment_id)
            self._cache[segment.segment_id] = clip
            while len(self._cache) > self.config.cache_size:
                self._cache.popitem(last=False)
            self.render_times.append(clip.render_s)
            del self.render_times[:-200]
            self.misses += 1
            self._cond.notify_all()
