"""Where a push's wall time goes: event marks, off unless ``SEQRANK_TRACE`` names a folder.

With ``SEQRANK_TRACE=DIR`` in a node's environment, each ``mark(event)`` appends one line to
``DIR/<pid>.trace``: the host's CLOCK_MONOTONIC time in nanoseconds (one clock for every process
on the host, so the marks of the policy, motion and sim nodes line up) and the event's name. Unset
(the default), a mark is one test of a module global. ``python tests/benchmarks/bench_ros_loop.py
--trace`` runs the loop with it and prints the median of each stage of a push
(``bench_ros_loop.trace_stages``); docs/benchmarks.md has a table of them.

The events: ``policy.episode`` (an episode starts, with a reset), then in the order of one push
of the policy's loop:
``policy.goal`` (the goal is sent), ``motion.goal`` (the motion node's goal callback),
``policy.accepted``, ``motion.execute``, ``motion.state`` (joints and a block pose taken after
the goal are in), ``motion.planned``, ``motion.message`` (the trajectory message is built),
``motion.sent``, ``sim.trajectory`` (the sim took it), ``sim.burst`` (each burst of physics,
fast_burst), ``sim.publish`` (each publish of /clock and the state topics), ``motion.joints``
(each joint state the motion node's executor hands to its callback), ``motion.arrived``
(the wait for the arm ended: it arrived and settled, or the push failed), ``motion.succeeded``, ``policy.result``, ``policy.poses`` (poses
taken after the push), ``policy.observed`` (the learner took the transition).
"""

from __future__ import annotations

import os
import time

_folder = os.environ.get("SEQRANK_TRACE") or None
_file = None


def mark(event: str) -> None:
    """Append ``event`` with the monotonic time now, when tracing is on."""
    global _file
    if _folder is None:
        return
    if _file is None:
        _file = open(os.path.join(_folder, f"{os.getpid()}.trace"), "a", buffering=1)
    _file.write(f"{time.monotonic_ns()} {event}\n")
