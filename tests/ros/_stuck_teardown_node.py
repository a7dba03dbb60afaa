"""A node whose destroy_node never returns, as when Fast DDS deadlocks deleting the participant
(tests/ros/test_node_exit.py runs it). It prints READY once spinning and CLOSED from close()."""

from __future__ import annotations

import threading

from rclpy.node import Node

from seqrank_ros import node_utils


class StuckTeardownNode(Node):
    def __init__(self) -> None:
        super().__init__("stuck_teardown")
        self.create_timer(0.05, self._ready_once)
        self._said = False

    def _ready_once(self) -> None:
        if not self._said:
            self._said = True
            print("READY", flush=True)

    def close(self) -> None:
        print("CLOSED", flush=True)

    def destroy_node(self) -> None:
        threading.Event().wait()  # never returns


if __name__ == "__main__":
    node_utils.EXIT_TIMEOUT = 2.0
    raise SystemExit(node_utils.run_node(StuckTeardownNode))
