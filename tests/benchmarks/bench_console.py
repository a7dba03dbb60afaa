"""Benchmark: how fast the operator console shows a new query, and what the render cache saves.

    python tests/benchmarks/bench_console.py                  # 10 queries, default frame size
    python tests/benchmarks/bench_console.py --queries 30 --screenshot /tmp/console.png

1. Render time per segment, in this process: ``ClipStore`` cold (MuJoCo frames by IK + JPEG
   sprite sheet) against a cached fetch of the same segment, over ``--segments`` segments.
2. Query-to-page latency over real DDS and a real browser: a preference node and a console
   node run as processes (the real launcher); this process feeds them plausible push
   transitions and subscribes to /preference/pending_query. Headless Chromium loads the page
   and answers each query by key. Latency = when the page showed the query (both clips decoded
   and drawn, ``window.seqrankShown[id]``, Date.now()) minus when the pending_query message
   announcing it reached this process (time.time(), same clock). Median and max over queries.
Prints figures; asserts nothing (benchmarks are scripts, STYLE.md principle 9).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))
os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
os.environ.setdefault("MUJOCO_GL", "osmesa")


def _segments(n: int, length: int, seed: int):
    from seqrank_ros.console.console_model import ShownSegment
    from tests.ros.test_console import push_episode

    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        obs, actions, _ = push_episode(rng, length + 1)
        out.append(ShownSegment(i + 1, i, 0, actions[:length], obs))  # H observations + the outcome
    return out


def bench_render(n: int, length: int, width: int, height: int) -> dict:
    """Cold render and cached fetch times per segment (seconds)."""
    from seqrank_ros.console.console_clips import ClipStore
    from seqrank_ros.console.console_model import ConsoleConfig

    store = ClipStore(ConsoleConfig(width=width, height=height, cache_size=max(2, n)))
    try:
        segments = _segments(n + 1, length, seed=1)
        store.get(segments[0], timeout=60)  # renderer start-up (GL context, IK model) not counted
        cold, cached = [], []
        for seg in segments[1:]:
            t0 = time.perf_counter()
            clip = store.get(seg, timeout=60)
            cold.append(time.perf_counter() - t0)
            assert clip is not None, store.error
            t0 = time.perf_counter()
            store.get(seg, timeout=60)
            cached.append(time.perf_counter() - t0)
        return {"frames_per_segment": length + 1, "frame_size": f"{width}x{height}",
                "cold_median_ms": round(1e3 * statistics.median(cold), 2),
                "cold_max_ms": round(1e3 * max(cold), 2),
                "cached_median_ms": round(1e3 * statistics.median(cached), 4),
                "jpeg_kib": round(len(clip.jpeg) / 1024, 1)}
    finally:
        store.close()


def bench_latency(queries: int, length: int, width: int, height: int, screenshot: str | None) -> dict:
    """Median / max time from a pending_query announcement to the page showing it."""
    from playwright.sync_api import sync_playwright

    from seqrank_interfaces.msg import Query
    from seqrank_ros.node_utils import LATCHED
    from tests.ros.suite import Probe, console_port, running_nodes
    from tests.ros.test_console import CHROMIUM, CHROMIUM_ARGS, feed_transitions, wait_js

    # Port 0: the console binds a free one and prints it (no bind-and-release race).
    params = {"preference": {"ros__parameters": {"segment.length": length, "answers_per_update": 1000}},
              "console": {"ros__parameters": {"port": 0, "width": width, "height": height}}}
    announced: dict[int, float] = {}
    lock = threading.Lock()

    def on_query(msg: Query) -> None:
        with lock:
            if msg.available:
                announced.setdefault(int(msg.query_id), time.time())

    with tempfile.TemporaryDirectory() as tmp, running_nodes(["preference", "console"], Path(tmp), params):
        probe = Probe("bench_console_probe")
        try:
            port = console_port(Path(tmp) / "logs" / "console.log")
            probe.node.create_subscription(Query, "/preference/pending_query", on_query, LATCHED)
            feed_transitions(probe, episodes=max(4, queries // 2), steps=2 * length)
            latencies: list[float] = []
            with sync_playwright() as p:
                browser = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
                page = browser.new_page(viewport={"width": 1280, "height": 800})
                deadline = time.monotonic() + 60
                while True:
                    try:
                        page.goto(f"http://127.0.0.1:{port}/")
                        break
                    except Exception:
                        if time.monotonic() > deadline:
                            raise
                        time.sleep(0.5)
                wait_js(page, "document.body.dataset.queryId !== '0'", 60)
                keys = ["ArrowLeft", "ArrowRight", "e", "1", "2"]
                for i in range(queries):
                    shown = int(page.evaluate("document.body.dataset.queryId"))
                    time.sleep(0.3)  # an operator looks first; lets the status poll settle
                    page.keyboard.press(keys[i % len(keys)])
                    wait_js(page, f"Number(document.body.dataset.queryId) > {shown}", 30)
                    new = int(page.evaluate("document.body.dataset.queryId"))
                    shown_ms = page.evaluate(f"window.seqrankShown[{new}]")
                    with lock:
                        t_pending = announced.get(new)
                    if t_pending is not None:
                        latencies.append(shown_ms / 1e3 - t_pending)
                if screenshot:
                    time.sleep(1.2)
                    page.screenshot(path=screenshot, full_page=True)
                browser.close()
        finally:
            probe.close()
    return {"queries": len(latencies), "frame_size": f"{width}x{height}", "segment_length": length,
            "pending_to_page_median_ms": round(1e3 * statistics.median(latencies), 1) if latencies else None,
            "pending_to_page_max_ms": round(1e3 * max(latencies), 1) if latencies else None}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--queries", type=int, default=10, help="queries answered in the browser")
    parser.add_argument("--segments", type=int, default=10, help="segments rendered cold")
    parser.add_argument("--length", type=int, default=10, help="segment length H")
    parser.add_argument("--width", type=int, default=240)
    parser.add_argument("--height", type=int, default=180)
    parser.add_argument("--screenshot", default=None, help="save a PNG of the page at the end")
    args = parser.parse_args()
    os.environ.setdefault("ROS_DOMAIN_ID", str(50 + os.getpid() % 10))
    render = bench_render(args.segments, args.length, args.width, args.height)
    print(f"render per segment ({render['frames_per_segment']} frames, {render['frame_size']}): cold "
          f"median {render['cold_median_ms']} ms (max {render['cold_max_ms']}), cached "
          f"{render['cached_median_ms']} ms; sprite sheet {render['jpeg_kib']} KiB", flush=True)
    latency = bench_latency(args.queries, args.length, args.width, args.height, args.screenshot)
    print(f"pending_query -> page shows it: median {latency['pending_to_page_median_ms']} ms, max "
          f"{latency['pending_to_page_max_ms']} ms over {latency['queries']} queries")
    print(json.dumps({"render": render, "latency": latency}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
