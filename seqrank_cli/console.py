"""`seqrank console`: the operator's preference console (web page, or --cli in the terminal)."""

from __future__ import annotations

import argparse
import sys

HELP = "the operator's preference console: a web page on 127.0.0.1:8765 (or --cli in the terminal)"
DESCRIPTION = (
    "Shows the preference node's pending query (both segments side by side, rendered off-screen "
    "from MuJoCo or, with --plot, as top-down paths of block, target and tool), takes answers from "
    "buttons or keys (<-/1 left, ->/2 right, E/3 equal, S/4 skip) and shows live status. It talks "
    "to /preference/get_query, /preference/submit and /preference/status only. Answers need the "
    "run's token, printed at start and embedded in the page for a browser on this machine. Only "
    "127.0.0.1 is bound by default: from another machine use `ssh -L 8765:127.0.0.1:8765 robot-pc`. "
    "See docs/console.md."
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Flags of ``seqrank console``; unset ones keep ConsoleConfig's defaults."""
    parser.add_argument("--cli", action="store_true",
                        help="terminal UI (text plots, single-key answers) instead of the web page")
    parser.add_argument("--host", default=None,
                        help="address to bind (default 127.0.0.1; another address exposes the console "
                        "to the network and needs --allow-remote)")
    parser.add_argument("--allow-remote", action="store_true",
                        help="allow a non-loopback --host (plain HTTP: trusted networks only; prefer "
                        "`ssh -L 8765:127.0.0.1:8765 robot-pc`)")
    parser.add_argument("--port", type=int, default=None, help="TCP port (default 8765; 0: any free port)")
    parser.add_argument("--token", default=None,
                        help="answer token (default: a fresh random one, printed at start)")
    parser.add_argument("--plot", action="store_true",
                        help="top-down plots from the observations instead of MuJoCo renders (real arm)")
    parser.add_argument("--width", type=int, default=None, help="rendered frame width in pixels (default 240)")
    parser.add_argument("--height", type=int, default=None, help="rendered frame height in pixels (default 180)")
    parser.add_argument("--frame-ms", type=int, default=None, help="milliseconds per animation step (default 450)")
    parser.add_argument("--profile", choices=("nominal", "shifted", "real"), default=None,
                        help="sim profile whose block size is drawn (default nominal)")


def build_config(args: argparse.Namespace):
    """ConsoleConfig from the flags (raises ValueError for bad values)."""
    from seqrank_ros.console.console_model import ConsoleConfig

    values = {name: getattr(args, name) for name in ("host", "port", "token", "width", "height",
                                                     "frame_ms", "profile")
              if getattr(args, name) is not None}
    if args.plot:
        values["plot"] = True
    if args.allow_remote:
        values["allow_remote"] = True
    return ConsoleConfig(**values)


def run(args: argparse.Namespace) -> int:
    import threading

    import rclpy
    from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor

    from seqrank_ros.console.console_node import ConsoleNode
    from seqrank_ros.node_utils import shutdown_rclpy, spin_guarded, stopped_by_signal

    try:
        config = build_config(args)
    except ValueError as exc:
        print(f"seqrank console: {exc}", file=sys.stderr)
        return 2
    name = "console_cli" if args.cli else "console"
    rclpy.init(args=["seqrank_console", "--ros-args", "-r", f"__node:={name}"])
    node = None
    try:
        try:
            node = ConsoleNode(config, web=not args.cli, name=name)
        except OSError as exc:  # port taken, address not local...
            print(f"seqrank console: cannot serve on {config.host}:{config.port}: {exc}", file=sys.stderr)
            return 1
        executor = MultiThreadedExecutor(num_threads=4)
        executor.add_node(node)
        if not args.cli:
            spin_guarded(executor, node)
            return 0
        spinner = threading.Thread(target=spin_guarded, args=(executor, node), daemon=True)
        spinner.start()
        from seqrank_ros.console.console_tui import TerminalConsole

        try:
            return TerminalConsole(node).run()
        finally:  # stop spinning before the node goes: a spin thread left running aborted the exit
            executor.shutdown(timeout_sec=5.0)
            spinner.join(timeout=5.0)
    except (KeyboardInterrupt, ExternalShutdownException):
        return 0
    except RuntimeError as exc:  # RCLError is a RuntimeError
        if stopped_by_signal(exc):
            return 0
        raise
    finally:
        if node is not None:
            node.close()
            node.destroy_node()
        shutdown_rclpy()
