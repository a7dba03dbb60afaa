"""The launcher behind `seqrank up`: one process per node, supervised.

No ros2 launch here (not available as wheels): each node runs as
``python -m seqrank_ros.<module> --ros-args -r __node:=<name> --params-file <yaml>`` in its own
process. The launcher

- writes one YAML parameter file for the run (defaults, then --profile/--method, then --params);
- respawns a node that dies, with exponential backoff, and gives up (exit 1) when one dies more
  than ``max_restarts`` times within ``restart_window`` seconds;
- gives every node, a respawned one included, the same ``SEQRANK_DATA_DIR`` (the folder of durable
  state: the preference node's label store, the policy's checkpoint), so a respawn resumes;
- gives every node the discovery settings of one ``seqrank_ros.network.Network``: by default
  ``local``, this host only, whatever the environment says (``seqrank up --network`` opens more);
- with ``arms`` = K > 1 (`seqrank up --arms K`), starts the arm's own nodes (``ARM_NODES``: the sim
  and the motion node, as a UR driver and its motion node would be) once per arm, in the
  namespace ``/arm<k>``, each with its own ``/arm<k>/clock``; the policy acts on all K arms and the
  other nodes run once, off sim time (K sims keep K clocks);
- shuts down cleanly on Ctrl-C or SIGTERM: SIGINT to every node, SIGKILL after a grace period;
  children also get SIGKILL from the kernel if the launcher itself is killed (PR_SET_PDEATHSIG),
  so no node is ever orphaned;
- removes the Fast DDS shared memory that dead processes left in /dev/shm (before the nodes
  start, after one dies, after they stop: ``seqrank_ros.shared_memory``).
"""

from __future__ import annotations

import copy
import ctypes
import importlib.util
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import yaml

from seqrank_core.paths import DATA_DIR_ENV  # noqa: E402 (the data folder has one owner)
from seqrank_ros.names import arm_namespace
from seqrank_ros.shared_memory import clean_zombies
from seqrank_ros.network import Network
from seqrank_ros.registry import DEFAULT_NODES, NODES, STOP_GRACE_S, UP_NODES  # noqa: E402

#: Node name -> module (``python -m``), from the one registry (``seqrank_ros.registry``). All
#: nodes that exist in this checkout run by default.
NODE_MODULES: dict[str, str] = {name: NODES[name][0] for name in UP_NODES}
#: The nodes each arm has to itself under ``--arms K``: its driver (here the sim) and its motion node.
ARM_NODES = ("sim", "motion")
#: Nodes that take /clock under use_sim_time but, with several arms, serve them all: there is no
#: one clock for them, so they run on the wall clock (the policy keeps each arm's time itself).
SHARED_SIM_TIME_NODES = ("policy", "preference", "recorder", "player")
__all__ = ["ARM_NODES", "DEFAULT_NODES", "NODE_MODULES", "Launcher", "available_nodes", "build_params",
           "child_name"]


def available_nodes() -> list[str]:
    return [n for n, m in NODE_MODULES.items() if importlib.util.find_spec(m) is not None]


def _merge(base: dict, extra: dict) -> dict:
    out = dict(base)
    for key, value in extra.items():
        out[key] = _merge(out[key], value) if isinstance(value, dict) and isinstance(out.get(key), dict) else value
    return out


def child_name(node: str, arm: int | None) -> str:
    """The launcher's name of a node process (its log file, ``Launcher.pid``): ``arm1_sim`` for
    arm 1's sim under ``--arms K``, the node's own name otherwise."""
    return node if arm is None else f"arm{arm}_{node}"


def build_params(profile: str, method: str, user_file: str | None, sim_time: bool,
                 overrides: dict | None = None, sets: dict | None = None, arms: int = 1) -> dict:
    """The run's parameter tree: package defaults, CLI choices (``overrides``), the user's YAML
    file, then single parameters given on the command line (``sets``, `seqrank up --set`).

    With ``arms`` = K > 1, each arm's sim and motion node (fully qualified ``/arm<k>/sim``, which
    a plain ``sim`` entry does not match) get the ``sim`` and ``motion`` entries, then any
    ``/arm<k>/<node>`` entry of the user's file; arm k's sim draws its noise from seed + k."""
    defaults_path = Path(__file__).resolve().parents[1] / "config" / "defaults.yaml"
    params: dict = yaml.safe_load(defaults_path.read_text()) if defaults_path.exists() else {}
    params = _merge(params, {
        "/**": {"ros__parameters": {"use_sim_time": sim_time}},
        "sim": {"ros__parameters": {"profile": profile, "use_sim_time": False}},
        # Nothing of theirs runs on the node clock (their timers are wall-clock, they stamp
        # nothing): off sim time they skip the /clock subscription, whose 100 messages a wall
        # second under a fast sim cost each of them a tenth to a third of a core in rclpy.
        "teacher": {"ros__parameters": {"use_sim_time": False}},
        "console": {"ros__parameters": {"use_sim_time": False}},
        "preference": {"ros__parameters": {"method": method}},
    })
    if sim_time:
        # The sim stands in for the arm, so the motion node plans for the profile's block and
        # pushes as far as the profile does, exactly as the in-process env (sim.env) does: on
        # `real` a 5.5 cm block and 7 cm pushes, where the node's defaults are 5 cm and 5 cm.
        # On a real arm (no sim node) they are the operator's to set (--params).
        from sim.profiles import get_profile

        shape = get_profile(profile)
        params = _merge(params, {"motion": {"ros__parameters": {
            "planner.block_half_size": shape.block_size / 2, "default_distance": shape.push_distance}}})
    if overrides:
        params = _merge(params, overrides)
    if user_file:
        loaded = yaml.safe_load(Path(user_file).read_text()) or {}
        if not isinstance(loaded, dict):
            raise ValueError(f"{user_file}: expected a mapping of node names to ros__parameters")
        params = _merge(params, loaded)
    if sets:
        params = _merge(params, sets)
    if arms > 1:
        params = _merge(params, {"policy": {"ros__parameters": {"arms": arms}}})
        if sim_time:
            params = _merge(params, {n: {"ros__parameters": {"use_sim_time": False}} for n in SHARED_SIM_TIME_NODES})
        for k in range(arms):
            for node in ARM_NODES:
                base = params.get(node, {"ros__parameters": {}})
                if node == "sim":
                    seed = int(base.get("ros__parameters", {}).get("seed", 0)) + k
                    base = _merge(base, {"ros__parameters": {"seed": seed}})
                # a copy: a YAML dump writes shared objects as aliases, which rcl refuses
                key = f"{arm_namespace(k, arms)}/{node}"
                params[key] = copy.deepcopy(_merge(base, params.get(key, {})))
    return params


def _die_with_parent() -> None:  # runs in the child between fork and exec
    os.setpgid(0, 0)
    try:
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    except OSError:
        pass


@dataclass
class _Child:
    name: str  # the launcher's (child_name): log file, alive(), pid()
    module: str
    node: str = ""  # the ROS node name ('' = name)
    namespace: str = "/"
    proc: subprocess.Popen | None = None
    log: object = None
    deaths: list[float] = field(default_factory=list)
    restart_at: float = 0.0
    starts: int = 0


class Launcher:
    """Starts and supervises the nodes; see the module docstring."""

    def __init__(self, nodes: list[str], params_file: Path, log_dir: Path, env: dict[str, str] | None = None,
                 max_restarts: int = 5, restart_window: float = 60.0, grace: float = 8.0,
                 echo: Callable[[str], None] = print, data_dir: Path | None = None,
                 network: Network | None = None, arms: int = 1, local_arms: list[int] | None = None) -> None:
        if arms < 1:
            raise ValueError(f"arms must be >= 1, got {arms}")
        local = list(range(arms)) if local_arms is None else sorted(set(local_arms))
        if not local or any(not 0 <= k < arms for k in local):
            raise ValueError(f"local arms {local_arms} must be among 0..{arms - 1}")
        unknown = sorted(set(nodes) - set(NODE_MODULES))
        if unknown:
            raise ValueError(f"unknown node(s) {unknown}; choose from {sorted(NODE_MODULES)}")
        missing = sorted(set(nodes) - set(available_nodes()))
        if missing:
            raise ValueError(f"node(s) {missing} are not part of this checkout")
        self.children = []
        for n in nodes:
            if arms > 1 and n in ARM_NODES:
                self.children += [_Child(child_name(n, k), NODE_MODULES[n], n, arm_namespace(k, arms))
                                  for k in local]
            else:
                self.children.append(_Child(n, NODE_MODULES[n], n))
        self.params_file, self.log_dir = params_file, log_dir
        #: who the nodes may reach (default: this host only); ``network_warnings``: what of
        #: ``env`` it overrode or kept (``seqrank up`` prints them)
        self.network = network if network is not None else Network()
        self.env, self.network_warnings = self.network.environment(os.environ if env is None else env)
        if data_dir is not None:
            self.env[DATA_DIR_ENV] = str(data_dir)
        #: SEQRANK_DATA_DIR of every node (None: each node's own default)
        self.data_dir: str | None = self.env.get(DATA_DIR_ENV)
        self.max_restarts, self.restart_window, self.grace = max_restarts, restart_window, grace
        self.echo = echo
        self.failed: str | None = None
        self._stopping = False

    def _start(self, child: _Child) -> None:
        self.log_dir.mkdir(parents=True, exist_ok=True)
        child.log = open(self.log_dir / f"{child.name}.log", "ab", buffering=0)
        cmd = [sys.executable, "-m", child.module, "--ros-args", "-r", f"__node:={child.node or child.name}",
               "--params-file", str(self.params_file)]
        if child.namespace != "/":
            # The arm's nodes in its namespace (they put the arm's interfaces there themselves,
            # seqrank_ros.names.in_arm); their sim time is the arm's own /clock.
            cmd[4:4] = ["-r", f"__ns:={child.namespace}", "-r", f"/clock:={child.namespace}/clock"]
        child.proc = subprocess.Popen(cmd, stdout=child.log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                      env=self.env, preexec_fn=_die_with_parent)
        child.starts += 1

    def start(self) -> None:
        self._clean_shared_memory("an earlier run")
        for child in self.children:
            self._start(child)

    def _clean_shared_memory(self, whose: str) -> None:
        """``fastdds shm clean``: the shared memory that dead processes left (see
        ``seqrank_ros.shared_memory``); live nodes hold theirs and keep it."""
        cleaned = clean_zombies()
        if cleaned:
            self.echo(f"[up] removed the Fast DDS shared memory {whose} left: {cleaned}")

    def poll(self) -> None:
        """Respawn dead nodes (with backoff); set ``failed`` when one keeps dying."""
        now = time.monotonic()
        for child in self.children:
            if child.proc is None:
                if now >= child.restart_at and not self._stopping:
                    self.echo(f"[up] restarting {child.name} (start {child.starts + 1})")
                    self._start(child)
                continue
            rc = child.proc.poll()
            if rc is None or self._stopping:
                continue
            child.proc = None
            child.log.close()
            child.deaths = [t for t in child.deaths if now - t < self.restart_window] + [now]
            if len(child.deaths) > self.max_restarts:
                self.failed = (f"node {child.name} died {len(child.deaths)} times in "
                               f"{self.restart_window:.0f} s (last exit code {rc}); see "
                               f"{self.log_dir / (child.name + '.log')}")
                return
            backoff = min(30.0, 0.5 * 2 ** (len(child.deaths) - 1))
            child.restart_at = now + backoff
            self.echo(f"[up] {child.name} exited with code {rc}; respawning in {backoff:.1f} s")
            self._clean_shared_memory(f"the dead {child.name} node")

    def alive(self) -> dict[str, bool]:
        return {c.name: c.proc is not None and c.proc.poll() is None for c in self.children}

    def pid(self, name: str) -> int | None:
        child = next(c for c in self.children if c.name == name)
        return child.proc.pid if child.proc is not None else None

    def stop(self) -> None:
        """SIGINT every node, wait up to ``grace`` seconds (a node in ``registry.STOP_GRACE_S``:
        its own, if longer), then SIGKILL what is left."""
        self._stopping = True
        running = [c for c in self.children if c.proc is not None and c.proc.poll() is None]
        for c in running:
            try:
                os.killpg(c.proc.pid, signal.SIGINT)
            except ProcessLookupError:
                pass
        start = time.monotonic()
        for c in running:
            grace = max(self.grace, STOP_GRACE_S.get(c.name, 0.0))  # the recorder drains first
            try:
                c.proc.wait(timeout=max(0.1, start + grace - time.monotonic()))
            except subprocess.TimeoutExpired:
                self.echo(f"[up] {c.name} did not stop in {grace:.0f} s: killing it")
                try:
                    os.killpg(c.proc.pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
                c.proc.wait()
        for c in self.children:
            if c.log is not None and not c.log.closed:
                c.log.close()
        self._clean_shared_memory("the nodes")
