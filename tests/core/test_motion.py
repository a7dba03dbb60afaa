"""Tests of the UR-5 model facts, the pusher IK and the push planner (seqrank_core.robot/ik/motion).

Everything runs the real Pinocchio model of example-robot-data's UR-5 and real Ruckig profiles.
Limits are checked on the sampled output by finite differences (mean-value theorem: a finite
difference over one sample period is an average of the true derivative, so it can never exceed a
bound the continuous trajectory respects) and the Cartesian path by FK of the samples.
"""

from __future__ import annotations

import dataclasses
import math
import subprocess
import sys
import xml.etree.ElementTree as ET

import numpy as np
import pinocchio as pin
import pytest

from seqrank_core.config import config_fields
from seqrank_core.ik import UnreachableError as IkUnreachableError
from seqrank_core.ik import Ur5Kinematics
from seqrank_core.motion import (
    _JointSpline,
    _profile_at,
    _time_profile,
    JointTrajectory,
    MotionConfig,
    OutsideWorkspaceError,
    PushPlanner,
    UnreachableError,
    heading_unit,
    plan_joint_path,
)
from seqrank_core.task import TaskConfig
from seqrank_core.robot import (
    DEFAULT_MAX_ACCELERATION,
    HOME_Q,
    JOINT_NAMES,
    MAX_JOINT_VELOCITY,
    WORKSPACE_CENTER,
    joint_position_limits,
    ur5_package_dir,
    ur5_urdf_path,
)

SPAWN_X = (-0.2, 0.2)  # spawn rectangle relative to WORKSPACE_CENTER (the sim's contract)
SPAWN_Y = (-0.1, 0.3)
CLASSIC_HOME = np.array([0.0, -math.pi / 2, math.pi / 2, -math.pi / 2, -math.pi / 2, 0.0])
LIMIT_TOL = 1e-6  # relative tolerance on the limit checks (floating point only)


@pytest.fixture(scope="module")
def planner() -> PushPlanner:
    return PushPlanner(MotionConfig())


def _spawn_grid(n: int) -> list[np.ndarray]:
    cx, cy = WORKSPACE_CENTER
    return [np.array([cx + dx, cy + dy])
            for dx in np.linspace(*SPAWN_X, n) for dy in np.linspace(*SPAWN_Y, n)]


def _tilt(kin: Ur5Kinematics, q: np.ndarray) -> float:
    _, axis = kin.tip_pose(q)
    return math.acos(min(1.0, -float(axis[2])))


def _assert_within_limits(traj: JointTrajectory, config: MotionConfig) -> None:
    dt = np.diff(traj.t)
    assert np.max(np.abs(traj.qd)) <= config.max_velocity * (1 + LIMIT_TOL)
    # Velocity from positions and acceleration from velocities: averages of the true values.
    fd_vel = np.diff(traj.q, axis=0) / dt[:, None]
    assert np.max(np.abs(fd_vel)) <= config.max_velocity * (1 + LIMIT_TOL)
    fd_acc = np.diff(traj.qd, axis=0) / dt[:, None]
    assert np.max(np.abs(fd_acc)) <= config.max_acceleration * (1 + LIMIT_TOL)
    # Jerk: second difference of qd on the uniform part of the grid (a triangular-weighted
    # average of the jerk over two periods).
    uniform = traj.qd[: len(traj.t) - (0 if math.isclose(dt[-1], dt[0]) else 1)]
    fd_jerk = np.diff(uniform, n=2, axis=0) / dt[0] ** 2
    assert np.max(np.abs(fd_jerk)) <= config.max_jerk * (1 + LIMIT_TOL)
    if traj.qdd is not None:
        assert np.max(np.abs(traj.qdd)) <= config.max_acceleration * (1 + LIMIT_TOL)


def _line_distance(points: np.ndarray, start: np.ndarray, end: np.ndarray) -> np.ndarray:
    seg = end - start
    u = np.clip((points - start) @ seg / (seg @ seg), 0.0, 1.0)
    return np.linalg.norm(points - start - u[:, None] * seg, axis=1)


# --------------------------------------------------------------------------------- robot.py
def test_urdf_and_joint_names_match_pinocchio() -> None:
    model = pin.buildModelFromUrdf(str(ur5_urdf_path()))
    assert tuple(model.names[1:]) == JOINT_NAMES
    assert model.existFrame("base") and model.existFrame("tool0")
    lower, upper = joint_position_limits()
    assert np.allclose(lower, model.lowerPositionLimit) and np.allclose(upper, model.upperPositionLimit)
    assert lower[2] == pytest.approx(-math.pi) and upper[2] == pytest.approx(math.pi)
    assert MAX_JOINT_VELOCITY == pytest.approx(math.pi) and DEFAULT_MAX_ACCELERATION == 5.0


def test_package_dir_resolves_every_mesh_uri() -> None:
    root = ET.parse(ur5_urdf_path()).getroot()
    uris = [m.get("filename") for m in root.iter("mesh")]
    assert uris and all(u.startswith("package://") for u in uris)
    for uri in uris:
        assert (ur5_package_dir() / uri[len("package://"):]).is_file(), uri


def test_fk_uses_ur_base_frame() -> None:
    # At q = 0 the UR-5 stretches along -x of the controller's base frame (DH: -(a2 + a3)).
    kin = Ur5Kinematics()
    pose = kin.fk(np.zeros(6))
    assert np.allclose(pose[:3, 3], [-0.81725, -0.19145, -0.005491], atol=1e-5)


def test_batched_fk_matches_pinocchio_per_sample() -> None:
    """``tip_poses`` (the planner's check of every sample) is the same FK as ``tip_pose``."""
    kin = Ur5Kinematics()
    rng = np.random.default_rng(3)
    for n in (1, 2, 349):
        qs = rng.uniform(kin.lower, kin.upper, (n, 6))
        tips, axes = kin.tip_poses(qs)
        assert tips.shape == axes.shape == (n, 3)
        for q, tip, axis in zip(qs, tips, axes):
            ref_tip, ref_axis = kin.tip_pose(q)
            np.testing.assert_allclose(tip, ref_tip, atol=1e-12)
            np.testing.assert_allclose(axis, ref_axis, atol=1e-12)
    np.testing.assert_allclose(kin.tip_positions(np.asarray(HOME_Q)), [kin.tip_position(np.asarray(HOME_Q))],
                               atol=1e-12)


def test_home_q_is_tool_down_elbow_up_over_workspace_center() -> None:
    kin = Ur5Kinematics(MotionConfig().pusher_length)
    q = np.array(HOME_Q)
    tip = kin.tip_position(q)
    expected = [*WORKSPACE_CENTER, MotionConfig().table_z + MotionConfig().approach_height]
    assert np.allclose(tip, expected, atol=1e-4)
    assert _tilt(kin, q) < 1e-4
    heights = kin.joint_heights(q)
    assert heights[0] > heights[1]  # elbow above the wrists
    assert abs(q[5]) < 1e-6


# ------------------------------------------------------------------------------------ ik.py
def test_ik_round_trip_under_1mm() -> None:
    rng = np.random.default_rng(7)
    kin = Ur5Kinematics()
    cx, cy = WORKSPACE_CENTER
    for _ in range(60):
        target = np.array([cx + rng.uniform(-0.3, 0.3), cy + rng.uniform(-0.2, 0.4),
                           rng.uniform(0.0, 0.25)])
        q = kin.ik(target, np.array(HOME_Q))
        assert np.linalg.norm(kin.tip_position(q) - target) < 1e-3
        assert _tilt(kin, q) < 1e-3
        assert np.all(q >= kin.lower) and np.all(q <= kin.upper)
        # FK -> IK from a perturbed start -> FK again lands on the same tip.
        q2 = kin.ik(kin.tip_position(q), q + rng.normal(0.0, 0.05, 6))
        assert np.linalg.norm(kin.tip_position(q2) - target) < 1e-3


def test_ik_keeps_wrist3_and_unreachable_target_raises() -> None:
    kin = Ur5Kinematics()
    q = kin.ik(np.array([-0.5, 0.1, 0.05]), np.array(HOME_Q))
    assert q[5] == pytest.approx(HOME_Q[5], abs=1e-9)  # yaw about the round rod left free
    with pytest.raises(IkUnreachableError, match="reaches at most"):
        kin.ik(np.array([2.0, 0.0, 0.05]), np.array(HOME_Q))


# -------------------------------------------------------------------------------- motion.py
@pytest.mark.parametrize("heading_bin", range(8))
def test_every_heading_plans_over_the_spawn_grid(planner: PushPlanner, heading_bin: int) -> None:
    q0 = np.array(HOME_Q)
    for block in _spawn_grid(5):
        traj = planner.plan_push(q0, block, heading_bin, 0.05)
        assert [name for name, _ in traj.phases] == ["approach", "descend", "push", "retreat"]
        assert np.array_equal(traj.q[0], q0)
        assert np.allclose(traj.qd[[0, -1]], 0.0, atol=1e-9)
        end = planner.push_points(block, heading_bin, 0.05)["retreat"]
        assert np.linalg.norm(planner.tip_position(traj.q[-1]) - end) < 1e-3


def test_sampled_trajectories_respect_limits(planner: PushPlanner) -> None:
    rng = np.random.default_rng(3)
    q = np.array(HOME_Q)
    cx, cy = WORKSPACE_CENTER
    for _ in range(12):  # chained, like an episode
        block = np.array([cx + rng.uniform(*SPAWN_X), cy + rng.uniform(*SPAWN_Y)])
        traj = planner.plan_push(q, block, int(rng.integers(8)), 0.05)
        _assert_within_limits(traj, planner.config)
        q = traj.q[-1]


def test_tight_limits_are_respected_and_used() -> None:
    # Speed caps lifted so that the joint limits, not the tip speed, shape the timing.
    velocity_bound = MotionConfig(max_velocity=0.3, max_tip_speed=2.0, push_speed=2.0)
    accel_bound = MotionConfig(max_velocity=0.6, max_acceleration=1.5, max_jerk=8.0,
                               max_tip_speed=2.0, push_speed=2.0)
    for config in (velocity_bound, accel_bound):
        traj = PushPlanner(config).plan_push(np.array(HOME_Q), np.array([-0.6, 0.15]), 6, 0.1)
        _assert_within_limits(traj, config)
        # The limits bind (a bound never approached would let a broken check pass).
        if config is velocity_bound:
            assert np.max(np.abs(traj.qd)) > 0.9 * config.max_velocity
        else:
            assert np.max(np.abs(traj.qdd)) > 0.8 * config.max_acceleration


def test_push_tip_stays_on_the_line_at_push_height(planner: PushPlanner) -> None:
    cfg = planner.config
    for block, heading in [(np.array(WORKSPACE_CENTER), 0), (np.array([-0.6, 0.15]), 3),
                           (np.array([-0.3, -0.18]), 6)]:
        traj = planner.plan_push(np.array(HOME_Q), block, heading, 0.05)
        pts = planner.push_points(block, heading, 0.05)
        tips = np.array([planner.tip_position(q) for q in traj.q[traj.phase_mask("push")]])
        assert np.max(_line_distance(tips, pts["prepush"], pts["push_end"])) <= cfg.max_path_deviation
        assert np.allclose(tips[:, 2], cfg.table_z + cfg.push_height, atol=1e-3)
        assert np.linalg.norm(tips[-1] - pts["push_end"]) < 1e-3
        # The planner adds its pre-push margin: the tip ends 5 cm past the block face.
        assert np.linalg.norm(pts["push_end"] - pts["prepush"]) == pytest.approx(0.05 + cfg.prepush_margin)
        # Every Cartesian phase follows its straight line.
        legs = {"approach": (planner.tip_position(traj.q[0]), pts["prepush_above"]),
                "descend": (pts["prepush_above"], pts["prepush"]),
                "retreat": (pts["push_end"], pts["retreat"])}
        for name, (a, b) in legs.items():
            tips = np.array([planner.tip_position(q) for q in traj.q[traj.phase_mask(name)]])
            assert np.max(_line_distance(tips, a, b)) <= cfg.max_path_deviation, name


def test_prepush_point_is_behind_the_block() -> None:
    cfg = MotionConfig()
    planner = PushPlanner(cfg)
    block = np.array([-0.5, 0.0])
    for k in range(8):
        pts = planner.push_points(block, k, 0.05)
        offset = block - pts["prepush"][:2]
        gap = cfg.block_half_size + cfg.pusher_radius + cfg.prepush_margin
        assert np.allclose(offset, gap * heading_unit(k))
    assert np.allclose(heading_unit(2), [0.0, 1.0], atol=1e-12)  # counter-clockwise from +x


def test_unreachable_push_raises_clear_error(planner: PushPlanner) -> None:
    with pytest.raises(UnreachableError, match="reaches at most"):
        planner.plan_push(np.array(HOME_Q), np.array([2.0, 0.0]), 0, 0.05)
    with pytest.raises(UnreachableError, match="phase"):  # on the base axis
        planner.plan_push(np.array(HOME_Q), np.array([0.0, 0.0]), 0, 0.05)
    assert issubclass(UnreachableError, ValueError)


def test_bad_inputs_raise_value_error(planner: PushPlanner) -> None:
    q0, block = np.array(HOME_Q), np.array(WORKSPACE_CENTER)
    for kwargs in [dict(heading_bin=8), dict(heading_bin=1.5), dict(distance=-0.1),
                   dict(distance=math.nan), dict(block_xy=np.array([0.1, 0.2, 0.3])),
                   dict(q0=np.zeros(5)), dict(q0=np.full(6, 7.0))]:
        args = dict(q0=q0, block_xy=block, heading_bin=0, distance=0.05) | kwargs
        with pytest.raises(ValueError) as info:
            planner.plan_push(**args)
        assert not isinstance(info.value, UnreachableError), kwargs


def test_output_is_deterministic(planner: PushPlanner) -> None:
    args = (np.array(HOME_Q), np.array([-0.55, 0.1]), 5, 0.05)
    a, b = planner.plan_push(*args), PushPlanner(MotionConfig()).plan_push(*args)
    assert np.array_equal(a.t, b.t) and np.array_equal(a.q, b.q) and np.array_equal(a.qd, b.qd)
    assert a.phases == b.phases


def test_sampling_period_and_exact_final_point(planner: PushPlanner) -> None:
    traj = planner.plan_push(np.array(HOME_Q), np.array(WORKSPACE_CENTER), 1, 0.05)
    dt = np.diff(traj.t)
    assert np.allclose(dt[:-1], planner.config.sample_dt)
    assert 0.0 < dt[-1] <= planner.config.sample_dt + 1e-12
    assert traj.t[-1] == traj.duration == traj.phase_interval("retreat")[1]
    starts = [t for _, t in traj.phases]
    assert starts == sorted(starts) and starts[0] == 0.0


def test_tilted_or_low_start_gets_align_and_lift(planner: PushPlanner) -> None:
    q_tilted = np.array(HOME_Q) + np.array([0.0, 0.0, 0.0, 0.0, 0.2, 0.0])
    traj = planner.plan_push(q_tilted, np.array(WORKSPACE_CENTER), 2, 0.05)
    assert traj.phases[0][0] == "align"
    t_align_end = traj.phase_interval("align")[1]
    q_after = traj.q[np.searchsorted(traj.t, t_align_end)]
    assert _tilt(planner.kinematics, q_after) < 0.01
    low = planner.ik(np.array([-0.4, -0.1, 0.03]), np.array(HOME_Q))
    traj = planner.plan_push(low, np.array(WORKSPACE_CENTER), 2, 0.05)
    assert [n for n, _ in traj.phases][:2] == ["lift", "approach"]
    _assert_within_limits(traj, planner.config)


def test_vectorised_profile_sampling_matches_ruckig() -> None:
    for length, v, a, j in [(0.1, 0.5, 2.0, 20.0), (0.3, 0.2, 5.0, 50.0), (0.01, 1.0, 1.0, 1.0),
                            (0.06, 0.1, 3.0, 40.0)]:
        profile = _time_profile(length, v, a, j)
        times = np.linspace(-0.1, profile.duration + 0.1, 301)
        expected = np.array([[x[0] for x in profile.at_time(float(min(max(t, 0.0), profile.duration)))]
                             for t in times])
        got = np.stack(_profile_at(profile, times), axis=1)
        np.testing.assert_allclose(got, expected, atol=1e-12)


@pytest.mark.parametrize("n_knots", [2, 3, 5])
def test_clamped_spline_interpolates_and_meets_its_end_slopes(n_knots: int) -> None:
    rng = np.random.default_rng(n_knots)
    s = np.cumsum(np.r_[0.0, rng.uniform(0.01, 0.05, n_knots - 1)])
    q = rng.normal(size=(n_knots, 6))
    d0, d1 = rng.normal(size=6), rng.normal(size=6)
    spline = _JointSpline(s, q, (d0, d1))
    q_at, dq_at, _ = spline.evaluate(s)
    np.testing.assert_allclose(q_at, q, atol=1e-12)
    np.testing.assert_allclose(dq_at[[0, -1]], [d0, d1], atol=1e-9)
    np.testing.assert_allclose(spline.midpoints(), spline.evaluate(0.5 * (s[:-1] + s[1:]))[0], atol=1e-12)
    # Bounds hold on a dense grid (and are attained up to the grid spacing).
    g1, g2, _ = spline.derivative_bounds()
    _, dq, ddq = spline.evaluate(np.linspace(s[0], s[-1], 2001))
    assert np.all(np.max(np.abs(dq), axis=0) <= g1 + 1e-9)
    assert np.all(np.max(np.abs(ddq), axis=0) <= g2 + 1e-9)
    assert np.allclose(np.max(np.abs(dq), axis=0), g1, rtol=1e-3, atol=1e-6)


def test_ik_line_knots_reach_their_points_and_tangents_match(planner: PushPlanner) -> None:
    kin = planner.kinematics
    q0 = np.array(HOME_Q)
    start = kin.tip_position(q0)
    end = start + np.array([0.12, -0.08, -0.05])
    s, knots, tangents = kin.ik_line(start, end, q0, 3)
    direction = (end - start) / np.linalg.norm(end - start)
    np.testing.assert_allclose(s, np.linspace(0.0, np.linalg.norm(end - start), 4))
    for k, q in enumerate(knots):
        tip, axis = kin.tip_pose(q)
        # Knots are solved to 0.1 mm and 1e-4 rad (ik._KNOT_TOLERANCE), not to ik()'s 1e-6.
        assert np.linalg.norm(tip - (start + s[k] * direction)) < 1e-4
        assert axis[2] < -math.cos(1e-4)
        np.testing.assert_allclose(tangents[k], kin.line_tangent(q, direction), atol=1e-9)
    s2, knots2 = kin.ik_line_knots(start, end, q0, 3)
    assert np.array_equal(s2, s) and np.array_equal(knots2, knots)


def test_plan_push_adds_the_prepush_margin_itself(planner: PushPlanner) -> None:
    cfg = planner.config
    block = np.array(WORKSPACE_CENTER)
    traj = planner.plan_push(np.array(HOME_Q), block, 0, 0.05)
    start, end = traj.phase_interval("push")
    tip_start = planner.tip_position(traj.q[np.searchsorted(traj.t, start)])
    tip_end = planner.tip_position(traj.q[np.searchsorted(traj.t, end)])
    face = block[0] - cfg.block_half_size
    # The rod's surface starts prepush_margin short of the face and ends 5 cm past it.
    assert tip_start[0] + cfg.pusher_radius == pytest.approx(face - cfg.prepush_margin, abs=1e-3)
    assert tip_end[0] + cfg.pusher_radius == pytest.approx(face + 0.05, abs=1e-3)


def test_plan_joint_path_stops_at_waypoints_within_limits() -> None:
    wps = np.array([HOME_Q, CLASSIC_HOME, np.array(HOME_Q) + 0.3])
    traj = plan_joint_path(wps)
    assert [n for n, _ in traj.phases] == ["segment_0", "segment_1"]
    _assert_within_limits(traj, MotionConfig())
    i = np.argmin(np.abs(traj.t - traj.phases[1][1]))
    assert np.allclose(traj.q[[0, -1]], wps[[0, -1]]) and np.allclose(traj.qd[-1], 0.0)
    assert np.allclose(traj.q[i], wps[1], atol=1e-3)
    smooth = plan_joint_path(wps, stop_at_waypoints=False, max_velocity=1.0)
    assert [n for n, _ in smooth.phases] == ["path"] and smooth.duration < traj.duration * 1.5
    _assert_within_limits(smooth, MotionConfig(max_velocity=1.0))
    assert np.allclose(smooth.q[-1], wps[-1])
    with pytest.raises(ValueError):
        plan_joint_path(wps[:1])


# ------------------------------------------------------------------------- the workspace box
def _tips(planner: PushPlanner, traj: JointTrajectory) -> np.ndarray:
    return np.array([planner.tip_position(q) for q in traj.q])


@pytest.mark.parametrize("push, half, offset", [(0.05, 0.025, 0.0), (0.07, 0.03, 0.02)])
def test_default_box_holds_every_push_the_task_asks_for(push: float, half: float, offset: float) -> None:
    """Blocks over the whole task workspace (its edges included), seen up to ``offset`` off in x
    and y (the real profile's calibration error is 1.8 cm), every heading, 5 cm (sim) and 7 cm
    (real profile) pushes: none is refused by the default box. Checked more finely by hand (9x9
    grid, +-3 sigma noise, 60 random-walk episodes per profile: 0 of 14,000 pushes refused)."""
    planner = PushPlanner(MotionConfig(block_half_size=half))
    task, (cx, cy) = TaskConfig(), WORKSPACE_CENTER
    planned = 0
    for x in np.linspace(*task.workspace_x, 4):
        for y in np.linspace(*task.workspace_y, 4):
            for k in range(8):
                block = np.array([cx + x, cy + y]) + offset * np.sign([x or 1.0, y or 1.0])
                try:
                    planner.plan_push(np.array(HOME_Q), block, k, push)
                except OutsideWorkspaceError as err:
                    pytest.fail(f"a task push was refused by the default box: {err}")
                except UnreachableError:
                    continue  # out of the arm's reach near the corners: not the box's doing
                planned += 1
    assert planned >= 0.75 * 4 * 4 * 8, planned  # most of them plan: the check saw real paths


def test_a_push_leaving_the_box_is_refused_with_the_phase_and_point() -> None:
    planner = PushPlanner(MotionConfig(tool_box_y=(-0.4, 0.0)))
    block = np.array([WORKSPACE_CENTER[0], -0.01])
    accepted = planner.plan_push(np.array(HOME_Q), block, 0, 0.05)  # along +x: y stays at -0.01
    assert np.all(_tips(planner, accepted)[:, 1] <= 0.0)
    with pytest.raises(OutsideWorkspaceError, match=r"the push phase would take the pusher tip to "
                                                    r"\[-0.475, 0.005, 0.015\], outside the workspace box "
                                                    r"\(x \[-0.9, -0.1\] y \[-0.4, 0\] z \[0.005, 0.3\] m in base\)"):
        planner.plan_push(np.array(HOME_Q), block, 2, 0.05)  # along +y: ends at y = +0.005
    assert issubclass(OutsideWorkspaceError, UnreachableError)  # the env and bench: nothing moved


def test_every_sample_is_checked_not_only_the_phase_targets(planner: PushPlanner) -> None:
    """A joint move whose targets lie in the box but whose tip rises out of it on the way."""
    raised = np.array(HOME_Q) + np.array([0.0, -0.6, 0.0, 0.0, 0.0, 0.0])  # shoulder up: tip high
    assert planner.tip_position(raised)[2] > 0.3
    over = plan_joint_path([HOME_Q, raised, HOME_Q], phase_names=["up", "down"])
    assert _first_tip_outside(planner, over) not in (0, len(over.t) - 1)
    with pytest.raises(OutsideWorkspaceError, match=r"the up phase would take the pusher tip to .* at t = "):
        planner.check_tool_path(over)


def _first_tip_outside(planner: PushPlanner, traj: JointTrajectory) -> int:
    low, high = planner.config.tool_box
    tips = _tips(planner, traj)
    return int(np.argmax(np.any((tips < low) | (tips > high), axis=1)))


def test_a_start_outside_the_box_is_refused(planner: PushPlanner) -> None:
    high = planner.ik(np.array([WORKSPACE_CENTER[0], WORKSPACE_CENTER[1], 0.35]), np.array(HOME_Q))
    with pytest.raises(OutsideWorkspaceError, match=r"starts at \[-0.475, -0.1, 0.35\], outside the "
                                                    r"workspace box .*move the arm into the box first"):
        planner.plan_push(high, np.array(WORKSPACE_CENTER), 0, 0.05)


def test_box_validation() -> None:
    for bad in [dict(tool_box_x=(-0.1, -0.9)), dict(tool_box_y=(0.0, math.nan)), dict(tool_box_z=(0.0,)),
                dict(tool_box_x="wide")]:
        with pytest.raises(ValueError, match="tool_box_"):
            MotionConfig(**bad)
    with pytest.raises(ValueError, match=r"table_z \+ push_height = 0.0150 m is outside tool_box_z"):
        MotionConfig(tool_box_z=(0.02, 0.3))
    with pytest.raises(ValueError, match="approach_height"):
        MotionConfig(table_z=0.25)  # the table moved, the box did not
    config = MotionConfig(tool_box_x=[-1, 0])  # a YAML list of ints
    assert config.tool_box_x == (-1.0, 0.0) and config.tool_box[0].tolist() == [-1.0, -0.4, 0.005]


def test_motion_config_validation_and_docs() -> None:
    with pytest.raises(ValueError, match="max_jerk"):
        MotionConfig(max_jerk=0.0)
    with pytest.raises(ValueError, match="approach_height"):
        MotionConfig(approach_height=0.01, push_height=0.015)
    with pytest.raises(ValueError, match="sample_dt"):
        MotionConfig(sample_dt=math.inf)
    with pytest.raises(dataclasses.FrozenInstanceError):
        MotionConfig().table_z = 1.0  # type: ignore[misc]
    fields = config_fields(MotionConfig)
    assert all(f.doc for f in fields), [f.name for f in fields if not f.doc]
    with pytest.raises(ValueError):
        JointTrajectory(t=np.array([0.0, 0.0]), q=np.zeros((2, 6)), qd=np.zeros((2, 6)), phases=())


def test_core_motion_does_not_import_ros() -> None:
    code = ("import sys, seqrank_core.motion, seqrank_core.robot, seqrank_core.ik; "
            "sys.exit(int(any(m.split('.')[0] in ('rclpy', 'std_msgs', 'trajectory_msgs') "
            "for m in sys.modules)))")
    assert subprocess.run([sys.executable, "-c", code], check=False).returncode == 0
