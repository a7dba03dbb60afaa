"""`seqrank doctor`: what works on this machine, and what to do about what does not.

Each check prints one line, OK / WARN / FAIL, and a fix for anything not OK; exit status 1 when
anything FAILs. The slow probes run in child processes started first (the DDS echo peer, the
off-screen render, the browser), so the whole report takes a few seconds. Nothing is changed:
the ROS checks are in :mod:`seqrank_cli._doctor_ros` (the round trip runs in a private domain on
this host), the data-folder checks in :mod:`seqrank_cli._doctor_data` (the label store is read
from a copy, its lock looked up in ``/proc/locks``, the checkpoint memory-mapped read-only).
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import subprocess
import sys
import time
from dataclasses import asdict
from pathlib import Path
from typing import Callable

from seqrank_cli._doctor_common import FAIL, OK, ROOT, WARN, Check, version_of  # noqa: F401 (re-exported)

HELP = "check this machine's set-up (Python, ROS 2 + DDS, MuJoCo, data folder) and how to fix it"
DESCRIPTION = (
    "Run quick checks of the Python environment, the core packages, ROS 2 (rclpy, the built "
    "seqrank_interfaces, the RMW and discovery settings, a real DDS round trip between two "
    "processes), MuJoCo (the scene steps; off-screen rendering), the data folder (writable, free "
    "space, the label store and the policy checkpoint, read without changing them) and the "
    "console's browser. One line per check, OK / WARN / FAIL, with a fix for each problem. Exit "
    "status 0 when nothing FAILs, else 1. Nothing on disk is changed."
)

GROUPS = ("python", "ros", "mujoco", "data", "browser")
CHROMIUM = "/usr/bin/chromium"
#: (import name, distribution name) of the packages every part of the project needs.
CORE_PACKAGES = [("numpy", "numpy"), ("torch", "torch"), ("mujoco", "mujoco"), ("pinocchio", "pin"),
                 ("ruckig", "ruckig"), ("mcap", "mcap"), ("mcap_ros2", "mcap-ros2-support"),
                 ("rosbags", "rosbags"), ("gymnasium", "gymnasium"), ("yaml", "pyyaml")]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Flags of ``seqrank doctor``."""
    parser.add_argument("--data-dir", default="", metavar="DIR",
                        help="data folder to inspect (default: $SEQRANK_DATA_DIR, else "
                             "~/.local/share/seqrank; a `seqrank up` run's is runs/NAME/data)")
    parser.add_argument("--only", default="", metavar="GROUPS",
                        help=f"comma-separated subset of {','.join(GROUPS)} (default: all)")
    parser.add_argument("--timeout", type=float, default=8.0, metavar="S",
                        help="seconds allowed for the DDS round trip and each probe (default: 8)")
    parser.add_argument("--json", action="store_true", help="print the report as one JSON object")


def run(args: argparse.Namespace) -> int:
    """Run the checks, print the report; 1 if any check FAILs."""
    from seqrank_cli import _doctor_data, _doctor_ros

    groups = [g.strip() for g in args.only.split(",") if g.strip()] or list(GROUPS)
    unknown = sorted(set(groups) - set(GROUPS))
    if unknown:
        print(f"seqrank doctor: unknown group(s) {unknown}; choose from {','.join(GROUPS)}", file=sys.stderr)
        return 2
    start = time.monotonic()
    os.environ.setdefault("MUJOCO_GL", "osmesa")  # as `import sim` does, before mujoco loads
    # Slow probes first, in child processes, so that they overlap the imports below.
    peer = _doctor_ros.DdsPeer(args.timeout) if "ros" in groups else None
    render = _Probe([sys.executable, "-c", _RENDER_PROBE], args.timeout) if "mujoco" in groups else None
    browser = (_Probe([CHROMIUM, "--version"], args.timeout)
               if "browser" in groups and os.access(CHROMIUM, os.X_OK) else None)
    plan: list[tuple[str, Callable[[], Check | list[Check]]]] = [
        ("python", lambda: [_check_python(), _check_packages()]),
        ("ros", lambda: _doctor_ros.check_ros(peer, args.timeout)),
        ("mujoco", lambda: [_check_scene(), _check_render(render)]),
        ("data", lambda: _doctor_data.check_data(args.data_dir)),
        ("browser", lambda: _check_browser(browser)),
    ]
    checks: list[Check] = []
    try:
        for group, check in plan:
            if group in groups:
                checks += _guarded(group, check)
    finally:
        for probe in (peer, render, browser):
            if probe is not None:
                probe.close()
    _print_report(checks, time.monotonic() - start, args.json)
    return 1 if any(c.status == FAIL for c in checks) else 0


def _guarded(group: str, check: Callable[[], Check | list[Check]]) -> list[Check]:
    """A check's lines; an unexpected error in the doctor itself is one FAIL line, not a traceback."""
    try:
        result = check()
    except Exception as exc:  # noqa: BLE001 -- the report must still come out
        return [Check(group, group, FAIL, f"the check itself failed: {type(exc).__name__}: {exc}",
                      "report this with the output of `seqrank doctor --json`")]
    return result if isinstance(result, list) else [result]


def _print_report(checks: list[Check], elapsed: float, as_json: bool) -> None:
    counts = {s: sum(c.status == s for c in checks) for s in (OK, WARN, FAIL)}
    if as_json:
        print(json.dumps({"ok": counts[FAIL] == 0, "root": str(ROOT), "elapsed_s": round(elapsed, 2),
                          "counts": counts, "checks": [asdict(c) for c in checks]}, default=str))
        return
    print(f"seqrank doctor: {ROOT}")
    for c in checks:
        print(f"  {c.status:<4}  {c.name:<18} {c.message}")
        if c.fix:
            print(f"  {'':<4}  {'':<18} fix: {c.fix}")
    print(f"{len(checks)} checks: {counts[OK]} OK, {counts[WARN]} WARN, {counts[FAIL]} FAIL ({elapsed:.1f} s)")


# ---------------------------------------------------------------------------------------- python
def _check_python() -> Check:
    version = ".".join(map(str, sys.version_info[:3]))
    venv = ROOT / ".venv"
    details = {"version": version, "executable": sys.executable, "prefix": sys.prefix}
    right_version = sys.version_info[:2] == (3, 11)  # the pinned ROS 2 Jazzy wheels are cp311
    if not venv.is_dir():
        return Check("python", "python", FAIL, f"Python {version}; {venv} does not exist", f"{ROOT}/setup.sh",
                     details)
    if Path(sys.prefix).resolve() != venv.resolve():
        return Check("python", "python", WARN if right_version else FAIL, f"Python {version} from "
                     f"{sys.prefix}, not the project's venv {venv}",
                     f"source {ROOT}/env.sh (or run {ROOT}/seqrank doctor)", details)
    if not right_version:
        return Check("python", "python", FAIL, f"the venv has Python {version}; the pinned wheels need 3.11",
                     f"rm -rf {venv} && SEQRANK_PYTHON=python3.11 {ROOT}/setup.sh", details)
    return Check("python", "python", OK, f"Python {version} in {venv}", details=details)


def _check_packages() -> Check:
    from importlib import import_module, metadata

    pins = _lock_pins()
    versions: dict[str, str] = {}
    broken: list[str] = []
    drift: list[str] = []
    for module, dist in CORE_PACKAGES:
        try:
            import_module(module)
            versions[module] = metadata.version(dist)
        except Exception as exc:  # noqa: BLE001 -- ImportError, OSError (a missing .so), anything
            broken.append(f"{module} ({type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''})")
            continue
        pin = pins.get(dist.lower())
        if pin and pin != versions[module].split("+")[0]:  # torch's '+cpu' local label is the same pin
            drift.append(f"{dist} {versions[module]} (lock: {pin})")
    listing = ", ".join(f"{m} {v}" for m, v in versions.items())
    details = {"versions": versions, "broken": broken, "drift": drift}
    if broken:
        listed = "; ".join(broken[:3]) + (f"; and {len(broken) - 3} more" if len(broken) > 3 else "")
        in_venv = Path(sys.prefix).resolve() == (ROOT / ".venv").resolve()
        return Check("python", "packages", FAIL, "do not import: " + listed,
                     f"{ROOT}/setup.sh --force (reinstalls requirements.lock)" if in_venv
                     else f"source {ROOT}/env.sh (this is not the project's venv)", details)
    if drift:
        return Check("python", "packages", WARN, "differ from requirements.lock: " + ", ".join(drift),
                     f"{ROOT}/setup.sh --force", details)
    return Check("python", "packages", OK, listing, details=details)


def _lock_pins() -> dict[str, str]:
    """``name==version`` lines of requirements.lock (names lower-cased)."""
    try:
        lines = (ROOT / "requirements.lock").read_text().splitlines()
    except OSError:
        return {}
    pins = {}
    for line in lines:
        name, sep, version = line.split("#")[0].split(";")[0].strip().partition("==")
        if sep:
            pins[name.strip().lower().replace("_", "-")] = version.strip()
    return pins


# ---------------------------------------------------------------------------------------- MuJoCo
def _check_scene() -> Check:
    try:
        import mujoco
        import numpy as np

        from sim.scene import build_model
        begin = time.monotonic()
        model = build_model("nominal")
        data = mujoco.MjData(model)
        mujoco.mj_step(model, data, nstep=200)
        if not np.all(np.isfinite(data.qpos)):
            raise RuntimeError("the state is not finite after 200 steps")
        seconds = time.monotonic() - begin
    except Exception as exc:  # noqa: BLE001
        fix = ("export MUJOCO_GL=osmesa" if "MUJOCO_GL" in str(exc)
               else f"{ROOT}/setup.sh --force (mujoco, pin, example-robot-data)")
        return Check("mujoco", "mujoco scene", FAIL, f"the push scene does not load and step: "
                     f"{type(exc).__name__}: {exc}", fix)
    return Check("mujoco", "mujoco scene", OK, f"UR-5 push scene loads and steps (mujoco "
                 f"{mujoco.__version__}, {model.nbody} bodies, {seconds:.2f} s)",
                 details={"version": mujoco.__version__, "seconds": round(seconds, 3)})


_RENDER_PROBE = """
import json, os, mujoco
xml = ("<mujoco><worldbody><light pos='0 0 2'/><camera name='c' pos='0 0 1'/>"
       "<geom type='box' size='.2 .2 .1' rgba='1 0 0 1'/></worldbody></mujoco>")
model = mujoco.MjModel.from_xml_string(xml)
data = mujoco.MjData(model)
mujoco.mj_forward(model, data)
renderer = mujoco.Renderer(model, 32, 32)
renderer.update_scene(data, camera="c")
frame = renderer.render()
renderer.close()
print(json.dumps({"max": int(frame.max()), "shape": list(frame.shape)}))
"""


class _Probe:
    """A short command run in the background; :meth:`result` waits for it."""

    def __init__(self, cmd: list[str], timeout: float) -> None:
        self.timeout = timeout
        self.out = self.err = ""
        self.rc: int | None = None
        try:
            self.proc: subprocess.Popen | None = subprocess.Popen(
                cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, stdin=subprocess.DEVNULL, text=True,
                cwd=ROOT)
        except OSError as exc:
            self.proc, self.err, self.rc = None, str(exc), -1

    def result(self) -> tuple[int, str, str]:
        """(exit status, stdout, stderr); 124 with a note when it ran past the timeout."""
        if self.proc is not None and self.rc is None:
            try:
                self.out, self.err = self.proc.communicate(timeout=self.timeout)
                self.rc = self.proc.returncode
            except subprocess.TimeoutExpired:
                self.close()
                self.err, self.rc = f"no answer within {self.timeout:.0f} s", 124
        return self.rc if self.rc is not None else -1, self.out, self.err

    def close(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.kill()
            self.proc.communicate()


def _check_render(probe: _Probe | None) -> Check:
    assert probe is not None
    backend = os.environ.get("MUJOCO_GL", "")
    rc, out, err = probe.result()
    fix = ("sudo apt-get install libosmesa6 && export MUJOCO_GL=osmesa PYOPENGL_PLATFORM=osmesa "
           "(rendering is optional: training does not need it)")
    if rc != 0:
        last = [line for line in (out + err).strip().splitlines() if line.strip()][-1:] or ["no output"]
        return Check("mujoco", "offscreen render", WARN, f"MUJOCO_GL={backend} does not render: {last[0]}",
                     fix, {"backend": backend, "output": (out + err)[-2000:]})
    try:
        frame = json.loads(out.strip().splitlines()[-1])
    except (ValueError, IndexError):
        frame = {}
    if frame.get("max", 0) == 0:
        return Check("mujoco", "offscreen render", WARN, f"MUJOCO_GL={backend} renders black frames", fix,
                     {"backend": backend})
    return Check("mujoco", "offscreen render", OK, f"MUJOCO_GL={backend} renders "
                 f"(PYOPENGL_PLATFORM={os.environ.get('PYOPENGL_PLATFORM', 'unset')})",
                 details={"backend": backend})


# --------------------------------------------------------------------------------------- browser
def _check_browser(probe: _Probe | None) -> Check:
    playwright = version_of("playwright") if importlib.util.find_spec("playwright") else ""
    fix = "sudo apt-get install chromium chromium-driver (only the console's browser tests need it)"
    if probe is None:
        return Check("browser", "browser", WARN, f"{CHROMIUM} not found", fix)
    rc, out, err = probe.result()
    if rc != 0 or not out.strip():
        return Check("browser", "browser", WARN, f"{CHROMIUM} --version failed: {(out + err).strip()[-200:]}",
                     fix)
    if not playwright:
        return Check("browser", "browser", WARN, f"{out.strip()}, but playwright is not installed",
                     f"{ROOT}/setup.sh --force")
    return Check("browser", "browser", OK, f"{out.strip()}, playwright {playwright}")
