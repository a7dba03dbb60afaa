"""Benchmark of the MuJoCo push env: push actions per second on one core, physics steps per action.

Run: ``seqrank bench sim [--actions 200] [--rounds 3] [--profile nominal] [--no-legacy]``, or
``seqrank bench sim --baseline REV [--rounds 5] [--actions 120]`` to compare this tree with a
git revision (checked out in a temporary worktree) push for push, CPU time per push.
It prints figures (no asserts): the in-process rate of env steps with a random/greedy policy mix
(median over rounds), the split between planning (Pinocchio IK + Ruckig) and physics (MuJoCo +
follower), the MuJoCo steps each action takes, simulated seconds per action, the raw MuJoCo step
rate of the scene, and how much of that raw rate a push gets.

``seqrank bench sim --node-slices [--actions 150] [--rounds 2]`` times a push's physics as the
sim node steps it as fast as possible (``sim_node.slice_steps``: bursts of ``fast_burst`` through
the trajectory and the hold after it) against ``SimArm.execute`` (the in-process env), on the
same planned pushes, alternating round by round: ms and sim seconds a push, ms a sim second.

``legacy`` rows run the same pushes with the physics settings before the speed work
(``SceneConfig(block_sleep=False, early_settle=False)``: the block never sleeps, every settle
lasts the full 0.2 s), interleaved round by round with the defaults so that both see the same
machine load. The machine is shared: compare rows of one run, not across runs.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

# A --baseline worker imports the code of another checkout (SEQRANK_BENCH_ROOT).
REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, os.environ.get("SEQRANK_BENCH_ROOT") or str(REPO))

import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from sim import OBS_NAMES, make_env  # noqa: E402
from sim.arm import SimArm  # noqa: E402
from sim.scene import SceneConfig  # noqa: E402


def _legacy() -> SceneConfig | None:
    try:
        return SceneConfig(block_sleep=False, early_settle=False)
    except TypeError:  # a --baseline checkout from before these settings
        return None


def _greedy(obs: np.ndarray) -> int:
    dx, dy = obs[OBS_NAMES.index("dx")], obs[OBS_NAMES.index("dy")]
    return int(round(math.atan2(dy, dx) / (math.pi / 4))) % 8


def bench_env(profile: str, actions: int, seed: int, scene: SceneConfig | None = None) -> dict[str, float]:
    """Run ``actions`` env steps (epsilon-greedy, eps 0.3) and time planning and physics apart."""
    env = make_env(profile, seed=seed, scene=scene)
    rng = np.random.default_rng(seed)
    plan_time = 0.0
    plan = env.planner.plan_push

    def timed_plan(*args, **kwargs):  # type: ignore[no-untyped-def]
        nonlocal plan_time
        t0 = time.perf_counter()
        try:
            return plan(*args, **kwargs)
        finally:
            plan_time += time.perf_counter() - t0

    env.planner.plan_push = timed_plan  # type: ignore[method-assign]
    obs, _ = env.reset()
    physics_steps, executed, episodes, successes = 0, 0, 0, 0
    step_wall: list[float] = []
    t0 = time.perf_counter()
    for _ in range(actions):
        action = int(rng.integers(8)) if rng.random() < 0.3 else _greedy(obs)
        s0 = time.perf_counter()
        obs, _, terminated, truncated, info = env.step(action)
        step_wall.append(time.perf_counter() - s0)
        physics_steps += info["physics_steps"]
        executed += info["executed"]
        if terminated or truncated:
            episodes += 1
            successes += info["success"]
            obs, _ = env.reset()
    wall = time.perf_counter() - t0
    timestep = env.arm.timestep
    return {
        "actions_per_s": actions / wall,
        "step_ms_median": 1e3 * float(np.median(step_wall)),
        "plan_ms_per_action": 1e3 * plan_time / actions,
        "physics_ms_per_action": 1e3 * (wall - plan_time) / actions,
        "physics_steps_per_action": physics_steps / max(executed, 1),
        "sim_s_per_action": physics_steps * timestep / max(executed, 1),
        "executed_fraction": executed / actions,
        "episodes": episodes,
        "successes": successes,
        "physics_steps_per_s": physics_steps / wall,
    }


def bench_raw_physics(steps: int = 20000, scene: SceneConfig | None = None) -> dict[str, float]:
    """MuJoCo steps per second of the scene holding still (block resting on the table): a
    Python loop of ``mj_step`` and MuJoCo's own loop (``mj_step(..., nstep)``)."""
    arm = SimArm(seed=0, scene=scene)
    model, data = arm.model, arm.data
    t0 = time.perf_counter()
    for _ in range(steps):
        mujoco.mj_step(model, data)
    python_loop = steps / (time.perf_counter() - t0)
    t0 = time.perf_counter()
    mujoco.mj_step(model, data, nstep=steps)
    c_loop = steps / (time.perf_counter() - t0)
    return {"python_loop": python_loop, "c_loop": c_loop}


def cpu_per_push(actions: int, seed: int) -> dict[str, float]:
    """CPU time per push (planning and ``SimArm.execute`` apart), MuJoCo steps per push and the
    raw C-loop step rate of the scene holding still, block awake and as configured."""
    env = make_env("nominal", seed=seed)
    cpu = {"plan": 0.0, "execute": 0.0}
    plan, execute = env.planner.plan_push, env.arm.execute

    def timed(fn, key):  # type: ignore[no-untyped-def]
        def call(*a, **k):  # type: ignore[no-untyped-def]
            t = time.process_time()
            try:
                return fn(*a, **k)
            finally:
                cpu[key] += time.process_time() - t
        return call

    env.planner.plan_push = timed(plan, "plan")  # type: ignore[method-assign]
    env.arm.execute = timed(execute, "execute")  # type: ignore[method-assign]
    rng = np.random.default_rng(seed)
    obs, _ = env.reset()
    steps = 0
    t0 = time.process_time()
    for _ in range(actions):
        action = int(rng.integers(8)) if rng.random() < 0.3 else _greedy(obs)
        obs, _, terminated, truncated, info = env.step(action)
        steps += info["physics_steps"]
        if terminated or truncated:
            obs, _ = env.reset()
    total = time.process_time() - t0

    def raw(scene: SceneConfig | None) -> float:
        arm = SimArm(seed=0, scene=scene)
        mujoco.mj_step(arm.model, arm.data, nstep=200)
        t = time.process_time()
        mujoco.mj_step(arm.model, arm.data, nstep=20000)
        return 20000 / (time.process_time() - t)

    return {"cpu_ms_per_push": 1e3 * total / actions, "plan_ms": 1e3 * cpu["plan"] / actions,
            "execute_ms": 1e3 * cpu["execute"] / actions, "mujoco_steps_per_push": steps / actions,
            "pushes_per_cpu_s": actions / total, "raw_steps_per_s_default": raw(None),
            "raw_steps_per_s_awake": raw(_legacy())}


def compare_with(rev: str, rounds: int, actions: int) -> int:
    """Alternate ``rounds`` runs of :func:`cpu_per_push` on ``rev`` and on this tree; medians."""
    tmp = Path(tempfile.mkdtemp(prefix="seqrank-baseline-"))
    tree = tmp / "tree"
    subprocess.run(["git", "-C", str(REPO), "worktree", "add", "--detach", str(tree), rev],
                   check=True, capture_output=True)
    rows: dict[str, list[dict[str, float]]] = {rev: [], "this tree": []}
    try:
        for r in range(rounds):
            for name, root in ((rev, tree), ("this tree", REPO)):
                out = subprocess.run(
                    [sys.executable, __file__, "--worker-cpu", str(actions), "--seed", str(r + 1)],
                    env={**os.environ, "SEQRANK_BENCH_ROOT": str(root)}, check=True,
                    capture_output=True, text=True).stdout
                rows[name].append(json.loads(out.strip().splitlines()[-1]))
    finally:
        subprocess.run(["git", "-C", str(REPO), "worktree", "remove", "--force", str(tree)],
                       check=False, capture_output=True)
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"nominal, {rounds} alternating runs of {actions} pushes each, medians, CPU time "
          f"(load average {load:.2f} at the end)")
    old, new = _median(rows[rev]), _median(rows["this tree"])
    print(f"  {'':26s} {rev[:12]:>12s} {'this tree':>12s}  ratio")
    for key in old:
        print(f"  {key:26s} {old[key]:12.2f} {new[key]:12.2f}  {new[key] / old[key]:.3f}")
    return 0


def node_slices(pushes: int, seed: int) -> dict[str, float]:
    """Physics of ``pushes`` planned random pushes stepped as the sim node steps them as fast as
    possible (``mode`` node: ``slice_steps`` bursts, ``SimNodeConfig.fast_burst`` long, through the
    trajectory and until the hold after it ends) and as the in-process env does (execute:
    ``SimArm.execute``, the trajectory in one call, then a settle that ends once block and arm are
    at rest). Only the stepping is timed; planning, observing and resets are not."""
    sys.path.insert(0, str(REPO / "ros2_ws" / "src" / "seqrank_ros"))
    from seqrank_core.ik import UnreachableError
    from seqrank_ros.nodes.sim_node import SimNodeConfig, slice_lengths, slice_steps

    cfg = SimNodeConfig(real_time_factor=0.0)  # as fast as possible: the bursts
    out: dict[str, float] = {}
    for mode in ("execute", "node"):
        env = make_env(seed=seed)
        rng = np.random.default_rng(seed)
        env.reset(seed=seed)
        arm, dt = env.arm, env.arm.timestep
        tick, burst = slice_lengths(cfg, dt)
        wall = sim_s = 0.0
        done = 0  # pushes stepped (an unreachable plan is skipped)
        for i in range(pushes):
            if i % 10 == 9:
                env.reset()
            try:
                traj = env.planner.plan_push(arm.joint_positions, env._observed_xy, int(rng.integers(8)),
                                             env.push_distance)
            except UnreachableError:
                continue
            t0, s0 = time.perf_counter(), arm.time
            if mode == "execute":
                arm.execute(traj, settle_time=env.config.settle_time)
            else:
                arm.set_trajectory(traj.t, traj.q, traj.qd)
                while (n := slice_steps(arm.follower, arm.time, tick, burst, cfg.fast_burst, dt)) > tick:
                    arm.step(n)
            wall += time.perf_counter() - t0
            sim_s += arm.time - s0
            done += 1
            env._observe()
        out[f"{mode}_ms_per_push"] = 1e3 * wall / max(done, 1)
        out[f"{mode}_sim_s_per_push"] = sim_s / max(done, 1)
        out[f"{mode}_ms_per_sim_s"] = 1e3 * wall / sim_s
    return out


def _median(rows: list[dict[str, float]]) -> dict[str, float]:
    return {k: float(np.median([r[k] for r in rows])) for k in rows[0]}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--actions", type=int, default=200, help="env steps per round and profile")
    parser.add_argument("--rounds", type=int, default=3, help="rounds (medians are printed)")
    parser.add_argument("--profile", action="append", help="profile(s) to run (default: nominal, real)")
    parser.add_argument("--no-legacy", action="store_true", help="skip the legacy-physics rows")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--baseline", metavar="REV", help="compare with git revision REV")
    parser.add_argument("--node-slices", action="store_true",
                        help="a push's physics as the sim node steps it against SimArm.execute (--actions pushes)")
    parser.add_argument("--worker-cpu", type=int, default=0, help=argparse.SUPPRESS)
    args = parser.parse_args()
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"cpu count {os.cpu_count()}, load average {load:.2f}; single-threaded in-process runs; "
          f"MuJoCo {mujoco.__version__}")
    if args.worker_cpu:
        print(json.dumps(cpu_per_push(args.worker_cpu, args.seed)))
        return 0
    if args.baseline:
        return compare_with(args.baseline, args.rounds, args.actions)
    if args.node_slices:
        rows_ = [node_slices(args.actions, args.seed) for _ in range(args.rounds)]
        for mode, what in (("execute", "SimArm.execute (in process)"), ("node", "the sim node's slices")):
            for r in rows_:
                print(f"{what:30s} {r[mode + '_ms_per_push']:6.2f} ms a push, {r[mode + '_sim_s_per_push']:.3f} s "
                      f"of sim time, {r[mode + '_ms_per_sim_s']:.2f} ms a sim second")
        return 0
    variants = {"default": None} if args.no_legacy else {"default": None, "legacy": _legacy()}
    raw = {name: _median([bench_raw_physics(scene=scene) for _ in range(args.rounds)])
           for name, scene in variants.items()}
    for name, r in raw.items():
        print(f"raw MuJoCo steps/s, scene holding still [{name}]: {r['c_loop']:,.0f} (C loop), "
              f"{r['python_loop']:,.0f} (Python loop)")
    for profile in args.profile or ["nominal", "real"]:
        rows: dict[str, list[dict[str, float]]] = {name: [] for name in variants}
        for _ in range(args.rounds):
            for name, scene in variants.items():
                rows[name].append(bench_env(profile, args.actions, args.seed, scene))
        for name in variants:
            r = _median(rows[name])
            print(f"[{profile}, {name}] {args.rounds} x {args.actions} actions (medians)")
            print(f"  push actions/s (one core, in-process): {r['actions_per_s']:.1f}; "
                  f"env.step median {r['step_ms_median']:.2f} ms")
            print(f"  planning ms/action:   {r['plan_ms_per_action']:.2f}")
            print(f"  physics ms/action:    {r['physics_ms_per_action']:.2f}")
            print(f"  physics steps/action: {r['physics_steps_per_action']:.0f} MuJoCo steps "
                  f"({r['sim_s_per_action']:.2f} s simulated)")
            print(f"  MuJoCo steps/s inside pushes: {r['physics_steps_per_s']:,.0f} "
                  f"({r['physics_steps_per_s'] / raw[name]['c_loop']:.2f} of the raw C-loop rate)")
            print(f"  executed fraction:    {r['executed_fraction']:.3f}; "
                  f"episodes {r['episodes']:.0f}, successes {r['successes']:.0f}")
            print(f"  20,000 actions would take {20000 / r['actions_per_s'] / 60:.1f} min on one core")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
