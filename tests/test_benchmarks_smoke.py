"""Smoke tests of the benchmark scripts: the real script with tiny settings, figures checked for
shape only (finite, positive), never for speed (STYLE.md: benchmarks print, tests do not time)."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
BENCH_THROUGHPUT = ROOT / "tests" / "benchmarks" / "bench_throughput.py"

#: Figures bench_throughput.py reports per part (peak_rss_mib_<node> for each node of the suite).
THROUGHPUT_FIGURES = {
    "sim": {"in_process_actions_per_s"},
    "loop": {"ros_loop_actions_per_s", "ratio_ros_over_in_process"},
    "full_loop": {"full_loop_actions_per_s", "ratio_full_loop_over_in_process"},
    "planning": {"planning_ms_p50", "planning_ms_p99"},
    "reward": {"reward_update_s_median", "reward_update_s_p90", "reward_epoch_ms_median"},
    "dqn": {"dqn_update_ms_median", "dqn_update_ms_p99", "dqn_update_ms_mean", "dqn_relabel_ms_median"},
    "nodes": {f"peak_rss_mib_{n}" for n in ("sim", "motion", "policy", "preference", "teacher", "recorder")},
    "trainer": {"peak_rss_mib_trainer"},
}


def _run_throughput(tmp_path: Path, parts: list[str] | None, env: dict[str, str] | None = None) -> dict:
    cmd = [sys.executable, str(BENCH_THROUGHPUT), "--quick", "--out", str(tmp_path)]
    if parts:
        cmd += ["--parts", *parts]
    out = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=600, env=env)
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-3000:]
    result = json.loads((tmp_path / "throughput.json").read_text())
    assert (tmp_path / "throughput.png").stat().st_size > 0
    expected = set().union(*(THROUGHPUT_FIGURES[p] for p in parts or THROUGHPUT_FIGURES))
    figures = result["figures"]
    assert expected <= set(figures), sorted(expected - set(figures))
    bad = {k: v for k, v in figures.items() if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0)}
    assert not bad, bad
    for key in ("loadavg_start", "loadavg_end"):
        assert len(result["machine"][key]) == 3
    for name in figures:  # each figure appears in the printed table
        assert name in out.stdout
    return result


def test_bench_throughput_quick_core_parts(tmp_path: Path) -> None:
    """The non-ROS parts (sim, planning, reward model, DQN) report finite positive figures."""
    result = _run_throughput(tmp_path, ["sim", "planning", "reward", "dqn"])
    reward = result["parts"]["reward"]
    assert reward["pairs"] >= reward["answers"] > 0  # root augmentation: at least a pair per answer
    assert result["parts"]["dqn"]["replay_size"] == result["parts"]["dqn"]["replay_capacity"]


@pytest.mark.slow
def test_bench_throughput_quick_all_parts(tmp_path: Path, ros_env: dict[str, str]) -> None:
    """Every part, the ROS loop and the `seqrank up` suite included (about a minute)."""
    result = _run_throughput(tmp_path, None, env=ros_env)
    nodes = result["parts"]["nodes"]
    assert nodes["respawns"] == 0
    assert nodes["steps"] > 0
    # The full loop is every node of the suite but the console, each a process of its own.
    assert set(result["parts"]["full_loop"]["cpu_percent_of_one_core"]) == {
        "sim", "motion", "policy", "preference", "teacher", "recorder"}
