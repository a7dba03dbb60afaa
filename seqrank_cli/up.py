"""`seqrank up`: the node suite, each node in its own process, supervised."""

from __future__ import annotations

import argparse
import os
import signal
import sys
import threading
import time
from datetime import datetime
from pathlib import Path

HELP = "run the ROS 2 node suite (sim arm, motion, policy, preferences, teacher, recorder)"
DESCRIPTION = (
    "Start the nodes, each in its own process with --ros-args and one YAML parameter file, print "
    "a status line, respawn a node that dies (with backoff) and exit non-zero if one keeps dying. "
    "Ctrl-C or SIGTERM stops every node. Logs and the parameter file go to runs/<name>/, the bag "
    "to bags/<name>/, durable state (every accepted answer, the policy checkpoint) to the data "
    "folder, from which a respawned node or a later run with the same --data-dir resumes. On a "
    "real arm, leave out `sim` and run ur_robot_driver instead. The nodes stay on this host "
    "(DDS discovery and UDP on localhost) unless --network opens them to other hosts."
)
ROOT = Path(__file__).resolve().parents[1]
#: The sim's cap on state messages per wall second under `seqrank up` (SimNodeConfig.max_publish_rate).
SUITE_MAX_PUBLISH_RATE = 50.0


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--nodes", default=None,
                        help="comma-separated nodes to start (default: sim,motion,policy,preference,"
                        "teacher,recorder; also: console)")
    parser.add_argument("--profile", choices=("nominal", "shifted", "real"), default="nominal",
                        help="sim profile (default: nominal); with the sim, the motion node also "
                             "plans for the profile's block size and pushes its push distance, as "
                             "`seqrank train` does (on real: 5.5 cm block, 7 cm pushes)")
    parser.add_argument("--method", choices=("root", "sequential", "pairwise", "insertion"), default="root",
                        help="comparison method of the preference node (default: root)")
    parser.add_argument("--arms", type=int, default=1, metavar="K",
                        help="arms to run (default 1): K > 1 starts a sim and a motion node per arm "
                             "under /arm0 .. /arm<K-1>, as K UR drivers under namespaces would be; one "
                             "policy acts on all of them and one preference service pools their segments")
    parser.add_argument("--local-arms", default=None, metavar="K,K...",
                        help="with --arms: start only these arms' sim and motion nodes on this host "
                             "(default: all); the others run on their own hosts (README: Several arms)")
    parser.add_argument("--teacher", default="oracle",
                        help="scripted teacher preset: oracle, stochastic, mistake, skip, equal, myopic")
    parser.add_argument("--params", default=None, metavar="FILE",
                        help="YAML file of ros__parameters per node, applied last")
    parser.add_argument("--duration", type=float, default=0.0,
                        help="stop after this many wall seconds (0: run until Ctrl-C)")
    parser.add_argument("--feedback-start", type=int, default=None, metavar="STEPS",
                        help="policy steps before the first query (default: the paper schedule's 1000, "
                             "as `seqrank train`; --params can set it too)")
    parser.add_argument("--real-time-factor", type=float, default=0.0,
                        help="sim seconds per wall second; 0 = as fast as possible (default)")
    parser.add_argument("--name", default=None, help="run name (default: a timestamp)")
    parser.add_argument("--run-dir", default=None,
                        help="folder for the parameter file, logs and summary (default: runs/<name>)")
    parser.add_argument("--data-dir", default=None, metavar="DIR",
                        help="folder of durable state that every node resumes from (the label store "
                        "<DIR>/preference/labels.sqlite, the policy checkpoint); default: "
                        "$SEQRANK_DATA_DIR if set, else <run dir>/data")
    parser.add_argument("--status-period", type=float, default=5.0, help="seconds between status lines")
    parser.add_argument("--max-restarts", type=int, default=5,
                        help="respawns allowed per node within a minute before giving up")
    parser.add_argument("--set", action="append", default=[], metavar="NODE.PARAM=VALUE",
                        help="one node parameter, applied after --params (repeatable; VALUE is "
                             "YAML, e.g. --set policy.checkpoint_in=runs/x/checkpoint.pt)")
    parser.add_argument("--network", nargs="+", default=None, metavar=("MODE", "ADDRESSES"),
                        help="which hosts may reach the nodes: local (the default: this host only, "
                        "whatever the environment's ROS_AUTOMATIC_DISCOVERY_RANGE says), subnet "
                        "(multicast discovery), peers HOST[,HOST...] (ROS_STATIC_PEERS) or "
                        "discovery-server HOST[:PORT][,...] (ROS_DISCOVERY_SERVER). There is no DDS "
                        "security: whoever reaches the nodes can command the arm, so anything but "
                        "local prints what it opens (README: Threat model)")


class _Monitor:
    """An in-process ROS node that reads the suite's progress for the status line."""

    def __init__(self) -> None:
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from seqrank_interfaces.msg import EpisodeSummary, Transition
        from seqrank_interfaces.srv import GetStatus

        from rclpy.signals import SignalHandlerOptions

        # The launcher handles Ctrl-C and SIGTERM itself (it must stop the nodes first).
        rclpy.init(args=["seqrank_up", "--ros-args", "-r", "__node:=seqrank_up"],
                   signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node("seqrank_up")
        self.status_client = self.node.create_client(GetStatus, "/preference/status")
        self.episodes: list = []
        self.node.create_subscription(EpisodeSummary, "/policy/episode", self.episodes.append, 50)
        #: time.monotonic() of the first /policy/transition: the first push done (None: none yet).
        self.first_transition_at: float | None = None
        self.node.create_subscription(Transition, "/policy/transition", self._on_transition, 50)
        self.executor = SingleThreadedExecutor()
        self.executor.add_node(self.node)
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._stop = False
        self._thread.start()
        self._GetStatus = GetStatus

    def _on_transition(self, _msg) -> None:
        if self.first_transition_at is None:
            self.first_transition_at = time.monotonic()

    def _spin(self) -> None:
        from rclpy.executors import ExternalShutdownException

        try:
            while not self._stop:
                self.executor.spin_once(timeout_sec=0.1)
        except ExternalShutdownException:
            pass

    def status(self):
        if not self.status_client.service_is_ready():
            return None
        future = self.status_client.call_async(self._GetStatus.Request())
        deadline = time.monotonic() + 2.0
        while not future.done() and time.monotonic() < deadline:
            time.sleep(0.01)
        return future.result() if future.done() else None

    def close(self) -> None:
        import rclpy

        self._stop = True
        self._thread.join(timeout=2)
        self.node.destroy_node()
        rclpy.shutdown()


def _status_line(monitor: _Monitor, alive: dict[str, bool], t0: float) -> tuple[str, dict]:
    eps = monitor.episodes
    recent = eps[-20:]
    s = monitor.status()
    info = {
        "elapsed_s": round(time.monotonic() - t0, 1),
        "episodes": len(eps),
        "steps": int(eps[-1].total_steps) if eps else 0,
        "success_rate_last20": round(sum(e.success for e in recent) / len(recent), 3) if recent else None,
        "answers": s.feedback_count if s else None,
        "pairs": s.pair_count if s else None,
        "efficiency": round(float(s.efficiency), 3) if s else None,
        "reward_model_version": s.reward_model_version if s else None,
        "reward_heldout_accuracy": (round(float(s.reward_heldout_accuracy), 3)
                                    if s and s.reward_heldout_accuracy == s.reward_heldout_accuracy else None),
    }
    down = [n for n, ok in alive.items() if not ok]
    line = (f"[up] {info['elapsed_s']:7.1f}s  episodes {info['episodes']:4d}  steps {info['steps']:6d}  "
            f"success(20) {info['success_rate_last20'] if info['success_rate_last20'] is not None else '-':>5}  "
            f"answers {info['answers'] if s else '-':>4}  pairs {info['pairs'] if s else '-':>5}  "
            f"reward v{info['reward_model_version'] if s else '-'}"
            + (f"  DOWN: {','.join(down)}" if down else ""))
    return line, info


def _use_network_here(env: dict[str, str]) -> None:
    """Give this process the nodes' discovery settings (before rclpy starts in it)."""
    from seqrank_ros.network import MANAGED_VARIABLES

    for name in MANAGED_VARIABLES + ("FASTRTPS_DEFAULT_PROFILES_FILE", "FASTDDS_DEFAULT_PROFILES_FILE"):
        if name in env:
            os.environ[name] = env[name]
        else:
            os.environ.pop(name, None)


def _apply_set(overrides: dict, item: str) -> None:
    """``NODE.PARAM=VALUE`` into ``overrides`` (VALUE parsed as YAML); ValueError when malformed."""
    import difflib

    import yaml

    key, sep, value = item.partition("=")
    node, dot, param = key.partition(".")
    if not (sep and dot and node and param):
        raise ValueError(f"--set takes NODE.PARAM=VALUE, got {item!r}")
    try:
        parsed = yaml.safe_load(value) if value else ""
    except yaml.YAMLError as exc:
        raise ValueError(f"--set {item!r}: the value is not YAML ({exc})") from None
    if isinstance(parsed, (dict, list)) or parsed is None:
        raise ValueError(f"--set {item!r}: the value must be a number, a bool or a string")
    from seqrank_ros.registry import PARAMETERS, parameter_types

    if node not in PARAMETERS:
        raise ValueError(f"--set {item!r}: no node {node!r}; nodes: {', '.join(PARAMETERS)}")
    known = parameter_types(node)
    if param not in known:
        close = difflib.get_close_matches(param, sorted(known), n=3)
        raise ValueError(f"--set {item!r}: the {node} node has no parameter {param!r}"
                         + (f" (did you mean {', '.join(close)}?)" if close else ""))
    # ROS refuses a value of another type than the declared one (the node would die at start):
    # YAML's `50` for a float parameter becomes 50.0, `123` for a string parameter "123".
    want = known[param]
    if want is float and isinstance(parsed, int) and not isinstance(parsed, bool):
        parsed = float(parsed)
    elif want is str and not isinstance(parsed, str):
        parsed = value
    elif want is tuple or not isinstance(parsed, want) or (want is int and isinstance(parsed, bool)):
        raise ValueError(f"--set {item!r}: {node}.{param} takes a {getattr(want, '__name__', want)}")
    overrides.setdefault(node, {"ros__parameters": {}}).setdefault("ros__parameters", {})[param] = parsed


def _write_episodes(path: Path, episodes: list) -> None:
    """Every /policy/episode summary the status monitor saw, one JSON object a line (what
    `seqrank demo` plots)."""
    import json

    with open(path, "w") as f:
        for e in episodes:
            f.write(json.dumps({"episode": int(e.episode), "total_steps": int(e.total_steps),
                                "length": int(e.length), "success": bool(e.success),
                                "true_return": float(e.true_return), "epsilon": float(e.epsilon),
                                "reward_model_version": int(e.reward_model_version),
                                "evaluation": bool(e.evaluation)}) + "\n")


def run_data_dir(explicit: str | None, run_dir: Path, environ: dict[str, str] | None = None) -> Path:
    """The data folder of a run: ``--data-dir``, else ``$SEQRANK_DATA_DIR``, else ``<run dir>/data``
    (absolute, so every node resolves the same folder)."""
    env = os.environ if environ is None else environ
    from seqrank_core.paths import DATA_DIR_ENV

    return Path(explicit or env.get(DATA_DIR_ENV) or run_dir / "data").expanduser().resolve()


def run(args: argparse.Namespace) -> int:
    import json

    import yaml

    from seqrank_ros.launcher import DEFAULT_NODES, Launcher, available_nodes, build_params
    from seqrank_ros.network import NetworkError, parse_network

    try:  # before anything is written: a bad --network changes nothing
        network = parse_network(args.network)
        env, network_warnings = network.environment(os.environ)
    except NetworkError as exc:
        print(f"seqrank up: {exc}", file=sys.stderr)
        return 2
    sets: dict = {}
    try:  # a bad --set too changes nothing
        for item in args.set:
            _apply_set(sets, item)
    except ValueError as exc:
        print(f"seqrank up: {exc}", file=sys.stderr)
        return 2
    if args.arms < 1:
        print(f"seqrank up: --arms must be >= 1, got {args.arms}", file=sys.stderr)
        return 2
    try:
        local_arms = [int(k) for k in args.local_arms.split(",")] if args.local_arms else None
    except ValueError:
        print(f"seqrank up: --local-arms takes arm numbers like 0,1; got {args.local_arms!r}", file=sys.stderr)
        return 2
    if local_arms is not None and (not local_arms or any(not 0 <= k < args.arms for k in local_arms)):
        print(f"seqrank up: --local-arms {args.local_arms}: arms are 0..{args.arms - 1}", file=sys.stderr)
        return 2
    nodes = [n.strip() for n in args.nodes.split(",") if n.strip()] if args.nodes else [
        n for n in DEFAULT_NODES if n in available_nodes()]
    name = args.name or datetime.now().strftime("%Y%m%d-%H%M%S")
    run_dir = Path(args.run_dir) if args.run_dir else ROOT / "runs" / name
    run_dir.mkdir(parents=True, exist_ok=True)
    bag_dir = ROOT / "bags" / name
    data_dir = run_data_dir(args.data_dir, run_dir)
    overrides = {
        # The whole suite shares 2 cores: half the node's default publish cap gave it 11 % more
        # pushes here (SimNodeConfig.max_publish_rate); --set sim.max_publish_rate changes it.
        "sim": {"ros__parameters": {"real_time_factor": float(args.real_time_factor),
                                    "max_publish_rate": SUITE_MAX_PUBLISH_RATE}},
        "teacher": {"ros__parameters": {"teacher": args.teacher}},
        "recorder": {"ros__parameters": {"output": str(bag_dir)}},
        "policy": {"ros__parameters": {"checkpoint_out": str(run_dir / "policy.ckpt")}},
    }
    if args.feedback_start is not None:
        if args.feedback_start < 0:
            print(f"seqrank up: --feedback-start must be >= 0, got {args.feedback_start}", file=sys.stderr)
            return 2
        overrides.setdefault("preference", {"ros__parameters": {}})["ros__parameters"]["feedback_start"] = int(args.feedback_start)
    try:
        params = build_params(args.profile, args.method, args.params, sim_time="sim" in nodes,
                              overrides=overrides, sets=sets, arms=args.arms)
        params_file = run_dir / "params.yaml"
        params_file.write_text(yaml.safe_dump(params, sort_keys=False))
        launcher = Launcher(nodes, params_file, run_dir / "logs", env=env, max_restarts=args.max_restarts,
                            data_dir=data_dir, network=network, arms=args.arms, local_arms=local_arms)
    except (ValueError, OSError, yaml.YAMLError) as exc:
        print(f"seqrank up: {exc}", file=sys.stderr)
        return 2

    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    print(f"[up] run {name}: nodes {', '.join(nodes)}; profile {args.profile}, method {args.method}, "
          f"teacher {args.teacher}" + (f"; {args.arms} arms (/arm0 .. /arm{args.arms - 1})" if args.arms > 1 else ""))
    print(f"[up] parameters {params_file}, logs {run_dir / 'logs'}" +
          (f", bag {bag_dir}" if "recorder" in nodes else ""))
    print(f"[up] data {data_dir} (resumed from when it holds state)")
    for warning in network_warnings:
        print(f"seqrank up: warning: {warning}", file=sys.stderr)
    print(f"[up] {network.describe(env)}", flush=True)
    _use_network_here(launcher.env)  # the status monitor below is a participant too
    started_at = time.monotonic()
    launcher.start()
    monitor = _Monitor()
    t0 = time.monotonic()
    next_status = t0 + args.status_period
    info: dict = {}
    try:
        while not stop.is_set():
            launcher.poll()
            if launcher.failed:
                break
            now = time.monotonic()
            if now >= next_status:
                line, info = _status_line(monitor, launcher.alive(), t0)
                print(line, flush=True)
                next_status = now + args.status_period
            if args.duration and now - t0 >= args.duration:
                break
            stop.wait(0.2)
        line, info = _status_line(monitor, launcher.alive(), t0)
    finally:
        monitor.close()
        launcher.stop()
    if launcher.failed:
        print(f"seqrank up: giving up: {launcher.failed}", file=sys.stderr)
        return 1
    print(line)
    summary = {"run": name, "nodes": nodes, "arms": args.arms, "profile": args.profile, "method": args.method,
               "network": network.mode, **info,
               "first_push_s": (round(monitor.first_transition_at - started_at, 1)
                                if monitor.first_transition_at is not None else None),
               "logs": str(run_dir / "logs"), "data_dir": str(data_dir),
               "bag": str(bag_dir) if "recorder" in nodes else None}
    (run_dir / "summary.json").write_text(json.dumps(summary, indent=2))
    _write_episodes(run_dir / "episodes.jsonl", monitor.episodes)
    print("[up] summary: " + json.dumps(summary))
    return 0
