"""Throughput of the full ROS loop against the in-process env, on the same machine.

Prints (and writes as JSON with --json-out):
- in-process actions/s of ``sim.make_env`` with random pushes (the same physics and planner);
- ROS-loop actions/s: sim, motion and policy nodes in their own processes (real DDS, policy on
  the true reward so no teacher is needed), counted from /policy/transition after a warm-up;
  with ``--full`` the full loop instead, every node of `seqrank up` but the console (sim, motion,
  policy, preference, teacher, recorder): the policy on the learned reward, queries from the
  first transition, the oracle teacher answering, every topic recorded, the sim's publish cap at
  `seqrank up`'s; the answers and reward models of the window too;
- their ratio;
- with ``--arms 1 2 ...``: the ROS loop's rate with K arms (``seqrank up --arms K``: K sim + motion
  pairs under /arm<k>, the one policy acting on all of them), each K in a fresh process, and its
  ratio to one arm (the arms share only the policy process, so the rate can grow with free cores);
- latency of one push through /motion/push from a client (median, p99), sim and motion only, and
  where it goes: to the goal's acceptance, to the motion node's trajectory, to the result;
- CPU per node (utime+stime from /proc over the measured window, as a percentage of one core).

Usage: python tests/benchmarks/bench_ros_loop.py [--seconds 60] [--pushes 40] [--arms 1 2]
[--rounds 1] [--full] [--json-out FILE]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))
os.environ.setdefault("ROS_DOMAIN_ID", "91")
os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")


def in_process(actions: int) -> float:
    from sim import make_env

    env = make_env(seed=0)
    rng = np.random.default_rng(0)
    env.reset(seed=0)
    t0 = time.perf_counter()
    for _ in range(actions):
        _, _, term, trunc, _ = env.step(int(rng.integers(8)))
        if term or trunc:
            env.reset()
    return actions / (time.perf_counter() - t0)


def _cpu_seconds(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _params(base: dict, sets: list[str] | None) -> dict:
    """``base`` with the ``NODE.PARAM=VALUE`` items on top, checked and typed as `seqrank up --set` does."""
    import copy

    from seqrank_cli.up import _apply_set

    tree = copy.deepcopy(base)
    for item in sets or []:
        _apply_set(tree, item)
    return tree


#: The loop of the ROS-loop figure: the arm, its motion and the policy (on the true reward).
LOOP = ["sim", "motion", "policy"]
#: The full loop (issue 14): every node of `seqrank up` but the console, each in its own process.
FULL_LOOP = ["sim", "motion", "policy", "preference", "teacher", "recorder"]


def ros_loop(seconds: float, warmup: float, arms: int = 1, sets: list[str] | None = None,
             full: bool = False) -> dict:
    """/policy/transition rate of the LOOP nodes (``full``: FULL_LOOP) after ``warmup`` seconds
    from the first transition, over ``seconds``, and each node's CPU over that window."""
    from tests.ros.suite import Probe, running_nodes
    from seqrank_cli.up import SUITE_MAX_PUBLISH_RATE
    from seqrank_interfaces.msg import Preference, RewardModel, Transition
    from seqrank_ros import names

    out: dict = {}
    with tempfile.TemporaryDirectory() as tmp:
        if full:  # as `seqrank up` runs it (its publish cap), the bag in tmp, queries from the start
            base = {"sim": {"ros__parameters": {"real_time_factor": 0.0, "max_publish_rate": SUITE_MAX_PUBLISH_RATE}},
                    "recorder": {"ros__parameters": {"output": f"{tmp}/bag"}}}
        else:
            base = {"sim": {"ros__parameters": {"real_time_factor": 0.0}},
                    "policy": {"ros__parameters": {"reward_source": "true"}}}
        params = _params(base, sets)
        with running_nodes(FULL_LOOP if full else LOOP, Path(tmp), params, arms=arms) as launcher:
            probe = Probe("bench_loop")
            stamps: list[float] = []
            seen = {"answers": 0, "reward_models": 0}
            probe.node.create_subscription(Transition, names.TRANSITION,
                                           lambda _m: stamps.append(time.monotonic()), 100)
            if full:
                probe.node.create_subscription(Preference, names.ANSWERS,
                                               lambda _m: seen.__setitem__("answers", seen["answers"] + 1), 100)
                probe.node.create_subscription(
                    RewardModel, names.REWARD_MODEL,
                    lambda _m: seen.__setitem__("reward_models", seen["reward_models"] + 1), 10)
            probe.wait_for(lambda: len(stamps) > 0, 120, "the first transition")
            time.sleep(warmup)
            pids = {c.name: c.proc.pid for c in launcher.children}
            cpu0 = {n: _cpu_seconds(p) for n, p in pids.items()}
            n0, t0, seen0 = len(stamps), time.monotonic(), dict(seen)
            time.sleep(seconds)
            n1, t1, seen1 = len(stamps), time.monotonic(), dict(seen)
            cpu1 = {n: _cpu_seconds(p) for n, p in pids.items()}
            probe.close()
    out["ros_actions_per_s"] = (n1 - n0) / (t1 - t0)
    out["cpu_percent_of_one_core"] = {n: round(100 * (cpu1[n] - cpu0[n]) / (t1 - t0), 1) for n in cpu0}
    if full:
        out["nodes"] = FULL_LOOP
        out.update({f"{k}_in_window": seen1[k] - seen0[k] for k in seen})
    return out


def wait_done(future, timeout: float = 60.0) -> None:
    """Block until the rclpy future is done (its done callback sets an Event: no busy wait that
    takes the GIL from the probe's executor thread)."""
    import threading

    done = threading.Event()
    future.add_done_callback(lambda _f: done.set())
    if not done.wait(timeout):
        raise AssertionError(f"no answer within {timeout} s")


def push_latency(pushes: int, sets: list[str] | None = None) -> dict:
    """Pushes through /motion/push from a client (sim and motion only), each split where its wall
    time goes: goal sent -> accepted; -> the motion node's trajectory seen on the controller
    topic (it waited for joints and a block pose taken after the goal, then planned); -> the
    result (the sim ran the trajectory, the motion node saw the arm arrive and settle and took a
    block pose after that). Also the sim time one push takes, trajectory and idle running included.

    Each goal carries the stamp of the newest block pose the client has, at least the reset's
    (``Push.Goal.state_stamp``), as the policy's goals do: a goal without one waits for the sim's
    next publish, up to ``sim.fast_followup`` (0.1 s) after the last push's end."""
    from geometry_msgs.msg import PoseStamped
    from seqrank_ros.conversions import time_to_sec
    from seqrank_ros.node_utils import RaceFreeActionClient
    from rosgraph_msgs.msg import Clock
    from trajectory_msgs.msg import JointTrajectory

    from tests.ros.suite import Probe, current_state_qos, running_nodes
    from seqrank_interfaces.action import Push
    from seqrank_interfaces.srv import ResetEpisode
    from seqrank_ros import names

    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        params = _params({"sim": {"ros__parameters": {"real_time_factor": 0.0}}}, sets)
        with running_nodes(["sim", "motion"], Path(tmp), params):
            probe = Probe("bench_push", executor="events")
            seen: dict = {"trajectory_at": None, "clock": 0.0, "block_stamp": None}
            probe.node.create_subscription(JointTrajectory, names.JTC_TOPIC,
                                           lambda _m: seen.__setitem__("trajectory_at", time.perf_counter()), 10)
            probe.node.create_subscription(
                Clock, names.CLOCK, lambda m: seen.__setitem__("clock", m.clock.sec + m.clock.nanosec * 1e-9), 10)
            probe.node.create_subscription(PoseStamped, names.BLOCK_POSE,
                                           lambda m: seen.__setitem__("block_stamp", m.header.stamp),
                                           current_state_qos())
            client = RaceFreeActionClient(probe.node, Push, names.PUSH_ACTION)
            assert client.wait_for_server(timeout_sec=60)
            # Warm-up push, not timed: the first goal's response can be lost while the server's
            # reply writer is still matching the new client (DDS discovery), so resend it.
            for _ in range(4):
                warm = client.send_goal_async(Push.Goal(heading_bin=0, distance=0.02))
                deadline = time.monotonic() + 15
                while not warm.done() and time.monotonic() < deadline:
                    time.sleep(0.02)
                if warm.done() and warm.result().accepted:
                    res = warm.result().get_result_async()
                    probe.wait_for(res.done, 60, "warm-up result")
                    break
                time.sleep(2.0)  # rejected as busy: the lost first goal is still running
            else:
                raise AssertionError("the motion node never answered a goal")
            rng = np.random.default_rng(0)
            for i in range(pushes):
                if i % 10 == 0:
                    reset = probe.call(ResetEpisode, names.RESET_EPISODE, ResetEpisode.Request(seed=i))
                    floor = reset.block_pose.header.stamp  # no state from before the reset
                latest = seen["block_stamp"]
                stamp = latest if latest is not None and time_to_sec(latest) >= time_to_sec(floor) else floor
                seen["trajectory_at"] = None
                clock0 = seen["clock"]
                t0 = time.perf_counter()
                goal = client.send_goal_async(Push.Goal(heading_bin=int(rng.integers(8)), distance=0.05,
                                                        state_stamp=stamp))
                wait_done(goal)
                t1 = time.perf_counter()
                res = goal.result().get_result_async()
                wait_done(res)
                t3 = time.perf_counter()
                t2 = seen["trajectory_at"] if seen["trajectory_at"] is not None else float("nan")
                rows.append((t3 - t0, t1 - t0, t2 - t1, t3 - t2, seen["clock"] - clock0))
            probe.close()
    a = np.array(rows)
    ms = lambda col, q=50: float(np.nanpercentile(a[:, col], q) * 1000)  # noqa: E731
    return {"push_latency_ms_median": ms(0), "push_latency_ms_p99": ms(0, 99),
            "push_accept_ms_median": ms(1), "push_accept_to_trajectory_ms_median": ms(2),
            "push_trajectory_to_result_ms_median": ms(3),
            "push_sim_seconds_median": float(np.median(a[:, 4]))}


#: The stages of one push of the policy's loop, as seqrank_ros.trace marks them: (from, to).
#: ``sim.burst.first`` / ``.last`` are the push's first and last burst of physics, and
#: ``sim.publish.after`` the sim's first publish after the last one, ``motion.joints.after`` the
#: first joint state the motion node's callback took after that publish.
STAGES = (("policy.goal", "motion.goal"), ("motion.goal", "policy.accepted"),
          ("policy.accepted", "motion.state"), ("motion.state", "motion.planned"),
          ("motion.planned", "motion.message"), ("motion.message", "motion.sent"),
          ("motion.sent", "sim.trajectory"), ("sim.trajectory", "sim.burst.first"),
          ("sim.burst.first", "sim.burst.last"), ("sim.burst.last", "sim.publish.after"),
          ("sim.publish.after", "motion.joints.after"), ("motion.joints.after", "motion.arrived"),
          ("motion.arrived", "motion.succeeded"),
          ("motion.succeeded", "policy.result"), ("policy.result", "policy.poses"),
          ("policy.poses", "policy.observed"), ("policy.observed", "policy.goal.next"))
#: What each stage is, for the printout.
STAGE_NOTES = {
    ("policy.accepted", "motion.state"): "the motion node waits for joints and a block pose taken after the goal",
    ("motion.state", "motion.planned"): "planning (IK + Ruckig)",
    ("motion.planned", "motion.message"): "the JointTrajectory message built",
    ("motion.sent", "sim.trajectory"): "DDS, and the sim parsing and checking the trajectory",
    ("sim.trajectory", "sim.burst.first"): "the first burst of physics",
    ("sim.burst.first", "sim.burst.last"): "the other bursts (the trajectory and the hold after it)",
    ("motion.message", "motion.sent"): "the message published (serialised)",
    ("sim.burst.last", "sim.publish.after"): "the sim's publish of the settled state",
    ("sim.publish.after", "motion.joints.after"): "DDS, and the motion node's executor (held by the push's poll)",
    ("motion.joints.after", "motion.arrived"): "the push thread wakes and sees the arm arrived",
    ("policy.result", "policy.poses"): "the policy waits for poses taken after the push",
    ("policy.poses", "policy.observed"): "the learner stores the transition (its DQN step runs during the next push)",
    ("policy.observed", "policy.goal.next"): "the transition published, the next action chosen",
}


def read_trace(folder: Path) -> list[tuple[int, str]]:
    """Every mark of every process's ``*.trace`` file in ``folder``, in time order."""
    events = []
    for path in sorted(Path(folder).glob("*.trace")):
        for line in path.read_text().splitlines():
            t, _, name = line.partition(" ")
            if name:
                events.append((int(t), name))
    events.sort()
    return events


def trace_stages(events: list[tuple[int, str]], skip: int = 20) -> dict:
    """Per-push stage durations (ms) from seqrank_ros.trace marks of the one-arm loop: each push
    runs from one ``policy.goal`` to the next; a push is counted when it has every stage (one
    that failed, or ended an episode so that a ``policy.episode`` and a reset came before the next
    goal, does not). The first ``skip`` (at most a fifth of them) are left out: the start-up.
    Returns ``{"pushes": n, "stages": [{"from", "to", "median_ms", "mean_ms"}], "push_ms_median": ...}``."""
    import bisect

    publishes = [t for t, e in events if e == "sim.publish"]
    joints = [t for t, e in events if e == "motion.joints"]
    pushes, current = [], None
    for t, e in events:
        if e == "policy.episode":  # the push before a reset: its last stage has the reset in it
            current = None
        elif e == "policy.goal":
            if current is not None:
                current["policy.goal.next"] = t
                pushes.append(current)
            current = {"policy.goal": t}
        elif current is None or e in ("sim.publish", "motion.joints"):
            continue
        elif e == "sim.burst":
            current.setdefault("sim.burst.first", t)
            current["sim.burst.last"] = t
        else:
            current.setdefault(e, t)
    for p in pushes:
        if "sim.burst.last" in p:
            i = bisect.bisect_left(publishes, p["sim.burst.last"])
            if i < len(publishes):
                p["sim.publish.after"] = publishes[i]
                j = bisect.bisect_left(joints, publishes[i])
                if j < len(joints):
                    p["motion.joints.after"] = joints[j]
    needed = {name for stage in STAGES for name in stage}
    done = [p for p in pushes[min(skip, len(pushes) // 5):] if needed <= p.keys()
            and all(p[a] <= p[b] for a, b in STAGES if (a, b) != ("policy.accepted", "motion.state"))]
    stages = []
    for a, b in STAGES:
        d = np.array([(p[b] - p[a]) / 1e6 for p in done]) if done else np.array([np.nan])
        stages.append({"from": a, "to": b, "median_ms": float(np.median(d)), "mean_ms": float(np.mean(d))})
    whole = [(p["policy.goal.next"] - p["policy.goal"]) / 1e6 for p in done]
    return {"pushes": len(done), "stages": stages,
            "push_ms_median": float(np.median(whole)) if whole else float("nan")}


def traced_loop(seconds: float, warmup: float, sets: list[str] | None = None, full: bool = False) -> dict:
    """The one-arm loop with seqrank_ros.trace on in every node: where a push's wall time goes."""
    with tempfile.TemporaryDirectory() as folder:
        os.environ["SEQRANK_TRACE"] = folder  # the nodes' environment (running_nodes copies it)
        try:
            got = ros_loop(seconds, warmup, 1, sets, full)
        finally:
            del os.environ["SEQRANK_TRACE"]
        stages = trace_stages(read_trace(Path(folder)))
    return {"traced_ros_actions_per_s": got["ros_actions_per_s"], "push_stages": stages}


def print_stages(stages: dict) -> None:
    print(f"where a push's wall time goes ({stages['pushes']} pushes, seqrank_ros.trace; "
          f"median push {stages['push_ms_median']:.1f} ms):")
    for row in stages["stages"]:
        note = STAGE_NOTES.get((row["from"], row["to"]), "")
        print(f"  {row['from']:>18} -> {row['to']:<18} median {row['median_ms']:6.2f} ms  "
              f"mean {row['mean_ms']:6.2f} ms  {note}")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=60.0, help="measured window of the ROS loop")
    ap.add_argument("--warmup", type=float, default=10.0)
    ap.add_argument("--pushes", type=int, default=40, help="pushes for the latency figure")
    ap.add_argument("--actions", type=int, default=300, help="in-process actions")
    ap.add_argument("--arms", type=int, nargs="+", default=[1],
                    help="arm counts of the ROS loop (seqrank up --arms K), each measured in turn")
    ap.add_argument("--set", action="append", default=[], metavar="NODE.PARAM=VALUE",
                    help="a node parameter for the ROS loop (repeatable), e.g. sim.max_publish_rate=50")
    ap.add_argument("--ab", default=None, metavar="NODE.PARAM=VALUE",
                    help="also measure each arm count with this parameter, alternating with the runs "
                         "without it (an A/B pair in one run); env:NAME=VALUE sets an environment "
                         "variable of the nodes instead, e.g. env:SEQRANK_EXECUTOR=single")
    ap.add_argument("--rounds", type=int, default=1, help="passes over --arms (alternating, for the noise)")
    ap.add_argument("--full", action="store_true",
                    help="the full loop (every node of `seqrank up` but the console) instead of sim, motion "
                         "and policy, in every loop phase (--ab and --trace included)")
    ap.add_argument("--trace", action="store_true",
                    help="also run the one-arm loop once with seqrank_ros.trace on in every node, and "
                         "print where a push's wall time goes, stage by stage")
    ap.add_argument("--json-out", default=None)
    ap.add_argument("--phase", choices=("in_process", "loop", "latency", "trace"), default=None,
                    help=argparse.SUPPRESS)  # one measurement in a fresh process (one rclpy init each)
    args = ap.parse_args()
    import torch

    torch.set_num_threads(1)
    if args.phase:
        fn = {"in_process": lambda: {"in_process_actions_per_s": in_process(args.actions)},
              "loop": lambda: ros_loop(args.seconds, args.warmup, args.arms[0], args.set, args.full),
              "latency": lambda: push_latency(args.pushes, args.set),
              "trace": lambda: traced_loop(args.seconds, args.warmup, args.set, args.full)}[args.phase]
        print("RESULT " + json.dumps(fn()))
        return 0
    import subprocess

    if any(k < 1 for k in args.arms) or args.rounds < 1:
        ap.error("--arms and --rounds must be >= 1")

    if args.ab and args.ab.startswith("env:") and "=" not in args.ab:
        ap.error("--ab env:NAME=VALUE")

    def phase_run(phase: str, arms: int = 1, variant: str = "") -> dict | None:
        env = dict(os.environ)
        if variant.startswith("env:"):
            name, value = variant[4:].split("=", 1)
            env[name] = value
            variant = ""
        sets = [a for item in args.set + ([variant] if variant else []) for a in ("--set", item)]
        out = subprocess.run([sys.executable, __file__, "--phase", phase, "--seconds", str(args.seconds),
                              "--warmup", str(args.warmup), "--pushes", str(args.pushes),
                              "--actions", str(args.actions), "--arms", str(arms), *sets,
                              *(["--full"] if args.full else [])],
                             capture_output=True, text=True, env=env)
        line = next((l for l in out.stdout.splitlines() if l.startswith("RESULT ")), None)
        if line is None:
            print(out.stdout[-2000:], out.stderr[-4000:], file=sys.stderr)
            return None
        return json.loads(line[7:])

    result: dict = {}
    by_arms: dict[int, list[float]] = {k: [] for k in args.arms}
    cpu_by_arms: dict[int, dict] = {}
    variants = [""] + ([args.ab] if args.ab else [])
    ab: dict[str, list[float]] = {}
    phases = ([("in_process", 1, "")] + [("loop", k, v) for _ in range(args.rounds) for k in args.arms
                                         for v in variants] + [("latency", 1, "")]
              + ([("trace", 1, "")] if args.trace else []))
    for phase, arms, variant in phases:
        got = phase_run(phase, arms, variant)
        if got is None:
            return 1
        if variant:
            ab.setdefault(str(arms), []).append(got["ros_actions_per_s"])
        elif phase == "loop":
            by_arms[arms].append(got["ros_actions_per_s"])
            cpu_by_arms[arms] = got["cpu_percent_of_one_core"]
            if arms == args.arms[0]:
                result.update(got)
        else:
            result.update(got)
    result["ros_actions_per_s"] = float(np.median(by_arms[args.arms[0]]))
    result["ros_actions_per_s_runs"] = by_arms[args.arms[0]]
    if args.ab:
        result["ab_variant"] = args.ab
        result["ab_actions_per_s_by_arms"] = ab
        result["ab_ratio_over_baseline_by_arms"] = {
            k: float(np.median(v)) / float(np.median(by_arms[int(k)])) for k, v in ab.items()}
    result["ratio_ros_over_in_process"] = result["ros_actions_per_s"] / result["in_process_actions_per_s"]
    if len(args.arms) > 1 or args.arms != [1]:
        base = float(np.median(by_arms[1])) if by_arms.get(1) else None
        result["ros_actions_per_s_by_arms"] = {str(k): v for k, v in by_arms.items()}
        result["ros_actions_per_s_median_by_arms"] = {str(k): float(np.median(v)) for k, v in by_arms.items()}
        if base:
            result["speedup_over_one_arm"] = {str(k): float(np.median(v)) / base for k, v in by_arms.items()}
        result["cpu_percent_of_one_core_by_arms"] = {str(k): v for k, v in cpu_by_arms.items()}
        result["cores"] = os.cpu_count()
    for k, v in result.items():
        if k != "push_stages":
            print(f"{k}: {round(v, 3) if isinstance(v, float) else v}")
    if "push_stages" in result:
        print_stages(result["push_stages"])
    if args.json_out:
        Path(args.json_out).write_text(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
