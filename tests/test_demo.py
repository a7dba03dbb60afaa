"""`seqrank demo`: the shipped pre-trained policy, the demo's parameters, its plot, and (slow) the
whole demo on a fresh run of the node suite."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from seqrank_cli import demo

ROOT = Path(__file__).resolve().parents[1]


def test_the_shipped_policy_loads_and_reaches_its_stated_success() -> None:
    """checkpoints/demo_nominal.pt is `seqrank train --steps 2000 --method root --teacher oracle
    --profile nominal --seed 0 --save-replay false --checkpoint-interval 0 --envs 1` (docs/training.md;
    one env, as every run was before ``--envs`` existed).
    Greedy, from the demo's start states (seed 1,000,000): 0.30 on nominal and 0.60 on real over
    10 episodes (0.33 and 0.57 over the demo's 30). It must load and keep that success, and stay
    short of solving `real`, or the demo would have nothing to fine-tune."""
    assert demo.DEMO_CHECKPOINT.is_file()
    assert demo.DEMO_CHECKPOINT.stat().st_size < 4 * 2**20  # small enough to ship
    from seqrank_cli.eval import evaluate_checkpoint

    nominal = evaluate_checkpoint(demo.DEMO_CHECKPOINT, "nominal", 10, 1_000_000)
    real = evaluate_checkpoint(demo.DEMO_CHECKPOINT, "real", 10, 1_000_000)
    assert nominal["success_rate"] == pytest.approx(0.30, abs=0.1)
    assert real["success_rate"] == pytest.approx(0.60, abs=0.1)
    assert real["success_rate"] <= 0.8


def test_every_demo_setting_is_a_parameter_of_its_node() -> None:
    """ROS ignores a parameter a node does not declare: a misspelt demo setting would change
    nothing and nobody would notice. `seqrank up --set` checks each name; so does this."""
    from seqrank_cli import up

    for item in (*demo.FINETUNE_SETS, *demo.WARM_START_SETS):
        up._apply_set({}, item.replace("{checkpoint}", "x.pt"))  # raises for an unknown name


def test_the_learning_curve_shows_both_evaluations(tmp_path) -> None:
    episodes = [{"episode": i, "total_steps": 10 * (i + 1), "length": 10, "success": i % 2 == 0,
                 "true_return": 1.0, "epsilon": 0.3, "reward_model_version": 1, "evaluation": False}
                for i in range(30)]
    png = tmp_path / "curve.png"
    demo.write_curve(png, episodes, 0.4, 0.7, "real")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 10_000
    demo.write_curve(tmp_path / "none.png", [], 0.4, None, "real")  # no episode, no second evaluation
    assert (tmp_path / "none.png").is_file()


def test_the_demo_refuses_bad_arguments_and_starts_nothing(tmp_path) -> None:
    for argv, why in ((["--episodes", "0"], "--episodes must be >= 1"),
                      (["--checkpoint", str(tmp_path / "none.pt")], "no policy checkpoint")):
        proc = subprocess.run([sys.executable, "-m", "seqrank_cli.main", "demo", *argv], cwd=ROOT,
                              capture_output=True, text=True, timeout=120)
        assert proc.returncode in (1, 2) and why in proc.stderr, proc.stdout + proc.stderr


@pytest.mark.slow
@pytest.mark.usefixtures("ros_env")
def test_the_demo_fine_tunes_through_the_node_suite_and_reports_both_success_rates() -> None:
    """The whole demo, short: zero-shot on real, the node suite fine-tuning from the shipped
    checkpoint with the scripted teacher, the evaluation again; demo.json, the PNG and the bag
    are there, and the time to the suite's first push is reported."""
    proc = subprocess.run([sys.executable, "-m", "seqrank_cli.main", "demo", "--duration", "60", "--episodes", "5",
                           "--port", "18765"], cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    line = next(ln for ln in proc.stdout.splitlines() if ln.startswith("[demo] first push"))
    run_json = Path(line.rsplit(" ", 1)[1])
    result = json.loads(run_json.read_text())
    assert 0.0 <= result["zero_shot"]["success_rate"] <= 1.0
    assert result["fine_tuned"] is not None and 0.0 <= result["fine_tuned"]["success_rate"] <= 1.0
    assert result["fine_tuning_pushes"] > 0 and result["answers"] > 0
    assert Path(result["learning_curve"]).is_file() and Path(result["bag"]).is_dir()
    assert result["first_push_s"] is not None  # a figure the demo prints, not a timed assert
