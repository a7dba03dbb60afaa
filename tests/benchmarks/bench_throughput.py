"""Throughput and memory of seqrank-ur5 on this machine, in one JSON file and one figure.

Parts (``--parts``, default all), each reusing the other benchmark scripts' functions:

- ``sim``: in-process push actions/s of ``sim.make_env`` (bench_ros_loop.in_process: random
  pushes, median over ``--repeats``);
- ``loop``: ROS-loop actions/s, sim + motion + policy nodes over real DDS
  (bench_ros_loop.ros_loop, in a process of its own), and its ratio to ``sim``;
- ``full_loop``: the same for the full loop of issue 14, every node of `seqrank up` but the
  console (sim, motion, policy, preference, teacher, recorder), each in its own process: the
  policy on the learned reward, queries from the first transition, the oracle teacher
  answering, the recorder writing every topic to a bag, the sim's publish cap at `seqrank up`'s
  (bench_ros_loop.ros_loop with ``full=True``); also the answers and reward models in the window;
- ``planning``: PushPlanner time per push, p50/p99 (bench_motion.plan_pushes);
- ``reward``: ``RewardModel.train`` on the pairs of a session of ``--answers`` answers (root
  method, oracle teacher) over H=10 windows of ``--env-steps`` real env steps, through the
  collector's own ``start_training`` (fresh model, 10 % held out, early stop at 97 % train
  accuracy): median/p90 over ``--reward-repeats`` and time per epoch;
- ``dqn``: ``DQNAgent.update`` (default config, full 20k replay) median/p99/mean, and
  ``DQNAgent.relabel`` of the 20k replay with the reward model's ``step_rewards``;
- ``nodes``: peak RSS (VmHWM) of each node process of the default ``seqrank up`` suite after it
  has run ``--node-seconds`` (counted from its first policy step) with the scripted teacher
  answering;
- ``trainer``: peak RSS (ru_maxrss) of a short in-process ``seqrank train`` run, for comparison.

The replay for ``dqn`` repeats the real transitions gathered for ``reward`` up to 20,000 (update
and relabel times depend on shapes only). Torch runs on one thread here and in the trainer; the
nodes keep their defaults. A script with printed figures, not a timed assert (STYLE.md); the
figures are only as steady as the machine (the JSON records its load average).

    .venv/bin/python tests/benchmarks/bench_throughput.py [--quick] [--parts reward dqn] [--out DIR]
"""

from __future__ import annotations

import argparse
import functools
import json
import math
import os
import random
import re
import shlex
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]
sys.path[:0] = [str(ROOT), str(HERE)]
# Our own DDS domain (as tests/conftest.py picks one) before bench_ros_loop sets its default.
os.environ.setdefault("ROS_DOMAIN_ID", str(random.Random(os.getpid()).randint(1, 100)))
os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")

import bench_motion  # noqa: E402
import bench_ros_loop  # noqa: E402
from bench_sim import _greedy  # noqa: E402

PARTS = ("sim", "loop", "full_loop", "planning", "reward", "dqn", "nodes", "trainer")
#: Settings of a full run and of ``--quick`` (a smoke run of well under a minute).
FULL = {"repeats": 3, "actions": 200, "loop_seconds": 60.0, "loop_warmup": 10.0, "pushes": 500,
        "env_steps": 1500, "answers": 800, "reward_repeats": 5, "dqn_updates": 2000, "relabel_repeats": 10,
        "node_seconds": 60.0, "trainer_steps": 1500}
QUICK = {"repeats": 3, "actions": 25, "loop_seconds": 3.0, "loop_warmup": 0.5, "pushes": 40,
         "env_steps": 150, "answers": 60, "reward_repeats": 3, "dqn_updates": 200, "relabel_repeats": 3,
         "node_seconds": 2.0, "trainer_steps": 80}
STARTUP_TIMEOUT_S = 180.0  # a suite that makes no policy step by then fails the part


def _pct(values: list[float] | np.ndarray, q: float) -> float:
    return float(np.percentile(np.asarray(values, dtype=float), q))


def _mib_from_status(pid: int, field: str) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith(field + ":"):
            return int(line.split()[1]) / 1024.0  # kB
    raise KeyError(f"{field} not in /proc/{pid}/status")


# ---------------------------------------------------------------------------------------- sim, loop
def bench_sim_rate(actions: int, repeats: int) -> dict[str, Any]:
    """In-process push actions/s (random pushes, as the ROS loop's early policy), ``repeats`` times."""
    rates = [bench_ros_loop.in_process(actions) for _ in range(repeats)]
    return {"actions_per_repeat": actions, "actions_per_s": rates,
            "actions_per_s_median": float(np.median(rates))}


def bench_loop(seconds: float, warmup: float, part: str = "loop") -> dict[str, Any]:
    """bench_ros_loop.ros_loop in a process of its own (one rclpy init per process); ``part``
    ``full_loop`` runs the full loop (every node but the console)."""
    # ros_loop waits up to 120 s for the first transition; the node shutdown takes a few more.
    return _child(part, ["--loop-seconds", str(seconds), "--loop-warmup", str(warmup)],
                  timeout=300 + seconds + warmup)


def _child(part: str, extra: list[str], timeout: float) -> dict[str, Any]:
    cmd = [sys.executable, __file__, "--child", part, *extra]
    out = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, timeout=timeout)
    line = next((ln for ln in out.stdout.splitlines() if ln.startswith("RESULT ")), None)
    if out.returncode or line is None:
        raise RuntimeError(f"{shlex.join(cmd)} failed (rc {out.returncode}):\n{out.stdout[-2000:]}\n"
                           f"{out.stderr[-4000:]}")
    return json.loads(line[len("RESULT "):])


# ------------------------------------------------------------------------------------------ planning
def bench_planning(pushes: int, seed: int = 0) -> dict[str, Any]:
    """bench_motion's chained pushes (episodes of 10, 6 cm) after one warm-up plan."""
    from seqrank_core.motion import MotionConfig, PushPlanner
    from seqrank_core.robot import HOME_Q, WORKSPACE_CENTER

    planner = PushPlanner(MotionConfig())
    planner.plan_push(np.array(HOME_Q), np.array(WORKSPACE_CENTER), 0, 0.05)  # warm-up (5 cm of block travel)
    r = bench_motion.plan_pushes(planner, np.random.default_rng(seed), pushes, 10, 0.05)
    ms = np.asarray(r["plan_s"]) * 1e3
    return {"pushes": pushes, "unreachable": r["failures"], "ms_p50": float(np.median(ms)),
            "ms_p99": _pct(ms, 99), "ms_max": float(ms.max())}


# ------------------------------------------------------------------------------- env transitions
class Transitions(NamedTuple):
    """Real env steps (epsilon-greedy, eps 0.5) in order, episodes numbered from 0."""

    episode: np.ndarray  #: int64[N]
    step: np.ndarray  #: int64[N], step within the episode
    obs: np.ndarray  #: float32[N, obs_dim]
    action: np.ndarray  #: int64[N]
    next_obs: np.ndarray  #: float32[N, obs_dim]
    terminated: np.ndarray  #: bool[N]
    episode_end: np.ndarray  #: bool[N], the episode ended (terminated or truncated) here
    true_reward: np.ndarray  #: float32[N]


@functools.cache
def env_transitions(steps: int, seed: int = 0) -> Transitions:
    from sim import make_env

    env = make_env(seed=seed)
    rng = np.random.default_rng(seed)
    obs, _ = env.reset(seed=seed)
    rows: list[tuple] = []
    episode = t = 0
    for _ in range(steps):
        action = int(rng.integers(8)) if rng.random() < 0.5 else _greedy(obs)
        next_obs, _, terminated, truncated, info = env.step(action)
        rows.append((episode, t, obs, action, next_obs, terminated, terminated or truncated, info["true_reward"]))
        obs, t = next_obs, t + 1
        if terminated or truncated:
            obs, _ = env.reset()
            episode, t = episode + 1, 0
    env.close()
    cols = list(zip(*rows))
    dtypes = (np.int64, np.int64, np.float32, np.int64, np.float32, bool, bool, np.float32)
    return Transitions(*(np.asarray(c, dtype=d) for c, d in zip(cols, dtypes)))


# -------------------------------------------------------------------------------------- reward model
def bench_reward(env_steps: int, answers: int, repeats: int, seed: int = 0) -> tuple[dict[str, Any], Any]:
    """Collect ``answers`` oracle answers (root method, sessions of 20) over real env segments,
    then time the collector's reward-model training ``repeats`` times. Returns the figures and
    the last trained model."""
    from seqrank_core.preferences import CollectorConfig, PreferenceCollector
    from seqrank_core.segments import SegmentConfig
    from seqrank_core.teachers import make_teacher

    tr = env_transitions(env_steps, seed)
    config = CollectorConfig(method="root", answers_per_update=20, train_reward_model=False,
                             segment=SegmentConfig(length=10, capacity_steps=max(env_steps, 10)))
    collector = PreferenceCollector(tr.obs.shape[1], 8, config, rng=np.random.default_rng(seed))
    for i in range(len(tr.action)):
        collector.add_transition(int(tr.episode[i]), int(tr.step[i]), tr.obs[i], int(tr.action[i]),
                                 float(tr.true_reward[i]))
        if tr.episode_end[i]:
            collector.end_episode(int(tr.episode[i]), bool(tr.terminated[i]), tr.next_obs[i])
    teacher, teacher_rng = make_teacher("oracle"), np.random.default_rng(seed + 1)
    while collector.feedback_count < answers and collector.answer_with(teacher, teacher_rng) is not None:
        pass
    status = collector.status()
    times, epochs, accuracy, job = [], [], [], None
    for _ in range(repeats):
        job = collector.start_training()  # fresh model copy, new held-out split and seed each time
        t0 = time.perf_counter()
        report = job.run()
        times.append(time.perf_counter() - t0)
        epochs.append(report.epochs)
        accuracy.append(report.train_accuracy)
    per_epoch_ms = [1e3 * t / e for t, e in zip(times, epochs)]
    data = job.train
    return {
        "env_steps": env_steps, "answers": status.feedback_count, "pairs": status.pair_count,
        "segments": int(data.observations.shape[0]), "train_pairs": data.n_pairs,
        "heldout_pairs": 0 if job.heldout is None else job.heldout.n_pairs,
        "segment_shape": list(data.observations.shape[1:]), "repeats": repeats,
        "update_s": times, "epochs": epochs, "train_accuracy": accuracy,
        "update_s_median": float(np.median(times)), "update_s_p90": _pct(times, 90),
        "epochs_median": float(np.median(epochs)), "epoch_ms_median": float(np.median(per_epoch_ms)),
    }, job.model


# ----------------------------------------------------------------------------------------------- DQN
def bench_dqn(env_steps: int, updates: int, relabel_repeats: int, reward_model: Any = None,
              seed: int = 0) -> dict[str, Any]:
    """``DQNAgent.update`` on a full default replay, and its relabelling with ``step_rewards``."""
    from seqrank_core.dqn import DQNAgent, DQNConfig
    from seqrank_core.reward_model import RewardModel

    tr = env_transitions(env_steps, seed)
    agent = DQNAgent(tr.obs.shape[1], 8, DQNConfig(), rng=np.random.default_rng(seed))
    capacity = agent.config.buffer_size
    for i in np.arange(capacity) % len(tr.action):  # the real steps, repeated to fill the replay
        agent.buffer.add(tr.obs[i], int(tr.action[i]), tr.next_obs[i], bool(tr.terminated[i]),
                         true_reward=float(tr.true_reward[i]))
    for _ in range(20):  # warm-up (allocator, Adam state)
        agent.update()
    update_s = []
    for _ in range(updates):
        t0 = time.perf_counter()
        agent.update()
        update_s.append(time.perf_counter() - t0)
    if reward_model is None:  # same architecture, untrained: relabelling time depends on shapes only
        reward_model = RewardModel(tr.obs.shape[1], 8)
        reward_model.fit_normalization(tr.obs)
    relabel_s = []
    for _ in range(relabel_repeats):
        t0 = time.perf_counter()
        agent.relabel(reward_model.step_rewards)
        relabel_s.append(time.perf_counter() - t0)
    ms, rl = np.asarray(update_s) * 1e3, np.asarray(relabel_s) * 1e3
    return {"replay_size": len(agent.buffer), "replay_capacity": capacity, "batch_size": agent.config.batch_size,
            "updates": updates, "update_ms_median": float(np.median(ms)), "update_ms_p99": _pct(ms, 99),
            "update_ms_mean": float(ms.mean()), "relabel_transitions": len(agent.buffer),
            "relabel_repeats": relabel_repeats, "relabel_ms": rl.tolist(),
            "relabel_ms_median": float(np.median(rl)), "relabel_ms_p90": _pct(rl, 90)}


# ------------------------------------------------------------------------------------- node memory
def _children(pid: int) -> dict[int, list[str]]:
    """Command lines of the processes whose parent is ``pid``."""
    out = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            if int(stat.read_text().rsplit(")", 1)[1].split()[1]) == pid:
                child = int(stat.parent.name)
                out[child] = (stat.parent / "cmdline").read_bytes().decode(errors="replace").split("\0")
        except (OSError, ValueError, IndexError):
            continue  # exited meanwhile
    return out


def _node_name(cmdline: list[str]) -> str | None:
    """``__node:=<name>`` of a launcher child (``python -m seqrank_ros.<family>.<module> --ros-args ...``)."""
    if not any(a.startswith("seqrank_ros.") for a in cmdline):
        return None
    return next((a.split(":=", 1)[1] for a in cmdline if a.startswith("__node:=")), None)


def bench_nodes(node_seconds: float) -> dict[str, Any]:
    """Run the default ``seqrank up`` suite; after ``node_seconds`` of policy steps read every node
    process's VmHWM (peak RSS) from /proc, then stop it with SIGINT as Ctrl-C would."""
    with tempfile.TemporaryDirectory(prefix="bench_nodes_") as tmp:
        params = Path(tmp) / "params.yaml"  # the bag goes to tmp, not bags/
        params.write_text(json.dumps({"recorder": {"ros__parameters": {"output": f"{tmp}/bag"}},
                                      # answers from the start, so a short run trains reward models
                                      "preference": {"ros__parameters": {"feedback_start": 0}}}))
        cmd = [sys.executable, "-m", "seqrank_cli.main", "up", "--duration", "0", "--status-period", "1",
               "--run-dir", f"{tmp}/run", "--name", "bench_throughput", "--params", str(params),
               "--data-dir", f"{tmp}/data"]  # never the user's $SEQRANK_DATA_DIR (answers, checkpoint)
        env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
        proc = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                text=True)
        lines: list[str] = []
        first_step = threading.Event()

        def _read() -> None:
            for line in proc.stdout:  # type: ignore[union-attr]
                lines.append(line.rstrip())
                if re.search(r"\bsteps\s+[1-9]", line):  # the status line once the policy has stepped
                    first_step.set()

        reader = threading.Thread(target=_read, daemon=True)
        reader.start()
        t_launch = time.monotonic()
        try:
            while not first_step.wait(0.5):
                if proc.poll() is not None or time.monotonic() - t_launch > STARTUP_TIMEOUT_S:
                    raise RuntimeError("the suite made no policy step (exit code "
                                       f"{proc.poll()}):\n" + "\n".join(lines[-30:]))
            startup_s = time.monotonic() - t_launch
            time.sleep(node_seconds)
            nodes = {name: pid for pid, c in _children(proc.pid).items() if (name := _node_name(c))}
            if proc.poll() is not None or not nodes:
                raise RuntimeError("the suite stopped:\n" + "\n".join(lines[-30:]))
            hwm = {n: _mib_from_status(p, "VmHWM") for n, p in sorted(nodes.items())}
            rss = {n: _mib_from_status(p, "VmRSS") for n, p in sorted(nodes.items())}
            launcher_hwm = _mib_from_status(proc.pid, "VmHWM")
        finally:
            proc.send_signal(signal.SIGINT)
            try:
                proc.wait(timeout=60)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
            reader.join(timeout=5)
        summary_file = Path(tmp) / "run" / "summary.json"
        summary = json.loads(summary_file.read_text()) if summary_file.exists() else {}
    return {"command": shlex.join(["seqrank", *cmd[3:]]).replace(tmp, "<tmp>"), "node_seconds": node_seconds,
            "startup_s": startup_s, "vmhwm_mib": hwm, "vmrss_mib": rss, "launcher_vmhwm_mib": launcher_hwm,
            "respawns": sum("restarting" in ln for ln in lines),
            **{k: summary.get(k) for k in ("steps", "episodes", "answers", "pairs", "reward_model_version")}}


def bench_trainer(steps: int, quick: bool) -> dict[str, Any]:
    """Peak RSS of a short ``seqrank train`` run (learned reward, oracle teacher), from wait4."""
    every = max(steps // 6, 20)
    with tempfile.TemporaryDirectory(prefix="bench_trainer_") as tmp:
        cmd = [sys.executable, "-m", "seqrank_cli.main", "train", "--steps", str(steps), "--out", tmp,
               "--no-progress", "--torch-threads", "1", "--feedback-start", str(every),
               "--feedback-interval", str(every), "--feedback-budget", "20" if quick else "100",
               "--eval-interval", "0", "--final-eval-episodes", "1" if quick else "5",
               "--checkpoint-interval", "0", "--dqn-learning-starts", str(every)]
        env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
        t0 = time.perf_counter()
        proc = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
        output = proc.stdout.read()  # type: ignore[union-attr]
        _, status, usage = os.wait4(proc.pid, 0)  # this child's own rusage, not all children's
        proc.returncode = os.waitstatus_to_exitcode(status)
        wall = time.perf_counter() - t0
        if proc.returncode:
            raise RuntimeError(f"{shlex.join(cmd)} failed (rc {proc.returncode}):\n"
                               f"{output.decode(errors='replace')[-3000:]}")
        summary = json.loads((Path(tmp) / "metrics.json").read_text())["summary"]
    return {"command": shlex.join(["seqrank", *cmd[3:]]).replace(tmp, "<tmp>"), "ru_maxrss_mib": usage.ru_maxrss / 1024.0,
            "wall_s": wall, "answers": summary.get("answers"), "reward_model_version": summary.get("reward_model_version")}


# --------------------------------------------------------------------------------------- reporting
#: What each figure is (written into the JSON next to them).
DEFINITIONS = {
    "in_process_actions_per_s": "sim.make_env steps/s, random pushes, one process (median over repeats)",
    "ros_loop_actions_per_s": "/policy/transition rate of sim+motion+policy nodes over DDS (true reward, no "
                              "teacher), after a warm-up",
    "ratio_ros_over_in_process": "ros_loop_actions_per_s / in_process_actions_per_s",
    "full_loop_actions_per_s": "/policy/transition rate of the full loop, sim+motion+policy+preference+"
                               "teacher+recorder nodes over DDS (learned reward, oracle teacher answering "
                               "from the first transition, every topic recorded), after a warm-up",
    "ratio_full_loop_over_in_process": "full_loop_actions_per_s / in_process_actions_per_s",
    "planning_ms_p50/p99": "PushPlanner.plan_push per push (IK + Ruckig), chained pushes as in bench_motion",
    "reward_update_s_median/p90": "PreferenceCollector.start_training().run(): RewardModel.train of a fresh "
                                  "model on 90 % of the session's pairs, early stop at 97 % train accuracy",
    "reward_epoch_ms_median": "one such training's time / its epochs (median over repeats)",
    "dqn_update_ms_median/p99/mean": "DQNAgent.update, default DQNConfig, replay full (20k)",
    "dqn_relabel_ms_median": "DQNAgent.relabel of the full 20k replay with RewardModel.step_rewards",
    "peak_rss_mib_<node>": "VmHWM of each node process of `seqrank up` (default suite, oracle teacher) "
                           "after node_seconds of policy steps",
    "peak_rss_mib_trainer": "ru_maxrss of a short `seqrank train` (learned reward, oracle teacher) from wait4",
}


def figures_of(r: dict[str, Any]) -> dict[str, float]:
    """The headline figures (all positive numbers), flat, units in the names."""
    f: dict[str, float] = {}
    if "sim" in r:
        f["in_process_actions_per_s"] = r["sim"]["actions_per_s_median"]
    if "loop" in r:
        f["ros_loop_actions_per_s"] = r["loop"]["ros_actions_per_s"]
        if "sim" in r:
            f["ratio_ros_over_in_process"] = f["ros_loop_actions_per_s"] / f["in_process_actions_per_s"]
    if "full_loop" in r:
        f["full_loop_actions_per_s"] = r["full_loop"]["ros_actions_per_s"]
        if "sim" in r:
            f["ratio_full_loop_over_in_process"] = f["full_loop_actions_per_s"] / f["in_process_actions_per_s"]
    if "planning" in r:
        f["planning_ms_p50"], f["planning_ms_p99"] = r["planning"]["ms_p50"], r["planning"]["ms_p99"]
    if "reward" in r:
        for k in ("update_s_median", "update_s_p90", "epoch_ms_median"):
            f[f"reward_{k}"] = r["reward"][k]
    if "dqn" in r:
        for k in ("update_ms_median", "update_ms_p99", "update_ms_mean", "relabel_ms_median"):
            f[f"dqn_{k}"] = r["dqn"][k]
    if "nodes" in r:
        for node, mib in r["nodes"]["vmhwm_mib"].items():
            f[f"peak_rss_mib_{node}"] = mib
    if "trainer" in r:
        f["peak_rss_mib_trainer"] = r["trainer"]["ru_maxrss_mib"]
    return f


def write_png(result: dict[str, Any], path: Path) -> None:
    """Peak RSS per process, timing medians (with p99/p90) and actions/s, side by side."""
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib import pyplot as plt

    r, f = result["parts"], result["figures"]
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.8), constrained_layout=True)
    ax = axes[0]
    mem = dict(r.get("nodes", {}).get("vmhwm_mib", {}))
    colors = ["C0"] * len(mem)
    if "trainer" in r:
        mem["seqrank train"] = r["trainer"]["ru_maxrss_mib"]
        colors.append("C1")
    ax.bar(list(mem), list(mem.values()), color=colors)
    ax.set_ylabel("peak RSS [MiB]")
    ax.set_title("peak memory per process (node: VmHWM)")
    ax.tick_params(axis="x", rotation=40)
    ax = axes[1]
    rows = [(label, f[med] * scale, f[tail] * scale if tail else None)
            for label, med, tail, scale in (
                ("plan push", "planning_ms_p50", "planning_ms_p99", 1.0),
                ("DQN update", "dqn_update_ms_median", "dqn_update_ms_p99", 1.0),
                ("relabel 20k", "dqn_relabel_ms_median", None, 1.0),
                ("reward epoch", "reward_epoch_ms_median", None, 1.0),
                ("reward update", "reward_update_s_median", "reward_update_s_p90", 1e3)) if med in f]
    ax.barh([x[0] for x in rows], [x[1] for x in rows], color="C2", label="median")
    tails = [(i, x[2]) for i, x in enumerate(rows) if x[2] is not None]
    if tails:
        ax.plot([t for _, t in tails], [i for i, _ in tails], "k|", markersize=14, label="p99 (reward update: p90)")
        ax.legend(loc="lower right", fontsize=8)
    ax.set_xscale("log")
    ax.set_xlabel("ms (log scale)")
    ax.set_title("timings")
    ax = axes[2]
    rates = {k: f[v] for k, v in (("in-process", "in_process_actions_per_s"),
                                  ("ROS loop\n(3 nodes)", "ros_loop_actions_per_s"),
                                  ("full loop\n(6 nodes)", "full_loop_actions_per_s")) if v in f}
    ax.bar(list(rates), list(rates.values()), color=["C0", "C3", "C4"][: len(rates)])
    ax.set_ylabel("push actions / s")
    ratios = [f"{f[k]:.3f}" for k in ("ratio_ros_over_in_process", "ratio_full_loop_over_in_process") if k in f]
    ax.set_title("actions per second" + (f" (ratios {' / '.join(ratios)})" if ratios else ""))
    for ax, shown in zip(axes, (mem, rows, rates)):
        if not shown:
            ax.text(0.5, 0.5, "not measured", ha="center", va="center", transform=ax.transAxes)
    load = result["machine"]
    fig.suptitle(f"bench_throughput on {load['cpu_count']} CPUs, load average {load['loadavg_start'][0]:.1f} -> "
                 f"{load['loadavg_end'][0]:.1f}{' (quick run)' if result['settings']['quick'] else ''}", fontsize=10)
    fig.savefig(path, dpi=80)
    plt.close(fig)


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                 formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    ap.add_argument("--parts", nargs="+", choices=PARTS, default=list(PARTS), help="what to measure")
    ap.add_argument("--quick", action="store_true", help="smoke run: every part with tiny settings")
    ap.add_argument("--out", default=str(HERE / "results"), help="folder for throughput.json and throughput.png")
    ap.add_argument("--seed", type=int, default=0)
    for key, help_ in (("repeats", "in-process repetitions (sim)"), ("actions", "actions per sim repetition"),
                       ("loop_seconds", "measured window of the ROS loop and of the full loop [s]"),
                       ("loop_warmup", "warm-up of each loop after its first transition [s]"),
                       ("pushes", "pushes planned (planning)"), ("env_steps", "real env steps for reward/dqn"),
                       ("answers", "teacher answers of the reward-model session"),
                       ("reward_repeats", "reward-model trainings timed"), ("dqn_updates", "DQN updates timed"),
                       ("relabel_repeats", "relabellings timed"),
                       ("node_seconds", "node suite run time after its first step, before reading VmHWM [s]"),
                       ("trainer_steps", "steps of the seqrank train run (trainer)")):
        ap.add_argument("--" + key.replace("_", "-"), type=type(FULL[key]), default=None,
                        help=f"{help_} (default {FULL[key]}; --quick {QUICK[key]})")
    ap.add_argument("--child", choices=("loop", "full_loop"), default=None, help=argparse.SUPPRESS)
    return ap


def main(argv: list[str] | None = None) -> int:
    parser = _parser()
    args = parser.parse_args(argv)
    preset = QUICK if args.quick else FULL
    for key, value in preset.items():
        if getattr(args, key) is None:
            setattr(args, key, value)
        elif not getattr(args, key) > 0:
            parser.error(f"--{key.replace('_', '-')} must be > 0, got {getattr(args, key)}")
    import torch

    torch.set_num_threads(1)
    if args.child:  # a fresh process: rclpy is initialised once per process
        result = bench_ros_loop.ros_loop(args.loop_seconds, args.loop_warmup, full=args.child == "full_loop")
        print("RESULT " + json.dumps(result), flush=True)
        return 0

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    machine: dict[str, Any] = {"cpu_count": os.cpu_count(), "loadavg_start": list(os.getloadavg())}
    parts: dict[str, Any] = {}
    wall: dict[str, float] = {}
    reward_model = None
    for part in [p for p in PARTS if p in args.parts]:
        print(f"[bench_throughput] {part} ...", flush=True)
        t0 = time.perf_counter()
        if part == "sim":
            parts[part] = bench_sim_rate(args.actions, args.repeats)
        elif part in ("loop", "full_loop"):
            parts[part] = bench_loop(args.loop_seconds, args.loop_warmup, part)
        elif part == "planning":
            parts[part] = bench_planning(args.pushes, args.seed)
        elif part == "reward":
            parts[part], reward_model = bench_reward(args.env_steps, args.answers, args.reward_repeats, args.seed)
        elif part == "dqn":
            parts[part] = bench_dqn(args.env_steps, args.dqn_updates, args.relabel_repeats, reward_model, args.seed)
        elif part == "nodes":
            parts[part] = bench_nodes(args.node_seconds)
        elif part == "trainer":
            parts[part] = bench_trainer(args.trainer_steps, args.quick)
        wall[part] = round(time.perf_counter() - t0, 1)
    machine["loadavg_end"] = list(os.getloadavg())
    machine["note"] = ("figures are medians/ratios on a shared machine: background jobs ran during the "
                       "measurement, so rates and timings are noisy (see the load averages, 1/5/15 min)")
    result = {
        "command": shlex.join([Path(sys.executable).name, str(Path(__file__).relative_to(ROOT)), *(sys.argv[1:] if argv is None else argv)]),
        "settings": {k: v for k, v in vars(args).items() if k != "child"},
        "machine": machine, "wall_s_per_part": wall,
        "figures": figures_of(parts), "definitions": DEFINITIONS, "parts": parts,
    }
    (out / "throughput.json").write_text(json.dumps(result, indent=2))
    write_png(result, out / "throughput.png")
    for key, value in result["figures"].items():
        print(f"{key:32s} {value:12.3f}")
    print(f"load average {machine['loadavg_start'][0]:.2f} -> {machine['loadavg_end'][0]:.2f}; "
          f"wrote {out / 'throughput.json'} and {out / 'throughput.png'}")
    return 0 if all(math.isfinite(v) and v > 0 for v in result["figures"].values()) else 1


if __name__ == "__main__":
    raise SystemExit(main())
