"""Two hosts: sim and motion in one network namespace, policy and preference in another.

The namespaces are joined by a veth pair on a private /30 that exists only inside this test;
Fast DDS is limited to UDP (no shared memory), so everything crosses the link as it would
between two machines with the same ROS_DOMAIN_ID.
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
    env = dict(ros_env)
    env.pop("ROS_AUTOMATIC_DISCOVERY_RANGE", None)  # discover across the subnet, as on a network
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "SUBNET"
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
