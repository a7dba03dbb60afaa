"""`seqrank up` and its launcher: respawn with backoff, give up on a node that keeps dying,
clean shutdown with no orphans."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[2]


def _children_of(pid: int) -> list[int]:
    out = subprocess.run(["ps", "-o", "pid=", "--ppid", str(pid)], capture_output=True, text=True)
    return [int(p) for p in out.stdout.split()]


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    stat = Path(f"/proc/{pid}/stat")
    return stat.exists() and stat.read_text().split(")")[-1].split()[0] != "Z"


def test_a_killed_node_is_respawned(ros_env, tmp_path) -> None:
    from seqrank_ros.launcher import Launcher, build_params

    params_file = tmp_path / "params.yaml"
    params_file.write_text(yaml.safe_dump(build_params("nominal", "root", None, sim_time=False)))
    messages: list[str] = []
    launcher = Launcher(["teacher"], params_file, tmp_path / "logs", env=ros_env, echo=messages.append)
    launcher.start()
    try:
        first = launcher.pid("teacher")
        time.sleep(2.0)
        os.kill(first, signal.SIGKILL)
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline and (launcher.pid("teacher") in (None, first)):
            launcher.poll()
            time.sleep(0.1)
        assert launcher.pid("teacher") not in (None, first), messages
        assert launcher.failed is None
        assert any("respawning" in m for m in messages) and any("restarting teacher" in m for m in messages)
    finally:
        launcher.stop()
    assert not _alive(first)


def test_a_node_that_keeps_dying_ends_the_launcher_with_an_error(ros_env, tmp_path) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text(yaml.safe_dump({"teacher": {"ros__parameters": {"teacher": "no-such-teacher"}}}))
    proc = subprocess.run(
        [sys.executable, "-m", "seqrank_cli.main", "up", "--nodes", "teacher", "--params", str(bad),
         "--max-restarts", "2", "--run-dir", str(tmp_path / "run"), "--status-period", "100"],
        cwd=ROOT, env=ros_env, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 1, proc.stdout + proc.stderr
    assert "giving up" in proc.stderr and "teacher died 3 times" in proc.stderr


def test_sigterm_stops_every_node_with_no_orphans(ros_env, tmp_path) -> None:
    proc = subprocess.Popen(
        [sys.executable, "-m", "seqrank_cli.main", "up", "--nodes", "preference,teacher",
         "--run-dir", str(tmp_path / "run"), "--data-dir", str(tmp_path / "data"), "--status-period", "1"],
        cwd=ROOT, env=ros_env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        deadline = time.monotonic() + 60
        kids: list[int] = []
        while time.monotonic() < deadline and len(kids) < 2:
            kids = _children_of(proc.pid)
            time.sleep(0.2)
        assert len(kids) == 2, f"expected 2 node processes, found {kids}"
        line = proc.stdout.readline()
        while line and "[up]" not in line:
            line = proc.stdout.readline()
        time.sleep(2.0)
        proc.send_signal(signal.SIGTERM)
        out, _ = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, out
    assert "[up] summary" in out
    time.sleep(0.5)
    assert not [k for k in kids if _alive(k)], "node processes outlived the launcher"


def test_the_run_data_dir_rule(tmp_path) -> None:
    from seqrank_cli.up import run_data_dir

    run = tmp_path / "run"
    assert run_data_dir(None, run, {}) == run / "data"
    assert run_data_dir(None, run, {"SEQRANK_DATA_DIR": str(tmp_path / "env")}) == tmp_path / "env"
    assert run_data_dir(str(tmp_path / "flag"), run, {"SEQRANK_DATA_DIR": "/x"}) == tmp_path / "flag"


def test_the_launcher_environment_carries_the_data_dir(tmp_path) -> None:
    from seqrank_ros.launcher import Launcher

    params = tmp_path / "params.yaml"
    params.write_text("{}\n")
    launcher = Launcher(["teacher"], params, tmp_path / "logs", env={"SEQRANK_DATA_DIR": "/old"},
                        data_dir=tmp_path / "data")
    assert launcher.env["SEQRANK_DATA_DIR"] == launcher.data_dir == str(tmp_path / "data")


# ---------------------------------------------------------------------------- --network
def _resolve(host: str) -> str | None:
    return {"robot-pc": "10.0.0.5", "10.0.0.6": "10.0.0.6", "ds": "10.0.0.9"}.get(host)


def test_the_network_forms_and_their_environment() -> None:
    from seqrank_ros.network import LOCAL_PROFILE, parse_network

    shell = {"ROS_DOMAIN_ID": "7", "PATH": "/bin"}
    cases = {
        (): {"ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST", "FASTRTPS_DEFAULT_PROFILES_FILE": str(LOCAL_PROFILE)},
        ("local",): {"ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST", "FASTRTPS_DEFAULT_PROFILES_FILE": str(LOCAL_PROFILE)},
        ("subnet",): {"ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET"},
        ("peers", "robot-pc,10.0.0.6"): {"ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST",
                                          "ROS_STATIC_PEERS": "robot-pc;10.0.0.6"},
        ("peers=robot-pc",): {"ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST", "ROS_STATIC_PEERS": "robot-pc"},
        ("discovery-server", "ds,10.0.0.6:11900"): {"ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST",
                                                     "ROS_DISCOVERY_SERVER": "10.0.0.9:11811;10.0.0.6:11900"},
    }
    for tokens, expected in cases.items():
        network = parse_network(list(tokens), resolve=_resolve)
        env, warnings = network.environment(shell)
        assert env == {**shell, **expected} and warnings == [], tokens
        line = network.describe(env)
        assert "ROS_DOMAIN_ID=7" in line
        assert ("OPEN" in line and "can command the arm" in line) == (network.mode != "local"), line


def test_the_shell_never_opens_the_nodes_by_itself() -> None:
    from seqrank_ros.network import Network, parse_network

    shell = {"ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET", "ROS_STATIC_PEERS": "10.9.9.9",
             "ROS_DISCOVERY_SERVER": "10.9.9.8:11811", "ROS_LOCALHOST_ONLY": "1"}
    env, warnings = Network().environment(shell)
    assert env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST"
    assert "ROS_STATIC_PEERS" not in env and "ROS_DISCOVERY_SERVER" not in env and "ROS_LOCALHOST_ONLY" not in env
    assert len(warnings) == 3 and all("overridden" in w for w in warnings), warnings
    assert "ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET from the environment is overridden" in warnings[0]
    # An explicit choice wins over the shell too, and says so.
    env, warnings = parse_network(["subnet"]).environment(shell)
    assert env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "SUBNET" and "ROS_STATIC_PEERS" not in env
    assert len(warnings) == 3 and "(--network subnet)" in warnings[0]
    # The user's own Fast DDS profile is kept, with a warning; ours never leaves `local`.
    env, warnings = Network().environment({"FASTRTPS_DEFAULT_PROFILES_FILE": "/etc/mine.xml"})
    assert env["FASTRTPS_DEFAULT_PROFILES_FILE"] == "/etc/mine.xml" and "is kept" in warnings[0]
    local, _ = Network().environment({})
    env, warnings = parse_network(["subnet"]).environment(local)
    assert "FASTRTPS_DEFAULT_PROFILES_FILE" not in env


def test_bad_network_values_are_refused_with_the_reason() -> None:
    from seqrank_ros.network import NetworkError, parse_network

    for tokens, match in [(["wifi"], "unknown network 'wifi'"), (["subnet", "10.0.0.1"], "takes no addresses"),
                          (["peers"], "takes one comma-separated list"), (["peers", "a", "b"], "one comma"),
                          (["peers", "robot-pc,"], "empty entry"), (["peers", "nowhere"], "does not resolve"),
                          (["peers", "robot-pc;rm"], "not a host name"),
                          (["discovery-server", "ds:0"], "not 1..65535"),
                          (["discovery-server", "ds:http"], "not 1..65535")]:
        try:
            parse_network(tokens, resolve=_resolve)
        except NetworkError as exc:
            assert match in str(exc), (tokens, str(exc))
        else:
            raise AssertionError(f"{tokens} was accepted")


def test_the_launcher_keeps_nodes_on_this_host_by_default(tmp_path) -> None:
    from seqrank_ros.launcher import Launcher
    from seqrank_ros.network import LOCAL_PROFILE, Network

    params = tmp_path / "params.yaml"
    params.write_text("{}\n")
    shell = {"ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET"}
    launcher = Launcher(["teacher"], params, tmp_path / "logs", env=shell)
    assert launcher.env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST"
    assert launcher.env["FASTRTPS_DEFAULT_PROFILES_FILE"] == str(LOCAL_PROFILE) and LOCAL_PROFILE.is_file()
    assert launcher.network_warnings
    opened = Launcher(["teacher"], params, tmp_path / "logs", env=shell, network=Network("subnet"))
    assert opened.env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "SUBNET" and not opened.network_warnings


def test_seqrank_up_refuses_a_bad_network_and_writes_nothing(tmp_path) -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "seqrank_cli.main", "up", "--nodes", "teacher", "--run-dir", str(tmp_path / "run"),
         "--network", "peers", "no-such-host.invalid"], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert "peer 'no-such-host.invalid' does not resolve" in proc.stderr
    assert not (tmp_path / "run").exists()


@pytest.mark.parametrize("profile", ["nominal", "shifted", "real"])
def test_the_motion_node_plans_for_the_sim_profiles_block_and_push(profile, tmp_path) -> None:
    """Under the sim, the motion node's block size and push distance are the profile's, the same
    the in-process env plans with (on `real`: a 5.5 cm block, 7 cm pushes); --params still wins,
    and without the sim (a real arm) the node's own defaults stay."""
    from seqrank_ros.launcher import build_params
    from sim.env import PushEnv

    env = PushEnv(profile=profile)
    try:
        expected = {"planner.block_half_size": env.motion_config.block_half_size,
                    "default_distance": env.push_distance}
    finally:
        env.close()
    motion = build_params(profile, "root", None, sim_time=True)["motion"]["ros__parameters"]
    assert {k: motion[k] for k in expected} == pytest.approx(expected)
    user = tmp_path / "mine.yaml"
    user.write_text(yaml.safe_dump({"motion": {"ros__parameters": {"default_distance": 0.04}}}))
    assert build_params(profile, "root", str(user), sim_time=True)["motion"]["ros__parameters"]["default_distance"] == 0.04
    real_arm = build_params(profile, "root", None, sim_time=False)
    assert "planner.block_half_size" not in real_arm.get("motion", {}).get("ros__parameters", {})


def test_the_sim_node_takes_every_profile_that_seqrank_up_offers() -> None:
    """`seqrank up --profile shifted` used to start a sim node that refused its own profile
    (its config knew only nominal and real): every profile of sim/profiles.py is taken, an
    unknown one is refused with the list."""
    from seqrank_ros.nodes.sim_node import SimNodeConfig
    from seqrank_cli import up
    from sim.profiles import PROFILES

    parser = __import__("argparse").ArgumentParser()
    up.add_arguments(parser)
    offered = next(a.choices for a in parser._actions if a.dest == "profile")
    assert set(offered) == set(PROFILES)
    for name in offered:
        assert SimNodeConfig(profile=name).profile == name
    with pytest.raises(ValueError, match="profile must be one of"):
        SimNodeConfig(profile="moon")


def test_the_registry_names_every_config_a_node_declares_its_parameters_from() -> None:
    """`seqrank up --set` checks names against registry.PARAMETERS: it must list, in order, the
    config dataclasses each node passes to declare_config (read from the node's own source)."""
    import importlib
    import inspect
    import re

    from seqrank_ros.registry import NODES, PARAMETERS

    assert set(PARAMETERS) == set(NODES)
    for node, (module, _script) in NODES.items():
        source = inspect.getsource(importlib.import_module(module))
        declared = re.findall(r'declare_config\(self, (\w+)(?:, prefix="([^"]*)")?\)', source)
        assert declared, node
        assert declared == [(ref.split(":")[1], prefix) for ref, prefix in PARAMETERS[node]], node


def test_seqrank_up_set_takes_node_parameters_and_refuses_unknown_ones(tmp_path) -> None:
    """--set NODE.PARAM=VALUE lands in the run's parameter file after --params; a misspelt
    parameter (which ROS would silently ignore) or node is refused, exit 2, nothing written."""
    from seqrank_cli import up

    sets: dict = {}
    for item in ("policy.dqn.start_epsilon=0.3", "policy.checkpoint_in=runs/x/checkpoint.pt",
                 "preference.session_interval=100", "console.port=9000", "sim.max_publish_rate=50",
                 "console.token=123"):
        up._apply_set(sets, item)
    # Each value has its parameter's declared type (a float 50.0, a string "123"): rclpy refuses
    # another, and the node would die at its start.
    assert sets == {"policy": {"ros__parameters": {"dqn.start_epsilon": 0.3, "checkpoint_in": "runs/x/checkpoint.pt"}},
                    "preference": {"ros__parameters": {"session_interval": 100}},
                    "console": {"ros__parameters": {"port": 9000, "token": "123"}},
                    "sim": {"ros__parameters": {"max_publish_rate": 50.0}}}
    assert type(sets["sim"]["ros__parameters"]["max_publish_rate"]) is float
    from seqrank_ros.launcher import build_params

    user = tmp_path / "mine.yaml"
    user.write_text(yaml.safe_dump({"preference": {"ros__parameters": {"session_interval": 7, "feedback_start": 3}}}))
    merged = build_params("real", "root", str(user), sim_time=True, sets=sets)["preference"]["ros__parameters"]
    assert (merged["session_interval"], merged["feedback_start"]) == (100, 3)
    for bad, why in (("policy.dqn.strat_epsilon=0.3", "did you mean dqn.start_epsilon"),
                     ("polcy.seed=1", "no node 'polcy'"), ("policy.seed", "NODE.PARAM=VALUE"),
                     ("policy.seed=[1, 2]", "a number, a bool or a string"),
                     ("policy.seed=1.5", "policy.seed takes a int"), ("sim.real_time_factor=yes", "takes a float")):
        with pytest.raises(ValueError, match=re.escape(why)):
            up._apply_set({}, bad)
        proc = subprocess.run([sys.executable, "-m", "seqrank_cli.main", "up", "--nodes", "teacher",
                               "--run-dir", str(tmp_path / "run"), "--set", bad],
                              cwd=ROOT, capture_output=True, text=True, timeout=60)
        assert proc.returncode == 2 and why in proc.stderr, proc.stdout + proc.stderr
        assert not (tmp_path / "run").exists()
