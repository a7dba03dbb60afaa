"""`seqrank bag record|play|info|export`: rosbag2-compatible MCAP bags without ros2cli."""

from __future__ import annotations

import argparse
import csv
import datetime as dt
import sys
from pathlib import Path

HELP = "record, play, inspect and export MCAP bags (ros2 bag compatible)"
DESCRIPTION = (
    "Bags are rosbag2 directories of MCAP files (profile ros2, ros2msg schemas, cdr): "
    "`ros2 bag`, Foxglove and the rosbags library read them. See docs/bags.md."
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="bag_command", metavar="ACTION")
    sub.required = True

    rec = sub.add_parser("record", help="record topics into a new bag directory")
    rec.add_argument("topics", nargs="*", help="topics to record (default: all)")
    rec.add_argument("-o", "--output", default="", help="bag directory (default bags/rosbag2_<date>)")
    rec.add_argument("-e", "--regex", default="", help="record topics matching this regex")
    rec.add_argument("-x", "--exclude", default="", help="do not record topics matching this regex")
    rec.add_argument("--compression", choices=["zstd", "lz4", "none"], default="zstd")
    rec.add_argument("--max-bag-size-mb", type=float, default=0.0, help="split after this many MB")
    rec.add_argument("--max-bag-duration", type=float, default=0.0, help="split after this many s")
    rec.add_argument("--duration", type=float, default=0.0, help="stop after this many seconds")
    rec.add_argument("--use-sim-time", action="store_true", help="stamp with /clock time")

    play = sub.add_parser("play", help="republish a bag with its recorded timing")
    play.add_argument("bag")
    play.add_argument("-r", "--rate", type=float, default=1.0)
    play.add_argument("-l", "--loop", action="store_true")
    play.add_argument("--topics", nargs="*", default=[], help="only these topics")
    play.add_argument("-x", "--exclude", default="", help="regex of topics not to play")
    play.add_argument("--start-offset", type=float, default=0.0, help="seconds into the bag")
    play.add_argument("--clock", type=float, nargs="?", const=100.0, default=0.0,
                      help="publish /clock from bag time (Hz, default 100 when given)")
    play.add_argument("-p", "--start-paused", action="store_true")
    play.add_argument("-d", "--delay", type=float, default=0.5,
                      help="seconds to wait for subscribers before playing")
    play.add_argument("--allow-truncated", action="store_true",
                      help="play the intact part of a bag whose recorder was killed")

    info = sub.add_parser("info", help="what `ros2 bag info` shows")
    info.add_argument("bag")
    info.add_argument("--allow-truncated", action="store_true")

    exp = sub.add_parser("export", help="one topic to CSV (one row per message, fields flattened)")
    exp.add_argument("bag")
    exp.add_argument("--topic", required=True)
    exp.add_argument("-o", "--output", default="-", help="CSV file (default: stdout)")
    exp.add_argument("--allow-truncated", action="store_true")


def _ros_args(params: dict[str, object]) -> list[str]:
    args = ["seqrank-bag", "--ros-args"]
    for name, value in params.items():
        if isinstance(value, bool):
            text = "true" if value else "false"
        elif isinstance(value, str):
            text = "'" + value.replace("'", "''") + "'"  # YAML string, whatever it contains
        else:
            text = repr(value)
        args += ["-p", f"{name}:={text}"]
    return args


def _record(args: argparse.Namespace) -> int:
    import threading

    from seqrank_ros.node_utils import shutdown_rclpy
    from seqrank_ros.bags.recorder import main as recorder_main

    params = {"output": args.output, "topics": ",".join(args.topics), "regex": args.regex,
              "exclude": args.exclude, "compression": args.compression,
              "max_bag_size_mb": args.max_bag_size_mb, "max_bag_duration_s": args.max_bag_duration}
    ros_args = _ros_args(params) + (["-p", "use_sim_time:=true"] if args.use_sim_time else [])
    if args.duration > 0:
        # try_shutdown, tolerating Ctrl-C's concurrent shutdown (rclpy.shutdown() raced it and
        # uninstalled the signal handlers from this timer thread).
        timer = threading.Timer(args.duration, shutdown_rclpy)
        timer.daemon = True
        timer.start()
    return recorder_main(ros_args)


def _play(args: argparse.Namespace) -> int:
    from seqrank_ros.bags.player import main as player_main

    params = {"bag": args.bag, "rate": args.rate, "loop": args.loop, "topics": ",".join(args.topics),
              "exclude": args.exclude, "start_offset": args.start_offset, "clock": float(args.clock),
              "start_paused": args.start_paused, "delay": args.delay,
              "allow_truncated": args.allow_truncated}
    return player_main(_ros_args(params))


def _stamp(ns: int) -> str:
    t = dt.datetime.fromtimestamp(ns * 1e-9, tz=dt.timezone.utc)
    sec, frac = divmod(ns, 1_000_000_000)
    return f"{t:%b %d %Y %H:%M:%S}.{frac:09d} ({sec}.{frac:09d})"


def format_info(reader) -> str:
    """The text of `ros2 bag info` for a BagReader."""
    topics = reader.topics
    files = "\n".join(f"{'Files:' if i == 0 else '':<19}{p.name}" for i, p in enumerate(reader.files))
    lines = [files,
             f"{'Bag size:':<19}{reader.size_bytes / 2**20:.1f} MiB",
             f"{'Storage id:':<19}mcap",
             f"{'ROS Distro:':<19}jazzy",
             f"{'Duration:':<19}{(reader.end_time - reader.start_time) * 1e-9:.9f}s",
             f"{'Start:':<19}{_stamp(reader.start_time)}",
             f"{'End:':<19}{_stamp(reader.end_time)}",
             f"{'Messages:':<19}{reader.message_count}"]
    for i, t in enumerate(topics):
        head = "Topic information: " if i == 0 else " " * 19
        lines.append(f"{head}Topic: {t.name} | Type: {t.type} | Count: {t.message_count} | "
                     f"Serialization Format: {t.serialization_format}"
                     + (" | latched" if t.is_latched() else ""))
    if reader.truncated:
        lines.append(f"{'Warning:':<19}truncated bag (recorder killed): the intact part is shown")
    return "\n".join(lines)


def _info(args: argparse.Namespace) -> int:
    from seqrank_ros.bags.bagfile import BagError, BagReader

    try:
        reader = BagReader(args.bag, allow_truncated=args.allow_truncated)
    except BagError as exc:
        print(f"seqrank bag info: {exc}", file=sys.stderr)
        return 1
    print(format_info(reader))
    return 0


def export_csv(bag: str | Path, topic: str, out, allow_truncated: bool = False) -> int:
    """Write one topic as CSV rows (log_time_ns, publish_time_ns, flattened fields); returns rows."""
    from rclpy.serialization import deserialize_message

    from seqrank_ros.bags.bag_ros import flatten_message, message_class
    from seqrank_ros.bags.bagfile import BagError, BagReader

    reader = BagReader(bag, allow_truncated=allow_truncated)
    types = {t.name: t.type for t in reader.topics}
    if topic not in types:
        raise BagError(f"topic {topic} is not in {bag}; it holds {sorted(types)}")
    cls = message_class(types[topic])
    writer, rows = None, 0
    for m in reader.messages({topic}):
        row = {"log_time_ns": m.log_time, "publish_time_ns": m.publish_time,
               **flatten_message(deserialize_message(m.data, cls))}
        if writer is None:
            writer = csv.DictWriter(out, fieldnames=list(row), extrasaction="ignore", restval="")
            writer.writeheader()
        writer.writerow(row)
        rows += 1
    return rows


def _export(args: argparse.Namespace) -> int:
    from seqrank_ros.bags.bagfile import BagError

    try:
        if args.output == "-":
            rows = export_csv(args.bag, args.topic, sys.stdout, args.allow_truncated)
        else:
            with open(args.output, "w", newline="") as f:
                rows = export_csv(args.bag, args.topic, f, args.allow_truncated)
    except BagError as exc:
        print(f"seqrank bag export: {exc}", file=sys.stderr)
        return 1
    print(f"{rows} rows of {args.topic}", file=sys.stderr)
    return 0


def run(args: argparse.Namespace) -> int:
    handler = {"record": _record, "play": _play, "info": _info, "export": _export}[args.bag_command]
    try:
        return handler(args)
    except Exception as exc:  # BagError, bad parameters: a message, not a traceback
        from seqrank_ros.bags.bagfile import BagError

        if isinstance(exc, (BagError, ValueError)):
            print(f"seqrank bag {args.bag_command}: {exc}", file=sys.stderr)
            return 1
        raise
