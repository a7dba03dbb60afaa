"""Run ``seqrank train`` subprocesses a few at a time (shared by the bench_train and bench_table4
scripts of ``seqrank bench``; in the package, so the benchmarks do not depend on each other's files).

Each job writes ``<out>/metrics.json``; with ``reuse`` a job whose metrics.json already exists
for the same number of steps and envs is read instead of rerun, so an interrupted grid resumes.
"""

from __future__ import annotations

import json
import os
import shlex
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]


@dataclass(frozen=True)
class Job:
    """One ``seqrank train`` run: a key for the results, its output folder and its flags."""

    key: tuple[Any, ...]
    out: Path
    args: list[str]
    steps: int

    def envs(self) -> int:
        """The training envs the job runs: its last ``--envs`` (as argparse reads it), else
        ``TrainConfig``'s default."""
        given = None
        for i, arg in enumerate(self.args):
            if arg == "--envs" and i + 1 < len(self.args):
                given = self.args[i + 1]
            elif arg.startswith("--envs="):
                given = arg.split("=", 1)[1]
        if given is not None:
            return int(given)
        from seqrank_core.training import TrainConfig

        return TrainConfig.envs

    def finished(self) -> dict[str, Any] | None:
        """The metrics of this job's run in ``out`` when one has finished with the same steps and
        envs (a run from before ``--envs`` existed had one env), else None."""
        path = self.out / "metrics.json"
        if not path.exists():
            return None
        m = json.loads(path.read_text())
        same = m["summary"].get("steps") == self.steps and m["config"].get("envs", 1) == self.envs()
        return m if same else None

    def command(self) -> list[str]:
        return ["nice", sys.executable, "-m", "seqrank_cli.main", "train", "--steps", str(self.steps),
                "--out", str(self.out), "--no-progress", "--torch-threads", "1", *self.args]


def run_jobs(jobs: list[Job], parallel: int, reuse: bool = False) -> dict[tuple[Any, ...], dict[str, Any]]:
    """Run every job, ``parallel`` at a time; their metrics.json by key (failed jobs are left
    out and reported)."""
    pending, results = [], {}
    for job in jobs:
        if reuse and (m := job.finished()) is not None:
            print(f"reuse {job.key}: {job.out / 'metrics.json'}", flush=True)
            results[job.key] = m
            continue
        pending.append(job)
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    running: dict[tuple[Any, ...], tuple[Job, subprocess.Popen[bytes], float, Any]] = {}
    while pending or running:
        while pending and len(running) < parallel:
            job = pending.pop(0)
            job.out.mkdir(parents=True, exist_ok=True)
            log = open(job.out / "train.log", "wb")  # noqa: SIM115 -- closed when the job ends
            print(f"start {job.key}: {shlex.join(job.command())}", flush=True)
            proc = subprocess.Popen(job.command(), cwd=ROOT, env=env, stdout=log, stderr=subprocess.STDOUT)
            running[job.key] = (job, proc, time.perf_counter(), log)
        time.sleep(1.0)
        for key, (job, proc, t0, log) in list(running.items()):
            if proc.poll() is None:
                continue
            log.close()
            del running[key]
            if proc.returncode != 0:
                print(f"FAILED {key} (rc {proc.returncode}); see {job.out / 'train.log'}", flush=True)
                continue
            results[key] = json.loads((job.out / "metrics.json").read_text())
            s = results[key]["summary"]
            print(f"done  {key}: success {s['final_success_rate']:.2f}, "
                  f"wall {s['wall_time_s']:.0f} s (process {time.perf_counter() - t0:.0f} s)", flush=True)
    return results
