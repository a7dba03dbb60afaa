"""Topics and services between two separate processes over real DDS (Fast DDS)."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.ros.suite import start_when_ready

PEER = str(Path(__file__).with_name("_peer.py"))


def _start_peer(ros_env: dict[str, str], *args: str) -> subprocess.Popen:
    return start_when_ready([sys.executable, PEER, *args], ros_env, "peer")


def _finish(proc: subprocess.Popen) -> list[dict]:
    out, err = proc.communicate(timeout=70)
    assert proc.returncode == 0, f"peer exited {proc.returncode}: {err}"
    return [json.loads(line) for line in out.splitlines() if line.startswith("{")]


def test_publisher_to_subscriber_in_another_process(ros_env) -> None:
    import rclpy
    from rclpy.node import Node
    from seqrank_interfaces.msg import Transition

    topic = f"/test_dds/transition_{int(time.time() * 1000) % 100000}"
    peer = _start_peer(ros_env, "subscriber", topic, "5")
    rclpy.init()
    try:
        node = Node("dds_test_publisher")
        pub = node.create_publisher(Transition, topic, 10)
        deadline = time.monotonic() + 30
        while pub.get_subscription_count() == 0 and time.monotonic() < deadline:
            rclpy.spin_once(node, timeout_sec=0.05)
        assert pub.get_subscription_count() == 1, "subscriber in the other process not discovered"
        for step in range(5):
            pub.publish(Transition(episode=7, step=step, observation=[float(step)] * 10,
                                   action=step % 8))
            rclpy.spin_once(node, timeout_sec=0.05)
        received = _finish(peer)
        node.destroy_node()
    finally:
        rclpy.shutdown()
        if peer.poll() is None:
            peer.kill()
    assert [m["step"] for m in received] == [0, 1, 2, 3, 4]
    assert all(m["episode"] == 7 and m["observation"] == [float(m["step"])] * 10 for m in received)
    assert [m["action"] for m in received] == [0, 1, 2, 3, 4]


def test_service_client_to_server_in_another_process(ros_env) -> None:
    import rclpy
    from rclpy.node import Node
    from seqrank_interfaces.srv import SubmitPreference

    service = f"/test_dds/submit_{int(time.time() * 1000) % 100000}"
    peer = _start_peer(ros_env, "server", service, "3")
    rclpy.init()
    try:
        node = Node("dds_test_client")
        client = node.create_client(SubmitPreference, service)
        assert client.wait_for_service(timeout_sec=30), "server in the other process not found"
        responses = []
        for qid, label in [(1, SubmitPreference.Request.LEFT), (2, 0), (3, SubmitPreference.Request.EQUAL)]:
            future = client.call_async(SubmitPreference.Request(query_id=qid, label=label, source="test"))
            rclpy.spin_until_future_complete(node, future, timeout_sec=10)
            assert future.done(), f"no response to query {qid}"
            responses.append(future.result())
        requests = _finish(peer)
        node.destroy_node()
    finally:
        rclpy.shutdown()
        if peer.poll() is None:
            peer.kill()
    assert [r["query_id"] for r in requests] == [1, 2, 3]
    assert [r.accepted for r in responses] == [True, False, True]
    assert "label 0" in responses[1].message
    assert [r.feedback_count for r in responses] == [1, 1, 2]
