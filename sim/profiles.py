"""Physical profiles of the push scene: ``nominal`` (pre-training), ``real`` and ``shifted``.

A :class:`Profile` fixes everything about the scene that differs between the simulator used for
pre-training and the real arm: contact friction, the block's mass and size, noise on the
*observed* block pose, actuation latency and how stiffly the joint servos track their setpoints.
The ``real`` profile stands in for the physical UR-5 when fine-tuning is tested without a robot,
following the authors' real-arm setup: 7 cm pushes on the arm against 5 cm in simulation, a
systematic calibration offset of the perceived block (1.5 cm, -1 cm: 1.8 cm), and a heavier,
grippier block, on top of ``shifted``. ``shifted`` (the ``real`` of earlier releases, which the
first Table 4 figures used) holds the shifts a sim-to-real transfer typically meets: a camera
with a few millimetres of noise, a 40 ms command pipeline, a softer servo loop, a slipperier
table and a heavier, slightly larger block.

Every number is a parameter: build your own with ``Profile(...)`` /
``dataclasses.replace(nominal, ...)``, or draw a randomised profile with
``ProfileRanges().sample(rng)`` for domain randomisation.

==========================  ==========  ==========  ==============  ==============================
field                       nominal     shifted     real            unit
==========================  ==========  ==========  ==============  ==============================
``table_friction``          0.50        0.35        0.60            sliding coefficient block-table
``pusher_friction``         0.30        0.21        0.45            sliding coefficient pusher-block
``block_mass``              0.10        0.15        0.25            kg
``block_size``              0.050       0.055       0.055           m (edge of the cube)
``obs_noise_xy``            0.0         0.003       0.003           m (std, per axis)
``obs_noise_yaw``           0.0         0.0349      0.0349          rad (std; 2 degrees)
``obs_offset_xy``           (0, 0)      (0, 0)      (0.015, -0.01)  m (calibration error)
``actuation_latency``       0.0         0.040       0.040           s
``servo_frequency``         8.0         4.0         4.0             Hz (PD natural frequency)
``servo_damping_ratio``     1.0         0.7         0.7             (critical = 1)
``push_distance``           0.05        0.05        0.07            m per action
==========================  ==========  ==========  ==============  ==============================

Measured (``docs/benchmarks.md``): the true-reward DQN pre-trained 20k pushes on ``nominal``
still succeeds 1.00 zero-shot on ``real``, as on ``shifted``: a closed-loop policy that re-observes
after every push and pushes roughly toward the target converges under any shift that keeps each
push within 45 degrees of its heading and shorter than about twice the 5 cm success radius.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

__all__ = ["Profile", "ProfileRanges", "NOMINAL", "SHIFTED", "REAL", "PROFILES", "get_profile"]


@dataclass(frozen=True)
class Profile:
    """Physical parameters of one variant of the push scene (see the module table)."""

    name: str = "nominal"
    """Label of the profile (shown in logs and info dicts)."""
    table_friction: float = 0.5
    """Sliding friction coefficient between block and table (the table geom has priority)."""
    pusher_friction: float = 0.3
    """Sliding friction coefficient between pusher rod and block (the pusher has priority)."""
    block_mass: float = 0.10
    """Mass of the cube in kg (uniform density)."""
    block_size: float = 0.05
    """Edge length of the cube in metres."""
    obs_noise_xy: float = 0.0
    """Std (m) of Gaussian noise added to each of the *observed* block x and y (never to physics)."""
    obs_noise_yaw: float = 0.0
    """Std (rad) of Gaussian noise added to the *observed* block yaw."""
    actuation_latency: float = 0.0
    """Transport delay (s) between a joint setpoint being commanded and the servos seeing it."""
    servo_frequency: float = 8.0
    """Natural frequency (Hz) of each joint's PD loop, set from the joint's inertia at home; lower
    means more tracking lag."""
    servo_damping_ratio: float = 1.0
    """Damping ratio of each joint's PD loop (1 = critically damped)."""
    push_distance: float = 0.05
    """Default distance (m) the pusher travels along the heading for one action."""
    obs_offset_xy: tuple[float, float] = (0.0, 0.0)
    """Systematic calibration error (m, in ``base``) added to the *observed* block x and y: a
    camera-to-base extrinsic that is a little off. The planner aims the pusher at the observed
    block, so an offset makes pushes hit off-centre or land on the block's face."""

    def __post_init__(self) -> None:
        positive = {
            "table_friction": self.table_friction,
            "pusher_friction": self.pusher_friction,
            "block_mass": self.block_mass,
            "block_size": self.block_size,
            "servo_frequency": self.servo_frequency,
            "servo_damping_ratio": self.servo_damping_ratio,
            "push_distance": self.push_distance,
        }
        for field, value in positive.items():
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"Profile.{field} must be finite and > 0, got {value!r}")
        non_negative = {
            "obs_noise_xy": self.obs_noise_xy,
            "obs_noise_yaw": self.obs_noise_yaw,
            "actuation_latency": self.actuation_latency,
        }
        for field, value in non_negative.items():
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"Profile.{field} must be finite and >= 0, got {value!r}")
        offset = tuple(float(v) for v in self.obs_offset_xy)
        if len(offset) != 2 or not all(math.isfinite(v) and abs(v) <= 0.1 for v in offset):
            raise ValueError(f"Profile.obs_offset_xy must be two finite values within +-0.1 m, got "
                             f"{self.obs_offset_xy!r}")
        object.__setattr__(self, "obs_offset_xy", offset)
        if not 0.01 <= self.block_size <= 0.2:
            raise ValueError(f"Profile.block_size must lie in [0.01, 0.2] m, got {self.block_size!r}")
        if self.actuation_latency > 1.0:
            raise ValueError(
                f"Profile.actuation_latency must be <= 1 s, got {self.actuation_latency!r}"
            )


NOMINAL = Profile()
"""The simulator used for pre-training."""

SHIFTED = Profile(
    name="shifted",
    table_friction=0.35,  # x0.7
    pusher_friction=0.21,  # x0.7
    block_mass=0.15,  # x1.5
    block_size=0.055,
    obs_noise_xy=0.003,
    obs_noise_yaw=math.radians(2.0),
    actuation_latency=0.040,
    servo_frequency=4.0,
    servo_damping_ratio=0.7,
)
"""A shifted simulator: friction, mass, size, noise, latency, servo (the module table)."""

REAL = dataclasses.replace(
    SHIFTED, name="real",
    push_distance=0.07,  # 7 cm pushes on the authors' arm, 5 cm in simulation
    obs_offset_xy=(0.015, -0.010),  # 1.8 cm camera-to-base calibration error
    block_mass=0.25, table_friction=0.60, pusher_friction=0.45,  # a heavier, grippier block
)
"""Stands in for the real arm (the authors' setup on top of ``shifted``; the module table)."""

PROFILES: dict[str, Profile] = {"nominal": NOMINAL, "shifted": SHIFTED, "real": REAL}


def get_profile(name: str | Profile) -> Profile:
    """The profile called ``name`` (``"nominal"``, ``"shifted"`` or ``"real"``); a
    :class:`Profile` passes through."""
    if isinstance(name, Profile):
        return name
    try:
        return PROFILES[name]
    except KeyError:
        raise ValueError(f"unknown profile {name!r}; known: {sorted(PROFILES)}") from None


@dataclass(frozen=True)
class ProfileRanges:
    """Uniform ranges ``(low, high)`` for domain randomisation; defaults span nominal..real."""

    table_friction: tuple[float, float] = (0.3, 0.6)
    """Range of :attr:`Profile.table_friction`."""
    pusher_friction: tuple[float, float] = (0.2, 0.35)
    """Range of :attr:`Profile.pusher_friction`."""
    block_mass: tuple[float, float] = (0.08, 0.18)
    """Range of :attr:`Profile.block_mass` (kg)."""
    block_size: tuple[float, float] = (0.045, 0.06)
    """Range of :attr:`Profile.block_size` (m)."""
    obs_noise_xy: tuple[float, float] = (0.0, 0.004)
    """Range of :attr:`Profile.obs_noise_xy` (m)."""
    obs_noise_yaw: tuple[float, float] = (0.0, math.radians(3.0))
    """Range of :attr:`Profile.obs_noise_yaw` (rad)."""
    actuation_latency: tuple[float, float] = (0.0, 0.05)
    """Range of :attr:`Profile.actuation_latency` (s)."""
    servo_frequency: tuple[float, float] = (3.5, 9.0)
    """Range of :attr:`Profile.servo_frequency` (Hz)."""
    servo_damping_ratio: tuple[float, float] = (0.6, 1.1)
    """Range of :attr:`Profile.servo_damping_ratio`."""
    push_distance: tuple[float, float] = (0.05, 0.05)
    """Range of :attr:`Profile.push_distance` (m); fixed by default (it defines the action)."""

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            low, high = getattr(self, f.name)
            if not (math.isfinite(low) and math.isfinite(high) and low <= high):
                raise ValueError(
                    f"ProfileRanges.{f.name} must be finite (low, high) with low <= high, "
                    f"got {(low, high)!r}"
                )

    def sample(self, rng: np.random.Generator, name: str = "randomised") -> Profile:
        """A profile with every field drawn uniformly from its range (validated as usual)."""
        values = {
            f.name: float(rng.uniform(*getattr(self, f.name))) for f in dataclasses.fields(self)
        }
        return Profile(name=name, **values)
