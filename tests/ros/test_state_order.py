"""The motion and policy nodes keep the newest state, whatever order executor threads finish in.

Both nodes spin a multi-threaded executor. With the state subscriptions in the reentrant group of
the action, two threads could take two /joint_states messages and finish them out of order, so
the node held an older arm state than the newest message. Under a sim at 50 to 130 times real
time a 30 ms lag is seconds of motion: 1 % of a soak's pushes were planned from such joints and
refused by the controller ("first point at t=0 is 0.12 to 0.39 rad from the current setpoint").
Here each callback is delayed by a random sleep before it stores the message, as a thread
descheduled between the take and the lock would be, and the state the node holds must only ever
move forward. Real rclpy, real DDS, in this process.
"""

from __future__ import annotations

import random
import threading
import time

import pytest

pytestmark = pytest.mark.usefixtures("ros_env")

N = 300


def _joint_state(i: int):
    from sensor_msgs.msg import JointState

    from seqrank_core.robot import JOINT_NAMES

    msg = JointState(name=list(JOINT_NAMES), position=[0.001 * i] * 6, velocity=[0.0] * 6, effort=[0.0] * 6)
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(i * 10_000_000, 1_000_000_000)
    return msg


def _drive(node) -> list[float]:
    """Publish N joint states with rising stamps to ``node`` spun by 4 executor threads; the
    state the node held after each callback (``node.seen``)."""
    import rclpy
    from rclpy.executors import MultiThreadedExecutor
    from sensor_msgs.msg import JointState

    from seqrank_ros import names

    pub_node = rclpy.create_node("state_order_publisher")
    pub = pub_node.create_publisher(JointState, names.JOINT_STATES, 100)
    executor = MultiThreadedExecutor(num_threads=4)
    executor.add_node(node)
    spinner = threading.Thread(target=executor.spin, daemon=True)
    spinner.start()
    try:
        deadline = time.monotonic() + 30
        while pub.get_subscription_count() < 1:  # barrier: the node's subscription matched
            assert time.monotonic() < deadline, "the node never subscribed to /joint_states"
            time.sleep(0.01)
        for i in range(1, N + 1):
            pub.publish(_joint_state(i))
            if i % 10 == 0:
                time.sleep(0.001)
        last = N * 0.01
        while not (node.seen and abs(node.seen[-1] - last) < 1e-9):
            assert time.monotonic() < deadline, f"the last joint state never arrived: {node.seen[-5:]}"
            time.sleep(0.01)
        return list(node.seen)
    finally:
        executor.shutdown()
        spinner.join(timeout=5)
        pub_node.destroy_node()


def _check(node_class) -> None:
    """Start ``node_class`` in this process, drive it, and check the state it held."""
    import rclpy

    rclpy.init()
    try:
        node = node_class()
        node.seen = []
        seen = _drive(node)
        node.destroy_node()
    finally:
        rclpy.shutdown()
    assert len(seen) >= 10
    _assert_never_back(seen)


def _assert_never_back(seen: list[float]) -> None:
    back = [(a, b) for a, b in zip(seen, seen[1:]) if b < a]
    assert not back, f"{len(back)} of {len(seen)} callbacks left an older state than before, e.g. {back[:3]}"


def test_the_motion_node_plans_from_the_newest_joints_it_received() -> None:
    from seqrank_ros.nodes.motion_node import MotionNode

    class Recording(MotionNode):
        seen: list[float]

        def _on_joints(self, msg) -> None:
            time.sleep(random.random() * 0.003)  # descheduled between take and lock
            super()._on_joints(msg)
            with self._lock:
                self.seen.append(self._q_stamp)

    _check(Recording)


def test_the_policy_node_observes_the_newest_joints_it_received() -> None:
    from seqrank_ros.nodes import policy_node

    class Recording(policy_node.PolicyNode):
        seen: list[float]

        def _on_joints(self, msg, arm) -> None:
            time.sleep(random.random() * 0.003)
            super()._on_joints(msg, arm)
            self.seen.append(float(arm.q[0]) * 10.0)  # position 0.001 i -> stamp 0.01 i

        def _run(self, arm) -> None:  # no loop: only the subscriptions are under test
            return

    _check(Recording)
