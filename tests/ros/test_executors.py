"""The executors run_node spins the nodes with (seqrank_ros.node_utils): the EventsExecutor by
default, rclpy's SingleThreadedExecutor under SEQRANK_EXECUTOR=single, and InThread, which lets
a coroutine callback wait for a blocking call while the node's one executor thread goes on."""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.ros.suite import Probe, logs, running_nodes


def _drive(coro):
    """Run a coroutine the way an executor does: resume it until it returns or raises."""
    while True:
        try:
            coro.send(None)
        except StopIteration as stop:
            return stop.value
        time.sleep(0.001)


def test_in_thread_returns_the_result_and_raises_the_error() -> None:
    from seqrank_ros.node_utils import InThread

    async def call(fn, *args):
        return await InThread(fn, *args)

    def slow_sum(a, b):
        time.sleep(0.05)
        return a + b

    def fail():
        raise ValueError("bad push")

    assert _drive(call(slow_sum, 2, 3)) == 5
    with pytest.raises(ValueError, match="bad push"):
        _drive(call(fail))


def test_make_executor_kinds_and_the_override(monkeypatch) -> None:
    import rclpy
    from rclpy.executors import MultiThreadedExecutor, SingleThreadedExecutor

    from seqrank_ros.node_utils import make_executor

    rclpy.init()
    try:
        _check_kinds(monkeypatch, make_executor, SingleThreadedExecutor, MultiThreadedExecutor)
    finally:
        rclpy.shutdown()


def _check_kinds(monkeypatch, make_executor, SingleThreadedExecutor, MultiThreadedExecutor) -> None:
    monkeypatch.delenv("SEQRANK_EXECUTOR", raising=False)
    assert type(make_executor("events")).__name__ == "EventsExecutor"
    assert isinstance(make_executor("single"), SingleThreadedExecutor)
    assert isinstance(make_executor("multi", threads=3), MultiThreadedExecutor)
    monkeypatch.setenv("SEQRANK_EXECUTOR", "single")
    assert isinstance(make_executor("events"), SingleThreadedExecutor)  # the way back
    assert isinstance(make_executor("multi", threads=3), MultiThreadedExecutor)  # only events is replaced
    monkeypatch.setenv("SEQRANK_EXECUTOR", "fast")
    with pytest.raises(ValueError, match="SEQRANK_EXECUTOR"):
        make_executor("events")
    monkeypatch.delenv("SEQRANK_EXECUTOR")
    with pytest.raises(ValueError, match="executor must be one of"):
        make_executor("asyncio")


@pytest.mark.parametrize("executor", ["events", "single"])
def test_an_action_awaiting_in_thread_leaves_the_executor_free(ros_env, executor) -> None:
    """The action's execute callback ends only after the same node's subscription took 20
    messages while it waited: with its executor blocked it would time out and abort."""
    from seqrank_ros.node_utils import RaceFreeActionClient  # rclpy's can drop a goal response (rclpy#1123)
    from std_msgs.msg import Int32

    from seqrank_interfaces.action import Push

    env = {**ros_env, "SEQRANK_EXECUTOR": executor}
    proc = subprocess.Popen([sys.executable, str(Path(__file__).with_name("_in_thread_node.py"))],
                            env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    probe = Probe("in_thread_probe")
    try:
        ticks = probe.node.create_publisher(Int32, "/test_in_thread/ticks", 100)
        client = RaceFreeActionClient(probe.node, Push, "/test_in_thread/wait")
        assert client.wait_for_server(timeout_sec=60), "the node's action server did not come up"
        probe.wait_for(lambda: ticks.get_subscription_count() >= 1, 60, "the node's subscription")
        # A goal sent right after the server is found can lose its response: the server's
        # response writer waits only 100 ms for the new client's reader to be discovered, and
        # drops the response after that (ros2/rmw_fastrtps#418; twice in full runs on a busy
        # machine, 30 s without an answer). The goal then still runs on the server; another one
        # is sent, and it is that one's result the test waits for.
        for attempt in range(3):
            goal = client.send_goal_async(Push.Goal(heading_bin=0))
            try:
                probe.wait_for(goal.done, 10, "the goal's response")
                break
            except AssertionError:
                if attempt == 2:
                    raise
        assert goal.result().accepted
        result = goal.result().get_result_async()
        deadline = time.monotonic() + 40
        n = 0
        while not result.done() and time.monotonic() < deadline:
            ticks.publish(Int32(data=n))
            n += 1
            time.sleep(0.02)
        assert result.done(), "no result: the awaiting callback held the executor"
        assert result.result().result.success, result.result().result.message
    finally:
        probe.close()
        proc.terminate()
        out = proc.communicate(timeout=30)[0]
    assert proc.returncode == 0, out[-3000:]


def test_a_push_with_every_node_back_on_rclpys_executor(ros_env, tmp_path, monkeypatch) -> None:
    """SEQRANK_EXECUTOR=single (the documented way back) still pushes: the motion node's awaited
    push on rclpy's SingleThreadedExecutor."""
    from seqrank_ros.node_utils import RaceFreeActionClient  # rclpy's can drop a goal response (rclpy#1123)

    from seqrank_interfaces.action import Push
    from seqrank_interfaces.srv import ResetEpisode

    monkeypatch.setenv("SEQRANK_EXECUTOR", "single")
    params = {"sim": {"ros__parameters": {"real_time_factor": 0.0}}}
    with running_nodes(["sim", "motion"], tmp_path, params):
        probe = Probe("single_push_probe")
        try:
            probe.call(ResetEpisode, "/sim/reset_episode", ResetEpisode.Request(seed=3), timeout=60)
            client = RaceFreeActionClient(probe.node, Push, "/motion/push")
            assert client.wait_for_server(timeout_sec=60), logs(tmp_path)
            for _ in range(3):  # the first goal's response can be lost while DDS still matches
                goal = client.send_goal_async(Push.Goal(heading_bin=2, distance=0.05))
                probe.wait_for(goal.done, 30, "the goal's response")
                if goal.result().accepted:
                    break
                time.sleep(2.0)
            assert goal.result().accepted, logs(tmp_path)
            result = goal.result().get_result_async()
            probe.wait_for(result.done, 60, "the push result")
            assert result.result().result.success, result.result().result.message + logs(tmp_path)
        finally:
            probe.close()
