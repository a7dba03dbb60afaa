"""BagWriter: a rosbag2-layout MCAP bag directory from serialized messages (see bagfile.py)."""

from __future__ import annotations

import math
import re
import time
from dataclasses import dataclass
from pathlib import Path

import yaml
from mcap.writer import CompressionType, Writer

from seqrank_ros.bags.bag_types import (METADATA_VERSION, ROS_DISTRO, BagError, BagTopic,
                                   qos_profiles_yaml, with_count)

__all__ = ["BagWriter", "BagWriterConfig"]


@dataclass(frozen=True)
class BagWriterConfig:
    """How a bag is written."""

    compression: str = "zstd"
    """Chunk compression: ``zstd``, ``lz4`` or ``none``."""
    chunk_size: int = 1024 * 1024
    """Uncompressed bytes per chunk; a crash loses at most the chunk in progress."""
    flush_interval_s: float = 1.0
    """Close the chunk in progress at least this often (seconds of wall time; 0 = only by size)."""
    max_file_size: int = 0
    """Split into a new file after this many bytes (0 = never)."""
    max_file_duration_s: float = 0.0
    """Split into a new file after this many seconds of message time (0 = never)."""

    def __post_init__(self) -> None:
        if self.compression not in ("zstd", "lz4", "none"):
            raise ValueError(f"compression must be zstd, lz4 or none, got {self.compression!r}")
        if self.chunk_size < 1024:
            raise ValueError(f"chunk_size must be >= 1024 bytes, got {self.chunk_size}")
        for name in ("flush_interval_s", "max_file_duration_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"{name} must be finite and >= 0, got {value}")
        if self.max_file_size < 0:
            raise ValueError(f"max_file_size must be >= 0, got {self.max_file_size}")


_COMPRESSION = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}


@dataclass
class _FileStats:
    path: str
    start: int = 2**63 - 1
    end: int = 0
    count: int = 0

    def add(self, t: int) -> None:
        self.start, self.end, self.count = min(self.start, t), max(self.end, t), self.count + 1


class _UnbufferedSink:
    """A file that hands every write to the OS at once, so each finished chunk survives a crash.

    (mcap's Writer wraps a raw ``FileIO`` in a ``BufferedWriter``; this object is not one.)
    """

    def __init__(self, path: Path) -> None:
        self._file = open(path, "wb", buffering=0)  # noqa: SIM115 - closed by close()

    def write(self, data: bytes) -> int:
        view = memoryview(data)
        while view:  # a raw write may be partial
            view = view[self._file.write(view):]
        return len(data)

    def tell(self) -> int:
        return self._file.tell()

    def flush(self) -> None:
        pass  # nothing is buffered here

    def close(self) -> None:
        self._file.close()


@dataclass
class _TopicState:
    topic: BagTopic
    definition: str
    count: int = 0
    channel_id: int = 0  # in the current file


class BagWriter:
    """Writes a rosbag2-layout MCAP bag directory; a context manager.

    >>> with BagWriter("bags/demo") as bag:
    ...     bag.add_topic(BagTopic("/chatter", "std_msgs/msg/String"), "string data")
    ...     bag.write("/chatter", cdr_bytes, log_time=time.time_ns())

    A directory that already holds files is refused, unless ``resume=True``: then it must hold
    this bag's own files (``<name>_<i>.mcap``, ``metadata.yaml``), which stay as they are, and
    writing goes on in a new file ``<name>_<max i + 1>.mcap``, as after a split. That is how a
    recorder that was killed and respawned records on in the same bag: the killed recorder's
    last file lacks its footer (its intact chunks are read with ``allow_truncated``), and the
    bag's metadata.yaml, rewritten at once, names every file and counts what each one holds.
    """

    def __init__(self, directory: str | Path, config: BagWriterConfig | None = None, resume: bool = False) -> None:
        self.config = config or BagWriterConfig()
        self.directory = Path(directory)
        self.name = self.directory.name
        self._topics: dict[str, _TopicState] = {}
        self._files: list[_FileStats] = []
        #: Topics of the files an earlier writer left (``resume``), with their message counts.
        self._earlier: dict[str, BagTopic] = {}
        self._next_index = 0
        self.earlier_files = 0  #: files an earlier writer of the bag left (``resume``)
        if self.directory.exists() and any(self.directory.iterdir()):
            if not resume:
                raise BagError(f"bag directory {self.directory} already exists and is not empty")
            self._adopt_earlier_files()
        self.directory.mkdir(parents=True, exist_ok=True)
        self._stream: _UnbufferedSink | None = None
        self._writer: Writer | None = None
        self._schema_ids: dict[str, int] = {}
        self._last_flush = time.monotonic()
        self._closed = False
        self._open_file()

    # ------------------------------------------------------------------ files
    def _adopt_earlier_files(self) -> None:
        """Index the files an earlier writer of this bag left (``resume``), in split order."""
        from seqrank_ros.bags.bag_reader import BagReader  # reading only what it needs

        pattern = re.compile(rf"{re.escape(self.name)}_(\d+)\.mcap")
        found: dict[int, Path] = {}
        for path in self.directory.iterdir():
            match = pattern.fullmatch(path.name)
            if match:
                found[int(match.group(1))] = path
            elif path.name not in ("metadata.yaml", "metadata.yaml.tmp"):
                raise BagError(f"cannot continue the bag {self.directory}: {path.name} is not one of its "
                               f"files ({self.name}_<i>.mcap, metadata.yaml)")
        if not found:
            raise BagError(f"cannot continue the bag {self.directory}: it holds no {self.name}_<i>.mcap file")
        for index in sorted(found):
            reader = BagReader(found[index], allow_truncated=True)
            stats = _FileStats(found[index].name)
            if reader.message_count:
                stats.start, stats.end, stats.count = reader.start_time, reader.end_time, reader.message_count
            self._files.append(stats)
            for topic in reader.topics:
                prev = self._earlier.get(topic.name)
                self._earlier[topic.name] = with_count(topic, topic.message_count + (prev.message_count if prev else 0))
        self._next_index = max(found) + 1
        self.earlier_files = len(self._files)

    def _open_file(self) -> None:
        path = self.directory / f"{self.name}_{self._next_index}.mcap"
        self._next_index += 1
        self._stream = _UnbufferedSink(path)
        self._writer = Writer(self._stream, chunk_size=self.config.chunk_size,
                              compression=_COMPRESSION[self.config.compression])
        self._writer.start(profile="ros2", library="seqrank-ur5 recorder (mcap-python)")
        self._files.append(_FileStats(path.name))
        self._schema_ids = {}
        for state in self._topics.values():
            self._register(state)
        if len(self._files) > 1:
            # After a split or on resume: metadata.yaml names the new file at once, so a reader
            # of a bag whose writer is killed from here on finds every file (not only those
            # that were closed).
            self._write_metadata_yaml()

    def _close_file(self) -> None:
        assert self._writer is not None and self._stream is not None
        self._writer.add_metadata("rosbag2", {
            "serialized_metadata": yaml.safe_dump(self.metadata()["rosbag2_bagfile_information"],
                                                  default_flow_style=False, sort_keys=False),
            "ROS_DISTRO": ROS_DISTRO,
        })
        self._writer.finish()
        self._stream.close()
        self._writer = self._stream = None
        self._write_metadata_yaml()

    def _register(self, state: _TopicState) -> None:
        assert self._writer is not None
        t = state.topic
        schema_id = self._schema_ids.get(t.type)
        if schema_id is None:
            schema_id = self._writer.register_schema(t.type, "ros2msg", state.definition.encode())
            self._schema_ids[t.type] = schema_id
        state.channel_id = self._writer.register_channel(t.name, t.serialization_format, schema_id, {
            "offered_qos_profiles": qos_profiles_yaml(t.offered_qos_profiles),
            "topic_type_hash": t.type_hash,
        })

    def _maybe_split(self, log_time: int) -> None:
        cfg, current = self.config, self._files[-1]
        if current.count == 0:
            return
        too_big = cfg.max_file_size and self._stream is not None and self._stream.tell() >= cfg.max_file_size
        too_long = cfg.max_file_duration_s and log_time - current.start >= cfg.max_file_duration_s * 1e9
        if too_big or too_long:
            self._close_file()
            self._open_file()

    # ------------------------------------------------------------------ API
    @property
    def topics(self) -> list[BagTopic]:
        """Topics of the bag (with their message counts, earlier files' included)."""
        out = dict(self._earlier)
        for name, s in self._topics.items():
            out[name] = with_count(s.topic, s.count + (out[name].message_count if name in out else 0))
        return list(out.values())

    @property
    def message_count(self) -> int:
        """Messages in the bag so far (an earlier writer's included, ``resume``)."""
        return sum(s.count for s in self._topics.values()) + sum(t.message_count for t in self._earlier.values())

    @property
    def files(self) -> list[Path]:
        """The MCAP files of the bag so far."""
        return [self.directory / f.path for f in self._files]

    def add_topic(self, topic: BagTopic, definition: str) -> None:
        """Declare a topic and the full ``ros2msg`` definition text of its type."""
        if self._closed:
            raise BagError("bag is closed")
        if topic.name in self._topics:
            raise BagError(f"topic {topic.name} was already added")
        if topic.serialization_format != "cdr":
            raise BagError(f"{topic.name}: only cdr is supported, got {topic.serialization_format!r}")
        state = _TopicState(topic, definition)
        self._topics[topic.name] = state
        self._register(state)

    def write(self, topic: str, data: bytes, log_time: int, publish_time: int | None = None) -> None:
        """Append one serialized message (``log_time``: receive time in ns)."""
        if self._closed:
            raise BagError("bag is closed")
        state = self._topics.get(topic)
        if state is None:
            raise BagError(f"unknown topic {topic}: call add_topic first")
        self._maybe_split(log_time)
        assert self._writer is not None
        self._writer.add_message(state.channel_id, log_time, bytes(data),
                                 log_time if publish_time is None else publish_time)
        state.count += 1
        self._files[-1].add(log_time)
        interval = self.config.flush_interval_s
        if interval and time.monotonic() - self._last_flush >= interval:
            self.flush()

    def flush(self) -> None:
        """Close the chunk in progress so that everything so far survives a crash."""
        if self._writer is not None:
            self._writer.flush()
        self._last_flush = time.monotonic()

    def close(self) -> None:
        """Finish the last file (summary, statistics, rosbag2 record) and write metadata.yaml."""
        if not self._closed:
            self._close_file()
            self._closed = True

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------ metadata
    def metadata(self) -> dict:
        """The bag's rosbag2 metadata (what metadata.yaml holds)."""
        files = [f for f in self._files if f.count] or self._files[:1]
        start = min((f.start for f in self._files if f.count), default=0)
        end = max((f.end for f in self._files if f.count), default=0)
        topics = self.topics
        return {"rosbag2_bagfile_information": {
            "version": METADATA_VERSION,
            "storage_identifier": "mcap",
            "duration": {"nanoseconds": max(0, end - start)},
            "starting_time": {"nanoseconds_since_epoch": start},
            "message_count": sum(t.message_count for t in topics),
            "topics_with_message_count": [{
                "topic_metadata": {
                    "name": t.name, "type": t.type,
                    "serialization_format": t.serialization_format,
                    "offered_qos_profiles": list(t.offered_qos_profiles),
                    "type_description_hash": t.type_hash,
                },
                "message_count": t.message_count,
            } for t in topics],
            "compression_format": "",
            "compression_mode": "",  # chunk compression lives inside MCAP, as rosbag2's Zstd option
            "relative_file_paths": [f.path for f in self._files],
            "files": [{
                "path": f.path,
                "starting_time": {"nanoseconds_since_epoch": f.start if f.count else 0},
                "duration": {"nanoseconds": max(0, f.end - f.start) if f.count else 0},
                "message_count": f.count,
            } for f in files if f.count or f is self._files[0]],
            "custom_data": None,
            "ros_distro": ROS_DISTRO,
        }}

    def _write_metadata_yaml(self) -> None:
        tmp = self.directory / "metadata.yaml.tmp"
        tmp.write_text(yaml.safe_dump(self.metadata(), default_flow_style=False, sort_keys=False))
        tmp.replace(self.directory / "metadata.yaml")
