"""Run on another "host" (network namespace): can this participant command the arm?

``python _netns_intruder.py TIMEOUT`` creates a JointTrajectory publisher on the arm's controller
topic and waits up to TIMEOUT seconds for a subscriber to match it (the sim node, or a UR driver:
a match is what it takes to send it a trajectory). Prints ``FOUND ...`` and exits 0 on a match,
prints ``NOT FOUND ...`` and exits 1 otherwise. It publishes nothing: finding the arm is enough.
"""

import sys
import time

import rclpy
from trajectory_msgs.msg import JointTrajectory

TOPIC = "/scaled_joint_trajectory_controller/joint_trajectory"


def main() -> int:
    timeout = float(sys.argv[1])
    rclpy.init()
    node = rclpy.create_node("netns_intruder")
    pub = node.create_publisher(JointTrajectory, TOPIC, 10)
    deadline = time.monotonic() + timeout
    while pub.get_subscription_count() == 0 and time.monotonic() < deadline:
        rclpy.spin_once(node, timeout_sec=0.1)
    found = pub.get_subscription_count() > 0
    print(f"{'FOUND' if found else 'NOT FOUND'}: {pub.get_subscription_count()} subscriber(s) on {TOPIC}; "
          f"nodes seen: {sorted(node.get_node_names())}", flush=True)
    node.destroy_node()
    rclpy.shutdown()
    return 0 if found else 1


if __name__ == "__main__":
    sys.exit(main())
