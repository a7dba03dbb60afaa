"""Shared pytest set-up.

ROS tests run in their own DDS domain (a ROS_DOMAIN_ID picked per test session) and discover
peers on this host only, so parallel runs and other sessions on the machine do not cross-talk.
"""

from __future__ import annotations

import atexit
import ctypes
import os
import random
import shutil
import tempfile

import pytest

from tests import processes

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

# Set before anything imports rclpy; child processes inherit it.
os.environ.setdefault("ROS_DOMAIN_ID", str(random.Random(os.getpid()).randint(1, 100)))
os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
os.environ.setdefault("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp")
os.environ.setdefault("MUJOCO_GL", "osmesa")
os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")
# Durable node state (policy checkpoints, label store) never goes to the user's real data folder:
# forced, not setdefault, so a shell that points SEQRANK_DATA_DIR at a robot's data is safe.
_DATA_DIR = tempfile.mkdtemp(prefix="seqrank-test-data-")
os.environ["SEQRANK_DATA_DIR"] = _DATA_DIR
atexit.register(shutil.rmtree, _DATA_DIR, ignore_errors=True)


# Property tests: the default run draws the same examples every time (a reproducible CI);
# SEQRANK_HYPOTHESIS=explore draws new ones on each run (the slow fuzz variants always do).
from hypothesis import settings as _hypothesis_settings  # noqa: E402

_hypothesis_settings.register_profile("reproducible", derandomize=True)
_hypothesis_settings.register_profile("explore", derandomize=False)
_hypothesis_settings.load_profile(os.environ.get("SEQRANK_HYPOTHESIS", "reproducible"))


def _clean_zombie_shared_memory() -> None:
    """Fast DDS's zombie shared memory (``seqrank_ros.shared_memory.clean_zombies``): the ports
    and segments that dead processes left in /dev/shm (nodes this suite SIGKILLs, crashed runs)
    slow the delivery on this host: with 1,461 files left by earlier runs and experiments, 40
    joint states took a test 9.6 s instead of well under 1 s, and a probe saw an arm's state
    seconds late, so that a real-time stop test failed in a full run. Run before the tests and
    after them; without the ROS workspace or the tool it changes nothing."""
    try:
        from seqrank_ros.shared_memory import clean_zombies
    except ImportError:
        return
    clean_zombies(timeout=120)


def pytest_sessionstart(session) -> None:
    _clean_zombie_shared_memory()


def _ros_available() -> str | None:
    try:
        import rclpy  # noqa: F401
        import seqrank_interfaces.msg  # noqa: F401
    except ImportError as exc:  # pragma: no cover - depends on the shell
        return f"ROS workspace not importable ({exc}); run `./setup.sh && source env.sh`"
    return None


@pytest.fixture(scope="session")
def ros_env() -> dict[str, str]:
    """The environment for ROS child processes; skips (fails under CI) without a built workspace."""
    problem = _ros_available()
    if problem:
        if os.environ.get("CI"):
            pytest.fail(problem)
        pytest.skip(problem)
    return dict(os.environ)


# ---------------------------------------------------------------------------- no process left behind
#: Seconds a process the test left running gets to finish exiting before it is killed.
LEFTOVER_GRACE = 10.0
_PR_SET_CHILD_SUBREAPER = 36


def _become_subreaper() -> bool:
    """Make this pytest process the reaper of its orphaned descendants (Linux prctl): a child
    that dies leaving a grandchild running (a benchmark killed on its timeout, its player still
    up) re-parents the grandchild to pytest instead of init, so the checks below still see it."""
    try:
        return ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_CHILD_SUBREAPER, 1, 0, 0, 0) == 0
    except (OSError, AttributeError):  # pragma: no cover - not Linux
        return False


_SUBREAPER = _become_subreaper()
_BEFORE_CALL = pytest.StashKey[dict]()  # descendants alive when the test body started
_CALL_FAILED = pytest.StashKey[bool]()
_WATCHDOG = pytest.StashKey[str]()  # what the watchdog killed, if it fired


#: Seconds before pytest's faulthandler_timeout ends the run (os._exit: no teardown runs then)
#: at which the hung test's processes are killed instead, which also unblocks a test waiting on one.
TIMEOUT_MARGIN = 10.0


@pytest.hookimpl(wrapper=True)
def pytest_runtest_protocol(item, nextitem):
    """A watchdog per test, just ahead of faulthandler_timeout: a hung test's processes (and what
    they started) are killed while teardown can still report it, not left orphaned by the exit."""
    import threading

    try:
        timeout = float(item.config.getini("faulthandler_timeout") or 0)
    except (ValueError, KeyError):
        timeout = 0.0
    before = processes.descendants()
    watchdog = None
    if timeout > TIMEOUT_MARGIN:
        def kill_new() -> None:
            born = {k: v for k, v in processes.descendants().items() if k not in before}
            if born:
                item.stash[_WATCHDOG] = (f"still running after {timeout - TIMEOUT_MARGIN:.0f} s (hung): its "
                                         f"processes were killed:\n{processes.describe(born)}")
                processes.kill_all(born)

        watchdog = threading.Timer(timeout - TIMEOUT_MARGIN, kill_new)
        watchdog.daemon = True
        watchdog.start()
    try:
        return (yield)
    finally:
        if watchdog is not None:
            watchdog.cancel()


@pytest.hookimpl(wrapper=True)
def pytest_runtest_call(item):
    # Processes alive before the test body ran: the ones a module- or class-scoped fixture
    # started belong to that fixture, not to this test.
    item.stash[_BEFORE_CALL] = processes.descendants()
    return (yield)


@pytest.hookimpl(wrapper=True)
def pytest_runtest_teardown(item, nextitem):
    """Kill what the test body started and left running once its fixtures are torn down; a test
    that passed but leaked a process errors at teardown (a failed one is reported already)."""
    try:
        return (yield)
    finally:
        hung = item.stash.get(_WATCHDOG, None)
        if hung is not None:
            raise AssertionError(f"the test was {hung}")
        before = item.stash.get(_BEFORE_CALL, None)
        if before is not None:
            born = {k: v for k, v in processes.descendants().items() if k not in before}
            left = processes.wait_gone(born, LEFTOVER_GRACE) if born else {}
            if left:
                processes.kill_all(left)
                if not item.stash.get(_CALL_FAILED, False):
                    raise AssertionError(f"the test left {len(left)} process(es) running after its teardown "
                                         f"(killed now):\n{processes.describe(left)}")


@pytest.hookimpl(wrapper=True)
def pytest_runtest_makereport(item, call):
    report = yield
    if report.when == "call" and report.failed:
        item.stash[_CALL_FAILED] = True
    return report


def pytest_sessionfinish(session, exitstatus):
    """Fail the run when a process the session started is still alive at its end (then kill it):
    a hung node or player must not outlive the run that started it. Then the shared memory the
    run's killed nodes left goes (``_clean_zombie_shared_memory``)."""
    left = processes.wait_gone(processes.descendants(), LEFTOVER_GRACE)
    processes.kill_all(left)
    _clean_zombie_shared_memory()
    if not left:
        return
    text = (f"{len(left)} process(es) started by this test session were still running at its end "
            f"(killed now):\n{processes.describe(left)}")
    reporter = session.config.pluginmanager.get_plugin("terminalreporter")
    if reporter is not None:
        reporter.ensure_newline()
        reporter.write_sep("=", "processes left running", red=True)
        reporter.write_line(text)
    else:  # pragma: no cover
        print(text)
    if session.exitstatus == pytest.ExitCode.OK:
        session.exitstatus = pytest.ExitCode.TESTS_FAILED
