"""seqrank_ros.trace (SEQRANK_TRACE) and bench_ros_loop's reading of it: where a push's wall
time goes, stage by stage. The marks of a real loop are read in tests/test_bench_scripts_smoke.py
(bench_ros_loop --trace)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "tests" / "benchmarks"))


def test_marks_are_written_only_when_tracing_is_on(tmp_path: Path) -> None:
    code = "from seqrank_ros import trace; trace.mark('policy.goal'); trace.mark('motion.goal')"
    env_on = {**__import__("os").environ, "SEQRANK_TRACE": str(tmp_path)}
    subprocess.run([sys.executable, "-c", code], check=True, env=env_on)
    (path,) = tmp_path.glob("*.trace")
    lines = [line.split(" ") for line in path.read_text().splitlines()]
    assert [name for _t, name in lines] == ["policy.goal", "motion.goal"]
    assert int(lines[0][0]) <= int(lines[1][0])  # monotonic nanoseconds
    env_off = {k: v for k, v in env_on.items() if k != "SEQRANK_TRACE"}
    off = tmp_path / "off"
    off.mkdir()
    subprocess.run([sys.executable, "-c", code], check=True, env=env_off, cwd=off)
    assert not list(off.iterdir()) and len(list(tmp_path.glob("*.trace"))) == 1


def _push(t0: int, ms: dict[str, float], bursts: int = 3) -> list[tuple[int, str]]:
    """One push's marks from t0 (ns), each event at the given ms after t0."""
    events = [(t0 + int(v * 1e6), k) for k, v in ms.items()]
    first, last = ms["sim.trajectory"] + 1.0, ms["sim.trajectory"] + 6.0
    events += [(t0 + int((first + i * (last - first) / (bursts - 1)) * 1e6), "sim.burst") for i in range(bursts)]
    events.append((t0 + int((last + 0.5) * 1e6), "sim.publish"))
    events.append((t0 + int((last + 1.2) * 1e6), "motion.joints"))
    return events


PUSH_MS = {"policy.goal": 0.0, "motion.goal": 0.5, "policy.accepted": 1.0, "motion.execute": 0.9,
           "motion.state": 3.0, "motion.planned": 4.5, "motion.message": 5.5, "motion.sent": 6.0,
           "sim.trajectory": 8.0, "motion.arrived": 16.0, "motion.succeeded": 16.1, "policy.result": 17.0,
           "policy.poses": 17.2, "policy.observed": 19.0}


def test_stages_of_pushes_from_their_marks() -> None:
    from bench_ros_loop import STAGES, read_trace, trace_stages  # noqa: F401

    events = []
    for i in range(6):  # pushes every 20 ms; the sim publishes also between them
        events += _push(i * 20_000_000, PUSH_MS)
        events.append((i * 20_000_000 + 12_000_000, "sim.publish"))
    # An episode's end: the push before the reset is not counted, nor one that never arrived.
    events.append((120_000_000, "policy.episode"))
    broken = dict(PUSH_MS)
    del broken["motion.arrived"]
    events += _push(130_000_000, broken) + _push(150_000_000, PUSH_MS) + [(170_000_000, "policy.goal")]
    got = trace_stages(sorted(events), skip=1)
    # 7 pushes end with a next goal (not the 6th: a reset came first). The first is skipped as
    # start-up and the 7th never arrived: pushes 2 to 5 and the 8th are counted.
    assert got["pushes"] == 5
    assert got["push_ms_median"] == pytest.approx(20.0)
    by_stage = {(r["from"], r["to"]): r["median_ms"] for r in got["stages"]}
    assert [tuple(s) for s in by_stage] == list(STAGES)
    assert by_stage[("policy.accepted", "motion.state")] == pytest.approx(2.0)
    assert by_stage[("sim.burst.first", "sim.burst.last")] == pytest.approx(5.0)
    assert by_stage[("sim.burst.last", "sim.publish.after")] == pytest.approx(0.5)
    assert by_stage[("sim.publish.after", "motion.joints.after")] == pytest.approx(0.7)
    assert by_stage[("motion.joints.after", "motion.arrived")] == pytest.approx(0.8)
    assert by_stage[("policy.observed", "policy.goal.next")] == pytest.approx(1.0)


def test_trace_files_are_read_in_time_order(tmp_path: Path) -> None:
    from bench_ros_loop import read_trace

    (tmp_path / "1.trace").write_text("300 motion.goal\n100 policy.goal\n")
    (tmp_path / "2.trace").write_text("200 sim.publish\n")
    assert read_trace(tmp_path) == [(100, "policy.goal"), (200, "sim.publish"), (300, "motion.goal")]
