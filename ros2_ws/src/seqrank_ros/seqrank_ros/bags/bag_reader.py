"""BagReader: a bag directory or .mcap file back as serialized messages (see bagfile.py)."""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterator

import yaml
from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.records import Channel, Message, Schema
from mcap.stream_reader import StreamReader

from seqrank_ros.bags.bag_types import MCAP_MAGIC, BagError, BagMessage, BagTopic, TruncatedBagError, parse_qos

__all__ = ["BagReader"]

@dataclass
class _FileIndex:
    path: Path
    truncated: bool
    channels: dict[int, Channel] = field(default_factory=dict)
    schemas: dict[int, Schema] = field(default_factory=dict)
    counts: dict[int, int] = field(default_factory=dict)
    start: int = 0
    end: int = 0
    intact_bytes: int = 0


def _file_is_complete(path: Path) -> bool:
    size = path.stat().st_size
    if size < 2 * len(MCAP_MAGIC):
        return False
    with open(path, "rb") as f:
        head = f.read(len(MCAP_MAGIC))
        f.seek(-len(MCAP_MAGIC), 2)
        return head == MCAP_MAGIC and f.read(len(MCAP_MAGIC)) == MCAP_MAGIC


def _mcap_files(path: Path) -> list[Path]:
    if path.is_file():
        return [path]
    if not path.is_dir():
        raise BagError(f"no bag at {path}")
    meta = path / "metadata.yaml"
    if meta.exists():
        info = yaml.safe_load(meta.read_text())["rosbag2_bagfile_information"]
        if info.get("storage_identifier") != "mcap":
            raise BagError(f"{path}: storage {info.get('storage_identifier')!r} is not mcap")
        files = [path / Path(p).name for p in info["relative_file_paths"]]
        missing = [str(f) for f in files if not f.exists()]
        if missing:
            raise BagError(f"{path}: files named in metadata.yaml are missing: {missing}")
        return files
    # No metadata.yaml: the recorder died before closing; take the files in split order.
    files = sorted(path.glob("*.mcap"), key=lambda p: [int(t) if t.isdigit() else t
                                                        for t in re.split(r"(\d+)", p.name)])
    if not files:
        raise BagError(f"{path} holds neither metadata.yaml nor .mcap files")
    return files


class BagReader:
    """Reads a bag directory or a single .mcap file written by :class:`BagWriter` or rosbag2.

    A file without its footer (recorder killed) raises :class:`TruncatedBagError` naming how
    much is intact, unless ``allow_truncated=True``: then the intact chunks are read.
    """

    def __init__(self, path: str | Path, allow_truncated: bool = False) -> None:
        self.path = Path(path)
        self.allow_truncated = allow_truncated
        self._files: list[_FileIndex] = []
        for f in _mcap_files(self.path):
            index = self._index(f)
            self._files.append(index)
        truncated = [f for f in self._files if f.truncated]
        if truncated and not allow_truncated:
            details = "; ".join(
                f"{f.path.name}: {sum(f.counts.values())} intact messages in the first "
                f"{f.intact_bytes} of {f.path.stat().st_size} bytes" for f in truncated)
            raise TruncatedBagError(
                f"bag {self.path} is truncated (the recorder did not close it): {details}. "
                "Pass allow_truncated=True (CLI: --allow-truncated) to use the intact part.")

    @staticmethod
    def _index(path: Path) -> _FileIndex:
        if _file_is_complete(path):
            with open(path, "rb") as f:
                try:
                    summary = make_reader(f).get_summary()
                except McapError as exc:
                    raise BagError(f"{path}: not a readable MCAP file: {exc}") from exc
            if summary is not None and summary.statistics is not None:
                st = summary.statistics
                return _FileIndex(path, False, dict(summary.channels), dict(summary.schemas),
                                  dict(st.channel_message_counts), st.message_start_time,
                                  st.message_end_time, path.stat().st_size)
        # Truncated (or without summary): scan the records that are intact.
        index = _FileIndex(path, not _file_is_complete(path))
        times = []
        for record, offset in _scan(path):
            if isinstance(record, Schema):
                index.schemas[record.id] = record
            elif isinstance(record, Channel):
                index.channels[record.id] = record
            elif isinstance(record, Message):
                index.counts[record.channel_id] = index.counts.get(record.channel_id, 0) + 1
                times.append(record.log_time)
            index.intact_bytes = offset
        index.start, index.end = (min(times), max(times)) if times else (0, 0)
        return index

    # ------------------------------------------------------------------ summary
    @property
    def truncated(self) -> bool:
        """Whether any file lacks its footer."""
        return any(f.truncated for f in self._files)

    @property
    def files(self) -> list[Path]:
        return [f.path for f in self._files]

    @property
    def topics(self) -> list[BagTopic]:
        """Topics in first-seen order, with counts summed over the files."""
        out: dict[str, BagTopic] = {}
        for f in self._files:
            for cid, ch in f.channels.items():
                schema = f.schemas.get(ch.schema_id)
                prev = out.get(ch.topic)
                count = f.counts.get(cid, 0) + (prev.message_count if prev else 0)
                out[ch.topic] = BagTopic(
                    ch.topic, schema.name if schema else "", parse_qos(ch.metadata.get("offered_qos_profiles", "")),
                    ch.metadata.get("topic_type_hash", ""), ch.message_encoding, count)
        return list(out.values())

    def definition(self, type_name: str) -> str:
        """The recorded ``ros2msg`` definition text of a type."""
        for f in self._files:
            for s in f.schemas.values():
                if s.name == type_name:
                    return s.data.decode()
        raise KeyError(type_name)

    @property
    def message_count(self) -> int:
        return sum(sum(f.counts.values()) for f in self._files)

    @property
    def start_time(self) -> int:
        """First log time (ns; 0 for an empty bag)."""
        times = [f.start for f in self._files if sum(f.counts.values())]
        return min(times) if times else 0

    @property
    def end_time(self) -> int:
        times = [f.end for f in self._files if sum(f.counts.values())]
        return max(times) if times else 0

    @property
    def size_bytes(self) -> int:
        return sum(f.path.stat().st_size for f in self._files)

    # ------------------------------------------------------------------ messages
    def messages(self, topics: set[str] | None = None, start_time: int | None = None) -> Iterator[BagMessage]:
        """Messages in log-time order (file by file; splits follow each other in time)."""
        for f in self._files:
            if f.truncated:
                records = self._intact_messages(f, topics, start_time)
            else:
                records = self._indexed_messages(f, topics, start_time)
            yield from records

    @staticmethod
    def _indexed_messages(f: _FileIndex, topics: set[str] | None, start_time: int | None) -> Iterator[BagMessage]:
        with open(f.path, "rb") as stream:
            reader = make_reader(stream)
            for _schema, channel, msg in reader.iter_messages(
                    topics=sorted(topics) if topics is not None else None,
                    starting_at=start_time, log_time_order=True):
                yield BagMessage(channel.topic, msg.data, msg.log_time, msg.publish_time)

    @staticmethod
    def _intact_messages(f: _FileIndex, topics: set[str] | None, start_time: int | None) -> Iterator[BagMessage]:
        pending: list[BagMessage] = []
        for record, _offset in _scan(f.path):
            if not isinstance(record, Message):
                continue
            ch = f.channels.get(record.channel_id)
            if ch is None or (topics is not None and ch.topic not in topics):
                continue
            if start_time is not None and record.log_time < start_time:
                continue
            pending.append(BagMessage(ch.topic, record.data, record.log_time, record.publish_time))
        pending.sort(key=lambda m: m.log_time)  # stable: file order among equal stamps
        yield from pending


def _scan(path: Path) -> Iterator[tuple[object, int]]:
    """(record, bytes consumed) for each intact record, stopping at the first torn one.

    A killed recorder leaves a partly written chunk at the end; everything before it is whole
    (chunks carry their own length and CRC), so reading stops quietly there.
    """
    with open(path, "rb") as f:
        reader = StreamReader(f, skip_magic=False)
        try:
            for record in reader.records:
                yield record, f.tell()
        except Exception:  # noqa: BLE001 - mcap raises assorted errors on a short read
            return
