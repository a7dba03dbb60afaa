"""The operator console against a real preference node: Chromium clicks, the token, the pty UI.

One preference node and one console node (started by the real launcher, as `seqrank up --nodes
preference,console` would) are shared by the module; the test process feeds the preference node
plausible push transitions, like tests/ros/test_preference_node.py.
"""

from __future__ import annotations

import json
import math
import os
import sys
import threading
import time
import urllib.error
import urllib.request

import numpy as np
import pytest

from tests.ros.suite import Probe, console_port, logs, running_nodes

TOKEN = "test-token-0123456789"
CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking"]


def push_episode(rng: np.random.Generator, steps: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Observations (sim/env.py OBS_NAMES layout), actions and true rewards of a plausible episode:
    each action pushes the block 5 cm along psi_k, the tool ends behind the block."""
    target = rng.uniform(-0.12, 0.12, size=2)
    block = rng.uniform(-0.15, 0.15, size=2)
    tool = block + np.array([0.0, -0.06])
    obs, actions, rewards = [], [], []
    for _ in range(steps):
        delta = target - block
        obs.append([*block, 0.0, 1.0, *target, *delta, *tool])
        k = int(rng.integers(8))
        direction = np.array([math.cos(k * math.pi / 4), math.sin(k * math.pi / 4)])
        new_block = block + 0.05 * direction
        rewards.append(30.0 * (np.linalg.norm(target - block) - np.linalg.norm(target - new_block)) - 0.02)
        block, tool = new_block, new_block - 0.06 * direction
        actions.append(k)
    return np.asarray(obs, np.float32), np.asarray(actions), np.asarray(rewards, np.float32)


def feed_transitions(probe: Probe, episodes: int, steps: int, seed: int = 0) -> None:
    from seqrank_interfaces.msg import Transition

    pub = probe.node.create_publisher(Transition, "/policy/transition", 100)
    probe.wait_for(lambda: pub.get_subscription_count() >= 1, 30, "the preference node's subscription")
    rng = np.random.default_rng(seed)
    for episode in range(episodes):
        obs, actions, rewards = push_episode(rng, steps)
        for step in range(steps):
            pub.publish(Transition(episode=episode, step=step, observation=obs[step].tolist(),
                                   action=int(actions[step]), has_true_reward=True,
                                   true_reward=float(rewards[step])))
            time.sleep(0.001)


def status(probe: Probe):
    from seqrank_interfaces.srv import GetStatus

    return probe.call(GetStatus, "/preference/status", GetStatus.Request())


@pytest.fixture(scope="module")
def console_suite(ros_env, tmp_path_factory):
    """(probe, base_url, launcher, tmp): a fed preference node and a console node on a free port."""
    tmp = tmp_path_factory.mktemp("console")
    params = {
        "preference": {"ros__parameters": {"use_sim_time": False, "segment.length": 4,
                                           "answers_per_update": 50}},
        "console": {"ros__parameters": {"use_sim_time": False, "port": 0, "token": TOKEN,
                                        "width": 160, "height": 120, "frame_ms": 100,
                                        "poll_period": 0.3}},
    }
    with running_nodes(["preference", "console"], tmp, params) as launcher:
        probe = Probe("console_test_probe")
        try:
            feed_transitions(probe, episodes=6, steps=8)
            base = f"http://127.0.0.1:{console_port(tmp / 'logs' / 'console.log')}"
            deadline = time.monotonic() + 60
            while True:  # the console is up and has the pending query
                try:
                    with urllib.request.urlopen(f"{base}/api/query?after=0&wait=1", timeout=5) as res:
                        if json.load(res).get("available"):
                            break
                except OSError:
                    pass
                assert time.monotonic() < deadline, "console never showed a query\n" + logs(tmp)
                time.sleep(0.3)
            yield probe, base, launcher, tmp
        finally:
            probe.close()


def wait_js(page, expression: str, timeout: float = 60.0) -> None:
    """Poll ``expression`` in the page until truthy (page.wait_for_function evals strings, which
    the console's Content-Security-Policy rightly forbids; page.evaluate goes through CDP)."""
    deadline = time.monotonic() + timeout
    while not page.evaluate(expression):
        assert time.monotonic() < deadline, f"timed out waiting for {expression}"
        time.sleep(0.02)


def _post(base: str, body: bytes, headers: dict[str, str]) -> tuple[int, dict]:
    req = urllib.request.Request(f"{base}/api/answer", data=body, method="POST",
                                 headers={"Content-Type": "application/json", **headers})
    try:
        with urllib.request.urlopen(req, timeout=10) as res:
            return res.status, json.load(res)
    except urllib.error.HTTPError as exc:
        return exc.code, json.loads(exc.read() or b"{}")


def _pending(base: str) -> dict:
    with urllib.request.urlopen(f"{base}/api/query?after=0&wait=5", timeout=10) as res:
        return json.load(res)


def test_console_layout_matches_the_env() -> None:
    from seqrank_ros.console import console_model as cm
    from seqrank_core.task import OBS_NAMES
    from sim.env import OBS_NAMES as ENV_OBS_NAMES

    assert ENV_OBS_NAMES is OBS_NAMES  # the env builds its observations with the task's layout
    assert len(OBS_NAMES) == cm.OBS_DIM
    assert [OBS_NAMES[i] for i in (*cm.BLOCK_XY, *cm.TARGET_XY, *cm.TOOL_XY)] == [
        "block_x", "block_y", "target_x", "target_y", "tool_x", "tool_y"]
    assert (OBS_NAMES[cm.BLOCK_SIN4YAW], OBS_NAMES[cm.BLOCK_COS4YAW]) == ("block_sin4yaw", "block_cos4yaw")


def test_answer_validation() -> None:
    from http import HTTPStatus

    from seqrank_ros.console.console_web import BadRequest, parse_answer

    ok = json.dumps({"query_id": 3, "label": 2}).encode()
    assert parse_answer(ok, TOKEN, TOKEN) == (3, 2)
    assert parse_answer(json.dumps({"query_id": 3, "label": 4, "token": TOKEN}).encode(), TOKEN, None) == (3, 4)
    cases = [
        (ok, None, HTTPStatus.FORBIDDEN), (ok, "wrong-token-xyz", HTTPStatus.FORBIDDEN),
        (b"not json", TOKEN, HTTPStatus.BAD_REQUEST), (b"[1, 2]", TOKEN, HTTPStatus.BAD_REQUEST),
        (b'{"query_id": 3, "label": 0}', TOKEN, HTTPStatus.BAD_REQUEST),
        (b'{"query_id": 3, "label": 5}', TOKEN, HTTPStatus.BAD_REQUEST),
        (b'{"query_id": 3, "label": true}', TOKEN, HTTPStatus.BAD_REQUEST),
        (b'{"query_id": 3, "label": 1.0}', TOKEN, HTTPStatus.BAD_REQUEST),
        (b'{"query_id": "3", "label": 1}', TOKEN, HTTPStatus.BAD_REQUEST),
        (b'{"query_id": 0, "label": 1}', TOKEN, HTTPStatus.BAD_REQUEST),
        (b'{"query_id": -1, "label": 1}', TOKEN, HTTPStatus.BAD_REQUEST),
        (b'{"label": 1}', TOKEN, HTTPStatus.BAD_REQUEST),
    ]
    for body, header, expected in cases:
        with pytest.raises(BadRequest) as info:
            parse_answer(body, TOKEN, header)
        assert info.value.status == expected, (body, header)


def test_token_and_inputs_are_enforced(console_suite) -> None:
    probe, base, _launcher, _tmp = console_suite
    query = _pending(base)
    assert query["available"], query
    before = status(probe)
    body = json.dumps({"query_id": query["query_id"], "label": 1}).encode()
    assert _post(base, body, {})[0] == 403
    assert _post(base, body, {"X-Seqrank-Token": "wrong-token-xyz"})[0] == 403
    assert _post(base, json.dumps({"query_id": query["query_id"], "label": 7}).encode(),
                 {"X-Seqrank-Token": TOKEN})[0] == 400
    assert _post(base, b"{" + b" " * (70 * 1024) + b"}", {"X-Seqrank-Token": TOKEN})[0] == 413
    code, res = _post(base, json.dumps({"query_id": query["query_id"] + 1000, "label": 1}).encode(),
                      {"X-Seqrank-Token": TOKEN})
    assert code == 409 and not res["accepted"] and res["message"]
    # A foreign Host header (DNS rebinding) gets nothing from a loopback console.
    req = urllib.request.Request(f"{base}/", headers={"Host": "evil.example:80"})
    with pytest.raises(urllib.error.HTTPError) as info:
        urllib.request.urlopen(req, timeout=5)
    assert info.value.code == 403
    after = status(probe)
    assert (after.feedback_count, after.pair_count) == (before.feedback_count, before.pair_count)
    # The page served to this (loopback) browser carries the token.
    with urllib.request.urlopen(f"{base}/", timeout=5) as res:
        assert f'content="{TOKEN}"' in res.read().decode()
    code, res = _post(base, body, {"X-Seqrank-Token": TOKEN})
    assert code == 200 and res["accepted"] and res["feedback_count"] == before.feedback_count + 1


def test_chromium_sees_both_clips_and_answers(console_suite) -> None:
    from playwright.sync_api import sync_playwright

    probe, base, _launcher, tmp = console_suite
    start = status(probe).feedback_count
    # The clips render in the console node while the page loads; one not ready within the
    # server's wait (2 x service_timeout) is left out and the page shows the plot alone. Fetch
    # both first, so a loaded machine gets no blank canvas: the page then loads them cached.
    query = _pending(base)
    deadline = time.monotonic() + 120
    for side in ("left", "right"):
        while True:
            try:
                with urllib.request.urlopen(f"{base}/api/clip/{query[side]['segment_id']}.jpg", timeout=30) as res:
                    res.read()
                break
            except urllib.error.HTTPError as exc:  # 503: not rendered within the server's wait
                assert exc.code == 503 and time.monotonic() < deadline, f"clip of the {side} segment: {exc}"
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        try:
            page = browser.new_page()
            errors: list[str] = []
            page.on("pageerror", lambda exc: errors.append(str(exc)))
            page.goto(base + "/")
            wait_js(page, "document.body.dataset.queryId !== '0'")
            first = int(page.evaluate("document.body.dataset.queryId"))
            # Both clips are real renders: canvases sized to the frames, with varied pixels.
            for side in ("left", "right"):
                stats = page.evaluate(f"""() => {{
                    const c = document.querySelector('#side-{side} .clip');
                    const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;
                    const seen = new Set();
                    for (let i = 0; i < d.length; i += 4 * 7) seen.add(d[i] * 65536 + d[i+1] * 256 + d[i+2]);
                    return [c.width, c.height, seen.size];
                }}""")
                assert stats[:2] == [160, 120], stats
                assert stats[2] > 20, f"{side} clip looks blank: {stats}"
                assert page.locator(f"#side-{side} .plot polyline").count() == 2
            assert page.locator(".side.defender").count() == 1  # root comparison marks the defender
            page.click("#answer-left")
            wait_js(page, f"Number(document.body.dataset.queryId) > {first}")
            assert status(probe).feedback_count == start + 1
            second = int(page.evaluate("document.body.dataset.queryId"))
            page.keyboard.press("ArrowRight")
            wait_js(page, f"Number(document.body.dataset.queryId) > {second}")
            s = status(probe)
            assert s.feedback_count == start + 2
            wait_js(page, f"document.getElementById('st-answers').textContent === '{s.feedback_count}'")
            assert not errors, errors
        finally:
            browser.close()


def test_terminal_console_through_a_pty(console_suite) -> None:
    import pexpect

    probe, _base, _launcher, tmp = console_suite
    start = status(probe).feedback_count
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    child = pexpect.spawn(sys.executable, ["-m", "seqrank_cli.main", "console", "--cli"], env=env,
                          encoding="utf-8", timeout=60, dimensions=(40, 120))
    try:
        child.expect(r"query (\d+) +root comparison")
        qid = int(child.match.group(1))
        child.expect(r"\[s / 4\] skip")
        assert "LEFT" in child.before and "RIGHT" in child.before and "X" in child.before
        child.send("\x1b[D")  # the left arrow key
        child.expect(rf"query {qid}: left better accepted -> {start + 1} answers")
        probe.wait_for(lambda: status(probe).feedback_count == start + 1, 30, "the answer to count")
        child.expect(r"query (\d+) +root comparison")
        assert int(child.match.group(1)) > qid
        child.expect(r"\[q\] quit")
        child.send("s")
        child.expect(rf"skip accepted -> {start + 2} answers")
        assert status(probe).skip_count >= 1
        child.send("q")
        child.expect(pexpect.EOF)
    finally:
        child.close(force=True)
    assert child.exitstatus == 0, child.before


def test_an_answer_given_before_discovery_waits_for_the_submit_service(console_suite, monkeypatch) -> None:
    """A fresh console shows the latched query before DDS has matched /preference/submit (the pty
    test above lost its first key press to that under CI load): the answer waits for the match,
    up to service_timeout, and fails with a clear message only when no service comes."""
    from seqrank_interfaces.srv import SubmitPreference
    from seqrank_ros import names
    from seqrank_ros.console.console_model import ConsoleConfig, ConsoleUnavailable
    from seqrank_ros.console.console_node import ConsoleNode

    probe = console_suite[0]
    name = f"/console_race_{os.getpid()}/submit"
    monkeypatch.setattr(names, "SUBMIT", name)  # a service nobody else offers
    console = ConsoleNode(ConsoleConfig(service_timeout=2.0, plot=True), web=False, name="console_race")
    probe.executor.add_node(console)
    service = None
    try:
        t0 = time.monotonic()
        with pytest.raises(ConsoleUnavailable, match="not running"):
            console.submit(1, SubmitPreference.Request.LEFT, "test")
        assert time.monotonic() - t0 >= 1.9  # it waited for discovery, then gave up

        answered = []

        def answer(request, response):
            answered.append(request.query_id)
            response.accepted, response.feedback_count, response.pair_count = True, 7, 9
            return response

        def offer() -> None:
            nonlocal service
            service = probe.node.create_service(SubmitPreference, name, answer)

        timer = threading.Timer(0.3, offer)  # the service appears after the answer was given
        timer.start()
        result = console.submit(5, SubmitPreference.Request.LEFT, "test")
        timer.join()
        assert result.accepted and (result.feedback_count, result.pair_count) == (7, 9) and answered == [5]
    finally:
        probe.executor.remove_node(console)
        if service is not None:
            probe.node.destroy_service(service)
        console.close()
        console.destroy_node()


def _query(defender: int = 1, method: str = "root"):
    from seqrank_ros.console.console_model import ConsoleQuery, ShownSegment

    rng = np.random.default_rng(3)
    sides = []
    for sid in (11, 12):
        obs, actions, _ = push_episode(rng, 6)
        sides.append(ShownSegment(sid, sid, 0, actions[:5], obs))
    return ConsoleQuery(7, sides[0], sides[1], defender, method, 0)


def test_query_board_long_poll_and_retire(ros_env) -> None:
    from seqrank_ros.console.console_model import QueryBoard

    board = QueryBoard()
    t0 = time.monotonic()
    assert board.wait_newer(0, 0.2)[0] is None and time.monotonic() - t0 >= 0.15
    query = _query()
    threading.Timer(0.1, board.update, args=(query,)).start()
    assert board.wait_newer(0, 5)[0] is query  # woken by the update, not the timeout
    assert board.wait_newer(query.query_id, 0.1)[0] is query  # same id: returns at the timeout
    board.retire(query.query_id)
    assert board.current()[0] is None
    assert not board.update(query)  # a late poll result does not bring an answered query back


def test_text_plot_draws_paths_on_a_common_scale(ros_env) -> None:
    from seqrank_ros.console.console_model import ShownSegment
    from seqrank_ros.console.console_tui import BLOCK_END, BLOCK_START, TARGET, render_query, text_plot

    obs = np.zeros((4, 10), np.float32)
    obs[:, 0] = [-0.1, -0.05, 0.0, 0.05]  # block moves +x towards a target at +0.15
    obs[:, 3] = 1.0
    obs[:, 4] = 0.15
    obs[:, 8] = obs[:, 0] - 0.06
    seg = ShownSegment(1, 0, 0, np.zeros(3, np.int64), obs)
    paths = seg.paths()
    lo, hi = np.vstack(list(paths.values())).min(0) - 0.04, np.vstack(list(paths.values())).max(0) + 0.04
    rows = text_plot(seg, lo, hi, cols=30, rows=9)
    assert len(rows) == 9 and all(len(r) == 30 for r in rows)
    text = "\n".join(rows)
    (r_start,), (r_end,), (r_target,) = ([i for i, r in enumerate(rows) if g in r] for g in (BLOCK_START, BLOCK_END, TARGET))
    assert r_start == r_end == r_target  # y is constant
    assert rows[r_start].index(BLOCK_START) < rows[r_end].index(BLOCK_END) < rows[r_target].index(TARGET), text
    screen = render_query(_query(defender=2), {"feedback_count": 3, "pair_count": 5, "efficiency": 5 / 3})
    assert "RIGHT  [defender: current best]" in screen and "answers 3 -> pairs 5 (x1.67)" in screen


def test_plot_mode_renders_nothing(ros_env) -> None:
    from seqrank_ros.console.console_clips import ClipStore
    from seqrank_ros.console.console_model import ConsoleConfig

    store = ClipStore(ConsoleConfig(plot=True))
    query = _query()
    assert not store.rendering and store.layout(query.left) is None
    assert store.get(query.left, timeout=0.1) is None
    payload = query.to_json(lambda s: None)
    assert payload["defender"] == "left" and payload["left"]["clip"] is None
    assert len(payload["left"]["paths"]["block"]) == 6  # 5 observations + the outcome row
    assert "true_rewards" not in json.dumps(payload)
    store.close()
    with pytest.raises(ValueError, match="port"):
        ConsoleConfig(port=70000)
    with pytest.raises(ValueError, match="token"):
        ConsoleConfig(token="short")
