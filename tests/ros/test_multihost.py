"""Two hosts: network namespaces joined by a veth pair on a private /30 that exists only inside
the test, as two machines with the same ROS_DOMAIN_ID.

- The loop runs across them (sim and motion on one, policy and preference on the other), with
  the discovery settings of ``seqrank up --network subnet``; Fast DDS is limited to UDP (no
  shared memory), so everything crosses the link.
- ``seqrank up`` keeps its nodes on its own host by default, even from a participant that
  names that host as a static peer (which ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST alone lets
  in), and ``--network subnet`` or ``--network peers`` opens them.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import uuid
from pathlib import Path

import pytest
import yaml

from tests import processes

HERE = Path(__file__).resolve().parent


def _ip(*args: str) -> None:
    subprocess.run(["ip", *args], check=True, capture_output=True, text=True)


@pytest.fixture()
def two_hosts():
    if os.geteuid() != 0 or shutil.which("ip") is None:
        if os.environ.get("CI"):
            pytest.fail("the multi-host test needs root and iproute2 (setup.sh installs iproute2)")
        pytest.skip("needs root and iproute2 to create network namespaces")
    tag = uuid.uuid4().hex[:6]
    a, b = f"sqa{tag}", f"sqb{tag}"
    try:
        _ip("netns", "add", a)
        _ip("netns", "add", b)
        _ip("link", "add", f"va{tag}", "type", "veth", "peer", "name", f"vb{tag}")
        _ip("link", "set", f"va{tag}", "netns", a)
        _ip("link", "set", f"vb{tag}", "netns", b)
        for ns, dev, addr in ((a, f"va{tag}", "10.203.7.1/30"), (b, f"vb{tag}", "10.203.7.2/30")):
            _ip("-n", ns, "addr", "add", addr, "dev", dev)
            _ip("-n", ns, "link", "set", dev, "up", "multicast", "on")
            _ip("-n", ns, "link", "set", "lo", "up")
            _ip("-n", ns, "route", "add", "224.0.0.0/4", "dev", dev)
        yield a, b
    finally:
        for ns in (a, b):
            subprocess.run(["ip", "netns", "del", ns], capture_output=True)


def test_nodes_in_two_network_namespaces_run_the_loop(ros_env, two_hosts, tmp_path) -> None:
    from seqrank_ros.launcher import NODE_MODULES, build_params

    ns_a, ns_b = two_hosts
    params = build_params("nominal", "root", None, sim_time=True, overrides={
        "sim": {"ros__parameters": {"real_time_factor": 0.0}},
        "preference": {"ros__parameters": {"segment.length": 3, "feedback_start": 0}},
    })
    params_file = tmp_path / "params.yaml"
    params_file.write_text(yaml.safe_dump(params))
    from seqrank_ros.network import Network

    env, _ = Network("subnet").environment(ros_env)  # what `seqrank up --network subnet` gives
    env["FASTDDS_BUILTIN_TRANSPORTS"] = "UDPv4"  # no shared memory between the "hosts"
    env["SEQRANK_DATA_DIR"] = str(tmp_path / "data")  # this test's own label store and checkpoint
    procs = []
    try:
        for ns, node in ((ns_a, "sim"), (ns_a, "motion"), (ns_b, "policy"), (ns_b, "preference")):
            log = open(tmp_path / f"{node}.log", "wb")
            procs.append(subprocess.Popen(
                ["ip", "netns", "exec", ns, sys.executable, "-m", NODE_MODULES[node], "--ros-args",
                 "-r", f"__node:={node}", "--params-file", str(params_file)],
                stdout=log, stderr=subprocess.STDOUT, env=env))
        check = subprocess.run(["ip", "netns", "exec", ns_b, sys.executable, str(HERE / "_netns_check.py"),
                                "3", "150"], env=env, capture_output=True, text=True, timeout=200)
        logs = "\n".join(f"--- {p.name}\n{p.read_text(errors='replace')[-2000:]}" for p in tmp_path.glob("*.log"))
        assert check.returncode == 0, f"{check.stdout}{check.stderr}\n{logs}"
    finally:
        for p in procs:
            p.terminate()
        for p in procs:
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                p.kill()


A_ADDRESS, B_ADDRESS = "10.203.7.1", "10.203.7.2"


def _intruder(ns: str, env: dict[str, str], timeout: float) -> subprocess.CompletedProcess:
    return processes.run(["ip", "netns", "exec", ns, sys.executable, str(HERE / "_netns_intruder.py"),
                          str(timeout)], timeout=timeout + 60, env=env)


@pytest.mark.parametrize("network, intruder_peers, reachable", [
    (None, B_ADDRESS, False),  # the default, with ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET in the shell
    (["subnet"], "", True),
    (["peers", B_ADDRESS], A_ADDRESS, True),
], ids=["default", "subnet", "peers"])
def test_seqrank_up_keeps_the_arm_on_its_host_unless_the_network_is_opened(
        ros_env, two_hosts, tmp_path, network, intruder_peers, reachable) -> None:
    """``seqrank up --nodes sim`` on host A; on host B a participant looks for the arm's trajectory
    subscription with multicast discovery and A as its static peer (the most a stranger on the
    LAN can try without A's cooperation). A check on A itself first shows the sim is up."""
    ns_a, ns_b = two_hosts
    env = {**ros_env, "ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET"}  # a shell that would open it
    for name in ("ROS_STATIC_PEERS", "ROS_DISCOVERY_SERVER", "FASTRTPS_DEFAULT_PROFILES_FILE"):
        env.pop(name, None)
    cmd = ["ip", "netns", "exec", ns_a, sys.executable, "-m", "seqrank_cli.main", "up", "--nodes", "sim",
           "--real-time-factor", "1", "--run-dir", str(tmp_path / "run"), "--data-dir", str(tmp_path / "data"),
           "--status-period", "1000", "--duration", "300"] + (["--network", *network] if network else [])
    up = processes.start(cmd, cwd=HERE.parents[1], env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                         text=True)
    try:
        local = _intruder(ns_a, {**env, "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}, 90)
        assert local.returncode == 0, f"the sim is not up on its own host: {local.stdout}{local.stderr}"
        stranger = {**env, "ROS_STATIC_PEERS": intruder_peers} if intruder_peers else env
        remote = _intruder(ns_b, stranger, 10 if not reachable else 60)
    finally:
        out = processes.stop(up, timeout=30)
    logs = f"{out}\n{remote.stdout}{remote.stderr}"
    assert (remote.returncode == 0) == reachable, logs
    if network is None:
        assert "[up] network: this host only" in out, out
        assert "ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET from the environment is overridden" in out, out
    else:
        assert "[up] network: OPEN to " in out and "can command the arm" in out, out
