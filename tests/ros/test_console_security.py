"""The console's exposure rules: loopback bind by default, a non-loopback bind only on purpose
(flag + warning), answers only with the token, no answer from a forged Host, bounded bodies, and
no token handed to a DNS-rebinding page.

The real HTTP server (``ConsoleServer``) runs in this process over real sockets. Its backend is
a recorder of what would reach the preference node (the ``ConsoleBackend`` interface the server
is written against), so "changes nothing" is checked directly: nothing is submitted.
tests/ros/test_console.py checks the token against a real preference node; the CLI tests here
run `seqrank console` itself.
"""

from __future__ import annotations

import http.client
import json
import re
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytest.importorskip("seqrank_ros.console.console_web", reason="run `source env.sh` (the built workspace)")

from seqrank_ros.console.console_clips import ClipStore  # noqa: E402
from seqrank_ros.console.console_model import AnswerResult, ConsoleConfig, QueryBoard  # noqa: E402
from seqrank_ros.console.console_web import MAX_BODY_BYTES, ConsoleServer  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
TOKEN = "security-token-0123456789"


class RecordingBackend:
    """ConsoleBackend that records submissions instead of calling /preference/submit."""

    def __init__(self, config: ConsoleConfig) -> None:
        self.config = config
        self.board = QueryBoard()
        self.clips = ClipStore(config)
        self.submitted: list[tuple[int, int, str]] = []

    def submit(self, query_id: int, label: int, source: str) -> AnswerResult:
        self.submitted.append((query_id, label, source))
        return AnswerResult(True, "", len(self.submitted), len(self.submitted))

    def status(self) -> dict:
        return {}


@pytest.fixture
def serve():
    servers: list[ConsoleServer] = []

    def start(**config) -> tuple[ConsoleServer, RecordingBackend]:
        backend = RecordingBackend(ConsoleConfig(port=0, token=TOKEN, plot=True, **config))
        server = ConsoleServer(backend, TOKEN)
        server.serve_in_thread()
        servers.append(server)
        return server, backend

    yield start
    for server in servers:
        server.close()


def _request(port: int, method: str, path: str, body: bytes | None = None,
             headers: dict[str, str] | None = None, address: str = "127.0.0.1") -> tuple[int, dict, bytes]:
    conn = http.client.HTTPConnection(address, port, timeout=10)
    try:
        conn.request(method, path, body=body, headers=headers or {})
        res = conn.getresponse()
        return res.status, dict(res.getheaders()), res.read()
    finally:
        conn.close()


def _answer(port: int, token: str | None = TOKEN, host: str | None = None, body_token: str | None = None) -> int:
    """POST a valid answer to query 7; ``token`` in the header, ``body_token`` in the JSON."""
    headers = {"Content-Type": "application/json"}
    if token is not None:
        headers["X-Seqrank-Token"] = token
    if host is not None:
        headers["Host"] = host
    fields = {} if body_token is None else {"token": body_token}
    body = json.dumps({"query_id": 7, "label": 1, **fields}).encode()
    return _request(port, "POST", "/api/answer", body, headers)[0]


def _raw(port: int, data: bytes) -> bytes:
    """Send raw bytes, return everything the server answers before it closes or goes quiet."""
    with socket.create_connection(("127.0.0.1", port), timeout=10) as s:
        s.sendall(data)
        chunks = []
        try:
            while chunk := s.recv(65536):
                chunks.append(chunk)
                if b"\r\n\r\n" in b"".join(chunks):
                    break
        except TimeoutError:
            pass
    return b"".join(chunks)


def _this_hosts_lan_address() -> str | None:
    """A non-loopback address of this machine, if it has one (no packet is sent)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            s.connect(("10.255.255.255", 1))
            address = s.getsockname()[0]
        except OSError:
            return None
    return None if address.startswith("127.") else address


# -- binding -----------------------------------------------------------------------------------------

def test_the_default_bind_is_loopback(serve) -> None:
    assert ConsoleConfig().host == "127.0.0.1" and not ConsoleConfig().allow_remote
    server, _ = serve()
    assert server.server_address[0] == "127.0.0.1"
    lan = _this_hosts_lan_address()
    if lan is not None:  # the machine's own LAN address does not reach a loopback server
        with pytest.raises(OSError):
            socket.create_connection((lan, server.port), timeout=3).close()


@pytest.mark.parametrize("host", ["0.0.0.0", "::", "192.168.1.20", "robot-pc.lab"])
def test_a_network_bind_needs_allow_remote(host: str) -> None:
    with pytest.raises(ValueError, match="allow-remote") as info:
        ConsoleConfig(host=host)
    assert "ssh -L 8765:127.0.0.1:8765" in str(info.value)
    assert ConsoleConfig(host=host, allow_remote=True).host == host


@pytest.mark.parametrize("host", ["127.0.0.1", "127.0.0.2", "localhost", "::1"])
def test_loopback_hosts_need_no_flag(host: str) -> None:
    assert ConsoleConfig(host=host).loopback_only


def test_seqrank_console_refuses_a_network_bind_without_the_flag(ros_env) -> None:
    proc = subprocess.run([sys.executable, "-m", "seqrank_cli.main", "console", "--host", "0.0.0.0", "--port", "0"],
                          cwd=ROOT, env=ros_env, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert "--allow-remote" in proc.stderr and "not a loopback address" in proc.stderr
    assert "[console] open" not in proc.stdout  # nothing was served


def _spinning(port: int) -> bool:
    """True once the console's executor has run a callback: its poll timer (or a query from a
    preference node) replaces the board's initial message. The HTTP server answers from its own
    thread before that, so a 200 alone does not show that Ctrl-C would find the node spinning."""
    try:
        status, _, body = _request(port, "GET", "/api/query?after=0&wait=0")
    except OSError:
        return False
    return status == 200 and json.loads(body) != {"available": False, "message": QueryBoard().current()[1]}


def test_seqrank_console_warns_when_bound_to_the_network(ros_env) -> None:
    # Port 0: the console binds a free port itself and prints it (no bind-and-release race).
    proc = subprocess.Popen([sys.executable, "-m", "seqrank_cli.main", "console", "--host", "0.0.0.0",
                             "--allow-remote", "--port", "0", "--plot", "--token", TOKEN],
                            cwd=ROOT, env=ros_env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    lines: list[str] = []
    rest = ""
    try:
        while not any("from another machine" in line for line in lines):
            line = proc.stdout.readline()
            if not line:
                break
            lines.append(line)
        text = "".join(lines)
        assert "[console] WARNING: bound to 0.0.0.0" in text and "SSH tunnel" in text, text
        assert f"?token={TOKEN}" in text, text  # the URL to open from elsewhere carries the token
        port = int(re.search(r"\[console\] open http://127\.0\.0\.1:(\d+)/", text).group(1))
        # Ctrl-C once the node spins (the lines above are printed while it is still starting).
        deadline = time.monotonic() + 60
        while not _spinning(port):
            assert time.monotonic() < deadline and proc.poll() is None, f"the console never spun\n{text}"
            time.sleep(0.1)
        proc.send_signal(signal.SIGINT)
        rest, _ = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, "".join(lines) + rest


# -- answers -----------------------------------------------------------------------------------------

def test_answers_need_the_token_and_a_loopback_host(serve) -> None:
    server, backend = serve()
    port = server.port
    assert _answer(port, token=None) == 403
    assert _answer(port, token="wrong-token-0123456789") == 403
    assert _answer(port, token=TOKEN[:-1]) == 403  # a prefix is not the token
    assert _answer(port, token=None, body_token="wrong-token-0123456789") == 403
    assert _answer(port, token="wrong-token-0123456789", body_token=TOKEN) == 403  # the header wins
    assert _answer(port, host="evil.example") == 403  # DNS rebinding, with the right token even
    assert _answer(port, host=f"evil.example:{port}") == 403
    assert _answer(port, host="127.0.0.1.evil.example") == 403
    assert backend.submitted == []
    assert _answer(port) == 200  # the same request with the token and a loopback Host gets through
    assert _answer(port, host=f"localhost:{port}") == 200
    assert _answer(port, token=None, body_token=TOKEN) == 200  # the documented body field
    assert backend.submitted == [(7, 1, "console:web")] * 3


def test_a_forged_host_gets_no_page_and_no_data(serve) -> None:
    server, _ = serve()
    for path in ("/", "/static/app.js", "/api/query?after=0&wait=0", "/api/status"):
        status, _, body = _request(server.port, "GET", path, headers={"Host": "evil.example"})
        assert status == 403 and TOKEN.encode() not in body, path
        assert _request(server.port, "GET", path)[0] == 200, path


def test_bodies_are_bounded_and_checked(serve) -> None:
    server, backend = serve()
    port = server.port
    big = b"{" + b" " * MAX_BODY_BYTES + b"}"
    headers = {"X-Seqrank-Token": TOKEN, "Content-Type": "application/json"}
    assert _request(port, "POST", "/api/answer", big, headers)[0] == 413
    # Announced but not sent: refused from the header alone, without waiting for the body.
    reply = _raw(port, b"POST /api/answer HTTP/1.1\r\nHost: 127.0.0.1\r\nX-Seqrank-Token: " + TOKEN.encode()
                 + b"\r\nContent-Length: 1000000000\r\n\r\n")
    assert reply.startswith(b"HTTP/1.1 413"), reply
    reply = _raw(port, b"POST /api/answer HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Length: -5\r\n\r\n")
    assert reply.startswith(b"HTTP/1.1 400"), reply
    for chunked in (b"POST /api/answer HTTP/1.1\r\nHost: 127.0.0.1\r\nTransfer-Encoding: chunked\r\n\r\n"
                    b"5\r\nhello\r\n0\r\n\r\n",
                    b"POST /api/answer HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n"):
        assert _raw(port, chunked).startswith(b"HTTP/1.1 411"), chunked
    deep = b"[" * 30_000 + b"]" * 30_000  # under the size limit, deeper than the JSON parser's stack
    assert _request(port, "POST", "/api/answer", deep, headers)[0] == 400
    for bad in (b"\xff\xfe", b"null", b'{"query_id": 7, "label": 1e400}', b'{"query_id": 2e64, "label": 1}'):
        assert _request(port, "POST", "/api/answer", bad, headers)[0] == 400, bad
    assert backend.submitted == []
    assert _answer(port) == 200  # and the server is still up


def test_query_parameters_and_paths_are_validated(serve) -> None:
    server, _ = serve()
    for query in ("after=abc", "after=1&wait=nan", "after=1&wait=-1", "after=1&wait=1e9", "wait=inf"):
        status, _, body = _request(server.port, "GET", f"/api/query?{query}")
        assert status == 400 and "error" in json.loads(body), query
    for path in ("/static/../console_web.py", "/static/%2e%2e/console_web.py", "/static/index.html",
                 "/api/clip/1.jpg", "/api/clip/../../etc/passwd", "/etc/passwd"):
        assert _request(server.port, "GET", path)[0] == 404, path
    assert _request(server.port, "POST", "/api/query", b"{}", {"X-Seqrank-Token": TOKEN})[0] == 404


def test_every_answer_carries_the_security_headers(serve) -> None:
    server, _ = serve()
    for method, path, body in (("GET", "/", None), ("GET", "/api/status", None),
                               ("GET", "/nope", None), ("POST", "/api/answer", b"{}")):
        _, headers, _ = _request(server.port, method, path, body)
        assert headers["X-Content-Type-Options"] == "nosniff", path
        assert headers["X-Frame-Options"] == "DENY" and "frame-ancestors 'none'" in headers["Content-Security-Policy"]
        assert headers["Referrer-Policy"] == "no-referrer" and headers["Cache-Control"]
        assert "Access-Control-Allow-Origin" not in headers  # no cross-origin reads


# -- the page and its token on a network bind --------------------------------------------------------

def _page_token(port: int, path: str = "/", host: str | None = None, address: str = "127.0.0.1") -> bool:
    status, _, body = _request(port, "GET", path, headers={"Host": host} if host else {}, address=address)
    assert status == 200
    return f'content="{TOKEN}"'.encode() in body


def test_a_network_bind_hands_the_token_only_to_local_browsers_and_the_url(serve) -> None:
    server, backend = serve(host="0.0.0.0", allow_remote=True)
    port = server.port
    assert _page_token(port)  # a browser on this machine
    assert _page_token(port, host=f"localhost:{port}")
    # A DNS-rebinding page (evil.example resolving to 127.0.0.1) reaches the server, gets no token...
    assert not _page_token(port, host=f"evil.example:{port}")
    assert _answer(port, token=None, host=f"evil.example:{port}") == 403
    # ...while the printed URL (with ?token=) works from anywhere.
    assert _page_token(port, path=f"/?token={TOKEN}", host=f"robot-pc:{port}")
    assert not _page_token(port, path="/?token=wrong-token-0123456789", host=f"robot-pc:{port}")
    lan = _this_hosts_lan_address()
    if lan is not None:  # a client on another address is not trusted without the token
        assert not _page_token(port, host=f"{lan}:{port}", address=lan)
        assert _page_token(port, path=f"/?token={TOKEN}", host=f"{lan}:{port}", address=lan)
    assert backend.submitted == []
