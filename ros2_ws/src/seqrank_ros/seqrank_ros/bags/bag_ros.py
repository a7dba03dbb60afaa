"""The ROS side of bags: message definitions, message classes, QoS <-> rosbag2 YAML, flattening.

- :func:`message_definition` builds the ``ros2msg`` schema text rosbag2 stores: the type's
  ``.msg`` file, then every dependency once, each after a line of 80 ``=`` and ``MSG: pkg/Type``;
  the ``.msg`` files are found through the ament index (``AMENT_PREFIX_PATH``).
- :func:`qos_to_dict` / :func:`qos_from_offers` map between rclpy ``QoSProfile`` and rosbag2's
  ``offered_qos_profiles`` entries (metadata version 9: lower-case policy names).
"""

from __future__ import annotations

import array
import importlib
import os
from functools import lru_cache
from pathlib import Path
from typing import Any, Iterable

from rclpy.duration import Duration
from rclpy.qos import DurabilityPolicy, HistoryPolicy, LivelinessPolicy, QoSProfile, ReliabilityPolicy

from seqrank_ros.bags.bag_types import INFINITE_DURATION

__all__ = ["flatten_message", "message_class", "message_definition", "qos_from_offers", "qos_to_dict"]

_SEPARATOR = "=" * 80
_PRIMITIVES = {
    "bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16", "uint16", "int32",
    "uint32", "int64", "uint64", "string", "wstring",
}


def _split_type(type_name: str) -> tuple[str, str]:
    parts = type_name.split("/")
    if len(parts) == 3 and parts[1] == "msg":
        return parts[0], parts[2]
    if len(parts) == 2:
        return parts[0], parts[1]
    raise ValueError(f"not a message type name: {type_name!r} (expected pkg/msg/Type)")


@lru_cache(maxsize=None)
def _msg_file(package: str, name: str) -> Path:
    for prefix in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep):
        candidate = Path(prefix) / "share" / package / "msg" / f"{name}.msg"
        if candidate.is_file():
            return candidate
    raise FileNotFoundError(f"{package}/msg/{name}.msg not found under AMENT_PREFIX_PATH")


def _dependencies(package: str, text: str) -> list[tuple[str, str]]:
    """(package, Type) of every non-primitive field type of a .msg text, in order."""
    deps = []
    for raw in text.splitlines():
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        type_token = line.split(None, 1)[0]  # constants (NAME=value) have primitive types
        base = type_token.split("[", 1)[0].split("<=", 1)[0]
        if base in _PRIMITIVES:
            continue
        if "/" in base:
            dep_pkg, dep_name = base.split("/")[0], base.split("/")[-1]
        else:
            dep_pkg, dep_name = package, base
        deps.append((dep_pkg, dep_name))
    return deps


@lru_cache(maxsize=None)
def message_definition(type_name: str) -> str:
    """The full ``ros2msg`` definition of ``pkg/msg/Type`` with its dependencies (rosbag2-style)."""
    package, name = _split_type(type_name)
    root = _msg_file(package, name).read_text()
    parts, seen = [root.rstrip("\n")], {(package, name)}
    queue = _dependencies(package, root)
    while queue:
        dep = queue.pop(0)
        if dep in seen:
            continue
        seen.add(dep)
        text = _msg_file(*dep).read_text()
        parts.append(f"{_SEPARATOR}\nMSG: {dep[0]}/{dep[1]}\n{text.rstrip(chr(10))}")
        queue.extend(_dependencies(dep[0], text))
    return "\n".join(parts) + "\n"


def message_class(type_name: str) -> type:
    """The Python message class of ``pkg/msg/Type`` (imported on demand)."""
    package, name = _split_type(type_name)
    module = importlib.import_module(f"{package}.msg")
    try:
        return getattr(module, name)
    except AttributeError:
        raise ValueError(f"{package}.msg has no message {name}") from None


# ------------------------------------------------------------------ QoS
def _duration_dict(d: Duration) -> dict[str, int]:
    ns = int(d.nanoseconds)
    if ns <= 0 or ns >= 9223372036854775807:  # rmw reports "infinite" as 0 or INT64_MAX
        return dict(INFINITE_DURATION)
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def qos_to_dict(qos: QoSProfile) -> dict[str, Any]:
    """A publisher's QoS as a rosbag2 (metadata version 9) ``offered_qos_profiles`` entry."""
    return {
        "history": HistoryPolicy(qos.history).name.lower(),
        "depth": int(qos.depth),
        "reliability": ReliabilityPolicy(qos.reliability).name.lower(),
        "durability": DurabilityPolicy(qos.durability).name.lower(),
        "deadline": _duration_dict(qos.deadline),
        "lifespan": _duration_dict(qos.lifespan),
        "liveliness": LivelinessPolicy(qos.liveliness).name.lower(),
        "liveliness_lease_duration": _duration_dict(qos.liveliness_lease_duration),
        "avoid_ros_namespace_conventions": bool(qos.avoid_ros_namespace_conventions),
    }


def qos_from_offers(offers: Iterable[dict[str, Any]], depth: int = 100, latched_depth: int = 1) -> QoSProfile:
    """The QoS to subscribe to, or republish, a topic with these recorded offers.

    Transient local when any publisher offered it (latched topics stay latched; a republisher
    keeps ``latched_depth`` = 1 like a latch, a recorder asks for more so that a burst of a
    latched topic is not cut to its last message), reliable unless some publisher was best
    effort (a reliable reader would not match a best-effort writer).
    """
    offers = list(offers)
    latched = any(o.get("durability") == "transient_local" for o in offers)
    best_effort = any(o.get("reliability") == "best_effort" for o in offers)
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST, depth=latched_depth if latched else depth,
        reliability=ReliabilityPolicy.BEST_EFFORT if best_effort else ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)


# ------------------------------------------------------------------ CSV export
def flatten_message(msg: Any, prefix: str = "") -> dict[str, Any]:
    """A message as ``{"header.stamp.sec": 1, "position.0": 0.5, ...}`` (arrays indexed)."""
    out: dict[str, Any] = {}
    fields = getattr(msg, "get_fields_and_field_types", None)
    if fields is None:
        out[prefix.rstrip(".") or "data"] = msg
        return out
    for name in msg.get_fields_and_field_types():
        value = getattr(msg, name)
        key = f"{prefix}{name}"
        if hasattr(value, "get_fields_and_field_types"):
            out.update(flatten_message(value, key + "."))
        elif isinstance(value, (list, tuple, array.array)) or hasattr(value, "dtype"):
            for i, item in enumerate(value):
                if hasattr(item, "get_fields_and_field_types"):
                    out.update(flatten_message(item, f"{key}.{i}."))
                else:
                    out[f"{key}.{i}"] = item.item() if hasattr(item, "item") else item
        elif isinstance(value, bytes):
            out[key] = value.hex()
        else:
            out[key] = value
    return out
