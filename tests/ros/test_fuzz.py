"""Fuzzing every service, action goal and subscribed topic of the node suite (issue 9, item 3).

Real nodes run in their own processes over real DDS, one group per class (class-scoped
fixtures: a group starts once and stops before the next, so no two groups share the domain).
Where a node's peers are the subject's inputs, the test process plays them over the same
interfaces: the arm driver for the motion node, the motion server, poses and reward model for
the policy node, the preference services for the teacher.

Every example is a message the node must refuse (tests/ros/fuzz_strategies.py builds only
those). After each example the node must still run, and after each batch its read-only state
(GetStatus, /diagnostics, poses, the console's /api/query) must be what it was; a node's log
must hold no traceback (run_node survives a callback exception, but logs it). At the end a
well-formed request must still be served. The ``long`` variants run many more examples:
``pytest -m slow tests/ros/test_fuzz.py``.
"""

from __future__ import annotations

import json
import math
import signal
import subprocess
import sys
import threading
import time
import urllib.request
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tests.ros import fuzz_strategies as fs
from tests.ros.suite import Probe, console_port, current_state_qos, logs, running_nodes

JTC = "/scaled_joint_trajectory_controller/joint_trajectory"
HOME_Q = (-0.01930358, -1.41582797, 2.06384911, -2.21881747, -1.57079633, 0.0)
#: Example counts: the default run, and the ``long`` (slow-marked) variant.
QUICK, LONG = 6, 150
EXAMPLES = [pytest.param(QUICK, id="quick"), pytest.param(LONG, id="long", marks=pytest.mark.slow)]
#: Bad messages sent to a 10-deep subscription before waiting for the node to count them: a node
#: that a loaded machine starves for a while then loses none (KEEP_LAST drops the oldest unread).
BURST = 8


def fuzz(examples: int):
    """The quick (default-run) variant follows the profile (tests/conftest.py: the same examples
    every run unless SEQRANK_HYPOTHESIS=explore); the long one draws new ones each time, to find
    what the quick one does not."""
    extra = {} if examples <= QUICK else {"derandomize": False}
    return settings(max_examples=examples, deadline=None, suppress_health_check=list(HealthCheck),
                    print_blob=True, **extra)


def fuzz_run(examples: int, strategy, check, each=()) -> None:
    """``check`` the simplest example of every kind (``each``), then ``examples`` drawn ones."""
    for case in each:
        check(case)

    @fuzz(examples)
    @given(case=strategy)
    def run(case):
        check(case)

    run()


def wait_future(future, timeout: float, what: str):
    deadline = time.monotonic() + timeout
    while not future.done():
        assert time.monotonic() < deadline, f"timed out after {timeout} s waiting for {what}"
        time.sleep(0.005)
    return future.result()


def _pose(x: float, y: float, z: float, frame: str = "base", stamp=None):
    from geometry_msgs.msg import PoseStamped

    msg = PoseStamped()
    msg.header.frame_id = frame
    if stamp is not None:
        msg.header.stamp = stamp
    msg.pose.position.x, msg.pose.position.y, msg.pose.position.z = x, y, z
    msg.pose.orientation.w = 1.0
    return msg


def _joint_state(q, stamp=None):
    from sensor_msgs.msg import JointState

    msg = JointState(name=list(fs.JOINT_NAMES), position=[float(v) for v in q])
    if stamp is not None:
        msg.header.stamp = stamp
    return msg


class Diag:
    """The latest /diagnostics values of each node (name -> {key: value}, plus _level, _message, _stamp)."""

    def __init__(self, probe: Probe) -> None:
        from diagnostic_msgs.msg import DiagnosticArray

        self.latest: dict[str, dict] = {}
        self._lock = threading.Lock()
        probe.node.create_subscription(DiagnosticArray, "/diagnostics", self._on, 50)

    def _on(self, msg) -> None:
        stamp = msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec
        with self._lock:
            for s in msg.status:
                values = {kv.key: kv.value for kv in s.values}
                values["_level"] = s.level[0] if isinstance(s.level, bytes) else int(s.level)
                values["_message"], values["_stamp"] = s.message, stamp
                self.latest[s.name] = values

    def get(self, node: str) -> dict:
        with self._lock:
            return dict(self.latest.get(node, {}))

    def fresh(self, node: str, timeout: float = 10.0) -> dict:
        """A report stamped after this call (diagnostics come at 1 Hz; every node here runs on
        wall time, as the test does)."""
        now = time.time()
        return self.wait(node, lambda d: d["_stamp"] > now, timeout, "a fresh report")

    def wait(self, node: str, predicate, timeout: float, what: str) -> dict:
        deadline = time.monotonic() + timeout
        while True:
            values = self.get(node)
            if values and predicate(values):
                return values
            assert time.monotonic() < deadline, f"timed out waiting for {what}; last /diagnostics of {node}: {values}"
            time.sleep(0.05)


@dataclass
class Group:
    probe: Probe
    launcher: object
    tmp: Path
    diag: Diag
    extra: dict = field(default_factory=dict)

    def assert_up(self, *names: str) -> None:
        """Every node still runs, and none has logged a traceback (a callback that raised)."""
        alive = self.launcher.alive()
        for name in names:
            assert alive[name], f"node {name} died\n{logs(self.tmp)}"
            text = (self.tmp / "logs" / f"{name}.log").read_text(errors="replace")
            assert "Traceback" not in text and "unhandled exception" not in text, \
                f"node {name} logged an exception:\n{text[-4000:]}"


@pytest.fixture(scope="class")
def group_factory(ros_env, tmp_path_factory):
    """Start a node group (one launcher) and a probe; everything stops at the class's end."""
    stack = []

    def start(nodes: list[str], params: dict, probe_name: str) -> Group:
        tmp = tmp_path_factory.mktemp("fuzz_" + "_".join(nodes))
        ctx = running_nodes(nodes, tmp, params)
        launcher = ctx.__enter__()
        stack.append(ctx)
        probe = Probe(probe_name)
        stack.append(probe)
        return Group(probe, launcher, tmp, Diag(probe))

    yield start
    for item in reversed(stack):
        if isinstance(item, Probe):
            item.close()
        else:
            item.__exit__(None, None, None)


# ======================================================================================== sim
class _Arm:
    """What the sim publishes: joints, true block pose, target pose, program state, scaling."""

    def __init__(self, probe: Probe) -> None:
        from geometry_msgs.msg import PoseStamped
        from sensor_msgs.msg import JointState
        from std_msgs.msg import Bool, Float64

        from seqrank_ros.node_utils import LATCHED

        self.q = self.block = self.target = None
        self.running = self.scaling = None
        self.stamp = 0.0  # sim time of the latest /joint_states
        self.counts = {"joints": 0, "block": 0, "target": 0}
        node = probe.node

        def on_js(msg):
            idx = {n: i for i, n in enumerate(msg.name)}
            self.q = np.array([msg.position[idx[n]] for n in fs.JOINT_NAMES])
            self.stamp = msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec
            self.counts["joints"] += 1

        def on_block(msg):
            self.block = np.array([msg.pose.position.x, msg.pose.position.y, msg.pose.position.z])
            self.counts["block"] += 1

        def on_target(msg):
            self.target = np.array([msg.pose.position.x, msg.pose.position.y])
            self.counts["target"] += 1

        # The current state, best effort (tests.ros.suite.current_state_qos: no backlog).
        node.create_subscription(JointState, "/joint_states", on_js, current_state_qos())
        node.create_subscription(PoseStamped, "/sim/block_pose_true", on_block, current_state_qos())
        node.create_subscription(PoseStamped, "/target_pose", on_target, current_state_qos())
        node.create_subscription(Bool, "/io_and_status_controller/robot_program_running",
                                 lambda m: setattr(self, "running", m.data), LATCHED)
        node.create_subscription(Float64, "/speed_scaling_state_broadcaster/speed_scaling",
                                 lambda m: setattr(self, "scaling", m.data), current_state_qos())

    def ready(self) -> bool:
        return all(v is not None for v in (self.q, self.block, self.target, self.running, self.scaling))

    def after_fresh_poses(self, probe: Probe) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Joints, block and target, each from messages received after this call (three topics:
        a fresh message on one says nothing about the others)."""
        before = dict(self.counts)
        probe.wait_for(lambda: all(self.counts[k] >= before[k] + 2 for k in before), 30, "fresh poses from the sim")
        return self.q.copy(), self.block.copy(), self.target.copy()

    def wait_sim_time(self, probe: Probe, seconds: float) -> None:
        """Until the sim has simulated ``seconds`` more (by /joint_states stamps): on a loaded
        machine the sim runs slower than the wall clock, so a wall-clock sleep proves less."""
        start = self.stamp
        probe.wait_for(lambda: self.stamp >= start + seconds, 30 + 5 * seconds, f"{seconds} s of sim time")


#: The sim's spawn area: WORKSPACE_CENTER + x in [-0.2, 0.2], y in [-0.1, 0.3] (sim.arm.SpawnConfig).
AREA_X, AREA_Y = (-0.675, -0.275), (-0.2, 0.2)


RESET_KINDS = ("non_finite", "outside", "too_close")


@st.composite
def bad_reset(draw, kind: str | None = None):
    """A ResetEpisode request with given poses that the sim must refuse."""
    from geometry_msgs.msg import Point
    from seqrank_interfaces.srv import ResetEpisode

    inside = st.tuples(st.floats(AREA_X[0] + 0.1, AREA_X[1] - 0.1), st.floats(AREA_Y[0] + 0.1, AREA_Y[1] - 0.1))
    block = list(draw(inside))
    target = [block[0] + 0.15, block[1]] if block[0] < -0.475 else [block[0] - 0.15, block[1]]
    kind = kind or draw(st.sampled_from(RESET_KINDS))
    which = draw(st.sampled_from([block, target]))
    axis = draw(st.integers(0, 1))
    if kind == "non_finite":
        which[axis] = draw(fs.NON_FINITE)
    elif kind == "outside":
        lo, hi = (AREA_X, AREA_Y)[axis]
        which[axis] = draw(st.one_of(st.floats(hi + 0.005, 1e300), st.floats(-1e300, lo - 0.005)))
    else:
        angle, gap = draw(st.floats(0, 2 * math.pi)), draw(st.floats(0.0, 0.095))
        target = [block[0] + gap * math.cos(angle), block[1] + gap * math.sin(angle)]
    req = ResetEpisode.Request(seed=draw(st.integers(-2**63, 2**63 - 1)), use_given_poses=True,
                               block_position=Point(x=block[0], y=block[1], z=draw(st.floats(allow_nan=True))),
                               target_position=Point(x=target[0], y=target[1]))
    return req, kind


@pytest.fixture(scope="class")
def sim_group(group_factory):
    g = group_factory(["sim"], {"sim": {"ros__parameters": {"real_time_factor": 1.0}}}, "fuzz_sim_probe")
    arm = _Arm(g.probe)
    try:
        g.probe.wait_for(arm.ready, 60, "the sim's topics")
    except AssertionError:
        raise AssertionError(logs(g.tmp)) from None
    from trajectory_msgs.msg import JointTrajectory

    # Entities are made once per group and never destroyed while the probe spins: rclpy's
    # executor can raise InvalidHandle in its thread if a publisher goes away mid-wait.
    jtc = g.probe.node.create_publisher(JointTrajectory, JTC, 100)
    g.probe.wait_for(lambda: jtc.get_subscription_count() > 0, 20, "the sim's JTC subscription")
    g.extra.update(arm=arm, jtc=jtc)
    return g


class TestSim:
    @pytest.mark.parametrize("examples", EXAMPLES)
    def test_bad_trajectories_are_refused_and_the_arm_holds(self, sim_group, examples) -> None:
        from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

        from seqrank_core.robot import joint_position_limits

        g, arm, pub = sim_group, sim_group.extra["arm"], sim_group.extra["jtc"]
        q0, block0, _ = arm.after_fresh_poses(g.probe)
        executed0 = g.diag.fresh("/sim")["trajectories_executed"]
        log = g.tmp / "logs" / "sim.log"
        lower, upper = joint_position_limits()

        def send_refused(msg, what: str) -> None:
            before = log.read_text().count("trajectory refused")
            pub.publish(msg)
            g.probe.wait_for(lambda: log.read_text().count("trajectory refused") > before, 15,
                             f"the sim to refuse a trajectory ({what})")
            assert g.launcher.alive()["sim"]

        def check(case):
            msg, kinds = case
            send_refused(msg, ", ".join(kinds))

        fuzz_run(examples, fs.bad_trajectory(q0, lower, upper), check,
                 fs.one_of_each(lambda k: fs.bad_trajectory(q0, lower, upper, k), fs.TRAJECTORY_KINDS))
        # Long ones: over the point cap (the long run only: ~5 s to build and send), and a long
        # one whose last point is NaN.
        if examples == LONG:
            point = JointTrajectoryPoint(positions=list(q0))
            send_refused(JointTrajectory(joint_names=list(fs.JOINT_NAMES), points=[point] * 100_001),
                         "100,001 points")
        long = [JointTrajectoryPoint(positions=list(q0), time_from_start=_duration(1.0 + 0.008 * k))
                for k in range(20_000 if examples == LONG else 2_000)]
        long[-1].positions = [math.nan] * 6
        send_refused(JointTrajectory(joint_names=list(fs.JOINT_NAMES), points=long), "many points, NaN last")
        # Every message above was refused (its log line seen). A trajectory wrongly taken as well
        # would be under way 1.2 s of sim time later (first points at 1 s): the arm must not have moved.
        arm.wait_sim_time(g.probe, 1.2)
        q1, block1, _ = arm.after_fresh_poses(g.probe)
        assert np.max(np.abs(q1 - q0)) < 2e-3, f"the arm moved: {q0} -> {q1}"
        assert np.max(np.abs(block1 - block0)) < 1e-4
        assert g.diag.fresh("/sim")["trajectories_executed"] == executed0
        g.assert_up("sim")

    @pytest.mark.parametrize("examples", EXAMPLES)
    def test_dashboard_calls_in_any_order(self, sim_group, examples) -> None:
        from std_srvs.srv import Trigger

        g, arm = sim_group, sim_group.extra["arm"]

        @fuzz(examples)
        @given(calls=st.lists(st.sampled_from(["play", "pause", "stop"]), min_size=1, max_size=6))
        def run(calls):
            running, paused = True, False
            g.probe.call(Trigger, "/dashboard_client/play", Trigger.Request())
            for name in calls:
                res = g.probe.call(Trigger, f"/dashboard_client/{name}", Trigger.Request())
                assert res.success and res.message, (name, res)
                if name == "play":
                    running, paused = True, False
                elif name == "pause":
                    paused = paused or running
                else:
                    running, paused = False, False
            g.probe.wait_for(lambda: arm.running == running, 30, f"robot_program_running {running} after {calls}")
            want = 0.0 if paused or not running else 100.0
            g.probe.wait_for(lambda: arm.scaling == want, 30, f"speed scaling {want} after {calls}")
            assert g.launcher.alive()["sim"]

        run()
        assert g.probe.call(Trigger, "/dashboard_client/play", Trigger.Request()).success
        g.assert_up("sim")

    @pytest.mark.parametrize("examples", EXAMPLES)
    def test_bad_resets_are_refused_and_change_nothing(self, sim_group, examples) -> None:
        from seqrank_interfaces.srv import ResetEpisode

        g, arm = sim_group, sim_group.extra["arm"]
        q0, block0, target0 = arm.after_fresh_poses(g.probe)

        def check(case):
            req, kind = case
            res = g.probe.call(ResetEpisode, "/sim/reset_episode", req)
            assert not res.success and res.message, f"a {kind} reset was taken: {res}"
            assert g.launcher.alive()["sim"]

        fuzz_run(examples, bad_reset(), check, fs.one_of_each(bad_reset, RESET_KINDS))
        q1, block1, target1 = arm.after_fresh_poses(g.probe)
        assert np.max(np.abs(block1 - block0)) < 1e-4 and np.max(np.abs(target1 - target0)) < 1e-6
        assert np.max(np.abs(q1 - q0)) < 2e-3
        g.assert_up("sim")

    def test_any_seed_resets_inside_the_area_and_the_arm_still_moves(self, sim_group) -> None:
        from seqrank_interfaces.srv import ResetEpisode
        from std_srvs.srv import Trigger
        from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

        g, arm = sim_group, sim_group.extra["arm"]

        @fuzz(QUICK)
        @given(seed=st.integers(-2**63, 2**63 - 1))
        def run(seed):
            res = g.probe.call(ResetEpisode, "/sim/reset_episode", ResetEpisode.Request(seed=seed))
            assert res.success, res.message
            b, t = res.block_pose.pose.position, res.target_pose.pose.position
            for x, y in ((b.x, b.y), (t.x, t.y)):
                assert AREA_X[0] - 1e-9 <= x <= AREA_X[1] + 1e-9 and AREA_Y[0] - 1e-9 <= y <= AREA_Y[1] + 1e-9
            assert math.hypot(b.x - t.x, b.y - t.y) >= 0.1 - 1e-9

        run()
        assert g.probe.call(Trigger, "/dashboard_client/play", Trigger.Request()).success
        q0, _, _ = arm.after_fresh_poses(g.probe)
        target = q0.copy()
        target[0] += 0.1
        g.extra["jtc"].publish(JointTrajectory(joint_names=list(fs.JOINT_NAMES), points=[
            JointTrajectoryPoint(positions=target.tolist(), time_from_start=_duration(1.0))]))
        g.probe.wait_for(lambda: np.max(np.abs(arm.q - target)) < 0.01, 30, "the arm to follow a good trajectory")
        g.assert_up("sim")


def _duration(t: float):
    from builtin_interfaces.msg import Duration

    return Duration(sec=int(t), nanosec=int(round((t % 1) * 1e9)))


# ===================================================================================== motion
#: The good state the test's stand-in driver reports: HOME_Q, block at the workspace centre.
BLOCK_XY = (-0.475, -0.10)


class _Driver:
    """The UR driver's topics as the motion node reads them, played by the test."""

    def __init__(self, probe: Probe) -> None:
        from geometry_msgs.msg import PoseStamped
        from sensor_msgs.msg import JointState
        from std_msgs.msg import Float64
        from trajectory_msgs.msg import JointTrajectory

        node = probe.node
        self.joints = node.create_publisher(JointState, "/joint_states", 100)
        self.block = node.create_publisher(PoseStamped, "/block_pose", 100)
        self.scaling = node.create_publisher(Float64, "/speed_scaling_state_broadcaster/speed_scaling", 100)
        self.q = np.array(HOME_Q)
        self.trajectories = []
        self.streaming = False

        def on_trajectory(msg):
            self.trajectories.append(msg)
            if self.streaming and msg.points:  # "execute" it: the joints jump to its end
                self.q = np.array(msg.points[-1].positions)

        node.create_subscription(JointTrajectory, JTC, on_trajectory, 10)
        node.create_timer(0.02, self._stream)
        self.clock = node.get_clock()

    def publish_good(self) -> None:
        from std_msgs.msg import Float64

        self.joints.publish(_joint_state(self.q, stamp=self.clock.now().to_msg()))
        # Stamped now, as a perception node stamps its poses: the motion node plans a push only
        # from a block pose taken after the goal came.
        self.block.publish(_pose(*BLOCK_XY, 0.02, stamp=self.clock.now().to_msg()))
        self.scaling.publish(Float64(data=100.0))

    def _stream(self) -> None:
        if self.streaming:
            self.publish_good()


@pytest.fixture(scope="class")
def motion_group(group_factory):
    from seqrank_ros.node_utils import RaceFreeActionClient  # rclpy's can drop a goal response (rclpy#1123)

    from seqrank_interfaces.action import Push

    g = group_factory(["motion"], {"motion": {"ros__parameters": {"use_sim_time": False}}}, "fuzz_motion_probe")
    driver = _Driver(g.probe)
    g.probe.wait_for(lambda: g.probe.node.count_subscribers("/block_pose") > 0, 60, "the motion node")
    deadline = time.monotonic() + 30
    while g.diag.get("/motion").get("_message") != "ready":  # state received
        driver.publish_good()
        assert time.monotonic() < deadline, logs(g.tmp)
        time.sleep(0.2)
    client = RaceFreeActionClient(g.probe.node, Push, "/motion/push")
    assert client.wait_for_server(timeout_sec=30)
    g.extra.update(driver=driver, client=client)
    return g


@st.composite
def bad_goal(draw, kind: str | None = None):
    from seqrank_interfaces.action import Push

    heading, distance = draw(st.integers(0, 7)), draw(st.floats(-1.0, 0.2))
    kind = kind or draw(st.sampled_from(["heading", "distance", "both"]))
    if kind in ("heading", "both"):
        heading = draw(st.integers(8, 255))
    if kind in ("distance", "both"):
        distance = draw(st.one_of(fs.NON_FINITE, st.floats(0.2000001, 1e308)))
    return Push.Goal(heading_bin=heading, distance=distance)


class TestMotion:
    @pytest.mark.parametrize("examples", EXAMPLES)
    def test_bad_goals_are_rejected(self, motion_group, examples) -> None:
        g, client = motion_group, motion_group.extra["client"]
        before = g.diag.fresh("/motion")
        sent = []

        def check(goal):
            handle = wait_future(client.send_goal_async(goal), 30, "the goal response")
            assert not handle.accepted, f"goal {goal} was accepted"
            sent.append(goal)
            assert g.launcher.alive()["motion"]

        fuzz_run(examples, bad_goal(), check, fs.one_of_each(bad_goal, ("heading", "distance", "both")))
        after = g.diag.wait("/motion", lambda d: int(d["rejected"]) == int(before["rejected"]) + len(sent), 30,
                            f"{len(sent)} more rejected goals")
        assert (after["busy"], after["succeeded"], after["failed"]) == ("False", before["succeeded"], before["failed"])
        assert "heading_bin" in (g.tmp / "logs" / "motion.log").read_text()  # the reason is logged
        g.assert_up("motion")

    @pytest.mark.parametrize("examples", EXAMPLES)
    def test_goals_sent_together_run_one_at_a_time(self, motion_group, examples) -> None:
        from action_msgs.msg import GoalStatus

        from seqrank_interfaces.action import Push

        g, client = motion_group, motion_group.extra["client"]

        @fuzz(max(2, examples // 3))
        @given(goals=st.lists(st.builds(Push.Goal, heading_bin=st.integers(0, 7), distance=st.floats(0.0, 0.08)),
                              min_size=2, max_size=5))
        def run(goals):
            futures = [client.send_goal_async(goal) for goal in goals]
            handles = [wait_future(f, 30, "goal responses") for f in futures]
            accepted = [h for h in handles if h.accepted]
            assert len(accepted) <= 1, f"{len(accepted)} of {len(goals)} concurrent pushes were accepted"
            for handle in accepted:
                wait_future(handle.cancel_goal_async(), 30, "the cancel response")
                result = wait_future(handle.get_result_async(), 30, "the cancelled push's result")
                assert result.status in (GoalStatus.STATUS_CANCELED, GoalStatus.STATUS_ABORTED), result
                assert result.result.message
            g.diag.wait("/motion", lambda d: d["busy"] == "False", 30, "the motion node to be idle")

        run()
        g.assert_up("motion")

    @pytest.mark.parametrize("examples", EXAMPLES)
    def test_bad_driver_messages_are_dropped(self, motion_group, examples) -> None:
        from std_msgs.msg import Float64

        g, driver = motion_group, motion_group.extra["driver"]
        before = g.diag.fresh("/motion")
        sent = []
        scaling = st.one_of(fs.NON_FINITE, st.floats(100.0001, 1e300), st.floats(-1e300, -1e-9)).map(lambda v: Float64(data=v))

        def joints(kind=None):
            return fs.bad_joint_state(HOME_Q, kind).map(lambda c: (driver.joints, c[0]))

        def block(kind=None):
            return fs.bad_pose(_pose(*BLOCK_XY, 0.02), kind).map(lambda c: (driver.block, c[0]))

        def counted(n: int) -> dict:
            return g.diag.wait("/motion", lambda d: int(d["dropped"]) >= int(before["dropped"]) + n, 30,
                               f"{n} dropped messages")

        def check(case):
            pub, msg = case
            pub.publish(msg)
            sent.append(msg)
            if len(sent) % BURST == 0:  # the node's queues are 10 deep: do not outrun it
                counted(len(sent))
            assert g.launcher.alive()["motion"]

        each = fs.one_of_each(joints, fs.JOINT_STATE_KINDS) + fs.one_of_each(block, fs.POSE_KINDS)
        fuzz_run(examples * 3, st.one_of(joints(), block(), scaling.map(lambda m: (driver.scaling, m))), check, each)
        after = counted(len(sent))
        assert int(after["dropped"]) == int(before["dropped"]) + len(sent)
        assert float(after["speed_scaling"]) == 100.0
        g.assert_up("motion")

    def test_a_push_waits_for_a_block_pose_taken_after_the_goal(self, motion_group) -> None:
        """A pose held from before the goal (before a reset, or before the operator moved the
        block) is not planned from: the push waits for one stamped after the goal came."""
        from action_msgs.msg import GoalStatus
        from builtin_interfaces.msg import Time

        from seqrank_interfaces.action import Push

        g, driver, client = motion_group, motion_group.extra["driver"], motion_group.extra["client"]
        moved = (BLOCK_XY[0] + 0.03, BLOCK_XY[1] - 0.02)
        old = Time(sec=max(1, int(time.time()) - 60))
        driver.joints.publish(_joint_state(driver.q, stamp=driver.clock.now().to_msg()))
        driver.block.publish(_pose(*moved, 0.02, stamp=old))  # where the block was a minute ago
        g.probe.wait_for(lambda: g.diag.get("/motion").get("_message") == "ready", 30, "the motion node")
        time.sleep(0.3)  # the stale pose is the motion node's latest
        driver.trajectories.clear()
        future = client.send_goal_async(Push.Goal(heading_bin=2, distance=0.05))
        handle = wait_future(future, 30, "the goal")
        assert handle.accepted
        result_future = handle.get_result_async()
        time.sleep(0.5)
        assert not result_future.done() and not driver.trajectories, "planned from the stale pose"
        driver.streaming = True  # now poses stamped after the goal come, at the good position
        try:
            result = wait_future(result_future, 60, "the push result")
        finally:
            driver.streaming = False
        assert result.status == GoalStatus.STATUS_SUCCEEDED, result.result.message
        before = result.result.block_pose_before.position
        assert (before.x, before.y) == BLOCK_XY, "planned from the stale pose"
        g.assert_up("motion")

    def test_a_push_plans_from_joints_taken_after_the_goal(self, motion_group) -> None:
        """Joints held from before the goal (the arm before a reset put it home at once) are not
        planned from: the push waits for joints stamped after the goal came and starts there."""
        from action_msgs.msg import GoalStatus
        from builtin_interfaces.msg import Time

        from seqrank_interfaces.action import Push

        g, driver, client = motion_group, motion_group.extra["driver"], motion_group.extra["client"]
        old = Time(sec=max(1, int(time.time()) - 60))
        elsewhere = np.array(HOME_Q) + np.array([0.3, -0.2, 0.2, 0.3, 0.0, 0.0])
        driver.joints.publish(_joint_state(elsewhere, stamp=old))  # where the arm was before a reset
        driver.block.publish(_pose(*BLOCK_XY, 0.02, stamp=driver.clock.now().to_msg()))
        g.probe.wait_for(lambda: g.diag.get("/motion").get("_message") == "ready", 30, "the motion node")
        time.sleep(0.3)  # the stale joints are the motion node's latest
        driver.trajectories.clear()
        driver.q = np.array(HOME_Q)
        future = client.send_goal_async(Push.Goal(heading_bin=2, distance=0.05))
        handle = wait_future(future, 30, "the goal")
        assert handle.accepted
        result_future = handle.get_result_async()
        driver.block.publish(_pose(*BLOCK_XY, 0.02, stamp=driver.clock.now().to_msg()))  # a fresh pose, old joints
        time.sleep(0.5)
        assert not result_future.done() and not driver.trajectories, "planned from joints before the goal"
        driver.streaming = True  # now joints (home) and poses stamped after the goal come
        try:
            result = wait_future(result_future, 60, "the push result")
        finally:
            driver.streaming = False
        assert result.status == GoalStatus.STATUS_SUCCEEDED, result.result.message
        first = np.array(driver.trajectories[0].points[0].positions)
        assert np.max(np.abs(first - np.array(HOME_Q))) < 1e-3, f"the trajectory starts at {first}, not at the arm (home)"
        g.assert_up("motion")

    def test_a_good_push_still_starts_from_the_good_state(self, motion_group) -> None:
        """After all the fuzzing, a push plans from the last good joints and block pose."""
        from action_msgs.msg import GoalStatus

        from seqrank_interfaces.action import Push

        g, driver, client = motion_group, motion_group.extra["driver"], motion_group.extra["client"]
        driver.trajectories.clear()
        driver.streaming = True
        try:
            handle = wait_future(client.send_goal_async(Push.Goal(heading_bin=2, distance=0.05)), 30, "the goal")
            assert handle.accepted
            result = wait_future(handle.get_result_async(), 60, "the push result")
        finally:
            driver.streaming = False
        assert result.status == GoalStatus.STATUS_SUCCEEDED, result.result.message
        before = result.result.block_pose_before.position
        assert (before.x, before.y) == BLOCK_XY
        first = np.array(driver.trajectories[0].points[0].positions)
        assert np.max(np.abs(first - np.array(HOME_Q))) < 0.05, f"planned from {first}, not {HOME_Q}"
        g.assert_up("motion")


# ============================================================================ preference + console
def _feed(probe: Probe, pub, steps: list[tuple[int, int, bool]]) -> None:
    from seqrank_interfaces.msg import Transition

    rng = np.random.default_rng(7)
    for episode, step, truncated in steps:
        pub.publish(Transition(episode=episode, step=step, observation=rng.uniform(-0.2, 0.2, 10).tolist(),
                               action=int(rng.integers(8)), has_true_reward=True,
                               true_reward=float(rng.normal()), truncated=truncated))
        time.sleep(0.002)


def _status_tuple(res) -> tuple:
    from seqrank_ros.console.console_node import STATUS_FIELDS

    values = []
    for name in STATUS_FIELDS:
        v = getattr(res, name)
        values.append(None if isinstance(v, float) and math.isnan(v) else v)
    return tuple(values)


@pytest.fixture(scope="class")
def pref_group(group_factory):
    from seqrank_interfaces.msg import Preference, Query, Transition

    from seqrank_ros.node_utils import LATCHED

    params = {"preference": {"ros__parameters": {"use_sim_time": False, "segment.length": 3,
                                                 "answers_per_update": 50}},
              "console": {"ros__parameters": {"use_sim_time": False, "port": 0, "token": "fuzz-token-0123",
                                              "plot": True, "poll_period": 0.3}}}
    g = group_factory(["preference", "console"], params, "fuzz_pref_probe")
    pub = g.probe.node.create_publisher(Transition, "/policy/transition", 1000)
    g.probe.wait_for(lambda: pub.get_subscription_count() >= 1, 60, "the preference node")
    answers: list = []
    answers_sub = g.probe.node.create_subscription(Preference, "/preference/answers", answers.append, 100)
    port = console_port(g.tmp / "logs" / "console.log")
    g.extra.update(transitions=pub, base=f"http://127.0.0.1:{port}", answers=answers, answers_sub=answers_sub,
                   queries=g.probe.node.create_publisher(Query, "/preference/pending_query", LATCHED))
    # Episode 0: two steps, then a time limit (closed, no window of 3); episode 1: one step so far.
    _feed(g.probe, pub, [(0, 0, False), (0, 1, True), (1, 0, False)])
    g.diag.wait("/preference", lambda d: d.get("replay_steps") == "3", 30, "3 steps in the replay")
    return g


class TestPreference:
    def _get_query(self, g):
        from seqrank_interfaces.srv import GetQuery

        return g.probe.call(GetQuery, "/preference/get_query", GetQuery.Request())

    def _status(self, g):
        from seqrank_interfaces.srv import GetStatus

        return g.probe.call(GetStatus, "/preference/status", GetStatus.Request())

    @pytest.mark.parametrize("examples", EXAMPLES)
    def test_bad_transitions_are_dropped_and_change_nothing(self, pref_group, examples) -> None:
        g = pref_group
        before_query, before_status = self._get_query(g), _status_tuple(self._status(g))
        assert not before_query.available and "3 steps in 2 episodes" in before_query.message, before_query.message
        before = g.diag.fresh("/preference")
        sent = []

        def check(case):
            msg, kinds = case
            g.extra["transitions"].publish(msg)
            sent.append(kinds)
            time.sleep(0.005)
            assert g.launcher.alive()["preference"]

        def transition(kind=None):
            return fs.bad_transition(open_episode=1, next_step=1, closed_episode=0, kind=kind)

        fuzz_run(examples * 2, transition(), check, fs.one_of_each(transition, fs.TRANSITION_KINDS))
        after = g.diag.wait("/preference", lambda d: int(d["bad_transitions"]) >= int(before["bad_transitions"]) + len(sent),
                            15, f"{len(sent)} refused transitions")
        assert int(after["bad_transitions"]) == int(before["bad_transitions"]) + len(sent)
        assert after["replay_steps"] == "3"
        assert self._get_query(g).message == before_query.message  # same steps in the same episodes
        assert _status_tuple(self._status(g)) == before_status
        g.assert_up("preference")

    @pytest.mark.parametrize("examples", EXAMPLES)
    def test_bad_answers_are_refused_and_change_nothing(self, pref_group, examples) -> None:
        from seqrank_interfaces.srv import SubmitPreference

        g = pref_group
        if not self._get_query(g).available:
            _feed(g.probe, g.extra["transitions"], [(e, s, s == 5) for e in range(2, 6) for s in range(6)])
            g.probe.wait_for(lambda: self._get_query(g).available, 30, "a query")
        query, status = self._get_query(g), self._status(g)
        pending, before = query.query_id, _status_tuple(status)
        label = st.integers(0, 255)
        source = st.one_of(st.just("fuzz"), fs.GOOD_ODD_SOURCE)

        @fuzz(examples * 3)
        @given(req=st.one_of(
            st.builds(SubmitPreference.Request, query_id=st.integers(0, 2**64 - 1).filter(lambda i: i != pending),
                      label=label, source=source),
            st.builds(SubmitPreference.Request, query_id=st.just(pending),
                      label=label.filter(lambda v: not 1 <= v <= 4), source=source),
            st.builds(SubmitPreference.Request, query_id=st.just(pending), label=st.integers(1, 4),
                      source=fs.BAD_SOURCE)))
        def run(req):
            res = g.probe.call(SubmitPreference, "/preference/submit", req)
            assert not res.accepted, f"accepted {req}"
            assert res.message, f"no reason given for refusing {req}"
            assert (res.feedback_count, res.pair_count) == (status.feedback_count, status.pair_count)
            assert g.launcher.alive()["preference"]

        run()
        assert _status_tuple(self._status(g)) == before
        again = self._get_query(g)
        assert (again.query_id, again.left.segment_id, again.right.segment_id) == (
            pending, query.left.segment_id, query.right.segment_id)
        g.assert_up("preference")

    @pytest.mark.parametrize("examples", EXAMPLES)
    def test_console_drops_bad_queries_and_keeps_showing_the_real_one(self, pref_group, examples) -> None:
        from seqrank_interfaces.msg import Query

        g = pref_group
        real = self._get_query(g)
        assert real.available

        def shown() -> int | None:
            with urllib.request.urlopen(f"{g.extra['base']}/api/query?after=0&wait=0", timeout=10) as res:
                return json.load(res).get("query_id")

        g.probe.wait_for(lambda: shown() == real.query_id, 30, "the console to show the pending query")
        before = g.diag.fresh("/console")
        pub = g.extra["queries"]
        g.probe.wait_for(lambda: pub.get_subscription_count() >= 1, 20, "the console's subscription")
        sent = []

        def check(case):
            msg, kind = case
            pub.publish(msg)
            sent.append(kind)
            # Pacing, not a barrier: the console's latched subscription holds one message, so a
            # burst would overwrite most examples unread. Nothing shows per message that the
            # console has taken it (queries_dropped comes at 1 Hz), so this check may run before
            # it has; the barrier below makes the final check sound.
            time.sleep(0.03)
            assert shown() == real.query_id, f"the console shows a bad query ({kind})"
            assert g.launcher.alive()["console"]

        def query(kind=None):
            return fs.bad_shown_query(real, real.query_id + 1000, kind)

        fuzz_run(examples * 2, query(), check, fs.one_of_each(query, fs.QUERY_KINDS))
        # The last bad query stays latched until the console takes it: at least that one is counted.
        g.diag.wait("/console", lambda d: int(d["queries_dropped"]) >= int(before["queries_dropped"]) + 1, 30,
                    "the console to drop a bad query")
        # Barrier: the real query again, after every bad one on the same publisher (delivered in
        # order); once the console has shown it, no bad query is still on its way.
        shown_before = int(g.diag.get("/console")["queries_shown"])
        pub.publish(Query(available=True, query_id=real.query_id, left=real.left, right=real.right,
                          defender=real.defender, method=real.method, session=real.session))
        after = g.diag.wait("/console", lambda d: int(d["queries_shown"]) > shown_before, 30,
                            "the console to take the real query after the bad ones")
        assert shown() == real.query_id
        dropped = int(after["queries_dropped"]) - int(before["queries_dropped"])
        assert 1 <= dropped <= len(sent), (dropped, len(sent))
        g.assert_up("console", "preference")

    def test_odd_printable_sources_are_accepted_and_recorded_verbatim(self, pref_group) -> None:
        from seqrank_interfaces.srv import SubmitPreference

        g = pref_group
        answers = g.extra["answers"]
        # Matched on the probe's side (made with the group, long before); not just discovered.
        g.probe.wait_for(lambda: g.extra["answers_sub"].get_publisher_count() >= 1, 30, "the answers topic")

        @fuzz(3)
        @given(source=fs.GOOD_ODD_SOURCE, label=st.integers(1, 4))
        def run(source, label):
            query, status = self._get_query(g), self._status(g)
            if not query.available:
                return
            res = g.probe.call(SubmitPreference, "/preference/submit",
                               SubmitPreference.Request(query_id=query.query_id, label=label, source=source))
            assert res.accepted and res.feedback_count == status.feedback_count + 1, res.message
            g.probe.wait_for(lambda: any(a.query_id == query.query_id for a in answers), 30, "the answer")
            assert next(a for a in answers if a.query_id == query.query_id).source == source

        run()
        # Many clients at once still see one pending query.
        ids: list[int] = []
        threads = [threading.Thread(target=lambda: ids.append(self._get_query(g).query_id)) for _ in range(8)]
        for t in threads:
            t.start()
        for t in threads:
            t.join(timeout=30)
        assert len(ids) == 8 and len(set(ids)) == 1
        g.assert_up("preference", "console")


# ===================================================================================== policy
class _PolicyWorld:
    """Arm, scene and preference node as the policy node sees them, played by the test."""

    BLOCK, TARGET, TOOL = (-0.45, -0.05, 0.02), (-0.55, 0.05, 0.0), (-0.45, -0.12, 0.10)

    def __init__(self, probe: Probe) -> None:
        from geometry_msgs.msg import PoseStamped
        from rclpy.action import ActionServer
        from sensor_msgs.msg import JointState

        from seqrank_interfaces.action import Push
        from seqrank_interfaces.msg import EpisodeSummary, RewardModel, Transition
        from seqrank_ros.node_utils import LATCHED

        node = probe.node
        self.node = node
        self.pubs = {key: node.create_publisher(PoseStamped, topic, 100) for key, topic in (
            ("block", "/block_pose"), ("target", "/target_pose"), ("tool", "/tcp_pose_broadcaster/pose"),
            ("block_true", "/sim/block_pose_true"))}
        self.joints = node.create_publisher(JointState, "/joint_states", 100)
        self.model = node.create_publisher(RewardModel, "/reward_model", LATCHED)
        self.inject: list[tuple[object, object]] = []  # (publisher, bad message) after every frame
        self.transitions: list = []
        self.episodes: list = []
        self.subs = [node.create_subscription(Transition, "/policy/transition", self.transitions.append, 100),
                     node.create_subscription(EpisodeSummary, "/policy/episode", self.episodes.append, 10)]

        def execute(handle):  # every push "succeeds" at once; the scene does not change
            handle.succeed()
            return Push.Result(success=True, message="pushed (test stand-in)")

        self.server = ActionServer(node, Push, "/motion/push", execute_callback=execute)
        node.create_timer(0.02, self._frame)

    def _frame(self) -> None:
        stamp = self.node.get_clock().now().to_msg()
        for key, xyz in (("block", self.BLOCK), ("block_true", self.BLOCK), ("target", self.TARGET), ("tool", self.TOOL)):
            self.pubs[key].publish(_pose(*xyz, stamp=stamp))
        self.joints.publish(_joint_state(HOME_Q, stamp))
        for pub, msg in list(self.inject):
            if hasattr(msg, "header"):
                msg.header.stamp = stamp
            pub.publish(msg)


def _reward_blobs() -> tuple[bytes, bytes]:
    """Weights of an untrained core reward model, and the same with one NaN parameter."""
    import torch

    from seqrank_core.reward_model import RewardModel

    model = RewardModel(10, 8)
    good = model.to_bytes()
    with torch.no_grad():
        next(model.members[0].parameters()).view(-1)[0] = float("nan")
    return good, model.to_bytes()


@pytest.fixture(scope="class")
def policy_group(group_factory):
    from std_srvs.srv import Trigger

    from seqrank_interfaces.msg import RewardModel

    params = {"policy": {"ros__parameters": {"use_sim_time": False, "reset_mode": "operator", "task.max_steps": 3,
                                             "push_timeout": 10.0, "checkpoint_interval_steps": 0,
                                             "dqn.learning_starts": 100_000}}}
    g = group_factory(["policy"], params, "fuzz_policy_probe")
    world = _PolicyWorld(g.probe)
    good, nan = _reward_blobs()
    world.model.publish(RewardModel(version=1, format="seqrank-reward-model/v1", obs_dim=10, n_actions=8,
                                    ensemble_size=1, weights=good))
    # The policy node imports torch and builds its learner before it subscribes: at a load
    # average of 20 to 50 (two suites and two soaks at once) that took over 60 s.
    g.probe.wait_for(lambda: g.probe.node.count_subscribers("/reward_model") >= 1, 180, "the policy node")
    client = g.probe.node.create_client(Trigger, "/policy/start_episode")
    assert client.wait_for_service(timeout_sec=60), logs(g.tmp)
    # The first episode's transitions and summary reach the probe only once its readers matched.
    g.probe.wait_for(lambda: all(sub.get_publisher_count() >= 1 for sub in world.subs), 60,
                     "the policy's /policy/transition and /policy/episode")

    def episode():
        """Start one episode; its summary and transitions."""
        n = len(world.episodes)
        res = wait_future(client.call_async(Trigger.Request()), 30, "/policy/start_episode")
        assert res.success, res.message
        g.probe.wait_for(lambda: len(world.episodes) > n, 30, "the episode's summary")
        summary = world.episodes[n]

        def steps():
            return [t for t in world.transitions if t.episode == summary.episode]

        # Transitions and summaries are two topics: the summary may come first.
        g.probe.wait_for(lambda: len(steps()) >= summary.length, 30,
                         f"the {summary.length} transitions of episode {summary.episode}")
        return summary, steps()

    def episode_with_model(version: int):
        """Episodes until one ran with reward model ``version`` (the policy takes a model between
        episodes; a latched one can arrive after the next episode started)."""
        deadline = time.monotonic() + 60
        while True:
            summary, steps = episode()
            if summary.reward_model_version == version:
                return summary, steps
            assert time.monotonic() < deadline, f"no episode with reward model v{version}: {summary}"

    summary, steps = episode_with_model(1)
    assert len(steps) == summary.length >= 1
    g.extra.update(world=world, episode=episode, episode_with_model=episode_with_model, good=good, nan=nan,
                   obs=np.array(steps[0].observation), joints=np.array(steps[0].joint_positions))
    return g


class TestPolicy:
    @pytest.mark.filterwarnings("ignore:Generating overly large repr")  # the weights in the message
    @pytest.mark.parametrize("examples", EXAMPLES)
    def test_bad_reward_models_are_ignored(self, policy_group, examples) -> None:
        from rclpy.duration import Duration

        from seqrank_interfaces.msg import RewardModel

        g, world, episode = policy_group, policy_group.extra["world"], policy_group.extra["episode"]

        def check(case):
            msg, kind = case
            world.model.publish(msg)
            # Received by the policy's reader (acknowledged). Nothing shows when its callback has
            # refused it (the log line is throttled), so it may do so only during this episode:
            # then the next episode, or the one after the loop, shows a model wrongly taken.
            assert world.model.wait_for_all_acked(Duration(seconds=30)), "the policy never got the model"
            summary, steps = episode()
            assert summary.reward_model_version == 1, f"a {kind} reward model was taken"
            assert len(steps) == summary.length >= 1
            assert g.launcher.alive()["policy"]

        def model(kind=None):
            return fs.bad_reward_model(g.extra["good"], g.extra["nan"], kind=kind)

        fuzz_run(max(2, examples // 3), model(), check, fs.one_of_each(model, fs.REWARD_MODEL_KINDS))
        summary, _ = episode()
        assert summary.reward_model_version == 1, "the last bad reward model was taken"
        world.model.publish(RewardModel(version=2, format="seqrank-reward-model/v1", obs_dim=10, n_actions=8,
                                        ensemble_size=1, weights=g.extra["good"]))
        g.extra["episode_with_model"](2)  # a good model is still taken
        g.assert_up("policy")

    @pytest.mark.parametrize("examples", EXAMPLES)
    def test_bad_poses_and_joints_never_reach_an_observation(self, policy_group, examples) -> None:
        g, world, episode = policy_group, policy_group.extra["world"], policy_group.extra["episode"]
        good = _pose(*world.BLOCK)
        topics = st.sampled_from(["block", "target", "tool", "block_true"])
        bad = st.one_of(st.tuples(topics.map(world.pubs.get), fs.bad_pose(good).map(lambda c: c[0])),
                        fs.bad_joint_state(HOME_Q).map(lambda c: (world.joints, c[0])))

        def check(batch):
            world.inject = batch
            try:
                _, steps = episode()
            finally:
                world.inject = []
            for t in steps:
                assert np.array_equal(np.array(t.observation), g.extra["obs"]), "a bad pose reached an observation"
                assert np.array_equal(np.array(t.joint_positions), g.extra["joints"]), "bad joints were taken"
            assert g.launcher.alive()["policy"]

        # Every kind of bad pose (on the block topic) and of bad joints together in one episode first.
        each = [[(world.pubs["block"], c[0]) for c in fs.one_of_each(lambda k: fs.bad_pose(good, k), fs.POSE_KINDS)]
                + [(world.joints, c[0]) for c in fs.one_of_each(lambda k: fs.bad_joint_state(HOME_Q, k),
                                                                 fs.JOINT_STATE_KINDS)]]
        fuzz_run(max(2, examples // 3), st.lists(bad, min_size=1, max_size=4), check, each)
        g.assert_up("policy")


# ==================================================================================== teacher
class _PreferenceStandIn:
    """GetQuery and SubmitPreference served by the test: one query at a time, each answer recorded."""

    def __init__(self, probe: Probe) -> None:
        from seqrank_interfaces.msg import EpisodeSummary
        from seqrank_interfaces.srv import GetQuery, SubmitPreference

        self.query_id = 1
        self.bad = None  # a GetQuery response to serve instead of the good query
        self.served = 0
        self.answers: list[tuple[int, int, str]] = []
        self._lock = threading.Lock()
        probe.node.create_service(GetQuery, "/preference/get_query", self._get)
        probe.node.create_service(SubmitPreference, "/preference/submit", self._submit)
        self.summaries = probe.node.create_publisher(EpisodeSummary, "/policy/episode", 100)

    @staticmethod
    def segment(segment_id: int, reward: float):
        from seqrank_interfaces.msg import Segment

        return Segment(segment_id=segment_id, length=3, obs_dim=10, observations=[0.1] * 30, actions=[1, 2, 3],
                       true_rewards=[reward] * 3)

    def _get(self, _req, res):
        with self._lock:
            self.served += 1
            if self.bad is not None:
                return self.bad
            res.available, res.query_id, res.method, res.defender = True, self.query_id, "root", 1
            res.left, res.right = self.segment(2 * self.query_id, 1.0), self.segment(2 * self.query_id + 1, 0.5)
        return res

    def _submit(self, req, res):
        with self._lock:
            self.answers.append((int(req.query_id), int(req.label), str(req.source)))
            res.accepted = req.query_id == self.query_id and self.bad is None
            res.message = "accepted" if res.accepted else "stale"
            if res.accepted:
                self.query_id += 1
        return res


TEACHER_QUERY_KINDS = ("obs_count", "length", "obs_dim", "obs_non_finite", "actions", "rewards_count",
                       "rewards_non_finite", "absorbing")


@st.composite
def bad_teacher_query(draw, query_id: int, kind: str | None = None):
    """A GetQuery response whose segments a teacher cannot read."""
    from seqrank_interfaces.srv import GetQuery

    left, right = _PreferenceStandIn.segment(1, 1.0), _PreferenceStandIn.segment(2, 0.5)
    seg = draw(st.sampled_from([left, right]))
    kind = kind or draw(st.sampled_from(TEACHER_QUERY_KINDS))
    if kind == "obs_count":
        seg.observations = [0.1] * draw(st.integers(0, 29))
    elif kind == "length":
        seg.length = draw(st.one_of(st.just(0), st.integers(10_001, 2**32 - 1), st.integers(4, 100)))
    elif kind == "obs_dim":
        seg.obs_dim = draw(st.one_of(st.just(0), st.integers(1_001, 2**32 - 1), st.integers(1, 9)))
    elif kind == "obs_non_finite":
        obs = list(seg.observations)
        obs[draw(st.integers(0, 29))] = draw(fs.NON_FINITE)
        seg.observations = obs
    elif kind == "actions":
        seg.actions = draw(st.lists(st.integers(0, 7), max_size=8).filter(lambda a: len(a) != 3))
    elif kind == "rewards_count":
        seg.true_rewards = draw(st.lists(st.floats(-1, 1), min_size=1, max_size=8).filter(lambda r: len(r) != 3))
    elif kind == "rewards_non_finite":
        seg.true_rewards = [1.0, draw(fs.NON_FINITE), 1.0]
    else:
        seg.n_absorbing = draw(st.integers(4, 2**32 - 1))
    res = GetQuery.Response(available=True, query_id=query_id, left=left, right=right, defender=1, method="root")
    return res, kind


@pytest.fixture(scope="class")
def teacher_group(group_factory):
    from seqrank_interfaces.msg import EpisodeSummary

    params = {"teacher": {"ros__parameters": {"use_sim_time": False, "teacher": "equal", "period": 0.05}}}
    g = group_factory(["teacher"], params, "fuzz_teacher_probe")
    pref = _PreferenceStandIn(g.probe)
    g.probe.wait_for(lambda: len(pref.answers) >= 2, 60, "the teacher's first answers")
    g.probe.wait_for(lambda: pref.summaries.get_subscription_count() >= 1, 20, "the teacher's /policy/episode")
    for episode in range(3):  # margin = 5 * 3 / 50 = 0.3: thres_equal = 0.1 * 0.3
        pref.summaries.publish(EpisodeSummary(episode=episode, length=50, has_true_return=True, true_return=5.0))
    g.diag.wait("/teacher", lambda d: d.get("thres_equal") == "0.0300", 30, "the teacher's margin")
    g.extra["pref"] = pref
    return g


class TestTeacher:
    @pytest.mark.parametrize("examples", EXAMPLES)
    def test_bad_episode_summaries_leave_the_margin_alone(self, teacher_group, examples) -> None:
        from seqrank_interfaces.msg import EpisodeSummary

        g, pref = teacher_group, teacher_group.extra["pref"]
        before = g.diag.fresh("/teacher")
        sent = []

        def counted(n: int) -> dict:
            return g.diag.wait("/teacher", lambda d: int(d["dropped_summaries"]) >= int(before["dropped_summaries"]) + n,
                               30, f"{n} dropped summaries")

        def check(case):
            msg, kind = case
            pref.summaries.publish(msg)
            sent.append(kind)
            if len(sent) % BURST == 0:  # /policy/episode is 10 deep in the teacher: do not outrun it
                counted(len(sent))
            assert g.launcher.alive()["teacher"]

        fuzz_run(examples * 2, fs.bad_episode_summary(), check, fs.one_of_each(fs.bad_episode_summary, fs.SUMMARY_KINDS))
        # Evaluation episodes and real-arm ones (no true return) never count, whatever they hold.
        pref.summaries.publish(EpisodeSummary(length=5, evaluation=True, has_true_return=True, true_return=1e30))
        pref.summaries.publish(EpisodeSummary(length=5, has_true_return=False, true_return=math.nan))
        after = counted(len(sent))
        assert int(after["dropped_summaries"]) == int(before["dropped_summaries"]) + len(sent)
        answered = int(after["answered"])
        after = g.diag.wait("/teacher", lambda d: int(d["answered"]) >= answered + 5, 30, "more answers")
        assert (after["thres_equal"], after["thres_skip"]) == (before["thres_equal"], before["thres_skip"]) == ("0.0300", "0.0000")
        g.assert_up("teacher")

    @pytest.mark.parametrize("examples", EXAMPLES)
    def test_unreadable_queries_are_never_answered(self, teacher_group, examples) -> None:
        g, pref = teacher_group, teacher_group.extra["pref"]
        before = g.diag.fresh("/teacher")
        tried = []

        def check(case):
            res, kind = case
            with pref._lock:
                pref.bad, served = res, pref.served
            try:
                g.probe.wait_for(lambda: pref.served >= served + 2, 30, "the teacher to fetch the bad query")
            finally:
                with pref._lock:
                    pref.bad = None
            tried.append(kind)
            assert not any(qid == 10**9 for qid, _, _ in pref.answers), f"the teacher answered a {kind} query"
            assert g.launcher.alive()["teacher"]

        fuzz_run(examples, bad_teacher_query(10**9), check,
                 fs.one_of_each(lambda k: bad_teacher_query(10**9, k), TEACHER_QUERY_KINDS))
        n = len(pref.answers)
        g.probe.wait_for(lambda: len(pref.answers) >= n + 2, 30, "the teacher to answer good queries again")
        after = g.diag.fresh("/teacher")
        assert int(after["bad_queries"]) >= int(before["bad_queries"]) + len(tried)
        assert all(label in (1, 2, 3, 4) and source == "teacher:equal" for _, label, source in pref.answers)
        g.assert_up("teacher")


# ===================================================================================== player
@pytest.fixture(scope="class")
def player_proc(ros_env, tmp_path_factory):
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import JointState

    from seqrank_ros.bags.bag_ros import message_definition
    from seqrank_ros.bags.bagfile import BagTopic, BagWriter, BagWriterConfig

    tmp = tmp_path_factory.mktemp("fuzz_player")
    bag = tmp / "bag"
    writer = BagWriter(bag, BagWriterConfig())
    writer.add_topic(BagTopic("/joint_states", "sensor_msgs/msg/JointState"), message_definition("sensor_msgs/msg/JointState"))
    t0 = 1_700_000_000_000_000_000
    for i in range(20):
        writer.write("/joint_states", serialize_message(JointState(name=["j"], position=[float(i)])), t0 + i * 10_000_000)
    writer.close()
    log = open(tmp / "player.log", "wb")
    proc = subprocess.Popen([sys.executable, "-m", "seqrank_ros.bags.player", "--ros-args", "-p", f"bag:={bag}",
                             "-p", "loop:=true", "-p", "exit_when_done:=false", "-p", "start_paused:=true",
                             "-p", "delay:=0.0"], env=ros_env, stdout=log, stderr=subprocess.STDOUT)
    probe = Probe("fuzz_player_probe")
    got: list[float] = []
    probe.node.create_subscription(JointState, "/joint_states", lambda m: got.append(m.position[0]), 100)
    try:
        yield probe, proc, tmp / "player.log", got
    finally:
        probe.close()
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
            try:
                proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        log.close()


class TestPlayer:
    @pytest.mark.parametrize("examples", EXAMPLES)
    def test_control_services_in_any_order(self, player_proc, examples) -> None:
        from std_srvs.srv import Trigger

        probe, proc, log, got = player_proc

        def call(name: str):
            return probe.call(Trigger, f"/rosbag2_player/{name}", Trigger.Request())

        assert call("pause").success

        @fuzz(examples)
        @given(calls=st.lists(st.sampled_from(["pause", "resume", "toggle_paused", "is_paused", "play_next"]),
                              min_size=1, max_size=8))
        def run(calls):
            paused = True
            assert call("pause").success
            for name in calls:
                res = call(name)
                assert res.message, (name, res)
                if name == "pause":
                    paused = True
                elif name == "resume":
                    paused = False
                elif name == "toggle_paused":
                    paused = not paused
                    assert res.message == ("paused" if paused else "resumed")
                elif name == "is_paused":
                    assert res.message == ("true" if paused else "false")
                if name == "play_next":
                    assert res.success == paused, (calls, res)
                else:
                    assert res.success
            assert call("is_paused").message == ("true" if paused else "false")
            assert proc.poll() is None, log.read_text()

        run()
        assert call("resume").success
        n = len(got)
        probe.wait_for(lambda: len(got) >= n + 25, 30, "playback to go on (looping)")
        assert call("pause").success
        assert proc.poll() is None and "Traceback" not in log.read_text()


# ============================================================================ a raising callback
def test_a_callback_that_raises_does_not_take_the_node_down(ros_env, tmp_path) -> None:
    """run_node survives an exception that escapes a callback, logs it and reports it."""
    from std_msgs.msg import String

    log = tmp_path / "raising.log"
    with open(log, "wb") as out:
        proc = subprocess.Popen([sys.executable, str(Path(__file__).with_name("_raising_node.py"))],
                                env=ros_env, stdout=out, stderr=subprocess.STDOUT)
    probe = Probe("fuzz_raising_probe")
    try:
        diag = Diag(probe)
        pub = probe.node.create_publisher(String, "/fuzz/raise", 10)
        probe.wait_for(lambda: pub.get_subscription_count() >= 1, 30, "the raising node")
        for i in range(3):
            pub.publish(String(data=f"boom {i}"))
        values = diag.wait("/raising", lambda d: d.get("callback_errors") == "3", 20, "3 reported callback errors")
        assert values["_level"] == 2 and "boom" in values["last_callback_error"]
        assert proc.poll() is None
        pub.publish(String(data="ok"))  # the node still serves its callbacks
        diag.wait("/raising", lambda d: d.get("handled") == "1", 10, "a good message handled")
    finally:
        probe.close()
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
        rc = proc.wait(timeout=15)
    text = log.read_text()
    assert rc == 0, text
    assert "unhandled exception in a callback" in text and "RuntimeError: boom 0" in text


# ====================================================================== what must still pass
@settings(max_examples=50, deadline=None)
@given(yaw=st.floats(-math.pi, math.pi), frame=st.sampled_from(["", "base"]),
       xyz=st.tuples(st.floats(-2, 2), st.floats(-2, 2), st.floats(-1, 1)),
       order=st.permutations(range(6)), extra=st.lists(st.sampled_from(["gripper_joint", "finger"]), unique=True),
       q=st.lists(st.floats(-2 * math.pi, 2 * math.pi), min_size=6, max_size=6),
       scaling=st.floats(0.0, 100.0), heading=st.integers(0, 7), distance=st.floats(-1.0, 0.2))
def test_the_checks_pass_what_the_arm_and_the_sim_send(ros_env, yaw, frame, xyz, order, extra, q, scaling, heading,
                                                         distance) -> None:
    """The validators refuse corrupt input only: real traffic of every shape goes through."""
    from sensor_msgs.msg import JointState

    from seqrank_interfaces.action import Push
    from seqrank_ros.conversions import yaw_quat_wxyz
    from seqrank_ros.validation import check_pose, check_push_goal, check_speed_scaling, ur5_joint_positions

    pose = _pose(*xyz, frame=frame)
    pose.pose.orientation.w, pose.pose.orientation.x, pose.pose.orientation.y, pose.pose.orientation.z = \
        yaw_quat_wxyz(yaw)
    check_pose(pose)
    names = [fs.JOINT_NAMES[i] for i in order] + extra
    state = JointState(name=names, position=[q[i] for i in order] + [0.5] * len(extra))
    assert np.array_equal(ur5_joint_positions(state), np.array(q))
    assert ur5_joint_positions(JointState(name=["gripper_joint"], position=[math.nan])) is None  # not ours
    assert check_speed_scaling(scaling) == scaling
    check_push_goal(Push.Goal(heading_bin=heading, distance=distance), 0.2)
