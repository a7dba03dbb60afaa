"""The sim's reading of JointTrajectory CDR bytes with numpy (seqrank_ros.trajectory_cdr)
against rclpy's own deserialisation: the same arrays for every shape it reads, and None (rclpy
reads it) for what it does not."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("trajectory_msgs.msg")


def _message(rng: np.random.Generator, joints: int, points: int, velocities: bool, accelerations: int, effort: int):
    from builtin_interfaces.msg import Duration
    from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

    msg = JointTrajectory(joint_names=[f"joint_{'x' * int(rng.integers(0, 7))}{i}" for i in range(joints)])
    msg.header.frame_id = "f" * int(rng.integers(0, 6))
    msg.header.stamp.sec, msg.header.stamp.nanosec = int(rng.integers(0, 100)), int(rng.integers(0, 10**9))
    for _ in range(points):
        p = JointTrajectoryPoint(positions=rng.normal(size=joints).tolist())
        if velocities:
            p.velocities = rng.normal(size=joints).tolist()
        p.accelerations = rng.normal(size=accelerations).tolist()
        p.effort = rng.normal(size=effort).tolist()
        p.time_from_start = Duration(sec=int(rng.integers(0, 5)), nanosec=int(rng.integers(0, 10**9)))
        msg.points.append(p)
    return msg


def test_decoded_arrays_are_rclpys_for_every_shape() -> None:
    from rclpy.serialization import deserialize_message, serialize_message
    from trajectory_msgs.msg import JointTrajectory

    from seqrank_ros.trajectory_cdr import decode

    rng = np.random.default_rng(0)
    decoded = 0
    for trial in range(200):
        joints = int(rng.integers(0, 8))
        points = int(rng.integers(0, 9)) if trial % 4 else int(rng.integers(300, 360))
        msg = _message(rng, joints, points, bool(rng.random() < 0.7), int(rng.integers(0, 3)), int(rng.integers(0, 2)))
        raw = serialize_message(msg)
        back = deserialize_message(raw, JointTrajectory)  # what rclpy reads from the same bytes
        got = decode(raw, 100_000)
        if got is None:
            continue
        decoded += 1
        assert got.joint_names == list(back.joint_names)
        assert got.stamp == (back.header.stamp.sec, back.header.stamp.nanosec)
        assert len(got.time_from_start) == len(back.points)
        if back.points:
            np.testing.assert_array_equal(got.positions, np.array([p.positions for p in back.points]).reshape(points, joints))
            if len(back.points[0].velocities):
                np.testing.assert_array_equal(got.velocities,
                                              np.array([p.velocities for p in back.points]).reshape(points, joints))
            else:
                assert got.velocities.shape == (points, 0)
            assert got.time_from_start.tolist() == [p.time_from_start.sec + p.time_from_start.nanosec * 1e-9
                                                    for p in back.points]
    assert decoded >= 190  # every shape these messages take is read here


def test_what_it_does_not_read_goes_to_rclpy() -> None:
    from rclpy.serialization import serialize_message

    from seqrank_ros.trajectory_cdr import decode

    rng = np.random.default_rng(1)
    raw = serialize_message(_message(rng, 6, 10, True, 0, 0))
    assert decode(raw, 100_000) is not None
    assert decode(raw, 9) is None  # more points than the sim takes: rclpy reads it, the sim refuses it
    assert decode(b"\x01" + raw[1:], 100_000) is None  # big-endian or another encapsulation
    assert decode(raw[: len(raw) // 2], 100_000) is None  # cut short
    assert decode(b"", 100_000) is None
    # Points of different shapes (one with velocities, one without) are rclpy's to read.
    mixed = _message(rng, 6, 4, True, 0, 0)
    mixed.points[2].velocities = []
    assert decode(serialize_message(mixed), 100_000) is None


def test_encoded_bytes_are_rclpys_for_every_shape() -> None:
    """The motion node's writer: bytes that rclpy (Fast CDR, what every subscriber's rmw uses)
    reads back as the very message, whatever the joint count (odd ones alternate two point
    layouts), the frame id and names (their lengths move every later alignment), the number of
    points and the velocities. (Not byte for byte: Fast CDR leaves padding uninitialised.)"""
    from rclpy.serialization import deserialize_message, serialize_message
    from trajectory_msgs.msg import JointTrajectory

    from seqrank_ros.trajectory_cdr import decode, encode

    rng = np.random.default_rng(2)
    for trial in range(300):
        joints = int(rng.integers(0, 8))
        points = int(rng.integers(0, 9)) if trial % 4 else int(rng.integers(300, 360))
        msg = _message(rng, joints, points, bool(rng.random() < 0.7), 0, 0)
        # Times on the nanosecond grid, as a Duration holds them.
        t = np.array([p.time_from_start.sec + p.time_from_start.nanosec * 1e-9 for p in msg.points])
        q = np.array([p.positions for p in msg.points], dtype=np.float64).reshape(points, joints)
        with_velocities = bool(msg.points) and len(msg.points[0].velocities) > 0
        qd = np.array([p.velocities for p in msg.points]).reshape(points, joints) if with_velocities else None
        stamp = (msg.header.stamp.sec, msg.header.stamp.nanosec)
        raw = encode(stamp, list(msg.joint_names), t, q, qd, frame_id=msg.header.frame_id)
        assert deserialize_message(raw, JointTrajectory) == msg, (trial, joints, points, with_velocities)
        assert len(serialize_message(msg)) >= len(raw)  # rclpy's buffer has an unused tail
        back = decode(raw, 100_000)
        assert back is not None and back.joint_names == list(msg.joint_names)


def test_the_motion_nodes_trajectory_bytes_are_its_messages() -> None:
    """What the motion node publishes (encode of a planned push) reads back as the message
    trajectory_msg builds from it: the times rounded to the nanosecond the same way."""
    from rclpy.serialization import deserialize_message
    from trajectory_msgs.msg import JointTrajectory

    from seqrank_core.motion import PushPlanner
    from seqrank_ros.nodes.motion_node import trajectory_bytes, trajectory_msg
    from sim.env import PushEnv

    env = PushEnv("nominal", seed=3)
    env.reset(seed=3)
    traj = PushPlanner().plan_push(env.arm.joint_positions, env.arm.block_xy, 2, 0.05)
    assert len(traj.t) > 100
    assert deserialize_message(trajectory_bytes(traj), JointTrajectory) == trajectory_msg(traj)
