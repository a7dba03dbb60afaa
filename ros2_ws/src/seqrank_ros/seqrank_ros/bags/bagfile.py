"""rosbag2-compatible MCAP bags without rosbag2: writing and reading serialized messages.

Pure file handling (no rclpy): the recorder hands in CDR bytes it never decoded, the player and
the offline tools read them back. The layout is rosbag2's (``ros2 bag record -s mcap``):

- a bag is a directory ``<name>/`` holding ``<name>_0.mcap``, ``<name>_1.mcap``, ... (one per
  split) and ``metadata.yaml`` (rosbag2 metadata version 9, what Jazzy writes);
- each file has profile ``ros2``, one ``ros2msg`` schema per type (the full definition text with
  its dependencies), channels with message encoding ``cdr`` and metadata
  ``offered_qos_profiles`` (YAML) and ``topic_type_hash``, a Statistics record, and a Metadata
  record named ``rosbag2`` (``serialized_metadata`` = the bag's metadata YAML, ``ROS_DISTRO``).

Crash safety: the file is opened unbuffered, so every finished chunk is in the OS as soon as it
is written; ``flush_interval_s`` closes the chunk in progress that often. A crash loses at most
the last chunk; :class:`BagReader` then reports the truncation clearly and, when allowed, reads
every intact chunk.
"""

from seqrank_ros.bags.bag_reader import BagReader
from seqrank_ros.bags.bag_types import (INFINITE_DURATION, METADATA_VERSION, ROS_DISTRO, BagError,
                                   BagMessage, BagTopic, TruncatedBagError, qos_profiles_yaml)
from seqrank_ros.bags.bag_writer import BagWriter, BagWriterConfig

__all__ = [
    "INFINITE_DURATION",
    "METADATA_VERSION",
    "ROS_DISTRO",
    "BagError",
    "BagMessage",
    "BagReader",
    "BagTopic",
    "BagWriter",
    "BagWriterConfig",
    "TruncatedBagError",
    "qos_profiles_yaml",
]
