"""The policy's action client keeps a goal whose response arrives before the request is recorded.

rclpy's ActionClient.send_goal_async sends the request, then records its sequence number. A
response taken by an executor thread in between is "unexpected" and dropped, and the goal's
future never completes (ros2/rclpy#1123): under `seqrank up` at 9 pushes/s the policy lost two
episodes in 100 s to it, 10 s each. Here the response is handled, by a second thread, at the
worst moment: right after the request went out and before send_goal_async records it. Real
rclpy objects in this process; no server is needed, the response is made here.
"""

from __future__ import annotations

import threading

import pytest

pytestmark = pytest.mark.usefixtures("ros_env")


def _race(client_class) -> bool:
    """True when the goal's future completes although its response was handled between the
    send and the bookkeeping of send_goal_async."""
    import rclpy

    from seqrank_interfaces.action import Push

    rclpy.init()
    node = rclpy.create_node("race_probe")
    try:
        client = client_class(node, Push, "/race/push")
        real_send = client._client_handle.send_goal_request
        handled = threading.Event()

        def send_and_answer_at_once(request):
            sequence = real_send(request)
            response = Push.Impl.SendGoalService.Response(accepted=True)
            # The executor's thread takes and handles the response now, before the caller
            # has recorded `sequence` (it waits for the lock where there is one).
            worker = threading.Thread(target=lambda: _run(client.execute({"goal": (sequence, response)})),
                                      daemon=True)
            worker.start()
            worker.join(timeout=0.5)
            handled.set()
            return sequence

        client._client_handle = _Handle(client._client_handle, send_and_answer_at_once)
        future = client.send_goal_async(Push.Goal(heading_bin=1, distance=0.05))
        assert handled.wait(5)
        deadline = threading.Event()
        for _ in range(50):
            if future.done():
                break
            deadline.wait(0.02)
        done = future.done() and future.result().accepted
        if not future.done():  # the dropped goal: nothing will ever complete it
            future.cancel()
        client._client_handle = client._client_handle._real
        client.destroy()
        return done
    finally:
        node.destroy_node()
        rclpy.shutdown()


class _Handle:
    """The client's rcl handle, with send_goal_request replaced (the pybind one is read-only)."""

    def __init__(self, real, send_goal_request) -> None:
        self._real = real
        self.send_goal_request = send_goal_request

    def __getattr__(self, name):
        return getattr(self._real, name)


def _run(coroutine) -> None:
    try:
        coroutine.send(None)
    except StopIteration:
        pass


def test_rclpys_own_client_drops_such_a_goal_and_ours_keeps_it() -> None:
    from rclpy.action import ActionClient

    from seqrank_ros.node_utils import RaceFreeActionClient

    assert not _race(ActionClient)  # the fault, as rclpy has it here
    assert _race(RaceFreeActionClient)
