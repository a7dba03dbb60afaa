"""A node process whose teardown hangs still ends (node_utils.arm_exit_watchdog).

Destroying the last node deletes Fast DDS's participant, which can deadlock for good in this
stack when a discovery callback is in flight (see arm_exit_watchdog). The stand-in node here
never returns from destroy_node; after SIGINT the process must end by itself, with exit code 1
and every thread's traceback on stderr, instead of hanging.
"""

from __future__ import annotations

import signal
import subprocess
import sys
from pathlib import Path

import pytest

from tests import processes

pytestmark = pytest.mark.usefixtures("ros_env")

NODE = str(Path(__file__).with_name("_stuck_teardown_node.py"))


def test_a_node_whose_teardown_hangs_ends_with_its_tracebacks(ros_env) -> None:
    proc = processes.start([sys.executable, NODE], env=ros_env, stdout=subprocess.PIPE,
                           stderr=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "READY", proc.stderr.read()
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=120)  # a guard: the watchdog fires after 2 s
    finally:
        processes.stop(proc)
    assert "CLOSED" in out, out + err  # close() ran before the teardown hung
    assert proc.returncode == 1, (proc.returncode, err[-3000:])
    assert "Timeout" in err and "destroy_node" in err, err[-3000:]
