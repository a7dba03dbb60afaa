"""A tiny run of every other benchmark script: it must run to the end and print its figures.

The figures are checked for presence and sanity only (finite, positive), never for speed: the
benchmarks print, the tests do not time (STYLE.md). Table 1/4, reward learning and throughput
have their own smoke tests (test_bench_tables_smoke.py, test_benchmarks_smoke.py).
"""

from __future__ import annotations

import json
import math
import re
import sys
from pathlib import Path

from tests import processes

ROOT = Path(__file__).resolve().parents[1]
BENCH = ROOT / "tests" / "benchmarks"


def _bench(name: str, *args: str, env: dict[str, str] | None = None, timeout: float = 300) -> str:
    # In its own process group: on a timeout the script's own children (recorder, player, nodes)
    # are killed with it instead of living on as orphans (tests.processes).
    out = processes.run([sys.executable, str(BENCH / f"bench_{name}.py"), *args], cwd=ROOT,
                        timeout=timeout, env=env)
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-3000:]
    return out.stdout


def _numbers(text: str) -> list[float]:
    return [float(x) for x in re.findall(r"-?\d+(?:\.\d+)?(?:e[-+]?\d+)?", text)]


def test_bench_ranking_small() -> None:
    out = _bench("ranking", "--segments", "200")
    for method in ("pairwise", "sequential", "root"):
        assert method in out
    assert "median" in out and all(math.isfinite(x) for x in _numbers(out))


def test_bench_motion_small() -> None:
    out = _bench("motion", "--pushes", "20", "--ik-solves", "20")
    assert "p99" in out and "unreachable" in out.lower()


def test_bench_optim_small() -> None:
    out = _bench("optim", "--rounds", "1", "--updates", "5", "--pairs", "40", "--segments", "20", "--epochs", "1")
    result = json.loads(out.split("RESULT ", 1)[1])
    for key in ("dqn_update_ms_plain", "dqn_update_ms_fused", "reward_train_s_plain", "reward_train_s_fused"):
        assert math.isfinite(result[key]) and result[key] > 0, result
    assert result["max_weight_diff"] < 1e-4  # the same algorithm, to float rounding


def test_bench_sim_small() -> None:
    out = _bench("sim", "--actions", "10", "--profile", "nominal")
    assert re.search(r"actions/s", out) and "physics" in out


def test_bench_sim_node_slices_small(ros_env: dict[str, str]) -> None:
    """The sim node's slices against SimArm.execute: a row per mode and round, figures positive."""
    out = _bench("sim", "--node-slices", "--actions", "4", "--rounds", "1", env=ros_env)
    rows = [line for line in out.splitlines() if "ms a sim second" in line]
    assert len(rows) == 2 and any("sim node" in r for r in rows) and any("execute" in r for r in rows)
    assert all(x > 0 for r in rows for x in _numbers(r.split(")", 1)[-1]))


def test_bench_label_store_small(tmp_path: Path) -> None:
    out = _bench("label_store", "--answers", "30", "--episodes", "20", "--dir", str(tmp_path))
    for line in ("in memory", "label store", "resume", "file size"):
        assert line in out
    assert all(math.isfinite(x) for x in _numbers(out))


def test_bench_train_tiny(tmp_path: Path) -> None:
    extra = ("--eval-episodes 2 --final-eval-episodes 2 --dqn-learning-starts 10 --dqn-batch-size 8 "
             "--dqn-hidden-sizes 32 32")
    out = _bench("train", "--seeds", "0", "--steps", "30", "--runs", "true", "--parallel", "1",
                 "--extra-args", extra, "--work", str(tmp_path / "work"), "--results", str(tmp_path / "results"))
    payload = json.loads((tmp_path / "results" / "bench_train.json").read_text())
    assert payload["table"]["true"]["runs"][0]["seed"] == 0 and "mean" in out
    assert (tmp_path / "results" / "bench_train.png").read_bytes()[:4] == b"\x89PNG"


def test_bench_finetune_tiny(tmp_path: Path) -> None:
    extra = "--dqn-learning-starts 10 --dqn-batch-size 8 --feedback-start 10 --feedback-interval 10"
    out = _bench("finetune", "--seeds", "0", "--variants", "base", "--steps", "30", "--episodes", "2",
                 "--parallel", "1", "--extra-args", extra, "--work", str(tmp_path / "work"),
                 "--results", str(tmp_path / "results"))
    rows = {r["variant"]: r for r in json.loads((tmp_path / "results" / "finetune.json").read_text())["rows"]}
    assert set(rows) == {"zero-shot", "base"} and len(rows["base"]["success"]) == 1
    assert 0.0 <= rows["base"]["success"][0] <= 1.0 and "gain" in out


def test_bench_gap_tiny(tmp_path: Path) -> None:
    out = _bench("gap", "--checkpoint", str(ROOT / "checkpoints" / "demo_nominal.pt"), "--profiles", "nominal",
                 "real_offset3", "--episodes", "1", "--results", str(tmp_path))
    rows = json.loads((tmp_path / "gap.json").read_text())["rows"]
    assert [r["profile"] for r in rows] == ["nominal", "real_offset3"]
    assert rows[1]["fields"]["obs_offset_xy"] == [0.03, 0.0] and "success" in out


def test_bench_ros_loop_tiny(tmp_path: Path, ros_env: dict[str, str]) -> None:
    out = _bench("ros_loop", "--seconds", "4", "--warmup", "3", "--pushes", "3", "--actions", "10", "--trace",
                 "--json-out", str(tmp_path / "loop.json"), env=ros_env)
    result = json.loads((tmp_path / "loop.json").read_text())
    numbers = [v for v in result.values() if isinstance(v, (int, float))]
    assert numbers and all(math.isfinite(v) for v in numbers)
    # The traced loop: the nodes' marks make whole pushes, every stage of them finite.
    stages = result["push_stages"]
    assert stages["pushes"] >= 1 and "where a push's wall time goes" in out, out
    assert all(math.isfinite(row["median_ms"]) and row["median_ms"] >= 0 for row in stages["stages"]
               if (row["from"], row["to"]) != ("policy.accepted", "motion.state")), stages


def test_bench_executors_tiny(ros_env: dict[str, str]) -> None:
    out = _bench("executors", "--messages", "200", "--rate", "200", "--rounds", "1", env=ros_env)
    result = json.loads(next(l for l in out.splitlines() if l.startswith("RESULT "))[7:])
    assert set(result) == {"events", "single", "multi"}, out
    for row in result.values():  # every message taken, a finite positive CPU figure
        assert row["lost_max"] == 0 and math.isfinite(row["cpu_ms_per_message"]) and row["cpu_ms_per_message"] > 0


def test_bench_bags_tiny(ros_env: dict[str, str]) -> None:
    out = _bench("bags", "--duration", "3", "--rate", "100", "--play-seconds", "1", env=ros_env)
    assert "msg/s" in out or "messages" in out


def test_bench_console_tiny(ros_env: dict[str, str]) -> None:
    out = _bench("console", "--queries", "1", "--segments", "1", env=ros_env)
    result = json.loads(out.strip().splitlines()[-1])
    assert set(result) == {"render", "latency"}


def test_a_finished_run_is_reused_only_for_the_same_steps_and_envs(tmp_path: Path) -> None:
    """``--reuse`` keeps a finished run only when it ran as the job would: a one-env run (or one
    from before ``--envs``, which had one env) is no answer to a two-env job."""
    from seqrank_cli.bench_jobs import Job, run_jobs
    from seqrank_core.training import TrainConfig

    assert Job(("k",), tmp_path, ["--envs", "1", "--seed", "0"], 5).envs() == 1
    assert Job(("k",), tmp_path, ["--envs", "1", "--envs=3"], 5).envs() == 3  # the last one, as argparse
    assert Job(("k",), tmp_path, ["--seed", "0"], 5).envs() == TrainConfig.envs
    for name, config in (("old", {}), ("one", {"envs": 1})):
        (tmp_path / name).mkdir()
        (tmp_path / name / "metrics.json").write_text(json.dumps({"summary": {"steps": 5}, "config": config}))
    reused = run_jobs([Job(("old",), tmp_path / "old", ["--envs", "1"], 5),
                       Job(("one",), tmp_path / "one", ["--envs", "1"], 5)], parallel=1, reuse=True)
    assert set(reused) == {("old",), ("one",)}  # nothing ran: both were reused
    # A two-env job finds no run of its kind there: it runs (a 5-push run on the toy env) and
    # replaces the one-env metrics.
    rerun = run_jobs([Job(("one",), tmp_path / "one", ["--envs", "2", "--env-factory",
                                                        "tests.core.test_dqn:PointPushEnv", "--reward", "true",
                                                        "--eval-interval", "0", "--final-eval-episodes", "1"], 5)],
                     parallel=1, reuse=True)
    assert rerun[("one",)]["config"]["envs"] == 2
