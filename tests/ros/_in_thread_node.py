"""A node on run_node's default executor with an action server whose execute callback awaits a
blocking call in a thread (node_utils.InThread), as the motion node's does; the call returns
only once the node's subscription, on the same executor, has taken 20 more messages
(tests/ros/test_executors.py runs it)."""

from __future__ import annotations

import threading
import time

from rclpy.action import ActionServer
from rclpy.node import Node
from std_msgs.msg import Int32

from seqrank_interfaces.action import Push
from seqrank_ros.node_utils import InThread, run_node


class InThreadNode(Node):
    def __init__(self) -> None:
        super().__init__("in_thread")
        self._taken = 0
        self._cond = threading.Condition()
        self.create_subscription(Int32, "/test_in_thread/ticks", self._on_tick, 100)
        self._server = ActionServer(self, Push, "/test_in_thread/wait", execute_callback=self._execute)

    def _on_tick(self, _msg: Int32) -> None:
        with self._cond:
            self._taken += 1
            self._cond.notify_all()

    def _wait_for_ticks(self, handle, more: int, timeout: float) -> Push.Result:
        deadline = time.monotonic() + timeout
        with self._cond:
            goal = self._taken + more
            while self._taken < goal and time.monotonic() < deadline:
                self._cond.wait(0.05)
            taken = self._taken - (goal - more)
        result = Push.Result(success=taken >= more, message=f"{taken} ticks taken while the push waited")
        handle.succeed() if result.success else handle.abort()
        return result

    async def _execute(self, handle) -> Push.Result:
        return await InThread(self._wait_for_ticks, handle, 20, 20.0)


if __name__ == "__main__":
    raise SystemExit(run_node(InThreadNode))
