"""The console's web server: one static page and a small JSON API (stdlib only).

Routes
    ``GET  /``                  the page (``web/index.html``), with the run's token embedded when
                                the browser is on this machine (or gave ``?token=`` correctly)
    ``GET  /static/<file>``     ``app.js``, ``style.css``
    ``GET  /api/query``         long-poll: ``?after=<query_id>&wait=<s>`` returns once a query
                                other than ``after`` is pending (or at the timeout)
    ``GET  /api/clip/<id>.jpg`` the rendered clip of a segment of the pending query (sprite sheet)
    ``GET  /api/status``        the preference node's GetStatus, plus console figures
    ``POST /api/answer``        ``{"query_id": int, "label": 1..4}``; needs the token in the
                                ``X-Seqrank-Token`` header (or a ``token`` field): 403 without it

Everything the server knows comes from a :class:`ConsoleBackend` (the console node), which talks
to the preference node's services only.
"""

from __future__ import annotations

import hmac
import html
import ipaddress
import json
import logging
import re
import socket
import threading
import time
from http import HTTPStatus
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from typing import Protocol
from urllib.parse import parse_qs, urlsplit

from seqrank_ros.console.console_clips import ClipStore
from seqrank_ros.console.console_model import (LABELS, AnswerResult, ConsoleConfig, ConsoleUnavailable, is_loopback_host,
                                       QueryBoard, ShownSegment)

#: The static page; located beside this module so a symlink install serves it unchanged.
WEB_DIR = Path(__file__).resolve().with_name("web")
STATIC_FILES = {"app.js": "text/javascript; charset=utf-8", "style.css": "text/css; charset=utf-8"}
MAX_BODY_BYTES = 64 * 1024
MAX_WAIT_S = 25.0
TOKEN_HEADER = "X-Seqrank-Token"
_CLIP_PATH = re.compile(r"^/api/clip/(\d{1,20})\.jpg$")
_LOG = logging.getLogger("seqrank.console")
_SECURITY_HEADERS = {
    "X-Content-Type-Options": "nosniff",
    "X-Frame-Options": "DENY",
    "Referrer-Policy": "no-referrer",  # the page URL may carry ?token=
    "Content-Security-Policy": ("default-src 'self'; img-src 'self' data: blob:; style-src 'self'; "
                                "script-src 'self'; connect-src 'self'; frame-ancestors 'none'"),
}


class ConsoleBackend(Protocol):
    """What the web server needs from the console node."""

    config: ConsoleConfig
    board: QueryBoard
    clips: ClipStore
    page_seen_at: float | None
    """time.monotonic() of the last /api/query (set here: a page is open)."""

    def submit(self, query_id: int, label: int, source: str) -> AnswerResult:
        """SubmitPreference; raises ConsoleUnavailable when the preference node does not answer."""

    def status(self) -> dict:
        """The last GetStatus as JSON-ready values (empty before the first answer)."""


class BadRequest(ValueError):
    """A request the API refuses; carries the HTTP status."""

    def __init__(self, status: HTTPStatus, message: str) -> None:
        super().__init__(message)
        self.status = status


def parse_answer(body: bytes, token: str, header_token: str | None) -> tuple[int, int]:
    """Validate a POST /api/answer body -> (query_id, label); raises BadRequest."""
    try:
        data = json.loads(body.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise BadRequest(HTTPStatus.BAD_REQUEST, f"body is not JSON: {exc}") from None
    except RecursionError:  # "[[[[..." nested deeper than the parser's stack
        raise BadRequest(HTTPStatus.BAD_REQUEST, "body is nested too deeply") from None
    if not isinstance(data, dict):
        raise BadRequest(HTTPStatus.BAD_REQUEST, "body must be a JSON object")
    given = header_token if header_token is not None else data.get("token")
    if not isinstance(given, str) or not hmac.compare_digest(given.encode(), token.encode()):
        raise BadRequest(HTTPStatus.FORBIDDEN, f"missing or wrong token ({TOKEN_HEADER} header)")
    query_id, label = data.get("query_id"), data.get("label")
    if isinstance(query_id, bool) or not isinstance(query_id, int) or not 0 < query_id < 2 ** 64:
        raise BadRequest(HTTPStatus.BAD_REQUEST, f"query_id must be a positive integer, got {query_id!r}")
    if isinstance(label, bool) or not isinstance(label, int) or label not in LABELS:
        raise BadRequest(HTTPStatus.BAD_REQUEST, f"label must be 1 (left), 2 (right), 3 (equal) "
                         f"or 4 (skip), got {label!r}")
    return query_id, label


def _is_loopback(address: str) -> bool:
    try:
        return ipaddress.ip_address(address.split("%")[0]).is_loopback
    except ValueError:
        return False


def _host_name(header: str | None) -> str:
    """The name part of a Host header, lower case: ``"[::1]:8765"`` -> ``"[::1]"``."""
    host = (header or "").strip().lower()
    return host.rsplit(":", 1)[0] if not host.endswith("]") else host


class ConsoleServer(ThreadingHTTPServer):
    """ThreadingHTTPServer bound to the console config; ``serve_in_thread`` starts it."""

    daemon_threads = True
    allow_reuse_address = True

    def __init__(self, backend: ConsoleBackend, token: str) -> None:
        missing = [n for n in ("index.html", *STATIC_FILES) if not (WEB_DIR / n).is_file()]
        if missing:  # e.g. a non-symlink install without the web/ package data
            raise FileNotFoundError(f"console page files {missing} not found in {WEB_DIR}")
        self.backend = backend
        self.token = token
        config = backend.config
        self.address_family = socket.AF_INET6 if ":" in config.host else socket.AF_INET
        super().__init__((config.host, config.port), _Handler)
        self._thread: threading.Thread | None = None

    @property
    def port(self) -> int:
        return int(self.server_address[1])

    def urls(self) -> tuple[str, str]:
        """(URL for a browser on this machine, URL with the token for anyone else)."""
        host = self.backend.config.host
        if host in ("0.0.0.0", "::"):  # all interfaces: this machine locally, its name for others
            return (f"http://127.0.0.1:{self.port}/",
                    f"http://{socket.gethostname()}:{self.port}/?token={self.token}")
        shown = f"[{host}]" if ":" in host else host
        return f"http://{shown}:{self.port}/", f"http://{shown}:{self.port}/?token={self.token}"

    def serve_in_thread(self) -> None:
        self._thread = threading.Thread(target=self.serve_forever, kwargs={"poll_interval": 0.2},
                                        name="console-http", daemon=True)
        self._thread.start()

    def handle_error(self, request, client_address) -> None:
        """A browser that closes a long-poll or a tab is normal, not a traceback."""
        import sys

        exc = sys.exc_info()[1]
        if isinstance(exc, (ConnectionError, TimeoutError)):
            _LOG.debug("client %s went away: %s", client_address, exc)
            return
        _LOG.exception("request from %s failed", client_address)

    def close(self) -> None:
        self.backend.board.close()
        if self._thread is not None:
            self.shutdown()
            self._thread.join(timeout=5)
        self.server_close()


class _Handler(BaseHTTPRequestHandler):
    server: ConsoleServer
    protocol_version = "HTTP/1.1"
    server_version = "seqrank-console"
    timeout = 60  # seconds of socket silence before a connection is dropped (a stalled body upload)

    # -- plumbing -------------------------------------------------------------------------------
    def log_message(self, format: str, *args) -> None:  # noqa: A002 (stdlib signature)
        _LOG.debug("%s %s", self.address_string(), format % args)

    def _send(self, status: int, body: bytes, content_type: str, cache: str = "no-store") -> None:
        self.send_response(status)
        self.send_header("Content-Type", content_type)
        self.send_header("Content-Length", str(len(body)))
        self.send_header("Cache-Control", cache)
        for name, value in _SECURITY_HEADERS.items():
            self.send_header(name, value)
        self.end_headers()
        if self.command != "HEAD":
            self.wfile.write(body)

    def _json(self, status: int, payload: dict) -> None:
        self._send(status, json.dumps(payload, allow_nan=False).encode(), "application/json")

    def _error(self, status: HTTPStatus, message: str) -> None:
        self._json(int(status), {"error": message})

    def _host_ok(self) -> bool:
        """Refuse other Host names on a loopback server (DNS rebinding would leak the token)."""
        if not self.server.backend.config.loopback_only:
            return True
        if is_loopback_host(_host_name(self.headers.get("Host"))):
            return True
        self._error(HTTPStatus.FORBIDDEN, f"unexpected Host header {self.headers.get('Host')!r}")
        return False

    # -- GET -----------------------------------------------------------------------------------
    def do_GET(self) -> None:  # noqa: N802 (stdlib name)
        if not self._host_ok():
            return
        url = urlsplit(self.path)
        try:
            if url.path in ("/", "/index.html"):
                self._page(parse_qs(url.query))
            elif url.path.startswith("/static/") and url.path[8:] in STATIC_FILES:
                name = url.path[8:]
                self._send(200, (WEB_DIR / name).read_bytes(), STATIC_FILES[name], "no-cache")
            elif url.path == "/favicon.ico":
                self._send(204, b"", "image/x-icon", "max-age=86400")
            elif url.path == "/api/query":
                self.server.backend.page_seen_at = time.monotonic()
                self._query(parse_qs(url.query))
            elif url.path == "/api/status":
                self._json(200, self._status())
            elif (m := _CLIP_PATH.match(url.path)) is not None:
                self._clip(int(m.group(1)))
            else:
                self._error(HTTPStatus.NOT_FOUND, f"no such page {url.path!r}")
        except BadRequest as exc:
            self._error(exc.status, str(exc))

    do_HEAD = do_GET

    def _page(self, query: dict[str, list[str]]) -> None:
        token = self.server.token
        given = (query.get("token") or [""])[0]
        # A browser on this machine gets the token, unless it came through another name: on a
        # non-loopback bind a DNS-rebinding page (evil.example -> 127.0.0.1) must not read it.
        local = (_is_loopback(self.client_address[0])
                 and is_loopback_host(_host_name(self.headers.get("Host"))))
        trusted = local or hmac.compare_digest(given.encode(), token.encode())
        config = self.server.backend.config
        page = (WEB_DIR / "index.html").read_text(encoding="utf-8")
        page = page.replace("{{TOKEN}}", html.escape(token if trusted else "", quote=True))
        page = page.replace("{{FRAME_MS}}", str(config.frame_ms))
        self._send(200, page.encode("utf-8"), "text/html; charset=utf-8")

    def _query(self, params: dict[str, list[str]]) -> None:
        try:
            after = int((params.get("after") or ["0"])[0])
            wait = float((params.get("wait") or ["0"])[0])
        except ValueError:
            raise BadRequest(HTTPStatus.BAD_REQUEST, "after must be an integer and wait a number") from None
        if not 0.0 <= wait <= MAX_WAIT_S:  # also rejects NaN
            raise BadRequest(HTTPStatus.BAD_REQUEST, f"wait must be within 0..{MAX_WAIT_S} s")
        backend = self.server.backend
        query, message = backend.board.wait_newer(after, wait)
        if query is None:
            self._json(200, {"available": False, "message": message})
            return

        def clip(segment: ShownSegment) -> dict | None:
            layout = backend.clips.layout(segment)
            if layout is None:
                return None
            backend.clips.prefetch(segment)
            return {"url": f"/api/clip/{segment.segment_id}.jpg", **layout.to_json()}

        payload = query.to_json(clip)
        payload["frame_ms"] = backend.config.frame_ms
        self._json(200, payload)

    def _clip(self, segment_id: int) -> None:
        backend = self.server.backend
        query, _ = backend.board.current()
        sides = [] if query is None else [s for s in (query.left, query.right) if s.segment_id == segment_id]
        if not sides:
            raise BadRequest(HTTPStatus.NOT_FOUND, f"segment {segment_id} is not part of the pending query")
        clip = backend.clips.get(sides[0], timeout=backend.config.service_timeout * 2)
        if clip is None:
            raise BadRequest(HTTPStatus.SERVICE_UNAVAILABLE,
                             backend.clips.error or f"segment {segment_id} could not be rendered")
        self._send(200, clip.jpeg, "image/jpeg", cache="private, max-age=600")

    def _status(self) -> dict:
        backend = self.server.backend
        return {"node": backend.status(), "clips": backend.clips.stats(),
                "mode": "render" if backend.clips.rendering else "plot"}

    # -- POST ----------------------------------------------------------------------------------
    def do_POST(self) -> None:  # noqa: N802 (stdlib name)
        if not self._host_ok():
            return
        if urlsplit(self.path).path != "/api/answer":
            self._error(HTTPStatus.NOT_FOUND, f"no such endpoint {self.path!r}")
            return
        try:
            length = int(self.headers.get("Content-Length", ""))
        except ValueError:
            self.close_connection = True  # an unread (e.g. chunked) body must not pass for a request
            self._error(HTTPStatus.LENGTH_REQUIRED, "Content-Length required")
            return
        if length < 0:
            self.close_connection = True
            self._error(HTTPStatus.BAD_REQUEST, f"Content-Length must be >= 0, got {length}")
            return
        if length > MAX_BODY_BYTES:
            self.close_connection = True  # do not read an oversized body
            self._error(HTTPStatus.REQUEST_ENTITY_TOO_LARGE, f"body over {MAX_BODY_BYTES} bytes")
            return
        body = self.rfile.read(length)
        backend = self.server.backend
        try:
            query_id, label = parse_answer(body, self.server.token, self.headers.get(TOKEN_HEADER))
            result = backend.submit(query_id, label, f"{backend.config.source}:web")
        except BadRequest as exc:
            self._error(exc.status, str(exc))
            return
        except ConsoleUnavailable as exc:
            self._error(HTTPStatus.SERVICE_UNAVAILABLE, str(exc))
            return
        self._json(200 if result.accepted else int(HTTPStatus.CONFLICT), {
            "accepted": result.accepted, "message": result.message,
            "feedback_count": result.feedback_count, "pair_count": result.pair_count})
