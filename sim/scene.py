"""The MuJoCo push scene, built at run time from example-robot-data's UR-5 URDF.

:func:`build_model` loads ``ur5_robot.urdf`` through :class:`mujoco.MjSpec` (after making its
``package://`` mesh paths absolute and swapping the ``.dae`` visuals for the STL collision
meshes, which MuJoCo cannot read otherwise) and adds:

- the arm standing on a table whose surface is the plane ``z = TABLE_Z`` of ``base``;
- a pusher rod on ``tool0``: a capsule along tool0 +z whose rounded tip is ``PUSHER_LENGTH``
  from the flange, radius ``PUSHER_RADIUS``;
- a cube block on a free joint, with the profile's mass, size and friction;
- a visual-only target marker (a mocap body, no contact) showing the success disc;
- one position (PD) actuator per joint, named like the joint, with UR-5 effort limits and
  gravity compensation routed through the actuators, gains from the profile;
- a top-down camera ``top_down`` over the workspace and lights for off-screen rendering.

Frames: the URDF's ``base_link`` is turned by pi about z in the world, so the MuJoCo world frame
*is* the UR ``base`` frame: every world position read from ``MjData`` is already in ``base``.

Contacts (cheap but honest): the block touches the table and every arm link (the pusher
included); arm links touch neither the table nor each other, which the planner keeps clear
anyway. The block can only move through contact forces: nothing in this package writes its
pose except at reset.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from functools import lru_cache

import mujoco
import numpy as np

from seqrank_core.robot import (
    HOME_Q,
    JOINT_NAMES,
    WORKSPACE_CENTER,
    joint_position_limits,
    ur5_package_dir,
    ur5_urdf_path,
)
from sim.profiles import Profile, get_profile

__all__ = [
    "TABLE_Z",
    "PUSHER_LENGTH",
    "PUSHER_RADIUS",
    "BLOCK_BODY",
    "BLOCK_GEOM",
    "TARGET_BODY",
    "PUSHER_GEOM",
    "TOOL_BODY",
    "CAMERA",
    "ARM_EFFORT_LIMITS",
    "ARM_MATERIALS",
    "SceneConfig",
    "build_spec",
    "build_model",
]

#: Height of the table surface in ``base`` (the arm stands on the table).
TABLE_Z: float = 0.0
#: Distance from tool0 to the pusher's tip along tool0 +z (m).
PUSHER_LENGTH: float = 0.10
#: Radius of the pusher rod (m).
PUSHER_RADIUS: float = 0.01

BLOCK_BODY = "block"
BLOCK_GEOM = "block"
TARGET_BODY = "target"
PUSHER_GEOM = "pusher"
TABLE_GEOM = "table"
TOOL_BODY = "tool0"
CAMERA = "top_down"

#: Joint torque limits (N m) from the UR-5 URDF, in JOINT_NAMES order.
ARM_EFFORT_LIMITS: tuple[float, ...] = (150.0, 150.0, 150.0, 28.0, 28.0, 28.0)

#: Materials of the arm's links and pusher (a renderer may make them translucent).
ARM_MATERIALS: tuple[str, ...] = ("arm", "joint_cap", "pusher")

# Collision bitmasks: a contact needs (contype_a & conaffinity_b) or (contype_b & conaffinity_a).
_TABLE_BIT, _BLOCK_BIT, _ARM_BIT = 1, 2, 4
_ARM_BODIES = (
    "base_link",
    "shoulder_link",
    "upper_arm_link",
    "forearm_link",
    "wrist_1_link",
    "wrist_2_link",
    "wrist_3_link",
    "ee_link",
    "tool0",
)


@dataclass(frozen=True)
class SceneConfig:
    """Physics and rendering settings of the scene (not part of a profile)."""

    timestep: float = 0.004
    """Physics step (s). 4 ms keeps pushing contact stable with the implicit-fast integrator."""
    solver_iterations: int = 20
    """Maximum Newton solver iterations per step (it converges in a few in this scene)."""
    ls_iterations: int = 10
    """Maximum line-search iterations per solver iteration."""
    elliptic_cones: bool = False
    """Elliptic friction cones (more exact, slower) instead of pyramidal ones."""
    block_sleep: bool = True
    """Let MuJoCo put the block to sleep while it rests untouched (``mjENBL_SLEEP``): a sleeping
    block's table contacts are not solved, which makes the steps of the approach and the settle
    cheaper; any contact with the arm (an actuated tree, which never sleeps) wakes it."""
    sleep_tolerance: float = 1e-5
    """Speed below which the block may fall asleep (MuJoCo's ``sleep_tolerance``)."""
    early_settle: bool = True
    """End the settle hold of ``SimArm.execute`` once block and arm are at rest."""
    arm_rest_speed: float = 0.005
    """Largest joint speed (rad/s) at which the arm counts as at rest for ``early_settle``."""
    joint_armature: float = 0.1
    """Reflected rotor inertia added to every arm joint (kg m^2); UR joints are geared ~100:1."""
    table_half_size: float = 0.75
    """Half side of the (square, rendered) table top (m); contact uses the infinite plane."""
    target_radius: float = 0.05
    """Radius of the visual target disc (m); drawn at the success radius."""
    camera_height: float = 1.2
    """Height of the top-down camera above the table (m)."""
    camera_fovy: float = 36.0
    """Vertical field of view of the top-down camera (degrees)."""
    camera_center: tuple[float, float] = (WORKSPACE_CENTER[0], WORKSPACE_CENTER[1] + 0.1)
    """xy in ``base`` the top-down camera looks at (the middle of the spawn area)."""

    def __post_init__(self) -> None:
        if not (math.isfinite(self.timestep) and 1e-4 <= self.timestep <= 0.01):
            raise ValueError(f"SceneConfig.timestep must lie in [1e-4, 0.01] s, got {self.timestep!r}")
        for name in ("sleep_tolerance", "arm_rest_speed"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"SceneConfig.{name} must be finite and > 0, got {value!r}")
        if self.solver_iterations < 1 or self.ls_iterations < 1:
            raise ValueError(
                "SceneConfig.solver_iterations and ls_iterations must be >= 1, got "
                f"{self.solver_iterations!r}, {self.ls_iterations!r}"
            )
        for name in ("joint_armature", "table_half_size", "target_radius", "camera_height"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"SceneConfig.{name} must be finite and > 0, got {value!r}")
        if not 1.0 <= self.camera_fovy <= 150.0:
            raise ValueError(f"SceneConfig.camera_fovy must lie in [1, 150] deg, got {self.camera_fovy!r}")
        if len(self.camera_center) != 2:
            raise ValueError(f"SceneConfig.camera_center must be (x, y), got {self.camera_center!r}")


@lru_cache(maxsize=1)
def _urdf_for_mujoco() -> str:
    """The UR-5 URDF text with absolute STL mesh paths and MuJoCo compiler hints."""
    text = ur5_urdf_path().read_text()
    text = text.replace("package://", f"{ur5_package_dir()}/")
    # MuJoCo reads no COLLADA: draw the visuals from the STL collision meshes instead.
    text = re.sub(r"/visual/(\w+)\.dae", r"/collision/\1.stl", text)
    # Keep the fixed-joint frames (tool0, base) as bodies. (The duplicate visual geoms are
    # deleted in _configure_arm: discardvisual would also drop our materials and target.)
    hint = '<mujoco><compiler fusestatic="false" discardvisual="false"/></mujoco>'
    return re.sub(r"(<robot\b[^>]*>)", r"\1" + hint, text, count=1)


def _quat_z(angle: float) -> list[float]:
    return [math.cos(angle / 2), 0.0, 0.0, math.sin(angle / 2)]


def build_spec(profile: Profile | str = "nominal", config: SceneConfig | None = None) -> mujoco.MjSpec:
    """The scene as an editable :class:`mujoco.MjSpec` (compile it with :func:`build_model`)."""
    profile = get_profile(profile)
    config = config or SceneConfig()
    spec = mujoco.MjSpec.from_string(_urdf_for_mujoco())
    spec.modelname = "ur5_push"
    _set_options(spec, config)
    _add_assets(spec)
    _configure_arm(spec, config)
    _add_pusher(spec, profile)
    _add_table(spec, profile, config)
    _add_block(spec, profile)
    _add_target(spec, config)
    _add_camera_and_lights(spec, config)
    _add_actuators(spec)
    return spec


def build_model(profile: Profile | str = "nominal", config: SceneConfig | None = None) -> mujoco.MjModel:
    """Compile the scene and set the joint servo gains from ``profile`` (see :func:`tune_servos`)."""
    profile = get_profile(profile)
    model = build_spec(profile, config).compile()
    tune_servos(model, profile)
    return model


def tune_servos(model: mujoco.MjModel, profile: Profile) -> None:
    """Set each joint's PD gains for the profile's natural frequency and damping ratio.

    With the effective inertia ``I_j`` of joint j at ``HOME_Q`` (diagonal of the joint-space
    mass matrix, armature included) the loop ``I qdd = kp (q_des - q) + kv (qd_des - qd)`` has
    natural frequency ``w = 2 pi f`` when ``kp = I w^2`` and damping ratio ``zeta`` when
    ``kv = 2 zeta I w``. The velocity feed-forward ``kv qd_des`` is sent through the position
    actuator's control as ``ctrl = q_des + (kv / kp) qd_des`` (see ``SimArm``).
    """
    data = mujoco.MjData(model)
    qadr = [model.joint(name).qposadr[0] for name in JOINT_NAMES]
    dofadr = [model.joint(name).dofadr[0] for name in JOINT_NAMES]
    data.qpos[qadr] = HOME_Q
    mujoco.mj_forward(model, data)
    full = np.zeros((model.nv, model.nv))
    mujoco.mj_fullM(model, data, full)
    omega = 2.0 * math.pi * profile.servo_frequency
    for name, dof in zip(JOINT_NAMES, dofadr):
        inertia = float(full[dof, dof])
        kp = inertia * omega**2
        kv = 2.0 * profile.servo_damping_ratio * inertia * omega
        act = model.actuator(name).id
        model.actuator_gainprm[act, 0] = kp
        model.actuator_biasprm[act, :3] = (0.0, -kp, -kv)


def _set_options(spec: mujoco.MjSpec, config: SceneConfig) -> None:
    opt = spec.option
    opt.timestep = config.timestep
    opt.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    opt.cone = mujoco.mjtCone.mjCONE_ELLIPTIC if config.elliptic_cones else mujoco.mjtCone.mjCONE_PYRAMIDAL
    opt.solver = mujoco.mjtSolver.mjSOL_NEWTON
    opt.iterations = config.solver_iterations
    opt.ls_iterations = config.ls_iterations
    if config.block_sleep:
        # Only the block's tree may sleep: MuJoCo never puts an actuated tree (the arm) to sleep.
        opt.enableflags |= mujoco.mjtEnableBit.mjENBL_SLEEP
        opt.sleep_tolerance = config.sleep_tolerance
    spec.visual.global_.offwidth = 640
    spec.visual.global_.offheight = 480
    spec.visual.headlight.ambient = [0.35, 0.35, 0.35]
    spec.visual.headlight.diffuse = [0.4, 0.4, 0.4]


def _add_assets(spec: mujoco.MjSpec) -> None:
    colours = {
        "arm": [0.72, 0.75, 0.80, 1.0],
        "joint_cap": [0.20, 0.35, 0.60, 1.0],
        "pusher": [0.15, 0.15, 0.15, 1.0],
        "table": [0.62, 0.52, 0.40, 1.0],
        "block": [0.90, 0.08, 0.05, 1.0],
        "target": [0.10, 0.75, 0.25, 0.45],
    }
    for name, rgba in colours.items():
        spec.add_material(name=name, rgba=rgba)


def _configure_arm(spec: mujoco.MjSpec, config: SceneConfig) -> None:
    # Turn the robot so that the URDF's `base` frame coincides with the world frame.
    spec.body("base_link").quat = _quat_z(math.pi)
    lower, upper = joint_position_limits()
    for name, lo, hi, effort in zip(JOINT_NAMES, lower, upper, ARM_EFFORT_LIMITS):
        joint = spec.joint(name)
        joint.armature = config.joint_armature
        joint.limited = mujoco.mjtLimited.mjLIMITED_TRUE
        joint.range = [lo, hi]
        joint.actfrclimited = mujoco.mjtLimited.mjLIMITED_TRUE
        joint.actfrcrange = [-effort, effort]
        # The UR controller compensates gravity itself; route it through the (limited) actuators.
        joint.actgravcomp = True
    for i, body_name in enumerate(_ARM_BODIES):
        body = spec.body(body_name)
        body.gravcomp = 1.0
        for geom in list(body.geoms):
            if geom.contype == 0 and geom.conaffinity == 0:
                spec.delete(geom)  # URDF <visual>: the same STL as the collision geom
                continue
            geom.contype = _ARM_BIT
            geom.conaffinity = 0
            geom.material = "joint_cap" if i % 2 else "arm"


def _add_pusher(spec: mujoco.MjSpec, profile: Profile) -> None:
    # Capsule from tool0 along +z; its rounded end (the tip) lies PUSHER_LENGTH from tool0.
    half_length = PUSHER_LENGTH / 2 - PUSHER_RADIUS
    spec.body(TOOL_BODY).add_geom(
        name=PUSHER_GEOM,
        type=mujoco.mjtGeom.mjGEOM_CAPSULE,
        size=[PUSHER_RADIUS, half_length, 0.0],
        pos=[0.0, 0.0, PUSHER_LENGTH / 2],
        mass=0.05,
        contype=_ARM_BIT,
        conaffinity=0,
        # Priority makes MuJoCo use this geom's friction for pusher-block contacts.
        priority=1,
        friction=[profile.pusher_friction, 0.005, 0.0001],
        material="pusher",
    )


def _add_table(spec: mujoco.MjSpec, profile: Profile, config: SceneConfig) -> None:
    cx, cy = config.camera_center
    spec.worldbody.add_geom(
        name=TABLE_GEOM,
        type=mujoco.mjtGeom.mjGEOM_PLANE,
        size=[config.table_half_size, config.table_half_size, 0.05],
        pos=[cx, cy, TABLE_Z],
        contype=_TABLE_BIT,
        conaffinity=0,
        priority=1,
        friction=[profile.table_friction, 0.005, 0.0001],
        material="table",
    )


def _add_block(spec: mujoco.MjSpec, profile: Profile) -> None:
    half = profile.block_size / 2
    x, y = WORKSPACE_CENTER
    body = spec.worldbody.add_body(name=BLOCK_BODY, pos=[x, y, TABLE_Z + half])
    body.add_freejoint(name=BLOCK_BODY)
    body.add_geom(
        name=BLOCK_GEOM,
        type=mujoco.mjtGeom.mjGEOM_BOX,
        size=[half, half, half],
        mass=profile.block_mass,
        contype=_BLOCK_BIT,
        conaffinity=_TABLE_BIT | _ARM_BIT,
        friction=[profile.table_friction, 0.005, 0.0001],
        material="block",
    )


def _add_target(spec: mujoco.MjSpec, config: SceneConfig) -> None:
    x, y = WORKSPACE_CENTER
    body = spec.worldbody.add_body(name=TARGET_BODY, pos=[x, y, TABLE_Z], mocap=True)
    body.add_geom(
        name=TARGET_BODY,
        type=mujoco.mjtGeom.mjGEOM_CYLINDER,
        size=[config.target_radius, 0.0005, 0.0],
        pos=[0.0, 0.0, 0.0006],
        contype=0,
        conaffinity=0,
        mass=0.0,
        material="target",
    )
    body.add_site(name=TARGET_BODY, size=[0.005, 0.005, 0.005])


def _add_camera_and_lights(spec: mujoco.MjSpec, config: SceneConfig) -> None:
    cx, cy = config.camera_center
    # Identity orientation looks down -z with image up = +y and image right = +x of base.
    spec.worldbody.add_camera(
        name=CAMERA, pos=[cx, cy, TABLE_Z + config.camera_height], quat=[1, 0, 0, 0],
        fovy=config.camera_fovy,
    )
    spec.worldbody.add_light(
        name="key", pos=[cx + 0.3, cy - 0.3, 2.0], dir=[-0.15, 0.15, -1.0],
        diffuse=[0.4, 0.4, 0.4], specular=[0.05, 0.05, 0.05], castshadow=False,
    )
    spec.worldbody.add_light(
        name="fill", pos=[cx - 0.5, cy + 0.5, 1.5], dir=[0.3, -0.3, -1.0],
        diffuse=[0.3, 0.3, 0.3], specular=[0.0, 0.0, 0.0], castshadow=False,
    )


def _add_actuators(spec: mujoco.MjSpec) -> None:
    for name in JOINT_NAMES:
        act = spec.add_actuator(name=name, target=name, trntype=mujoco.mjtTrn.mjTRN_JOINT)
        # Gains are placeholders here; tune_servos() sets them from the profile after compiling.
        act.set_to_position(kp=1.0, kv=0.0)
