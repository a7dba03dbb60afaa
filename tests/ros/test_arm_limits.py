"""The sim node refuses joint trajectories beyond the URDF's joint limits, as the UR controller does.

The check (``seqrank_ros.validation.check_trajectory_limits``) runs in the sim node itself, before
the trajectory reaches the follower (``sim.controller``), whose own limits may change: the cases
below sit between the URDF's speed limits (3.15 rad/s on the big joints, 3.2 on the wrists) and
the follower's (pi rad/s plus 2 %), so only the node's check can refuse them. One sim node runs
in its own process for the module; a JointTrajectory publisher in the test process drives it
over real DDS. Waits are barriers (the refusal's log line, the node's counters on /diagnostics,
sim time on /joint_states), never sleeps.
"""

from __future__ import annotations

import math
import threading

import numpy as np
import pytest

from tests.ros.suite import Probe, current_state_qos, logs, running_nodes

JTC = "/scaled_joint_trajectory_controller/joint_trajectory"
NAMES = ["shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint", "wrist_1_joint",
         "wrist_2_joint", "wrist_3_joint"]
REFUSED = "trajectory refused, arm holds:"


# ---------------------------------------------------------------------------- the check itself
def _limits():
    from seqrank_ros.validation import urdf_joint_limits

    return urdf_joint_limits()


def test_limits_are_the_urdfs() -> None:
    limits = _limits()
    assert limits.velocity == pytest.approx((3.15, 3.15, 3.15, 3.2, 3.2, 3.2))
    assert limits.lower[0] == pytest.approx(-2 * math.pi) and limits.upper[5] == pytest.approx(2 * math.pi)
    assert (limits.lower[2], limits.upper[2]) == pytest.approx((-math.pi, math.pi))  # the elbow


@pytest.mark.parametrize("case, match", [
    ("position", r"wrist_3_joint at 6\.3332 rad is beyond its URDF position limits"),
    ("given_velocity", r"shoulder_pan_joint velocity 3\.1800 rad/s is beyond its URDF velocity limit 3\.1500"),
    ("implied_velocity", r"elbow_joint would move at 3\.1800 rad/s from point 0 to 1, beyond its URDF"),
    ("from_start", r"wrist_1_joint would move at 3\.3000 rad/s from the current position to point 0"),
    ("times", r"times from start must increase"),
])
def test_check_refuses_what_breaks_a_limit(case: str, match: str) -> None:
    from seqrank_ros.validation import check_trajectory_limits

    q0 = np.zeros(6)
    t, q, qd, start = np.array([1.0, 1.1]), np.vstack([q0, q0]), None, None
    if case == "position":
        q[1, 5] = 2 * math.pi + 0.05
        t = np.array([1.0, 10.0])
    elif case == "given_velocity":
        qd = np.zeros((2, 6))
        qd[1, 0] = 3.18
    elif case == "implied_velocity":
        q[1, 2] = 0.318
    elif case == "from_start":
        start, q = q0.copy(), q + np.array([0, 0, 0, 3.3, 0, 0])
    else:
        t = np.array([1.0, 1.0])
    with pytest.raises(ValueError, match=match):
        check_trajectory_limits(t, q, qd, _limits(), q_start=start)


def test_check_takes_what_stays_within_the_limits() -> None:
    from seqrank_ros.validation import check_trajectory_limits

    limits = _limits()
    vmax = np.asarray(limits.velocity)
    t = np.array([1.0, 2.0])
    q = np.vstack([vmax, np.zeros(6)])  # out and back, each exactly at the joint's speed limit
    q[:, 2] = [math.pi - 0.1, math.pi]  # the elbow, slowly, up to its position limit
    start = np.zeros(6)
    start[2] = math.pi - 0.2
    check_trajectory_limits(t, q, np.vstack([vmax, -vmax]), limits, q_start=start)


# ---------------------------------------------------------------------------- a sim node over DDS
class _Arm:
    """The sim's latest joints (and their sim-time stamp) and its /diagnostics counters."""

    def __init__(self, probe: Probe) -> None:
        from diagnostic_msgs.msg import DiagnosticArray
        from sensor_msgs.msg import JointState

        self.q, self.stamp, self.diag = None, 0.0, {}
        self._lock = threading.Lock()

        def on_js(msg) -> None:
            idx = {n: i for i, n in enumerate(msg.name)}
            with self._lock:
                self.q = np.array([msg.position[idx[n]] for n in NAMES])
                self.stamp = msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec

        def on_diag(msg) -> None:
            for status in msg.status:
                if status.name == "/sim":
                    with self._lock:
                        self.diag = {kv.key: kv.value for kv in status.values}

        probe.node.create_subscription(JointState, "/joint_states", on_js, current_state_qos())  # the current one
        probe.node.create_subscription(DiagnosticArray, "/diagnostics", on_diag, 10)

    def joints(self) -> np.ndarray:
        with self._lock:
            return self.q.copy()

    def counter(self, name: str) -> int | None:
        with self._lock:
            value = self.diag.get(name)
        return None if value is None else int(value)


@pytest.fixture(scope="module")
def sim(ros_env, tmp_path_factory):
    from trajectory_msgs.msg import JointTrajectory

    tmp = tmp_path_factory.mktemp("arm_limits")
    with running_nodes(["sim"], tmp, {"sim": {"ros__parameters": {"real_time_factor": 1.0}}}):
        probe = Probe("arm_limits_probe")
        try:
            arm = _Arm(probe)
            pub = probe.node.create_publisher(JointTrajectory, JTC, 10)
            try:
                probe.wait_for(lambda: arm.q is not None and arm.counter("trajectories_refused") is not None,
                               60, "the sim's /joint_states and /diagnostics")
                probe.wait_for(lambda: pub.get_subscription_count() > 0, 60, "the sim's trajectory subscription")
            except AssertionError as exc:
                raise AssertionError(f"{exc}\n{logs(tmp)}") from None
            yield probe, arm, pub, tmp
        finally:
            probe.close()


def _trajectory(points: list[tuple[float, np.ndarray, np.ndarray | None]]):
    from builtin_interfaces.msg import Duration
    from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

    msg = JointTrajectory(joint_names=list(NAMES))
    for t, q, qd in points:
        point = JointTrajectoryPoint(positions=[float(v) for v in q],
                                     time_from_start=Duration(sec=int(t), nanosec=int(round((t % 1) * 1e9))))
        if qd is not None:
            point.velocities = [float(v) for v in qd]
        msg.points.append(point)
    return msg


def _sim_seconds(probe: Probe, arm: _Arm, seconds: float) -> None:
    """Until /joint_states stamped ``seconds`` of sim time later arrive (a loaded machine slows
    the sim down with everything else, so wall time proves less)."""
    start = arm.stamp
    probe.wait_for(lambda: arm.stamp >= start + seconds, 30 + 5 * seconds, f"{seconds} s of sim time")


def _log(tmp) -> str:
    return (tmp / "logs" / "sim.log").read_text(errors="replace")


def _velocity(joint: int, value: float) -> np.ndarray:
    v = np.zeros(6)
    v[joint] = value
    return v


def _bad_cases(q0: np.ndarray) -> dict[str, tuple]:
    """name -> (trajectory, text of the refusal): each beyond one URDF limit, each within the
    follower's own speed limit (pi rad/s + 2 % = 3.204 rad/s)."""
    beyond = q0.copy()
    beyond[5] = 2 * math.pi + 0.05  # wrist 3 past +2 pi, reached slowly (0.6 rad/s)
    step = q0 + _velocity(2, 0.318)  # the elbow 0.318 rad in 0.1 s: 3.18 rad/s > 3.15
    return {
        "position": (_trajectory([(10.0, beyond, None)]), "wrist_3_joint at 6.3332 rad is beyond its URDF position"),
        "given velocity": (_trajectory([(2.0, q0, np.zeros(6)), (3.0, q0 + _velocity(0, 0.01), _velocity(0, 3.18))]),
                           "shoulder_pan_joint velocity 3.1800 rad/s is beyond its URDF velocity limit 3.1500"),
        "implied velocity": (_trajectory([(2.0, q0, None), (2.1, step, None)]),
                             "elbow_joint would move at 3.1800 rad/s from point 0 to 1, beyond its URDF"),
        "wrist speed": (_trajectory([(2.0, q0, _velocity(4, 3.202))]),
                        "wrist_2_joint velocity 3.2020 rad/s is beyond its URDF velocity limit 3.2000"),
    }


def test_sim_refuses_trajectories_beyond_urdf_limits_and_the_arm_holds(sim) -> None:
    probe, arm, pub, tmp = sim
    _sim_seconds(probe, arm, 0.2)
    q0 = arm.joints()
    refused0, executed0 = arm.counter("trajectories_refused"), arm.counter("trajectories_executed")
    cases = _bad_cases(q0)
    for n, (name, (msg, text)) in enumerate(cases.items(), start=1):
        before = _log(tmp).count(text)
        pub.publish(msg)
        probe.wait_for(lambda: _log(tmp).count(text) > before, 30, f"the sim to refuse the {name} case")
        line = next(ln for ln in _log(tmp).splitlines() if text in ln)
        assert REFUSED in line, line
        probe.wait_for(lambda: arm.counter("trajectories_refused") >= refused0 + n, 30,
                       f"/diagnostics counting {n} refusal(s)")
        assert arm.counter("trajectories_executed") == executed0, f"the {name} case was executed"
    # A trajectory wrongly taken would be under way 2.5 s of sim time later (first points at 2 s).
    _sim_seconds(probe, arm, 2.5)
    assert np.max(np.abs(arm.joints() - q0)) < 2e-3, f"the arm moved: {q0} -> {arm.joints()}"
    assert arm.counter("trajectories_executed") == executed0


def test_sim_executes_a_trajectory_within_the_limits(sim) -> None:
    """The check refuses what breaks a limit, not a move that keeps to them."""
    probe, arm, pub, tmp = sim
    q0 = arm.joints()
    executed0 = arm.counter("trajectories_executed")
    target = q0 + _velocity(0, 0.1)  # the shoulder pan 0.1 rad in 1 s
    pub.publish(_trajectory([(1.0, target, None)]))
    probe.wait_for(lambda: arm.counter("trajectories_executed") == executed0 + 1, 30, "the sim to take it")
    probe.wait_for(lambda: np.max(np.abs(arm.joints() - target)) < 5e-3, 60, "the arm to reach the target")
    pub.publish(_trajectory([(1.0, q0, None)]))  # and back, for whatever runs next
    probe.wait_for(lambda: np.max(np.abs(arm.joints() - q0)) < 5e-3, 60, "the arm to return")
