"""Fast DDS's shared memory left behind by dead processes: ``clean_zombies``.

Every node's DDS participant keeps ports and segments in /dev/shm. A process that dies without
closing them (a SIGKILL, a crash, and in practice also many clean exits: one run of
``tests/benchmarks/bench_ros_loop.py``, whose nodes stop on SIGINT, left 6 ports and 10 segments)
leaves them there, and they pile up. Delivery on the host then slows: with 1,461 such files a
test's 40 joint states took 9.6 s instead of well under 1 s, and a probe saw the arm's state
seconds late. ``fastdds shm clean`` removes the ones no live process holds (their owners lock
them), so it is safe beside running nodes.

Pure (no rclpy): the launcher calls it before its nodes start, after one dies, and after they
stop; the test session before and after its run.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path


def _fastdds() -> str | None:
    """The ``fastdds`` tool next to this interpreter (the venv's), else the one on PATH."""
    beside = Path(sys.executable).parent / "fastdds"
    return str(beside) if beside.is_file() else shutil.which("fastdds")


def clean_zombies(timeout: float = 60.0) -> str | None:
    """Remove the zombie Fast DDS ports and segments of this host; what it removed, as
    ``fastdds shm clean`` says it (e.g. "6 zombie ports cleaned, 10 zombie segments cleaned"),
    "" when there were none, or None when the tool is missing or failed (which changes nothing)."""
    exe = _fastdds()
    if exe is None:
        return None
    try:
        done = subprocess.run([exe, "shm", "clean"], capture_output=True, text=True, timeout=timeout, check=False)
    except (OSError, subprocess.SubprocessError):
        return None
    if done.returncode != 0:
        return None
    cleaned = [line.strip() for line in done.stdout.splitlines()
               if "zombie" in line and not line.strip().startswith("0 ")]
    return ", ".join(cleaned)
