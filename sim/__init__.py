"""sim: the MuJoCo UR-5 push scene, its profiles and a gymnasium env.

``from sim import make_env``; see ``docs/sim.md``. Importing ``sim`` sets ``MUJOCO_GL=osmesa``
when it is unset, so off-screen rendering (``sim.render``) works on a headless machine; it must
happen before ``mujoco`` is first imported.

The env and its dependencies (mujoco, pinocchio) load on first use of ``make_env`` & co, so
``sim.controller`` and ``sim.profiles`` stay importable on their own (pure numpy).
"""

from __future__ import annotations

import importlib
import os
from typing import TYPE_CHECKING, Any

os.environ.setdefault("MUJOCO_GL", "osmesa")

from sim.profiles import NOMINAL, REAL, SHIFTED, Profile, ProfileRanges, get_profile  # noqa: E402

if TYPE_CHECKING:
    from sim.env import OBS_NAMES, PushEnv, PushEnvConfig, make_env

_LAZY = {"make_env": "sim.env", "PushEnv": "sim.env", "PushEnvConfig": "sim.env", "OBS_NAMES": "sim.env"}

__all__ = [
    "make_env", "PushEnv", "PushEnvConfig", "OBS_NAMES",
    "Profile", "ProfileRanges", "NOMINAL", "SHIFTED", "REAL", "get_profile",
]


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'sim' has no attribute {name!r}")
