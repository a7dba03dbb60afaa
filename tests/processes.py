"""Processes the tests start: each in its own process group, stopped together with its group.

A test that starts a node, a player or a benchmark script starts it through :func:`start` or
:func:`run`: the process is the leader of a new session (``start_new_session=True``), so it and
everything it starts in turn (a benchmark's recorder and player, a launcher's nodes) can be
signalled at once with ``os.killpg``. :func:`stop` asks the group to stop (SIGINT), waits, and
SIGKILLs whatever of the group is left; :func:`run` is ``subprocess.run`` that, on a timeout,
kills the whole group instead of the direct child only (``subprocess.run`` leaves grandchildren
running, which is how a benchmark's player outlived its test).

conftest.py adds the net under it: every process a test body started that is still running after
the test's teardown is killed (the test errors if it had passed), and the session fails if any
process it started is still alive at its end (:func:`descendants`; the pytest process is made a
child subreaper, so an orphaned grandchild is re-parented to it and still counts).
"""

from __future__ import annotations

import os
import signal
import subprocess
import time
from dataclasses import dataclass

#: Seconds a process gets to exit after the signal before its group is killed.
STOP_TIMEOUT = 15.0


def start(cmd: list[str], **popen_kwargs) -> subprocess.Popen:
    """``subprocess.Popen(cmd, ...)`` as the leader of a new process group."""
    popen_kwargs.setdefault("start_new_session", True)
    return subprocess.Popen(cmd, **popen_kwargs)


def kill_group(proc: subprocess.Popen, sig: int = signal.SIGKILL) -> None:
    """Send ``sig`` to the process group ``proc`` leads (nothing if it is gone)."""
    try:
        os.killpg(proc.pid, sig)
    except (ProcessLookupError, PermissionError):
        pass


def stop(proc: subprocess.Popen, timeout: float = STOP_TIMEOUT, sig: int = signal.SIGINT):
    """Stop ``proc`` and its group: ``sig`` to the group, up to ``timeout`` s for ``proc`` to exit,
    then SIGKILL to the group. Returns ``proc.communicate()``'s output (None without pipes).

    The group is killed at the end in every case: what ``proc`` started and left behind would
    otherwise run on as an orphan.
    """
    if proc.poll() is None:
        kill_group(proc, sig)
    try:
        out, _ = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        kill_group(proc)
        out, _ = proc.communicate()
    kill_group(proc)
    return out


def run(cmd: list[str], timeout: float, **kwargs) -> subprocess.CompletedProcess:
    """``subprocess.run(cmd, capture_output=True, text=True, timeout=...)`` in a new process
    group; on a timeout the whole group is killed before TimeoutExpired is raised, and what the
    command left running in its group when it exited is killed too."""
    kwargs.setdefault("capture_output", True)
    kwargs.setdefault("text", True)
    if kwargs.pop("capture_output"):
        kwargs.setdefault("stdout", subprocess.PIPE)
        kwargs.setdefault("stderr", subprocess.PIPE)
    proc = start(cmd, **kwargs)
    try:
        out, err = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired as exc:
        kill_group(proc)
        out, err = proc.communicate()
        raise subprocess.TimeoutExpired(cmd, timeout, output=out, stderr=err) from exc
    except BaseException:  # KeyboardInterrupt, a failing test's teardown: leave nothing behind
        kill_group(proc)
        proc.wait()
        raise
    finally:
        kill_group(proc)
    return subprocess.CompletedProcess(cmd, proc.returncode, out, err)


# ---------------------------------------------------------------------------- the process tree
@dataclass(frozen=True)
class ProcInfo:
    pid: int
    ppid: int
    pgid: int
    start: int  # clock ticks after boot: with the pid, identifies the process across pid reuse
    state: str
    cmdline: str

    @property
    def key(self) -> tuple[int, int]:
        return self.pid, self.start


def _read(pid: int) -> ProcInfo | None:
    try:
        with open(f"/proc/{pid}/stat", "rb") as f:
            stat = f.read().decode(errors="replace")
        with open(f"/proc/{pid}/cmdline", "rb") as f:
            cmdline = f.read().replace(b"\0", b" ").decode(errors="replace").strip()
    except OSError:  # gone meanwhile, or not ours to read
        return None
    # "pid (comm) state ppid pgrp ..." where comm may hold spaces and parentheses.
    fields = stat[stat.rindex(")") + 2:].split()
    return ProcInfo(pid, int(fields[1]), int(fields[2]), int(fields[19]), fields[0], cmdline)


def descendants(root: int | None = None) -> dict[tuple[int, int], ProcInfo]:
    """Every live (not zombie) process below ``root`` (default: this process), by (pid, start)."""
    root = os.getpid() if root is None else root
    children: dict[int, list[ProcInfo]] = {}
    for name in os.listdir("/proc"):
        if name.isdigit():
            info = _read(int(name))
            if info is not None:
                children.setdefault(info.ppid, []).append(info)
    found: dict[tuple[int, int], ProcInfo] = {}
    todo = [root]
    while todo:
        for info in children.get(todo.pop(), []):
            if info.key not in found:
                todo.append(info.pid)
                if info.state not in ("Z", "X"):
                    found[info.key] = info
    return found


def alive(procs: dict[tuple[int, int], ProcInfo]) -> dict[tuple[int, int], ProcInfo]:
    """Those of ``procs`` still running (same pid and start time, not a zombie)."""
    left = {}
    for key, info in procs.items():
        now = _read(info.pid)
        if now is not None and now.start == info.start and now.state not in ("Z", "X"):
            left[key] = info
    return left


def wait_gone(procs: dict[tuple[int, int], ProcInfo], timeout: float) -> dict[tuple[int, int], ProcInfo]:
    """Give processes that are exiting up to ``timeout`` s to finish; returns those still alive."""
    deadline = time.monotonic() + timeout
    left = alive(procs)
    while left and time.monotonic() < deadline:
        time.sleep(0.05)
        left = alive(left)
    return left


def kill_all(procs: dict[tuple[int, int], ProcInfo]) -> None:
    """SIGKILL each process and the process group it leads (never this process's own group)."""
    own_group = os.getpgrp()
    for info in alive(procs).values():
        try:
            if info.pgid != own_group and info.pgid == info.pid:
                os.killpg(info.pgid, signal.SIGKILL)
            os.kill(info.pid, signal.SIGKILL)
        except (ProcessLookupError, PermissionError):
            pass


def describe(procs: dict[tuple[int, int], ProcInfo]) -> str:
    return "\n".join(f"  pid {p.pid} (parent {p.ppid}, group {p.pgid}): {p.cmdline[:300]}"
                     for p in sorted(procs.values(), key=lambda p: p.pid))
