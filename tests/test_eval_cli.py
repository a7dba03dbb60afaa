"""`seqrank eval`: a checkpoint's greedy success on a profile, from fixed start states (real sim)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np

from seqrank_core.dqn import DQNAgent, DQNConfig

ROOT = Path(__file__).resolve().parents[1]


def _eval(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "seqrank_cli.main", "eval", *args], cwd=ROOT,
                          capture_output=True, text=True, timeout=300)


def test_eval_reports_the_same_figures_for_the_same_start_states(tmp_path: Path) -> None:
    path = tmp_path / "agent.pt"
    DQNAgent(10, 8, DQNConfig(hidden_sizes=(16,)), rng=np.random.default_rng(3)).save(path)
    runs = [_eval(str(path), "--profile", profile, "--episodes", "1", "--seed", "7", "--json")
            for profile in ("real", "real")]
    for r in runs:
        assert r.returncode == 0, r.stderr
    first, again = (json.loads(r.stdout.strip().splitlines()[-1]) for r in runs)
    assert first == again  # fixed start states, greedy policy
    assert first["episodes"] == 1 and first["profile"] == "real"
    assert 0.0 <= first["success_rate"] <= 1.0 and first["mean_length"] >= 1


def test_eval_refuses_a_missing_checkpoint_or_profile(tmp_path: Path) -> None:
    missing = _eval(str(tmp_path / "none.pt"))
    assert missing.returncode == 1 and "no checkpoint" in missing.stderr
    path = tmp_path / "agent.pt"
    DQNAgent(10, 8, DQNConfig(hidden_sizes=(8,))).save(path)
    bad = _eval(str(path), "--profile", "moon")
    assert bad.returncode == 1 and "unknown profile" in bad.stderr
    assert _eval(str(path), "--episodes", "0").returncode == 2
