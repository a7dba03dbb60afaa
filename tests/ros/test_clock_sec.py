"""A node clock's time and a message's stamp, in seconds, compare equal when they are the same
time (``seqrank_ros.conversions.clock_sec`` against ``time_to_sec``)."""

from __future__ import annotations

import numpy as np


def test_a_stamp_at_the_clocks_time_compares_equal_to_it(ros_env) -> None:
    from builtin_interfaces.msg import Time as TimeMsg
    from rclpy.clock import ROSClock
    from rclpy.time import Time

    from seqrank_ros.conversions import clock_sec, sec_to_time, time_to_sec

    clock = ROSClock()
    clock._set_ros_time_is_active(True)
    rng = np.random.default_rng(0)
    # Sim times as the sim stamps them (whole 4 ms steps), and arbitrary nanoseconds.
    times = [sec_to_time(round(k) * 0.004) for k in rng.integers(0, 10**7, 2000)]
    times += [TimeMsg(sec=int(s), nanosec=int(n)) for s, n in zip(rng.integers(0, 10**6, 2000),
                                                                  rng.integers(0, 10**9, 2000))]
    naive_differs = 0
    for stamp in times:
        ns = stamp.sec * 1_000_000_000 + stamp.nanosec
        clock.set_ros_time_override(Time(nanoseconds=ns))
        assert clock_sec(clock) == time_to_sec(stamp), (stamp, clock_sec(clock), time_to_sec(stamp))
        naive_differs += clock.now().nanoseconds * 1e-9 != time_to_sec(stamp)
    # The formula it replaced rounds differently for a good share of them (13.872 s was one).
    assert naive_differs > 100, naive_differs
    clock.set_ros_time_override(Time(nanoseconds=13_872_000_000))
    assert 13_872_000_000 * 1e-9 > time_to_sec(TimeMsg(sec=13, nanosec=872_000_000)) == clock_sec(clock)
