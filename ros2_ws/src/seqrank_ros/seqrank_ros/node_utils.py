"""Pieces every node shares: the Jazzy main() boilerplate, latched and stream QoS and /diagnostics."""

from __future__ import annotations

import math
import os
import sys
import traceback
from typing import Callable

import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor, SingleThreadedExecutor
from rclpy.clock import Clock, ClockType
from rclpy.action import ActionClient
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

#: Exceptions that escaped a callback of this process's node: [count, last one] (see run_node).
CALLBACK_ERRORS: list = [0, ""]


class RaceFreeActionClient(ActionClient):
    """rclpy's ActionClient without its send/receive race (ros2/rclpy#1123; fixed upstream by
    a lock in #1308, later than the rclpy here).

    ``send_goal_async`` sends the request and only then records its sequence number. An executor
    thread that takes the response in between finds no such request, logs "Ignoring unexpected
    goal response" and drops it: the goal's future never completes. The policy node sends goals
    from its own thread, so under `seqrank up` this cost two episodes in one 100 s run, 10 s
    each. Here sending and recording happen under one lock, and handling a response takes it too.
    The same holds for result and cancel requests."""

    def __init__(self, *args, **kwargs) -> None:  # noqa: ANN002, ANN003
        import threading

        self._race_lock = threading.RLock()
        super().__init__(*args, **kwargs)

    def send_goal_async(self, *args, **kwargs):  # noqa: ANN002, ANN003, ANN201
        with self._race_lock:
            return super().send_goal_async(*args, **kwargs)

    def _get_result_async(self, goal_handle):  # noqa: ANN001, ANN201
        with self._race_lock:
            return super()._get_result_async(goal_handle)

    def _cancel_goal_async(self, goal_handle):  # noqa: ANN001, ANN201
        with self._race_lock:
            return super()._cancel_goal_async(goal_handle)

    async def execute(self, taken_data):  # noqa: ANN001, ANN201
        with self._race_lock:
            return await super().execute(taken_data)


#: Reliable + transient local, depth 1: what ROS calls a latched topic.
LATCHED = QoSProfile(depth=1, history=HistoryPolicy.KEEP_LAST,
                     reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)

#: Seconds of a stream that a publisher's history holds (:func:`stream_qos`).
STREAM_COVER_S = 5.0


def stream_qos(rate_hz: float, cover_s: float = STREAM_COVER_S) -> QoSProfile:
    """Reliable KEEP_LAST QoS for a topic published at ``rate_hz``, its depth ``cover_s`` seconds.

    A reliable KEEP_LAST writer never blocks: once its history is full it overwrites the oldest
    sample, acknowledged or not. A subscriber that stalls longer than the history lasts (the
    recorder on a starved core) then loses samples for good; 52 of 250 Hz /clock were lost that
    way in 10 minutes with a depth of 100 (0.4 s). A depth of a few seconds of the stream costs
    little memory (5,000 JointState samples are about 1 MB) and covers the stalls a busy 2-core
    machine has (docs/bags.md)."""
    if not (math.isfinite(rate_hz) and rate_hz > 0):
        raise ValueError(f"rate_hz must be finite and > 0, got {rate_hz!r}")
    return QoSProfile(depth=max(10, math.ceil(rate_hz * cover_s)), history=HistoryPolicy.KEEP_LAST,
                      reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)


def create_wall_timer(node: Node, period: float, callback: Callable[[], None]):
    """A timer of ``node`` on the steady (wall) clock, also under ``use_sim_time``: a timer on
    the node clock fires on every /clock message of a sim running far faster than real time
    (up to the sim's publish cap, 50 to 100 a wall second), and never while no /clock comes."""
    return node.create_timer(period, callback, clock=Clock(clock_type=ClockType.STEADY_TIME))


class Diagnostics:
    """Publishes one DiagnosticStatus on /diagnostics at 1 Hz (wall clock).

    ``fill()`` returns (level, message, {key: value}); levels are DiagnosticStatus.OK/WARN/ERROR.
    """

    def __init__(self, node: Node, fill: Callable[[], tuple[int, str, dict[str, object]]],
                 period: float = 1.0) -> None:
        self._node = node
        self._fill = fill
        self._pub = node.create_publisher(DiagnosticArray, "/diagnostics", 10)
        # 1 Hz of wall time even under use_sim_time: a sim running 50x faster than real time
        # must not flood /diagnostics (the node clock still stamps the messages).
        self._timer = create_wall_timer(node, period, self._publish)

    def _publish(self) -> None:
        try:
            level, message, values = self._fill()
        except Exception as exc:  # a diagnostics bug must not take the node down
            level, message, values = DiagnosticStatus.ERROR, f"diagnostics failed: {exc}", {}
        if CALLBACK_ERRORS[0]:  # a bug the node survived (run_node) stays an error until restart
            level, message = DiagnosticStatus.ERROR, f"{message}; {CALLBACK_ERRORS[0]} callback exception(s)"
            values = {**values, "callback_errors": CALLBACK_ERRORS[0], "last_callback_error": CALLBACK_ERRORS[1]}
        status = DiagnosticStatus(level=level if isinstance(level, bytes) else bytes([level]), name=self._node.get_fully_qualified_name(),
                                  message=message, hardware_id="seqrank-ur5",
                                  values=[KeyValue(key=k, value=str(v)) for k, v in values.items()])
        msg = DiagnosticArray(status=[status])
        msg.header.stamp = self._node.get_clock().now().to_msg()
        self._pub.publish(msg)


def spin_guarded(executor, node: Node) -> None:
    """``executor.spin()``, surviving an exception that escapes a callback.

    rclpy re-raises a callback's exception out of ``spin()`` (executors.py), which would end the
    process, and with it the node's in-memory state, over one message a callback failed to
    refuse. Each such exception is logged with its traceback (at most one a second) and counted;
    /diagnostics reports ERROR from then on, so the bug stays visible and gets fixed at its
    callback. Callbacks still refuse bad input themselves (seqrank_ros.validation): a service
    callback that raises sends no response at all.
    """
    while rclpy.ok():
        try:
            executor.spin()
            return
        except (KeyboardInterrupt, ExternalShutdownException):
            raise
        except Exception as exc:  # noqa: BLE001 - logged, counted and reported, see above
            CALLBACK_ERRORS[0] += 1
            CALLBACK_ERRORS[1] = f"{type(exc).__name__}: {exc}"[:500]
            node.get_logger().error(f"unhandled exception in a callback ({CALLBACK_ERRORS[0]} so far); "
                                    f"the node keeps running:\n{traceback.format_exc()}",
                                    throttle_duration_sec=1.0)


def shutdown_rclpy() -> None:
    """``rclpy.try_shutdown()``, tolerating a concurrent shutdown by rclpy's signal handler.

    On SIGINT/SIGTERM rclpy shuts its contexts down from its own thread while the main thread
    unwinds; an ``if rclpy.ok(): rclpy.shutdown()`` racing it raised RCLError ("rcl_shutdown
    already called") and turned a clean Ctrl-C into exit code 1 on a loaded machine.
    """
    from rclpy._rclpy_pybind11 import RCLError

    try:
        rclpy.try_shutdown()
    except RCLError:
        if rclpy.ok():  # not the race above: a real failure
            raise


def stopped_by_signal(exc: BaseException) -> bool:
    """Whether ``exc`` is rcl refusing work because Ctrl-C/SIGTERM already shut the context down
    (a signal landing while a node starts, before it spins): a clean stop, not a failure."""
    from rclpy._rclpy_pybind11 import RCLError

    return isinstance(exc, RCLError) and not rclpy.ok()


#: Seconds a node process may take, once its node is closed, to destroy it, shut rclpy down and
#: exit before the exit watchdog ends it (see arm_exit_watchdog).
EXIT_TIMEOUT = 10.0


def arm_exit_watchdog(timeout: float | None = None) -> None:
    """End this process ``timeout`` s from now, with every thread's traceback on stderr and exit
    code 1, unless it has exited by then: for a process that is going away anyway (its node
    closed, its files written).

    Destroying the last node of a context deletes Fast DDS's participant, and that can deadlock
    for good in this stack (Fast DDS 2.14.5, rmw_fastrtps, Jazzy wheels). Caught live in a test
    process under load (gdb): the main thread, in rcl_node_fini -> rmw destroy_participant ->
    ``DomainParticipant::set_listener``, spun on the CPU holding a mutex (its owner) that a UDP
    receive thread waited for inside ``onWriterDiscovery`` (a peer's writer going away), i.e.
    waiting for a discovery callback that could not finish. A discovery callback in flight as
    the participant goes is enough: a node and its peers stopping together, as at the end of a
    test or of a bag playback. faulthandler's watchdog is a C thread: it fires although the
    stuck main thread holds the GIL.
    """
    import faulthandler

    faulthandler.dump_traceback_later(EXIT_TIMEOUT if timeout is None else timeout, exit=True)


#: Executors ``run_node`` can spin a node with (``executor=``, or the SEQRANK_EXECUTOR variable).
EXECUTORS = ("events", "single", "multi")


def make_executor(kind: str | None = None, threads: int = 1):
    """The executor ``run_node`` spins a node with: ``kind``, or by default ``multi`` for a node
    that asks for more than one thread and ``events`` for the others.

    ``events`` is rclpy's EventsExecutor (``rclpy.experimental``, in C++): one thread, callbacks
    dispatched as their events arrive, with no wait set rebuilt per callback. Measured here
    (tests/benchmarks/bench_executors.py: one node taking JointState and Clock messages at 1,000
    a second from another process): 0.17 ms of the process's CPU per message, against 0.42 ms
    with rclpy's SingleThreadedExecutor and 0.88 ms with its MultiThreadedExecutor (4 threads);
    docs/benchmarks.md. ``single`` and
    ``multi`` (``threads`` threads) are rclpy's Python executors. ``SEQRANK_EXECUTOR=single`` in
    the environment spins every node that would take ``events`` with rclpy's SingleThreadedExecutor
    instead: the way back should the experimental executor misbehave on another machine.
    """
    if kind is None:
        kind = "multi" if threads > 1 else "events"
    if kind not in EXECUTORS:
        raise ValueError(f"executor must be one of {EXECUTORS}, got {kind!r}")
    override = os.environ.get("SEQRANK_EXECUTOR", "")
    if override not in ("", "events", "single"):
        raise ValueError(f"SEQRANK_EXECUTOR must be 'events' or 'single', got {override!r}")
    if kind == "events" and override == "single":
        kind = "single"
    if kind == "events":
        from rclpy.experimental import EventsExecutor

        return EventsExecutor()
    if kind == "multi" and threads > 1:
        return MultiThreadedExecutor(num_threads=threads)
    return SingleThreadedExecutor()


def _spin(executor, node: Node) -> None:
    """Spin until shutdown. The EventsExecutor is spun one ``spin_once`` at a time: its
    ``spin()`` in this rclpy (7.1.6) never answered a service request (measured: a Trigger
    service under ``spin()`` took requests and sent no response, under ``spin_once`` in a loop it
    answered at once)."""
    if type(executor).__name__ == "EventsExecutor":
        _spin_until(executor, node, lambda: False)
    else:
        spin_guarded(executor, node)


class InThread:
    """``await InThread(fn, *args)``: ``fn(*args)`` in a thread of its own, awaited by a coroutine
    callback without holding the executor.

    A node on one executor thread (the EventsExecutor) cannot block in a callback that waits for
    other messages (the motion node's push waits for the arm's joint states). Its callback is
    a coroutine instead, and awaits the call here; each time the executor resumes it, it waits at
    most ``poll_s`` for the thread (GIL released) before it yields the executor back to the
    node's other callbacks. (The executors resume a yielded coroutine at once, with no wake-up
    of their own: without the bounded wait it would spin a core, as a bare ``await`` on an rclpy
    Future did, measured at 1.0 CPU second per second of waiting.) The call's exception, if any,
    is raised in the coroutine.
    """

    def __init__(self, fn: Callable, *args, poll_s: float = 0.001, name: str = "in_thread") -> None:
        import threading

        self._fn, self._args, self._poll_s = fn, args, poll_s
        self._done = threading.Event()
        self._result = self._error = None
        threading.Thread(target=self._run, name=name, daemon=True).start()

    def _run(self) -> None:
        try:
            self._result = self._fn(*self._args)
        except BaseException as exc:  # noqa: BLE001 - handed to the awaiting coroutine
            self._error = exc
        finally:
            self._done.set()

    def __await__(self):
        while not self._done.wait(self._poll_s):
            yield
        if self._error is not None:
            raise self._error
        return self._result


def run_node(factory: Callable[[], Node], threads: int = 1, args: list[str] | None = None,
             drain_s: float = 0.0, executor: str | None = None) -> int:
    """rclpy.init / spin / destroy / shutdown, with Ctrl-C and external shutdown handled.

    ``executor`` (:func:`make_executor`): ``events`` by default, rclpy's EventsExecutor, the
    cheapest per callback, which matters for nodes that take hundreds of messages a second; with
    ``threads > 1`` rclpy's MultiThreadedExecutor (``multi``), for a node whose callbacks block
    (the console's). A node on the EventsExecutor that must wait inside a callback awaits
    :class:`InThread` instead (the motion node).

    ``drain_s > 0`` (the recorder): on SIGINT/SIGTERM the node first takes, for at most
    ``drain_s`` seconds, the messages DDS has already received and acknowledged for it, until
    ``node.progress()`` stops moving over :data:`DRAIN_IDLE_SPINS` spins in a row, each
    waiting up to 50 ms for work (counted in spins, not in wall time: a loaded machine that
    deschedules the process for a while does not end the drain, whose messages are still there
    when it runs again; a 0.3 s quiet window did, and lost 4,178 of 9,000 acknowledged messages
    beside two test suites and a soak); only then is it closed. rclpy's own signal handler would
    shut the context down at once and lose them: a reliable subscriber that lags its publishers
    holds up to its queue depth of acknowledged samples. A second signal stops the drain.

    In a node process (``factory`` defined by the program's main module: ``python -m
    seqrank_ros.nodes.policy_node``, as the launcher runs every node) a clean stop ends the
    process at once (:func:`end_node_process`), skipping the interpreter's own finalization.
    """
    if drain_s > 0:
        return end_node_process(factory, _run_draining(factory, threads, args, drain_s, executor))
    rclpy.init(args=args if args is not None else sys.argv)
    node = spinner = None
    try:
        node = factory()
        spinner = make_executor(executor, threads)
        spinner.add_node(node)
        _spin(spinner, node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except RuntimeError as exc:  # RCLError is a RuntimeError
        if not stopped_by_signal(exc):
            raise
    finally:
        _finish(node, spinner)
    return end_node_process(factory, 0)


def end_node_process(factory: Callable[[], Node], code: int) -> int:
    """``code``, or, when ``factory`` was defined by the program's main module (this process
    exists to run that node), the end of the process with ``code`` at once (``os._exit``, after
    flushing stdout and stderr).

    Reached only after a clean stop: the node is closed (its files written) and rclpy is shut
    down, so nothing is lost by skipping the interpreter's finalization, and that finalization
    (garbage-collecting torch, MuJoCo and rclpy, tearing down their modules) is slow: measured
    under `seqrank up` on a busy 2-core machine, 3.6 to over 6 s per process after rclpy had shut
    down, all six nodes finalizing at once. The policy node overran the launcher's 8 s grace on
    Ctrl-C and was SIGKILLed in four runs of four (the preference node in three: it also waited
    for a reward-model training, see ``PreferenceService.close``); now all six end within 2 s."""
    if getattr(factory, "__module__", None) != "__main__":
        return code
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):  # closed or gone: nothing more to write there
            pass
    os._exit(code)


#: Seconds a stopping node process gives its executor's callbacks in flight to finish
#: (``Executor.shutdown``) before it destroys the node.
EXECUTOR_SHUTDOWN_S = 2.0


def _finish(node: Node | None, executor=None) -> None:
    """Close the node (its threads, its files), then release what it holds in the middleware:
    the executor first, then the node, then rclpy.

    The executor is shut down before the node is destroyed, and the node's action servers and
    clients are destroyed with it: while the executor still holds the node's entities, or an
    action server or client (which rclpy's ``destroy_node`` leaves) still holds the node,
    destroying the node only defers it, Fast DDS's participant is never deleted, and the process
    that then ends at once (:func:`end_node_process`) left its shared-memory segment and port in
    /dev/shm on every clean stop (10 segments after one `seqrank up`, removed only by the
    launcher's ``fastdds shm clean``; still 4 with the executor shut down first, and the motion and
    policy nodes, each alone, still left theirs). Released in this order, the participant goes
    and takes them (0 after `seqrank up` with the console)."""
    if node is not None:
        close = getattr(node, "close", None)
        if close is not None:
            close()  # the node's own threads stopped, its files (a bag) finished
    # From here on nothing is lost by ending the process: a middleware deadlock in the
    # teardown below must not leave it hanging (arm_exit_watchdog).
    arm_exit_watchdog()
    if executor is not None:
        executor.shutdown(timeout_sec=EXECUTOR_SHUTDOWN_S)
    if node is not None:
        # rclpy's destroy_node leaves the node's waitables (action servers and clients), and
        # each keeps the node, so the participant, alive as well.
        for waitable in list(node.waitables):
            destroy = getattr(waitable, "destroy", None)
            if destroy is not None:
                destroy()
        node.destroy_node()
    shutdown_rclpy()


#: Spins in a row without progress that end a drain (run_node's ``drain_s``).
DRAIN_IDLE_SPINS = 6


def _run_draining(factory: Callable[[], Node], threads: int, args: list[str] | None, drain_s: float,
                  kind: str | None = None) -> int:
    """run_node with our own SIGINT/SIGTERM handling and a drain before close (see run_node)."""
    import signal
    import threading
    import time

    from rclpy.signals import SignalHandlerOptions

    signals = [0]
    stop = threading.Event()

    def on_signal(_signum, _frame) -> None:
        signals[0] += 1
        stop.set()

    previous = {sig: signal.signal(sig, on_signal) for sig in (signal.SIGINT, signal.SIGTERM)}
    rclpy.init(args=args if args is not None else sys.argv, signal_handler_options=SignalHandlerOptions.NO)
    node = executor = None
    try:
        node = factory()
        executor = make_executor(kind, threads)
        executor.add_node(node)
        _spin_until(executor, node, stop.is_set)
        progress = getattr(node, "progress", None)
        if progress is not None and rclpy.ok():
            deadline, last, idle = time.monotonic() + drain_s, progress(), 0
            while signals[0] < 2 and rclpy.ok() and time.monotonic() < deadline:
                _spin_until(executor, node, lambda: True, timeout=0.05)
                value = progress()
                idle = 0 if value != last else idle + 1
                last = value
                if idle >= DRAIN_IDLE_SPINS:
                    break
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except RuntimeError as exc:  # RCLError is a RuntimeError
        if rclpy.ok():
            raise
    finally:
        try:
            _finish(node, executor)
        finally:
            for sig, handler in previous.items():
                signal.signal(sig, handler)
    return 0


def _spin_until(executor, node: Node, done: Callable[[], bool], timeout: float = 0.1) -> None:
    """``executor.spin_once`` until ``done()`` (checked after each), surviving callback
    exceptions as :func:`spin_guarded` does; ``done`` that is always true spins once."""
    while rclpy.ok():
        try:
            executor.spin_once(timeout_sec=timeout)
        except (KeyboardInterrupt, ExternalShutdownException):
            raise
        except Exception as exc:  # noqa: BLE001 - as spin_guarded
            CALLBACK_ERRORS[0] += 1
            CALLBACK_ERRORS[1] = f"{type(exc).__name__}: {exc}"[:500]
            node.get_logger().error(f"unhandled exception in a callback ({CALLBACK_ERRORS[0]} so far); "
                                    f"the node keeps running:\n{traceback.format_exc()}",
                                    throttle_duration_sec=1.0)
        if done():
            return
