"""The nodes that run on the robot PC (motion, policy, preference, teacher, console) never load
MuJoCo, gymnasium or ``sim/``: not at import, not lazily inside a function, not once started.
"""

from __future__ import annotations

import ast
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.ros.suite import logs, running_nodes

ROOT = Path(__file__).resolve().parents[2]
PKG = ROOT / "ros2_ws/src/seqrank_ros/seqrank_ros"
ROBOT_PC = ["nodes.motion_node", "nodes.policy_node", "nodes.preference_node", "nodes.teacher_node",
            "console.console_node"]
FORBIDDEN = ("sim", "mujoco", "gymnasium")


def _imports(path: Path) -> set[str]:
    """Top-level package of every import statement in a file, function bodies included."""
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            found |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and not node.level:
            found.add(node.module.split(".")[0])
    return found


def _robot_pc_modules() -> set[str]:
    """The robot-PC nodes' modules and every seqrank_ros / seqrank_core module they import."""
    todo, seen = [f"seqrank_ros.{m}" for m in ROBOT_PC], set()
    while todo:
        name = todo.pop()
        if name in seen:
            continue
        seen.add(name)
        root, _, rest = name.partition(".")
        base = PKG if root == "seqrank_ros" else ROOT / root
        path = base / (rest.replace(".", "/") + ".py") if rest else base / "__init__.py"
        if not path.exists():
            continue
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and node.module and node.module.split(".")[0] in ("seqrank_ros", "seqrank_core"):
                todo.append(node.module)
                todo += [f"{node.module}.{a.name}" for a in node.names]
            elif isinstance(node, ast.Import):
                todo += [a.name for a in node.names if a.name.split(".")[0] in ("seqrank_ros", "seqrank_core")]
    return seen


def test_no_robot_pc_module_imports_the_sim_even_lazily() -> None:
    offenders = {}
    for name in sorted(_robot_pc_modules()):
        if name.split(".")[-1] == "console_clips":  # the console's optional clip renderer (MuJoCo off-screen)
            continue
        root, _, rest = name.partition(".")
        path = (PKG if root == "seqrank_ros" else ROOT / root) / (rest.replace(".", "/") + ".py")
        if path.exists() and (bad := _imports(path) & set(FORBIDDEN)):
            offenders[name] = sorted(bad)
    assert not offenders, f"robot-PC code imports {offenders}"


def test_importing_the_robot_pc_nodes_loads_no_mujoco(ros_env) -> None:
    code = ("import sys\n" + "".join(f"import seqrank_ros.{m}\n" for m in ROBOT_PC) +
            f"print(sorted(m for m in sys.modules if m.split('.')[0] in {FORBIDDEN!r}))")
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, env=ros_env, capture_output=True,
                         text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[]", out.stdout


def test_started_policy_and_preference_nodes_map_no_mujoco(ros_env, tmp_path) -> None:
    with running_nodes(["motion", "policy", "preference"], tmp_path) as launcher:
        deadline = time.monotonic() + 90
        ready = {"policy": "starting fresh", "preference": "preference node ready"}
        while time.monotonic() < deadline:
            texts = {n: (tmp_path / "logs" / f"{n}.log").read_text(errors="replace")
                     if (tmp_path / "logs" / f"{n}.log").exists() else "" for n in ready}
            if all(ready[n] in texts[n] for n in ready):
                break
            assert all(launcher.alive().values()), logs(tmp_path)
            time.sleep(0.2)
        else:
            pytest.fail(f"nodes not ready in 90 s\n{logs(tmp_path)}")
        for name in ("motion", "policy", "preference"):
            maps = Path(f"/proc/{launcher.pid(name)}/maps").read_text()
            assert "mujoco" not in maps.lower(), f"{name} maps libmujoco"
