"""Shared types of the bag modules: topics, messages, errors and rosbag2 constants."""

from __future__ import annotations

from dataclasses import dataclass

import yaml

__all__ = ["BagError", "BagMessage", "BagTopic", "TruncatedBagError", "parse_qos", "qos_profiles_yaml", "with_count"]

ROS_DISTRO = "jazzy"
METADATA_VERSION = 9  # rosbag2 on Jazzy
MCAP_MAGIC = b"\x89MCAP0\r\n"
#: A duration rosbag2 writes for "infinite" (INT64_MAX nanoseconds).
INFINITE_DURATION = {"sec": 9223372036, "nsec": 854775807}


class BagError(Exception):
    """A bag that cannot be read or written as asked."""


class TruncatedBagError(BagError):
    """A bag file ends before its footer (the recorder was killed); the intact part is readable
    with ``allow_truncated=True``."""


@dataclass(frozen=True)
class BagTopic:
    """One topic of a bag: what rosbag2 calls topic metadata."""

    name: str
    type: str  #: ``pkg/msg/Type``
    offered_qos_profiles: tuple[dict, ...] = ()  #: rosbag2 v9 dicts (see ``qos_profiles_yaml``)
    type_hash: str = ""  #: ``RIHS01_...`` where the publisher told it
    serialization_format: str = "cdr"
    message_count: int = 0

    def is_latched(self) -> bool:
        """Whether any recorded publisher offered transient-local durability."""
        return any(p.get("durability") == "transient_local" for p in self.offered_qos_profiles)

    def is_reliable(self) -> bool:
        """Whether every recorded publisher offered reliable delivery (default when unknown)."""
        return all(p.get("reliability") != "best_effort" for p in self.offered_qos_profiles)


@dataclass(frozen=True)
class BagMessage:
    """One recorded message: CDR bytes, receive time (``log_time``) and publish time (ns)."""

    topic: str
    data: bytes
    log_time: int
    publish_time: int


def qos_profiles_yaml(profiles: tuple[dict, ...] | list[dict]) -> str:
    """The ``offered_qos_profiles`` channel-metadata string (a YAML list, as rosbag2 writes)."""
    if not profiles:
        return ""
    return yaml.safe_dump(list(profiles), default_flow_style=False, sort_keys=False).strip()


def parse_qos(text: str) -> tuple[dict, ...]:
    """Inverse of :func:`qos_profiles_yaml` (empty for missing or malformed metadata)."""
    if not text:
        return ()
    value = yaml.safe_load(text)
    return tuple(value) if isinstance(value, list) else ()


def with_count(topic: BagTopic, count: int) -> BagTopic:
    """The same topic with another message count."""
    return BagTopic(topic.name, topic.type, topic.offered_qos_profiles, topic.type_hash,
                    topic.serialization_format, count)
