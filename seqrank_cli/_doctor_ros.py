"""The ROS 2 checks of `seqrank doctor`: rclpy, the built workspace, the RMW and discovery
settings, and a DDS round trip between this process and a peer process.

The round trip stays on this host whatever the shell says (a private ROS_DOMAIN_ID, discovery
LOCALHOST, a unique topic), so a running suite never sees it; both contexts are destroyed, which
is what removes Fast DDS's shared-memory files. ``python -m seqrank_cli._doctor_ros --dds-peer``
is the peer.
"""

from __future__ import annotations

import hashlib
import os
import random
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

from seqrank_cli._doctor_common import FAIL, OK, ROOT, WARN, Check, version_of


def check_ros(peer: DdsPeer | None, timeout: float) -> list[Check]:
    """rclpy, the workspace, the settings and the round trip. rclpy is imported here only once the
    peer process has shown that it imports: rcl *exits the process* (status 102) at load time when
    RMW_IMPLEMENTATION names an rmw that is not the one it finds."""
    assert peer is not None
    settings = _check_ros_env()
    not_run = ("ros", "dds round trip", FAIL, "not run: rclpy does not import", "fix the rclpy line first")
    if not peer.wait_imported(timeout):
        tail = " | ".join(line for line in peer.lines[-3:] if line.strip()) or "no output"
        rmw = os.environ.get("RMW_IMPLEMENTATION", "")
        fix = (f"export RMW_IMPLEMENTATION=rmw_fastrtps_cpp" if rmw and not _rmw_installed(rmw)
               else f"source {ROOT}/env.sh" if "AMENT_PREFIX_PATH" not in os.environ
               else f"{ROOT}/setup.sh --force")
        return [Check("ros", "rclpy", FAIL, f"a process importing rclpy failed (exit {peer.proc.poll()}): "
                      f"{tail[-300:]}", fix),
                Check("ros", "seqrank_interfaces", FAIL, "not run: rclpy does not import", "fix the rclpy "
                      "line first"), settings, Check(*not_run)]
    try:
        import rclpy
        rclpy_check = Check("ros", "rclpy", OK, f"rclpy {version_of('ros-jazzy-rclpy')} "
                            f"({Path(rclpy.__file__).parent})")
    except Exception as exc:  # noqa: BLE001 -- a missing librmw_*.so is an ImportError or OSError
        return [Check("ros", "rclpy", FAIL, f"does not import: {exc}", f"{ROOT}/setup.sh --force"),
                Check("ros", "seqrank_interfaces", FAIL, "not run: rclpy does not import",
                      "fix the rclpy line first"), settings, Check(*not_run)]
    return [rclpy_check, _check_interfaces(), settings, _dds_round_trip(peer, timeout)]


def _check_interfaces() -> Check:
    install = ROOT / "ros2_ws" / "install" / "seqrank_interfaces"
    try:
        import seqrank_interfaces.action
        import seqrank_interfaces.msg
        import seqrank_interfaces.srv  # noqa: F401
        import seqrank_ros  # noqa: F401
        from rclpy.serialization import serialize_message
        # Serialising loads the C type support libraries, which a stale or partial build lacks.
        serialize_message(seqrank_interfaces.msg.Transition())
    except Exception as exc:  # noqa: BLE001
        if not install.is_dir():
            return Check("ros", "seqrank_interfaces", FAIL, f"not built ({install} is missing)", f"{ROOT}/setup.sh")
        return Check("ros", "seqrank_interfaces", FAIL, f"does not import: {exc}",
                     f"source {ROOT}/env.sh" if os.environ.get("SEQRANK_ROOT") != str(ROOT)
                     else f"{ROOT}/setup.sh --force")
    where = Path(seqrank_interfaces.msg.__file__).resolve()
    if ROOT / "ros2_ws" not in where.parents:
        return Check("ros", "seqrank_interfaces", WARN, f"imported from another workspace ({where})",
                     f"source {ROOT}/env.sh in a fresh shell")
    stamp = ROOT / ".setup-stamps" / "colcon-interfaces"
    if stamp.is_file() and stamp.read_text().strip() != _interfaces_hash():
        return Check("ros", "seqrank_interfaces", WARN, "built, but ros2_ws/src/seqrank_interfaces or "
                     "requirements.lock changed since the build", f"{ROOT}/setup.sh")
    return Check("ros", "seqrank_interfaces", OK, f"built and importable ({install})")


def _interfaces_hash() -> str:
    """The stamp setup.sh writes after building the interfaces (its ``pkg_hash`` + the lock's hash):
    sha256 over ``sha256sum`` lines of every file, sorted by path, as ``find | sort`` lists them."""
    src = ROOT / "ros2_ws" / "src" / "seqrank_interfaces"
    rels = []
    for folder, dirs, files in os.walk(src):
        dirs[:] = [d for d in dirs if not os.path.islink(os.path.join(folder, d))]
        for name in files:
            rel = "./" + os.path.relpath(os.path.join(folder, name), src)
            if not name.endswith(".pyc") and "/__pycache__/" not in rel and not os.path.islink(src / rel):
                rels.append(rel)
    listing = "".join(f"{hashlib.sha256((src / r).read_bytes()).hexdigest()}  {r}\n"
                      for r in sorted(rels, key=os.fsencode))
    lock = hashlib.sha256((ROOT / "requirements.lock").read_bytes()).hexdigest()
    return f"{hashlib.sha256(listing.encode()).hexdigest()}-{lock}"


def _check_ros_env() -> Check:
    env = os.environ
    rmw = env.get("RMW_IMPLEMENTATION", "")
    domain = env.get("ROS_DOMAIN_ID", "")
    scope = env.get("ROS_AUTOMATIC_DISCOVERY_RANGE", "")
    details = {k: env.get(k) for k in ("RMW_IMPLEMENTATION", "ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE",
                                       "ROS_LOCALHOST_ONLY", "ROS_STATIC_PEERS", "ROS_DISCOVERY_SERVER",
                                       "FASTRTPS_DEFAULT_PROFILES_FILE") if env.get(k)}
    summary = (f"RMW {rmw or 'unset'}, ROS_DOMAIN_ID {domain or '0 (unset)'}, discovery "
               f"{scope or 'SUBNET (unset)'}")
    for extra in ("ROS_STATIC_PEERS", "ROS_DISCOVERY_SERVER"):
        if env.get(extra):
            summary += f", {extra}={env[extra]}"
    problems: list[tuple[str, str, str]] = []  # (status, what, fix)
    if domain and (not domain.isdigit() or int(domain) > 232):
        problems.append((FAIL, f"ROS_DOMAIN_ID={domain!r} is not an integer in 0..232",
                         "export ROS_DOMAIN_ID=0 (any 0..101; the same on every host)"))
    elif domain and 101 < int(domain) < 215:
        problems.append((WARN, f"ROS_DOMAIN_ID={domain} may clash with Linux's ephemeral ports",
                         "export ROS_DOMAIN_ID=<0..101>"))
    if scope and scope.upper() not in ("SUBNET", "LOCALHOST", "OFF", "SYSTEM_DEFAULT"):
        problems.append((WARN, f"ROS_AUTOMATIC_DISCOVERY_RANGE={scope!r} is not SUBNET, LOCALHOST, OFF or "
                               "SYSTEM_DEFAULT (rcl then assumes LOCALHOST)",
                         "unset ROS_AUTOMATIC_DISCOVERY_RANGE (or set LOCALHOST for this host only)"))
    elif scope.upper() == "OFF" and not env.get("ROS_STATIC_PEERS"):
        problems.append((WARN, "automatic discovery is OFF and ROS_STATIC_PEERS is empty: nodes will "
                               "not find each other", "unset ROS_AUTOMATIC_DISCOVERY_RANGE"))
    if env.get("ROS_LOCALHOST_ONLY", "") not in ("", "0"):
        problems.append((WARN, "ROS_LOCALHOST_ONLY is deprecated in Jazzy",
                         "unset ROS_LOCALHOST_ONLY; export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST"))
    if not rmw:
        problems.append((WARN, "RMW_IMPLEMENTATION is unset (env.sh sets rmw_fastrtps_cpp, the one "
                               "the lock installs)", "export RMW_IMPLEMENTATION=rmw_fastrtps_cpp"))
    elif not _rmw_installed(rmw):
        problems.append((FAIL, f"{rmw} is not installed (no lib{rmw}.so on AMENT_PREFIX_PATH)",
                         "export RMW_IMPLEMENTATION=rmw_fastrtps_cpp"))
    if scope.upper() == "LOCALHOST":
        summary += " (this host only)"
    # The shell's range is what ros2 and other tools get; `seqrank up` sets its nodes' own.
    summary += "; seqrank up: this host only unless --network"
    if not problems:
        return Check("ros", "ros settings", OK, summary, details=details)
    status = FAIL if any(p[0] == FAIL for p in problems) else WARN
    worst = [p for p in problems if p[0] == status]
    return Check("ros", "ros settings", status, "; ".join(p[1] for p in problems) + f" [{summary}]",
                 worst[0][2], details)


def _rmw_installed(rmw: str) -> bool:
    prefixes = [p for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    return any((Path(p) / "lib" / f"lib{rmw}.so").exists() for p in prefixes + [sys.prefix])


#: Variables the round trip overrides so that it stays on this host whatever the shell says.
_DDS_ENV = {"ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST", "ROS_LOCALHOST_ONLY": None,
            "ROS_STATIC_PEERS": None, "ROS_DISCOVERY_SERVER": None}


class DdsPeer:
    """The other end of the round trip: ``python -m seqrank_cli._doctor_ros --dds-peer ...`` echoes
    std_msgs/String from ``<base>/ping`` to ``<base>/pong`` until its stdin closes."""

    def __init__(self, timeout: float) -> None:
        # A private domain other than the shell's, and a unique topic: a running suite never sees it.
        current = os.environ.get("ROS_DOMAIN_ID", "")
        self.domain = random.choice([d for d in range(1, 101) if str(d) != current])
        self.base = f"/seqrank_doctor_{os.getpid()}_{random.randrange(1 << 30)}"
        env = {**os.environ, "ROS_DOMAIN_ID": str(self.domain)}
        for key, value in _DDS_ENV.items():
            env.pop(key, None) if value is None else env.__setitem__(key, value)
        self.lines: list[str] = []
        self.imported = threading.Event()
        self.ready = threading.Event()
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "seqrank_cli._doctor_ros", "--dds-peer", self.base, str(timeout + 2)],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env,
            cwd=ROOT)
        self.reader = threading.Thread(target=self._read, daemon=True)
        self.reader.start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            self.lines.append(line.rstrip())
            if line.startswith("IMPORTED"):
                self.imported.set()
            elif line.startswith("READY"):
                self.ready.set()

    def wait_imported(self, timeout: float) -> bool:
        """Whether the peer imported rclpy (False once it has exited or ``timeout`` passed)."""
        deadline = time.monotonic() + timeout
        while not self.imported.wait(0.05):
            if self.proc.poll() is not None or time.monotonic() > deadline:
                self.reader.join(timeout=1)  # the rest of its output
                return self.imported.is_set()
        return True

    def go(self) -> None:
        """Start the peer's node. Both participants start together: discovery then takes ~0.1 s,
        where a participant that has been up for seconds answers a newcomer only after ~1.5 s."""
        try:
            self.proc.stdin.write("go\n")
            self.proc.stdin.flush()
        except OSError:
            pass  # it has exited; the round trip reports it

    def close(self) -> None:
        """Let the peer shut down cleanly (closing its stdin), killing it only if it hangs."""
        if self.proc.poll() is None:
            try:
                self.proc.stdin.close()
                self.proc.wait(timeout=5)
            except (OSError, subprocess.TimeoutExpired):
                self.proc.kill()
                self.proc.wait()


def _dds_round_trip(peer: DdsPeer | None, timeout: float) -> Check:
    """Publish pings until the peer process echoes one back (discovery included) or time runs out."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from std_msgs.msg import String

    assert peer is not None
    saved = {k: os.environ.get(k) for k in _DDS_ENV}
    for key, value in _DDS_ENV.items():
        os.environ.pop(key, None) if value is None else os.environ.__setitem__(key, value)
    context = rclpy.Context()
    node = executor = None
    got: list[str] = []
    nonce = f"{random.randrange(1 << 62)}"
    details: dict[str, Any] = {"domain": peer.domain, "topic": peer.base}
    try:
        peer.go()
        rclpy.init(context=context, domain_id=peer.domain)
        details["rmw"] = rclpy.get_rmw_implementation_identifier()
        node = Node("seqrank_doctor", context=context, start_parameter_services=False, enable_rosout=False)
        qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
        publisher = node.create_publisher(String, peer.base + "/ping", qos)
        node.create_subscription(String, peer.base + "/pong", lambda m: got.append(m.data), qos)
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(node)
        begin = time.monotonic()
        deadline = begin + timeout
        sent_at = 0.0
        while nonce not in got and time.monotonic() < deadline and peer.proc.poll() is None:
            if time.monotonic() - sent_at > 0.1:
                publisher.publish(String(data=nonce))
                sent_at = time.monotonic()
            executor.spin_once(timeout_sec=0.02)
        details["seconds"] = round(time.monotonic() - begin, 3)
    except Exception as exc:  # noqa: BLE001 -- rcl init errors, a missing rmw library
        return Check("ros", "dds round trip", FAIL, f"could not start a ROS context: {exc}",
                     "export RMW_IMPLEMENTATION=rmw_fastrtps_cpp; check ROS_DOMAIN_ID", details)
    finally:
        if executor is not None:
            executor.shutdown()
        if node is not None:
            node.destroy_node()
        _close_context(context)
        for key, value in saved.items():
            os.environ.pop(key, None) if value is None else os.environ.__setitem__(key, value)
    rmw = details.get("rmw", "?")
    if nonce in got:
        return Check("ros", "dds round trip", OK, f"two processes exchanged a message in "
                     f"{details['seconds']:.2f} s ({rmw}, private domain {peer.domain}, this host)",
                     details=details)
    if not peer.ready.is_set():
        tail = " | ".join(peer.lines[-3:]) or "no output"
        return Check("ros", "dds round trip", FAIL, f"the peer process did not start ({tail})",
                     f"echo go | {sys.executable} -m seqrank_cli._doctor_ros --dds-peer /x 5  (shows its error)",
                     details)
    return Check("ros", "dds round trip", FAIL, f"no reply within {timeout:.0f} s between two processes "
                 f"({rmw}, domain {peer.domain}, localhost)",
                 "check `ip link show lo` is UP, /dev/shm is writable and not full, and "
                 "FASTRTPS_DEFAULT_PROFILES_FILE / FASTDDS_* settings; see docs/doctor.md", details)


def _dds_peer_main(base: str, lifetime: float) -> int:
    """The echo peer (runs in its own process; see :class:`DdsPeer`): imports rclpy, says
    IMPORTED, waits for ``go`` on stdin, then echoes pings (READY) until stdin closes or
    ``lifetime`` seconds pass. A doctor that dies closes the pipe, so the peer never lingers."""
    import select

    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from std_msgs.msg import String

    print("IMPORTED", flush=True)

    def stdin_byte(wait: float) -> bytes | None:
        """A byte of stdin (b'' at its end), None when nothing came within ``wait`` s."""
        return os.read(0, 1) if select.select([0], [], [], wait)[0] else None

    byte = None
    while byte != b"\n":
        byte = stdin_byte(1.0)
        if byte == b"":
            return 0  # the doctor needs no round trip after all
    deadline = time.monotonic() + lifetime
    context = rclpy.Context()
    rclpy.init(context=context)
    node = Node("seqrank_doctor_peer", context=context, start_parameter_services=False, enable_rosout=False)
    qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
    publisher = node.create_publisher(String, base + "/pong", qos)
    node.create_subscription(String, base + "/ping", lambda m: publisher.publish(m), qos)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    print("READY", rclpy.get_rmw_implementation_identifier(), flush=True)
    try:
        while time.monotonic() < deadline and stdin_byte(0) != b"":
            executor.spin_once(timeout_sec=0.02)
    finally:
        executor.shutdown()
        node.destroy_node()
        _close_context(context)
    return 0


def _close_context(context: Any) -> None:
    """Shut down and destroy a context: only ``destroy`` removes Fast DDS's shared-memory files
    (``/dev/shm/fastrtps_*``), which a plain shutdown at exit leaves behind."""
    try:
        context.try_shutdown()
        context.destroy()
    except Exception:  # noqa: BLE001 -- a context that never initialised has nothing to free
        pass


if __name__ == "__main__":
    if len(sys.argv) != 4 or sys.argv[1] != "--dds-peer":
        sys.exit("usage: python -m seqrank_cli._doctor_ros --dds-peer TOPIC_BASE SECONDS (the doctor's peer)")
    sys.exit(_dds_peer_main(sys.argv[2], float(sys.argv[3])))
