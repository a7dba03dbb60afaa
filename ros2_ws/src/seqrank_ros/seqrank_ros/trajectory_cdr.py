"""A JointTrajectory read straight from its CDR bytes with numpy (the sim), and written straight
to them (the motion node): the trajectory topic's two ends.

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


def _string(text: str) -> bytes:
    """A CDR string's bytes (4-aligned): its length with the NUL, the text, the NUL."""
    data = text.encode("utf-8") + b"\x00"
    return _U32.pack(len(data)) + data


def encode(stamp: tuple[int, int], joint_names: list[str], t: np.ndarray, q: np.ndarray,
           qd: np.ndarray | None = None, frame_id: str = "") -> bytes:
    """The little-endian CDR bytes of the JointTrajectory with this header stamp (sec, nanosec),
    joint names and points (times from start ``t`` in s, positions ``q`` (N, J), velocities
    ``qd`` (N, J) or None; no accelerations or efforts), in a few numpy writes instead of a
    Python object per point. rclpy (Fast CDR, what every subscriber's rmw reads with) reads
    them back as that very message (tests/ros/test_trajectory_cdr.py); they are rclpy's
    ``serialize_message`` bytes but for padding, which Fast CDR leaves uninitialised and this
    zeroes, and that buffer's unused tail. ``Publisher.publish`` sends bytes as they are.

    Each point's time is rounded to the nanosecond once, as ``conversions`` rounds a Duration."""
    t = np.asarray(t, dtype=np.float64)
    q = np.ascontiguousarray(q, dtype=np.float64)
    if q.ndim != 2 or len(q) != len(t):
        raise ValueError(f"q must be ({len(t)}, joints), got shape {q.shape}")
    joints = q.shape[1]
    qd = None if qd is None else np.ascontiguousarray(qd, dtype=np.float64).reshape(len(t), joints)
    out = [_CDR_LE + b"\x00\x00", _TIME.pack(int(stamp[0]), int(stamp[1]))]
    o = 12

    def put(data: bytes) -> None:  # 4-aligned (a count, or a string's length and bytes)
        nonlocal o
        o2 = _align(o, 4)
        out.append(b"\x00" * (o2 - o) + data)
        o = o2 + len(data)

    put(_string(frame_id))
    put(_U32.pack(len(joint_names)))
    for name in joint_names:
        put(_string(name))
    put(_U32.pack(len(t)))
    if len(t):
        counts = [joints, joints if qd is not None else 0, 0, 0]
        ns = np.round(t * 1e9).astype(np.int64)
        # As the decoder reads them: a point that is 0 mod 8 bytes long leaves the next one at
        # its own alignment, so from the first such point on, one layout repeats; before it,
        # at most one point of another; if neither is, two points alternate (their sum is).
        first, end0 = _layout(o, counts)
        head, period = [], [(first, o, end0)]
        if (end0 - o) % 8 and len(t) > 1:
            second, end1 = _layout(end0, counts)
            if (end1 - end0) % 8 == 0:
                head, period = [(first, o, end0)], [(second, end0, end1)]
            else:
                period = [(first, o, end0), (second, end0, end1)]
        i = len(head)
        if head:
            out.append(_records(head, [slice(0, 1)], counts, q, qd, ns))
        step = len(period)
        body = _records(period, [slice(i + k, None, step) for k in range(step)], counts, q, qd, ns)
        size = period[-1][2] - period[0][1]
        if step == 2 and (len(t) - i) % 2:  # the last record's second point is not in the message
            body = body[: len(body) - size + (period[0][2] - period[0][1])]
        out.append(body)
    return b"".join(out)


def _records(layouts, rows: list[slice], counts: list[int], q: np.ndarray, qd: np.ndarray | None,
             ns: np.ndarray) -> bytes:
    """Points as structured records, each the points of ``layouts`` ((fields, start, end) as
    ``_layout`` gives them, one after the other) in turn: point j of every record is rows
    ``rows[j]`` of the arrays (its field names end in j)."""
    base = layouts[0][1]
    fields = [(f"{name}{j}", fmt, off - base) for j, (layout, _start, _end) in enumerate(layouts)
              for name, fmt, off in layout]
    dtype = np.dtype({"names": [f[0] for f in fields], "formats": [f[1] for f in fields],
                      "offsets": [f[2] for f in fields], "itemsize": layouts[-1][2] - base})
    n = len(ns[rows[0]])
    rec = np.zeros(n, dtype=dtype)
    for k, sl in enumerate(rows):
        m = len(ns[sl])
        rec[f"c0{k}"][:m] = counts[0]
        rec[f"c1{k}"][:m] = counts[1]
        if counts[0]:
            rec[f"q{k}"][:m] = q[sl]
        if counts[1]:
            rec[f"v{k}"][:m] = qd[sl]
        rec[f"s{k}"][:m] = ns[sl] // 1_000_000_000
        rec[f"n{k}"][:m] = ns[sl] % 1_000_000_000
    return rec.tobytes()


def _layout(o: int, counts: list[int]) -> tuple[list[tuple[str, object, int]], int]:
    """The fields of one point at offset ``o`` with these sequence counts (positions,
    velocities, accelerations, effort), each at its offset, and where the point ends.
    The accelerations' and efforts' counts (always 0 here) are left out: the records are zeroed."""
    fields: list[tuple[str, object, int]] = []
    for j, c in enumerate(counts):
        o = _align(o, 4)
        if j < 2:
            fields.append((f"c{j}", "<u4", o))
        o += 4
        if c:
            o = _align(o, 8)
            fields.append(("qv"[j], ("<f8", (c,)), o))
            o += 8 * c
    o = _align(o, 4)
    fields += [("s", "<i4", o), ("n", "<u4", o + 4)]
    return fields, o + 8

