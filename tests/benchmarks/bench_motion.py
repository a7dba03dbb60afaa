"""Benchmark of the UR-5 push planner: planning time per push (median, p99) and what it yields.

Chains pushes like an episode does (each push starts from the joints where the previous one
ended, episodes restart at HOME_Q), blocks uniform over the sim's spawn rectangle around
WORKSPACE_CENTER, random heading bins. Prints figures; asserts nothing. Wall time is what a
caller waits (it includes the time the process is preempted on a loaded machine); CPU time is
the process's own, the better figure to compare code on a shared machine.

    .venv/bin/python tests/benchmarks/bench_motion.py --pushes 1000
    seqrank bench motion --baseline REV [--rounds 4] [--pushes 250]   # this tree against REV

``--baseline`` checks REV out in a temporary git worktree and alternates runs of the same pushes
on REV and on this tree (a planner from before ``plan_push`` added its own pre-push margin is
given ``distance + prepush_margin``, so both plan the same pushes).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

# Run from anywhere; a --baseline worker imports another checkout (SEQRANK_BENCH_ROOT).
REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, os.environ.get("SEQRANK_BENCH_ROOT") or str(REPO))

from seqrank_core.motion import MotionConfig, PushPlanner, UnreachableError  # noqa: E402
from seqrank_core.robot import HOME_Q, WORKSPACE_CENTER  # noqa: E402

SPAWN_X = (-0.2, 0.2)
SPAWN_Y = (-0.1, 0.3)


def _percentiles(values_s: list[float]) -> str:
    ms = np.asarray(values_s) * 1e3
    return (f"median {np.median(ms):7.2f} ms   p99 {np.percentile(ms, 99):7.2f} ms   "
            f"max {np.max(ms):7.2f} ms")


def plan_pushes(planner: PushPlanner, rng: np.random.Generator, pushes: int, episode_length: int,
                distance: float) -> dict[str, Any]:
    """Plan ``pushes`` chained pushes (see the module docstring): the planning seconds of each
    (unreachable ones included), trajectory durations and sample counts, and the failure count."""
    cx, cy = WORKSPACE_CENTER
    plan_s: list[float] = []
    plan_cpu_s: list[float] = []
    durations, samples, failures = [], [], 0
    q = np.array(HOME_Q)
    for i in range(pushes):
        if i % episode_length == 0:
            q = np.array(HOME_Q)
        block = np.array([cx + rng.uniform(*SPAWN_X), cy + rng.uniform(*SPAWN_Y)])
        heading = int(rng.integers(8))
        start, cpu = time.perf_counter(), time.process_time()
        try:
            traj = planner.plan_push(q, block, heading, distance)
        except UnreachableError:
            failures += 1
            plan_s.append(time.perf_counter() - start)
            plan_cpu_s.append(time.process_time() - cpu)
            continue
        plan_s.append(time.perf_counter() - start)
        plan_cpu_s.append(time.process_time() - cpu)
        durations.append(traj.duration)
        samples.append(len(traj.t))
        q = traj.q[-1]
    return {"plan_s": plan_s, "plan_cpu_s": plan_cpu_s, "durations": durations, "samples": samples,
            "failures": failures}


def _adds_margin(planner: PushPlanner) -> bool:
    """Whether this planner's ``plan_push`` adds ``prepush_margin`` to the distance itself."""
    pts = planner.push_points(np.array(WORKSPACE_CENTER), 0, 0.05)
    return bool(np.linalg.norm(pts["push_end"] - pts["prepush"]) > 0.05 + 1e-9)


def _worker(pushes: int, seed: int, distance: float) -> dict[str, list[float]]:
    planner = PushPlanner(MotionConfig())
    if not _adds_margin(planner):
        distance += planner.config.prepush_margin
    for _ in range(5):  # warm-up
        planner.plan_push(np.array(HOME_Q), np.array(WORKSPACE_CENTER), 0, distance)
    r = plan_pushes(planner, np.random.default_rng(seed), pushes, 10, distance)
    return {"wall": r["plan_s"], "cpu": r["plan_cpu_s"]}


def compare_with(rev: str, rounds: int, pushes: int, distance: float) -> int:
    """Alternate ``rounds`` runs of the same chained pushes on ``rev`` and on this tree."""
    tmp = Path(tempfile.mkdtemp(prefix="seqrank-baseline-"))
    tree = tmp / "tree"
    subprocess.run(["git", "-C", str(REPO), "worktree", "add", "--detach", str(tree), rev],
                   check=True, capture_output=True)
    times: dict[str, dict[str, list[float]]] = {rev: {"wall": [], "cpu": []},
                                               "this tree": {"wall": [], "cpu": []}}
    try:
        for r in range(rounds):
            for name, root in ((rev, tree), ("this tree", REPO)):
                out = subprocess.run(
                    [sys.executable, __file__, "--worker", "--pushes", str(pushes), "--seed",
                     str(r + 1), "--distance", str(distance)],
                    env={**os.environ, "SEQRANK_BENCH_ROOT": str(root)}, check=True,
                    capture_output=True, text=True).stdout
                got = json.loads(out.strip().splitlines()[-1])
                for key in ("wall", "cpu"):
                    times[name][key] += got[key]
    finally:
        subprocess.run(["git", "-C", str(REPO), "worktree", "remove", "--force", str(tree)],
                       check=False, capture_output=True)
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"plan_push, {rounds} alternating runs of {pushes} chained pushes each "
          f"(load average {load:.2f} at the end)")
    for key in ("wall", "cpu"):
        for name in (rev, "this tree"):
            print(f"  {key:4s} {name[:12]:>12s}: {_percentiles(times[name][key])}")
        ratio = np.median(times["this tree"][key]) / np.median(times[rev][key])
        print(f"  {key:4s} median ratio this tree / {rev[:12]}: {ratio:.3f}")
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pushes", type=int, default=500, help="pushes to plan")
    parser.add_argument("--episode-length", type=int, default=10,
                        help="pushes chained before restarting from HOME_Q")
    parser.add_argument("--distance", type=float, default=0.05,
                        help="block travel per push [m] (the planner adds its pre-push margin)")
    parser.add_argument("--ik-solves", type=int, default=2000, help="single IK solves to time")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--baseline", metavar="REV", help="compare with git revision REV")
    parser.add_argument("--rounds", type=int, default=4, help="alternating runs with --baseline")
    parser.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.worker:
        print(json.dumps(_worker(args.pushes, args.seed, args.distance)))
        return 0
    if args.baseline:
        return compare_with(args.baseline, args.rounds, args.pushes, args.distance)

    rng = np.random.default_rng(args.seed)
    t0 = time.perf_counter()
    planner = PushPlanner(MotionConfig())
    print(f"planner construction (URDF load): {(time.perf_counter() - t0) * 1e3:.1f} ms")
    planner.plan_push(np.array(HOME_Q), np.array(WORKSPACE_CENTER), 0, args.distance)  # warm-up

    planned = plan_pushes(planner, rng, args.pushes, args.episode_length, args.distance)
    plan_s, durations, samples, failures = (planned[k] for k in ("plan_s", "durations", "samples", "failures"))

    kin = planner.kinematics
    ik_s = []
    q_prev = np.array(HOME_Q)
    for _ in range(args.ik_solves):  # warm-started, ~2 cm steps: the planner's inner loop
        target = kin.tip_position(q_prev) + np.append(rng.normal(0.0, 0.012, 2), 0.0)
        start = time.perf_counter()
        try:
            q_prev = kin.ik(target, q_prev)
        except UnreachableError:
            q_prev = np.array(HOME_Q)
        ik_s.append(time.perf_counter() - start)
        if np.linalg.norm(kin.tip_position(q_prev)[:2] - np.array(WORKSPACE_CENTER)) > 0.2:
            q_prev = np.array(HOME_Q)

    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"load average {load:.2f} on {os.cpu_count()} cpus")
    print(f"plan_push x{args.pushes} (distance {args.distance} m), wall: {_percentiles(plan_s)}")
    print(f"plan_push x{args.pushes} (distance {args.distance} m), cpu:  "
          f"{_percentiles(planned['plan_cpu_s'])}")
    print(f"  unreachable: {failures}/{args.pushes}")
    if durations:
        print(f"  trajectory duration: median {np.median(durations):.2f} s, "
              f"range {np.min(durations):.2f}-{np.max(durations):.2f} s; "
              f"samples median {int(np.median(samples))}")
    print(f"ik (warm start, 2 cm step) x{args.ik_solves}: {_percentiles(ik_s)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
