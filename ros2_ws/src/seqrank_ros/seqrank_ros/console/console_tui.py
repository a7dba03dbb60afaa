"""The console in a terminal (``seqrank console --cli``): text plots and single-key answers.

For SSH sessions without a browser. Both segments are drawn as top-down character plots on one
common scale (so distances compare across the two), with the defender marked; a single key
answers: ``<-``/``1`` left, ``->``/``2`` right, ``e``/``3`` equal, ``s``/``4`` skip, ``q`` quits.
"""

from __future__ import annotations

import os
import select
import sys
import termios
import tty
from typing import TextIO

import numpy as np

from seqrank_ros.console.console_model import DEFENDER_SIDES, ConsoleQuery, ConsoleUnavailable, ShownSegment
from seqrank_ros.console.console_web import ConsoleBackend

#: Key bytes -> SubmitPreference label (arrow keys arrive as ANSI escape sequences).
KEYS: dict[bytes, int] = {b"\x1b[D": 1, b"\x1bOD": 1, b"1": 1, b"\x1b[C": 2, b"\x1bOC": 2, b"2": 2,
                          b"e": 3, b"E": 3, b"3": 3, b"s": 4, b"S": 4, b"4": 4}
QUIT_KEYS = (b"q", b"Q", b"\x04")
LABEL_NAMES = {1: "left better", 2: "right better", 3: "equal", 4: "skip"}
_ARROWS_UTF8 = "\u2192\u2197\u2191\u2196\u2190\u2199\u2193\u2198"
_ARROWS_ASCII = ["E", "NE", "N", "NW", "W", "SW", "S", "SE"]
# Glyphs, drawn in this order (later ones on top).
TOOL_PATH, BLOCK_PATH, BLOCK_START, TARGET, BLOCK_END = ".", "+", "o", "X", "B"
LEGEND = f"X target   o block start   + block path   B block at the end   {TOOL_PATH} tool path"


def _bounds(segments: list[ShownSegment]) -> tuple[np.ndarray, np.ndarray] | None:
    points = [p for s in segments if (paths := s.paths()) is not None for p in paths.values()]
    if not points:
        return None
    allp = np.vstack(points)
    return allp.min(axis=0) - 0.04, allp.max(axis=0) + 0.04


def text_plot(segment: ShownSegment, lo: np.ndarray, hi: np.ndarray, cols: int = 34,
              rows: int = 13) -> list[str]:
    """``rows`` strings of ``cols`` characters: the segment's paths, x right and y up.

    A character cell is about twice as tall as wide, so one row spans two columns' width in
    metres; the plot keeps that aspect so a diagonal push looks diagonal.
    """
    grid = [[" "] * cols for _ in range(rows)]
    paths = segment.paths()
    if paths is None:
        grid[rows // 2][:20] = list("(no layout to plot)".ljust(20))
        return ["".join(r) for r in grid]
    span = np.maximum(hi - lo, 1e-6)
    scale = min((cols - 1) / span[0], 2.0 * (rows - 1) / span[1])  # chars per metre in x
    mid = (lo + hi) / 2.0

    def cell(p: np.ndarray) -> tuple[int, int] | None:
        c = int(round((cols - 1) / 2 + (p[0] - mid[0]) * scale))
        r = int(round((rows - 1) / 2 - (p[1] - mid[1]) * scale / 2.0))
        return (r, c) if 0 <= r < rows and 0 <= c < cols else None

    def put(p: np.ndarray, glyph: str) -> None:
        rc = cell(p)
        if rc is not None:
            grid[rc[0]][rc[1]] = glyph

    def line(path: np.ndarray, glyph: str) -> None:
        for a, b in zip(path[:-1], path[1:]):  # sample densely so a path reads as a line
            n = max(2, int(np.linalg.norm(b - a) * scale * 1.5))
            for t in np.linspace(0.0, 1.0, n):
                put(a + t * (b - a), glyph)

    line(paths["tool"], TOOL_PATH)
    line(paths["block"], BLOCK_PATH)
    put(paths["block"][0], BLOCK_START)
    put(paths["target"][-1], TARGET)
    put(paths["block"][-1], BLOCK_END)
    return ["".join(r) for r in grid]


def render_query(query: ConsoleQuery, status: dict, cols: int = 34, rows: int = 13,
                 unicode: bool = True) -> str:
    """The whole screen for one query: header, both plots side by side, captions, keys."""
    sides = (query.left, query.right)
    bounds = _bounds(list(sides))
    lo, hi = bounds if bounds is not None else (np.zeros(2), np.ones(2))
    plots = [text_plot(s, lo, hi, cols, rows) for s in sides]
    defender = DEFENDER_SIDES[query.defender]
    badge = "defender: current best" if query.method == "root" else "defender"
    titles = [f"LEFT{'  [' + badge + ']' if defender == 'left' else ''}",
              f"RIGHT{'  [' + badge + ']' if defender == 'right' else ''}"]
    arrows = _ARROWS_UTF8 if unicode else None

    def caption(s: ShownSegment) -> list[str]:
        out = [f"episode {s.episode}, steps {s.start_step}-{s.start_step + s.length - 1}"]
        paths = s.paths()
        if paths is not None:
            d = np.linalg.norm(paths["target"] - paths["block"], axis=1)
            out.append(f"block-target {100 * d[0]:.1f} -> {100 * d[-1]:.1f} cm")
        pushes = "".join(arrows[a] for a in s.actions) if arrows else " ".join(_ARROWS_ASCII[a] for a in s.actions)
        out.append(f"pushes {pushes}"[:cols + 2])
        return out

    lines = [f"query {query.query_id}   {query.method} comparison, session {query.session}   "
             + _status_line(status), ""]
    if query.confirms:
        lines[-1] = (f"asked again: the pair of query {query.confirms}, sides swapped; that answer "
                     "enters the ranking only if this one agrees")
    if query.ranking is not None:
        lines.append(query.ranking.strip_text())
    lines.append(f" {titles[0]:<{cols + 2}}  {titles[1]}")
    border = "+" + "-" * cols + "+"
    lines.append(f"{border}  {border}")
    lines += [f"|{a}|  |{b}|" for a, b in zip(*plots)]
    lines.append(f"{border}  {border}")
    caps = [caption(s) for s in sides]
    lines += [f" {a:<{cols + 2}}  {b}" for a, b in zip(*caps)]
    lines += ["", LEGEND,
              "answer:  [<- / 1] left better   [-> / 2] right better   [e / 3] equal   "
              "[s / 4] skip   [q] quit"]
    return "\n".join(lines)


def _status_line(status: dict) -> str:
    if "feedback_count" not in status:
        return ""
    model = status.get("reward_model_version") or 0
    conflicts = status.get("conflict_count") or 0
    return (f"answers {status['feedback_count']} -> pairs {status['pair_count']} "
            f"(x{status.get('efficiency') or 0:.2f}), reward model v{model}"
            + (f", conflicts {conflicts}" if conflicts else ""))


class TerminalConsole:
    """Single-key answering loop on a terminal (``stdin`` in cbreak mode while it runs)."""

    def __init__(self, backend: ConsoleBackend, stdin: TextIO = sys.stdin, stdout: TextIO = sys.stdout) -> None:
        self.backend = backend
        self.stdin, self.stdout = stdin, stdout
        self.unicode = (getattr(stdout, "encoding", "") or "").lower().replace("-", "") == "utf8"
        self.shown: ConsoleQuery | None = None
        self.answered = 0

    def _write(self, text: str) -> None:
        self.stdout.write(text)
        self.stdout.flush()

    def _redraw(self, query: ConsoleQuery | None, message: str) -> None:
        clear = "\x1b[2J\x1b[H" if self.stdout.isatty() else "\n"
        body = (render_query(query, self.backend.status(), unicode=self.unicode) if query is not None
                else f"no query: {message}\n(waiting; [q] quits)")
        self._write(clear + body + "\n")

    def run(self) -> int:
        """Answer queries until ``q``, Ctrl-D or end of input; returns the exit code."""
        fd = self.stdin.fileno()
        saved = termios.tcgetattr(fd) if os.isatty(fd) else None
        if saved is not None:
            tty.setcbreak(fd)
        try:
            return self._loop(fd)
        except KeyboardInterrupt:
            return 130
        finally:
            if saved is not None:
                termios.tcsetattr(fd, termios.TCSADRAIN, saved)
            self._write("\n")

    def _loop(self, fd: int) -> int:
        last_message = None
        while True:
            query, message = self.backend.board.current()
            if (query is None) != (self.shown is None) or (
                    query is not None and self.shown is not None and query.query_id != self.shown.query_id) or (
                    query is None and message != last_message):
                self.shown, last_message = query, message
                self._redraw(query, message)
            ready, _, _ = select.select([fd], [], [], 0.2)
            if not ready:
                continue
            key = os.read(fd, 16)
            if not key or key in QUIT_KEYS:
                return 0
            label = KEYS.get(key)
            if label is None or self.shown is None:
                continue
            self._answer(self.shown, label)

    def _answer(self, query: ConsoleQuery, label: int) -> None:
        try:
            result = self.backend.submit(query.query_id, label, f"{self.backend.config.source}:cli")
        except ConsoleUnavailable as exc:
            self._write(f"not sent: {exc}\n")
            return
        if result.accepted:
            self.answered += 1
            self._write(f"query {query.query_id}: {LABEL_NAMES[label]} accepted -> "
                        f"{result.feedback_count} answers, {result.pair_count} pairs\n")
        else:
            self._write(f"query {query.query_id}: refused: {result.message}\n")
