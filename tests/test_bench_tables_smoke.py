"""Smoke runs of the Table 1 and Table 4 benchmarks and of `seqrank bench` (tiny settings;
the figures are checked for shape and consistency, never for speed)."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _seqrank(*args: str, timeout: float = 600) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "seqrank_cli.main", *args], cwd=ROOT, capture_output=True,
                          text=True, timeout=timeout)


def test_bench_efficiency_table1_matches_the_exact_derivation(tmp_path: Path) -> None:
    out = _seqrank("bench", "efficiency", "--trials", "400", "--feedback", "10", "50", "--results", str(tmp_path))
    assert out.returncode == 0, out.stderr
    payload = json.loads((tmp_path / "table1.json").read_text())
    assert (tmp_path / "table1.png").read_bytes()[:4] == b"\x89PNG"
    rows = {(r["method"], r["feedback"]): r for r in payload["rows"]}
    assert set(rows) == {(m, n) for m in ("pairwise", "sequential", "root", "insertion") for n in (10, 50)}
    for (method, n), r in rows.items():
        assert r["trials"] == 400
        if method == "pairwise":
            assert r["efficiency"] == 1.0 and r["stderr_efficiency"] == 0.0
        else:  # the comparison code agrees with the derivation within 5 standard errors
            assert abs(r["efficiency"] - r["expected_efficiency"]) < 5 * r["stderr_efficiency"]
            assert 1.0 < r["efficiency"] < r["coin_model_efficiency"] < r["best_efficiency"]
    assert rows[("root", 50)]["efficiency"] > rows[("sequential", 50)]["efficiency"] > 1.0
    assert rows[("insertion", 50)]["efficiency"] > rows[("root", 50)]["efficiency"]
    assert rows[("insertion", 10)]["paper_efficiency"] is None  # not in the paper
    assert abs(rows[("root", 10)]["paper_efficiency"] - rows[("root", 10)]["expected_efficiency"]) < 1e-9
    assert "paper" in out.stdout and "exact (ours)" in out.stdout


def test_bench_table4_grid_runs_end_to_end_on_the_sim(tmp_path: Path) -> None:
    """One seed, root with the oracle teacher, a few dozen steps: pre-training (RLHF and true
    reward), zero-shot evaluation, fine-tuning on `real` and the table, JSON and PNG."""
    tiny = ("--feedback-start 10 --feedback-interval 10 --answers-per-session 4 --feedback-budget 8 "
            "--eval-episodes 2 --final-eval-episodes 2 --dqn-learning-starts 10 --dqn-batch-size 8 "
            "--reward-model-max-epochs 5 --reward-model-hidden 16 --dqn-hidden-sizes 32 32")
    out = _seqrank("bench", "table4", "--seeds", "0", "--methods", "root", "--teachers", "oracle",
                   "--pretrain-steps", "40", "--finetune-steps", "30", "--zero-shot-episodes", "2",
                   "--extra-args", tiny, "--pretrain", str(tmp_path / "pre"), "--work", str(tmp_path / "ft"),
                   "--results", str(tmp_path / "results"))
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-3000:]
    payload = json.loads((tmp_path / "results" / "table4.json").read_text())
    assert (tmp_path / "results" / "table4.png").read_bytes()[:4] == b"\x89PNG"
    rows = {r["method"]: r for r in payload["rows"]}
    assert set(rows) == {"zero-shot root", "zero-shot true", "root", "true"}
    rlhf = rows["root"]
    assert rlhf["seeds"] == [0] and rlhf["answers"]["mean"] == 8
    assert rlhf["pairs"]["mean"] >= 8  # root gives at least a pair per answer
    assert 0.0 <= rlhf["reward_accuracy"]["mean"] <= 1.0
    for row in rows.values():
        assert 0.0 <= row["final_success_rate"]["mean"] <= 1.0 and row["final_mean_length"]["mean"] >= 1
    # The fine-tuning runs really started from the pre-trained policies and ran on `real`.
    config = json.loads((tmp_path / "ft" / "oracle_root_s0" / "metrics.json").read_text())["config"]
    assert config["profile"] == "real" and config["init"].endswith("root_s0/checkpoint.pt")
    assert config["steps"] == 30 and not config["init_replay"]
    assert payload["wall"]["total_s"] > 0 and math.isfinite(payload["wall"]["finetune_s"])
    # A second run with --reuse reads the finished runs instead of training again.
    again = _seqrank("bench", "table4", "--seeds", "0", "--methods", "root", "--teachers", "oracle",
                     "--pretrain-steps", "40", "--finetune-steps", "30", "--zero-shot-episodes", "2", "--reuse",
                     "--extra-args", tiny, "--pretrain", str(tmp_path / "pre"), "--work", str(tmp_path / "ft"),
                     "--results", str(tmp_path / "results"))
    assert again.returncode == 0 and again.stdout.count("reuse ") == 4 and "start " not in again.stdout


def test_bench_reward_learning_compares_methods_on_the_same_transitions(tmp_path: Path) -> None:
    """Without a checkpoint it collects random pushes in the sim, then every method answers."""
    out = _seqrank("bench", "reward_learning", "--replay", str(tmp_path / "none.pt"), "--collect", "300",
                   "--answers", "20", "--checkpoints", "10", "20", "--per-session", "10", "--seeds", "0",
                   "--protocols", "default", "fair", "--results", str(tmp_path))
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-3000:]
    payload = json.loads((tmp_path / "reward_learning.json").read_text())
    assert payload["transitions"] == 300 and "random pushes" in payload["source"]
    rows = {(r["protocol"], r["teacher"], r["method"], r["answers"]): r for r in payload["methods"]}
    methods = ("pairwise", "sequential", "root", "insertion")
    assert set(rows) == {(p, t, m, n) for p in ("default", "fair") for t in ("oracle", "mistake")
                         for m in methods for n in (10, 20)}
    for (_, teacher, method, n), r in rows.items():
        assert r["pairs"] >= (n if method != "pairwise" else 1)
        assert r["pairs_per_answer"] == r["pairs"] / n
        for key in ("reward_accuracy", "ordinary_accuracy"):
            assert 0.0 <= r[key] <= 1.0 or math.isnan(r[key])
        assert 0.0 <= r["bits_per_answer"] <= math.log2(3)
        assert 1.0 <= r["distinct_defenders_per_10"] <= 10.0
        if teacher == "oracle":  # a noiseless teacher and exact closure never label a pair wrongly
            assert r["wrong_pair_fraction"] == 0.0
    assert rows[("default", "oracle", "pairwise", 20)]["pairs"] == 20
    # pairwise draws a fresh defender for every answer; root keeps its running best
    assert rows[("default", "oracle", "pairwise", 20)]["distinct_defenders_per_10"] == 10.0
    assert rows[("default", "oracle", "root", 20)]["distinct_defenders_per_10"] < 10.0
    assert {r["features"] for r in payload["features"]} == {"s,a", "s,a,s'-s"}


def test_seqrank_bench_lists_benchmarks_and_refuses_unknown_names() -> None:
    helped = _seqrank("bench", "--help")
    assert helped.returncode == 0
    for name in ("efficiency", "table4", "train", "ranking"):
        assert f"  {name}" in helped.stdout
    bad = _seqrank("bench", "no-such-bench")
    assert bad.returncode == 2 and "unknown benchmark 'no-such-bench'" in bad.stderr
