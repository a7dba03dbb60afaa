"""The MuJoCo scene, SimArm physics (real contact), profiles and off-screen rendering."""

from __future__ import annotations

import dataclasses
import glob
import math

import mujoco
import numpy as np
import pytest

from seqrank_core.motion import MotionConfig, PushPlanner
from seqrank_core.robot import HOME_Q, JOINT_NAMES, WORKSPACE_CENTER
from sim.arm import SimArm, yaw_from_quat
from sim.profiles import NOMINAL, REAL, SHIFTED, Profile, ProfileRanges, get_profile
from sim.scene import (
    BLOCK_BODY,
    PUSHER_GEOM,
    PUSHER_LENGTH,
    PUSHER_RADIUS,
    TABLE_Z,
    TARGET_BODY,
    SceneConfig,
    build_model,
)

CENTER = np.asarray(WORKSPACE_CENTER)


@pytest.fixture(scope="module")
def planner() -> PushPlanner:
    return PushPlanner(MotionConfig(table_z=TABLE_Z, pusher_length=PUSHER_LENGTH,
                                    pusher_radius=PUSHER_RADIUS))


def test_scene_has_the_six_named_joints_and_actuators() -> None:
    model = build_model()
    for name in JOINT_NAMES:
        joint = model.joint(name)
        assert joint.type[0] == mujoco.mjtJoint.mjJNT_HINGE
        actuator = model.actuator(name)
        assert model.actuator_trnid[actuator.id, 0] == joint.id
        assert model.actuator_gainprm[actuator.id, 0] > 0
    assert model.nu == 6
    assert model.joint(BLOCK_BODY).type[0] == mujoco.mjtJoint.mjJNT_FREE
    target_geom = model.geom(TARGET_BODY)
    assert target_geom.contype[0] == 0 and target_geom.conaffinity[0] == 0
    assert model.body(BLOCK_BODY).mass[0] == pytest.approx(NOMINAL.block_mass)


def test_world_frame_is_the_ur_base_frame_and_home_is_over_the_workspace() -> None:
    arm = SimArm(seed=0)
    pos, quat = arm.tcp_pose
    rot = np.zeros(9)
    mujoco.mju_quat2Mat(rot, quat)
    tool_z = rot.reshape(3, 3)[:, 2]
    np.testing.assert_allclose(tool_z, [0.0, 0.0, -1.0], atol=1e-6)  # tool pointing down
    np.testing.assert_allclose(pos[:2], CENTER, atol=1e-3)
    pusher_tip = arm.data.geom(PUSHER_GEOM).xpos + tool_z * PUSHER_LENGTH / 2
    planner_tip = PushPlanner().tip_position(np.asarray(HOME_Q))
    np.testing.assert_allclose(pusher_tip, planner_tip, atol=1e-6)  # same kinematics, same frame


def test_block_stays_still_without_a_push() -> None:
    arm = SimArm(seed=1)
    arm.reset(1, block_xy=CENTER + [0.1, 0.15], block_yaw=0.3)
    start_xy, start_yaw = arm.block_xy, arm.block_yaw
    arm.step(int(2.0 / arm.timestep))
    assert np.linalg.norm(arm.block_xy - start_xy) < 1e-4
    assert abs(arm.block_yaw - start_yaw) < 1e-3
    np.testing.assert_allclose(arm.joint_positions, HOME_Q, atol=1e-3)


def test_resting_block_sleeps_and_a_push_wakes_it(planner) -> None:
    arm = SimArm(seed=4)
    assert arm.model.opt.enableflags & mujoco.mjtEnableBit.mjENBL_SLEEP
    block_tree = int(arm.model.body_treeid[arm.model.body(BLOCK_BODY).id])
    arm_tree = int(arm.model.body_treeid[arm.model.body("tool0").id])
    arm.reset(4, block_xy=CENTER + [0.0, 0.05], block_yaw=0.0)
    arm.step(int(0.5 / arm.timestep))
    assert arm.data.tree_awake[block_tree] == 0 and arm.data.tree_awake[arm_tree] == 1
    trajectory = planner.plan_push(arm.joint_positions, arm.block_xy, 0, 0.05)
    steps = arm.execute(trajectory)
    assert arm.block_xy[0] - (CENTER[0]) == pytest.approx(0.05, abs=0.008)
    assert steps > 0 and arm.block_speed() < 0.002
    # Awake from the reset on, it behaves the same: the sleeping scene moves it the same way.
    awake = SimArm(seed=4, scene=SceneConfig(block_sleep=False))
    awake.reset(4, block_xy=CENTER + [0.0, 0.05], block_yaw=0.0)
    awake.step(int(0.5 / awake.timestep))
    awake.execute(planner.plan_push(awake.joint_positions, awake.block_xy, 0, 0.05))
    np.testing.assert_allclose(awake.block_xy, arm.block_xy, atol=1e-3)


def test_execute_settles_until_at_rest_and_counts_physics_steps(planner) -> None:
    runs = {}
    for early in (True, False):
        arm = SimArm(seed=5, scene=SceneConfig(early_settle=early))
        arm.reset(5, block_xy=CENTER + [0.05, 0.1], block_yaw=0.0)
        trajectory = planner.plan_push(arm.joint_positions, arm.block_xy, 2, 0.05)
        before = arm.physics_steps
        steps = arm.execute(trajectory, settle_time=0.2)
        assert steps == arm.physics_steps - before
        end = trajectory.duration + 0.2
        if early:
            # Stops before the full settle, with block and arm at rest.
            assert trajectory.duration <= arm.time < end - 1e-9
            assert arm.block_speed() < 0.002
            assert np.max(np.abs(arm.joint_velocities)) < arm.scene.arm_rest_speed
        else:
            assert arm.time == pytest.approx(end, abs=arm.timestep)
        runs[early] = arm.block_xy
    np.testing.assert_allclose(runs[True], runs[False], atol=1e-4)


@pytest.mark.parametrize("profile", ["nominal", "shifted", "real"])
def test_push_along_plus_x_moves_the_block_about_5_cm_only_during_contact(profile, planner) -> None:
    arm = SimArm(profile, seed=2)
    cfg = dataclasses.replace(planner.config, block_half_size=arm.profile.block_size / 2)
    planner = PushPlanner(cfg, planner.kinematics)
    block0 = CENTER + [0.0, 0.05]
    arm.reset(2, block_xy=block0, block_yaw=0.0)
    trajectory = planner.plan_push(arm.joint_positions, block0, 0, 0.05)  # block travel: the planner adds its margin
    arm.set_trajectory(trajectory.t, trajectory.q, trajectory.qd)
    push_start, _ = trajectory.phase_interval("push")
    arm.step(int(push_start / arm.timestep) - 2)
    # Approach and descent go around the block without touching it.
    assert np.linalg.norm(arm.block_xy - block0) < 1e-4
    remaining = arm.follower.end_time - arm.time
    arm.step(int(math.ceil(remaining / arm.timestep)) + int(0.3 / arm.timestep))
    moved = arm.block_xy - block0
    assert moved[0] == pytest.approx(0.05, abs=0.008)
    assert abs(moved[1]) < 0.01
    assert arm.block_speed() < 0.01
    assert arm.block_pose[0][2] == pytest.approx(TABLE_Z + arm.profile.block_size / 2, abs=1e-3)


def test_joint_tracking_follows_the_trajectory(planner) -> None:
    arm = SimArm(seed=3)
    trajectory = planner.plan_push(arm.joint_positions, arm.block_xy, 2, 0.05)
    arm.set_trajectory(trajectory.t, trajectory.q, trajectory.qd)
    errors = []
    for _ in range(int(trajectory.duration / arm.timestep)):
        arm.step(1)
        errors.append(np.abs(arm.joint_positions - arm.follower.command(arm.time)[0]).max())
    assert max(errors) < 0.02  # rad, nominal servo at 8 Hz


def test_actuation_latency_delays_the_arm() -> None:
    moved = {}
    for profile in (NOMINAL, REAL):
        arm = SimArm(profile, seed=4)
        q1 = np.asarray(HOME_Q) + np.array([0.3, 0, 0, 0, 0, 0])
        arm.set_trajectory([0.0, 1.0], np.stack([arm.follower.command(0.0)[0], q1]), None)
        arm.step(int(0.03 / arm.timestep))  # 30 ms: inside the real profile's 40 ms latency
        moved[profile.name] = abs(arm.joint_positions[0] - HOME_Q[0])
    assert moved["nominal"] > 1e-3
    assert moved["real"] < 1e-5


def test_observation_noise_only_on_the_observed_pose() -> None:
    nominal, real = SimArm(NOMINAL, seed=5), SimArm(REAL, seed=5)
    xy, yaw = nominal.observed_block_pose()
    np.testing.assert_array_equal(xy, nominal.block_xy)
    assert yaw == nominal.block_yaw
    samples = np.array([real.observed_block_pose()[0] - real.block_xy for _ in range(400)])
    assert np.std(samples, axis=0) == pytest.approx([REAL.obs_noise_xy] * 2, rel=0.2)
    # The calibration offset is systematic: the mean error is the offset, not zero.
    np.testing.assert_allclose(samples.mean(axis=0), REAL.obs_offset_xy, atol=0.001)
    true_before = real.block_xy
    real.step(10)
    np.testing.assert_allclose(real.block_xy, true_before, atol=1e-6)


def test_reset_spawns_within_ranges_and_is_seeded() -> None:
    arm = SimArm(seed=6)
    spawns = []
    for seed in range(30):
        arm.reset(seed)
        offset = arm.block_xy - CENTER
        assert -0.2 <= offset[0] <= 0.2 and -0.1 <= offset[1] <= 0.3
        assert np.linalg.norm(arm.block_xy - arm.target_xy) >= 0.10
        spawns.append((arm.block_xy, arm.target_xy))
    arm.reset(7)
    np.testing.assert_array_equal(arm.block_xy, spawns[7][0])
    np.testing.assert_array_equal(arm.target_xy, spawns[7][1])
    assert yaw_from_quat(arm.block_pose[1]) == pytest.approx(arm.block_yaw)


def test_profiles_differ_as_documented() -> None:
    assert get_profile("nominal") is NOMINAL and get_profile("real") is REAL and get_profile("shifted") is SHIFTED
    assert SHIFTED.table_friction == pytest.approx(0.7 * NOMINAL.table_friction)
    assert SHIFTED.pusher_friction == pytest.approx(0.7 * NOMINAL.pusher_friction)
    assert SHIFTED.block_mass == pytest.approx(1.5 * NOMINAL.block_mass)
    assert (NOMINAL.block_size, SHIFTED.block_size, REAL.block_size) == (0.05, 0.055, 0.055)
    for p in (SHIFTED, REAL):
        assert p.obs_noise_xy == 0.003 and p.obs_noise_yaw == pytest.approx(math.radians(2))
        assert p.actuation_latency == 0.04 and p.servo_frequency < NOMINAL.servo_frequency
    assert NOMINAL.actuation_latency == 0.0
    assert SHIFTED.push_distance == NOMINAL.push_distance == 0.05
    # The authors' real arm on top of the shift: 7 cm pushes, a 1.8 cm calibration offset, a
    # heavier and grippier block.
    assert REAL.push_distance == 0.07
    assert math.hypot(*REAL.obs_offset_xy) == pytest.approx(0.018, abs=0.001)
    assert REAL.block_mass > SHIFTED.block_mass and REAL.table_friction > NOMINAL.table_friction
    assert NOMINAL.obs_offset_xy == SHIFTED.obs_offset_xy == (0.0, 0.0)
    with pytest.raises(ValueError, match="obs_offset_xy"):
        Profile(obs_offset_xy=(0.5, 0.0))
    real_model, nominal_model = build_model(SHIFTED), build_model(NOMINAL)
    assert real_model.geom("block").size[0] == pytest.approx(0.0275)
    assert real_model.geom("table").friction[0] == pytest.approx(0.35)
    assert real_model.actuator_gainprm[0, 0] < nominal_model.actuator_gainprm[0, 0]
    with pytest.raises(ValueError, match="unknown profile"):
        get_profile("sim2real")


def test_profile_validation_and_sampling() -> None:
    with pytest.raises(ValueError, match="block_mass"):
        Profile(block_mass=-1.0)
    with pytest.raises(ValueError, match="obs_noise_xy"):
        Profile(obs_noise_xy=float("nan"))
    with pytest.raises(ValueError, match="table_friction"):
        ProfileRanges(table_friction=(0.6, 0.3))
    ranges = ProfileRanges()
    rng = np.random.default_rng(0)
    for _ in range(20):
        p = ranges.sample(rng)
        for f in dataclasses.fields(ranges):
            low, high = getattr(ranges, f.name)
            assert low <= getattr(p, f.name) <= high
    assert ranges.sample(np.random.default_rng(1)) == ranges.sample(np.random.default_rng(1))


_HAS_OSMESA = bool(glob.glob("/usr/lib/x86_64-linux-gnu/libOSMesa*"))


@pytest.mark.skipif(not _HAS_OSMESA, reason="libosmesa6 missing: off-screen rendering needs it")
def test_segment_renderer_draws_the_block_where_it_is() -> None:
    from sim.env import observation_from_state
    from sim.render import SegmentRenderer, render_rollout

    def red_centroid(frame: np.ndarray) -> np.ndarray:
        r, g, b = (frame[..., i].astype(int) for i in range(3))
        ys, xs = np.nonzero((r - g > 80) & (r - b > 80))
        assert xs.size > 20, "block not visible"
        return np.array([xs.mean(), ys.mean()])

    target = CENTER + [0.15, 0.25]
    with SegmentRenderer(320, 240) as renderer:
        left = renderer.render_state(HOME_Q, CENTER + [-0.15, 0.25], 0.0, target)
        right = renderer.render_state(HOME_Q, CENTER + [0.0, 0.25], 0.0, target)
        assert left.shape == (240, 320, 3) and left.dtype == np.uint8
        shift = red_centroid(right) - red_centroid(left)
        assert shift[0] > 20 and abs(shift[1]) < 5  # +x of base is image right
        obs = observation_from_state(CENTER + [-0.15, 0.25], 0.0, target, CENTER)
        frames = renderer.render_observations(np.stack([obs, obs]))
        assert frames.shape == (2, 240, 320, 3)
        np.testing.assert_allclose(red_centroid(frames[0]), red_centroid(left), atol=2.0)
    rollout = render_rollout([(HOME_Q, CENTER + [-0.15, 0.25], 0.0, target)], 160, 120)
    assert rollout.shape == (1, 120, 160, 3)


def test_rollout_stepping_is_bit_identical_to_the_python_loop(planner, monkeypatch) -> None:
    import sim.arm as arm_module

    states = []
    for threshold in (arm_module._ROLLOUT_MIN_STEPS, 10**9):  # rollout, then the plain loop
        monkeypatch.setattr(arm_module, "_ROLLOUT_MIN_STEPS", threshold)
        arm = SimArm("real", seed=6)  # the delay line too
        arm.reset(6, block_xy=CENTER + [0.0, 0.1], block_yaw=0.4)
        steps = arm.execute(planner.plan_push(arm.joint_positions, arm.block_xy, 1, 0.05))
        states.append((steps, arm.time, arm.data.qpos.copy(), arm.data.qvel.copy(),
                       arm.data.xpos.copy(), arm.target_xy))
    (s0, t0, *a), (s1, t1, *b) = states
    assert s0 == s1 and t0 == t1
    for x, y in zip(a, b):
        assert np.array_equal(x, y)
