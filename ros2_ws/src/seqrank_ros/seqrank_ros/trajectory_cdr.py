"""A JointTrajectory read straight from its CDR bytes with numpy: the sim's trajectory topic.

rclpy's ``deserialize_message`` builds one Python object per point (1.55 ms for a push's 350
points, docs/benchmarks.md), and the sim then copies them into arrays. The sim's subscription is
raw (``create_subscription(..., raw=True)``) and ``decode`` reads the arrays at once when every
point has the same number of positions, velocities, accelerations and efforts (what any
trajectory client sends), in little-endian CDR (encapsulation 0x0001, what Fast DDS and Cyclone
DDS send for ROS 2 types). For anything else it returns None and the sim deserialises the
message with rclpy as before, so every message rclpy reads is read the same (tests/ros/
test_trajectory_cdr.py holds the two equal).

CDR (OMG CDR 1, as rmw sends ROS 2 messages): offsets count from the payload, after the 4-byte
encapsulation header; each primitive is aligned to its size (8 for float64); a string is a
uint32 length (with its terminating NUL) and its bytes; a sequence is a uint32 count and its
elements.
"""

from __future__ import annotations

import struct
from typing import NamedTuple

import numpy as np

_CDR_LE = b"\x00\x01"
_U32 = struct.Struct("<I")
_TIME = struct.Struct("<iI")


class Decoded(NamedTuple):
    stamp: tuple[int, int]  #: header.stamp (sec, nanosec)
    joint_names: list[str]
    time_from_start: np.ndarray  #: (N,) seconds
    positions: np.ndarray  #: (N, J)
    velocities: np.ndarray  #: (N, J), or (N, 0) when no point carries them


def _align(o: int, n: int) -> int:
    return o + (-(o - 4)) % n


def _point(raw: bytes, o: int) -> tuple[list[int], list[int], list[int], int, int]:
    """One JointTrajectoryPoint at offset ``o``: its 4 sequence counts (positions, velocities,
    accelerations, effort), where each count is, where each one's values start, where its
    time_from_start is, and where the point ends."""
    counts, count_at, values_at = [], [], []
    for _ in range(4):
        o = _align(o, 4)
        (c,) = _U32.unpack_from(raw, o)
        count_at.append(o)
        o += 4
        if c:
            o = _align(o, 8)
        counts.append(c)
        values_at.append(o)
        o += 8 * c
    o = _align(o, 4)
    return counts, count_at, values_at, o, o + 8


def decode(raw: bytes, max_points: int) -> Decoded | None:
    """The trajectory's header stamp, joint names and arrays, or None when rclpy must read it
    (not little-endian CDR, points of different shapes, more than ``max_points`` points, or
    bytes that do not parse)."""
    try:
        return _decode(bytes(raw), max_points)
    except (struct.error, IndexError, UnicodeDecodeError, ValueError):
        return None


def _decode(raw: bytes, max_points: int) -> Decoded | None:
    if raw[:2] != _CDR_LE:
        return None
    o = 4
    sec, nsec = _TIME.unpack_from(raw, o)
    o += 8
    (n,) = _U32.unpack_from(raw, o)  # header.frame_id
    o += 4 + n
    o = _align(o, 4)
    (count,) = _U32.unpack_from(raw, o)
    o += 4
    if count > 64:
        return None
    names = []
    for _ in range(count):
        o = _align(o, 4)
        (n,) = _U32.unpack_from(raw, o)
        o += 4
        if n < 1 or raw[o + n - 1] != 0:
            return None
        names.append(raw[o:o + n - 1].decode("utf-8"))
        o += n
    o = _align(o, 4)
    (npts,) = _U32.unpack_from(raw, o)
    o += 4
    if npts > max_points:
        return None
    if npts == 0:
        return Decoded((sec, nsec), names, np.empty(0), np.empty((0, 0)), np.empty((0, 0)))
    first = _point(raw, o)
    counts = first[0]
    if counts[1] not in (0, counts[0]):
        return None
    # Each point is 4 or 0 mod 8 bytes long, so from the first point of 0 mod 8 on (or over
    # pairs of points that are) every point lies at the same alignment: one structured view.
    head: list = []  # points read one by one before the repeating ones
    if first[4] - o & 7 == 0 or npts == 1:
        period_layouts = [first]
    else:
        second = _point(raw, first[4])
        if second[0] != counts:
            return None
        if second[4] - first[4] & 7 == 0:
            head, period_layouts = [first], [second]
        else:
            period_layouts = [first, second]
    base = head[-1][4] if head else o
    period = period_layouts[-1][4] - base
    step = len(period_layouts)
    fields: list[tuple[str, object, int]] = []
    for k, (_c, count_at, values_at, time_at, _end) in enumerate(period_layouts):
        fields += [(f"c{k}{j}", "<u4", count_at[j] - base) for j in range(4)]
        fields += [(f"v{k}{j}", ("<f8", (counts[j],)), values_at[j] - base) for j in (0, 1) if counts[j]]
        fields += [(f"s{k}", "<i4", time_at - base), (f"n{k}", "<u4", time_at + 4 - base)]
    dtype = np.dtype({"names": [f[0] for f in fields], "formats": [f[1] for f in fields],
                      "offsets": [f[2] for f in fields], "itemsize": period})
    h = len(head)
    full, rest = divmod(npts - h, step)
    view = np.frombuffer(raw, dtype=dtype, count=full, offset=base)
    for k in range(step):
        for j in range(4):
            if not np.all(view[f"c{k}{j}"] == counts[j]):
                return None
    joints = counts[0]
    t = np.empty(npts)
    q = np.empty((npts, joints))
    qd = np.empty((npts, counts[1]))
    for k in range(step):
        rows = slice(h + k, h + full * step, step)
        t[rows] = view[f"s{k}"] + view[f"n{k}"] * 1e-9
        if joints:
            q[rows] = view[f"v{k}0"]
        if counts[1]:
            qd[rows] = view[f"v{k}1"]
    singles = [(0, p) for p in head]
    if rest:  # an odd count over pairs: the last point has the first one's layout, one period on
        last = _point(raw, base + full * period)
        if last[0] != counts:
            return None
        singles.append((npts - 1, last))
    for i, (_c, _count_at, values_at, time_at, _end) in singles:
        sec_i, nsec_i = _TIME.unpack_from(raw, time_at)
        t[i] = sec_i + nsec_i * 1e-9
        if joints:
            q[i] = np.frombuffer(raw, "<f8", joints, values_at[0])
        if counts[1]:
            qd[i] = np.frombuffer(raw, "<f8", counts[1], values_at[1])
    return Decoded((sec, nsec), names, t, q, qd)
