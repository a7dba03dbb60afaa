"""The console with insertion and confirming re-asks, in Chromium against a real preference node:
the ranked strip (the defender and the challenger's open bracket), the confirming query's note,
and a contradicting confirmation counted as a conflict on the page.

Its own module, so its preference node (method insertion, confirm_fraction 1) never runs beside
test_console.py's (root) in the same DDS domain.
"""

from __future__ import annotations

import json
import time
import urllib.request

import numpy as np
import pytest

from tests.ros.suite import Probe, console_port, logs, running_nodes
from tests.ros.test_console import CHROMIUM, CHROMIUM_ARGS, TOKEN, feed_transitions, status, wait_js


@pytest.fixture(scope="module")
def insertion_suite(ros_env, tmp_path_factory):
    """(probe, base_url): a fed insertion preference node that confirms every answer, and a console."""
    tmp = tmp_path_factory.mktemp("console_ranking")
    params = {
        "preference": {"ros__parameters": {"use_sim_time": False, "segment.length": 4,
                                           "answers_per_update": 50, "confirm_fraction": 1.0}},
        "console": {"ros__parameters": {"use_sim_time": False, "port": 0, "token": TOKEN, "plot": True,
                                        "frame_ms": 100, "poll_period": 0.3}},
    }
    with running_nodes(["preference", "console"], tmp, params, method="insertion"):
        probe = Probe("console_ranking_probe")
        try:
            feed_transitions(probe, episodes=8, steps=8)
            base = f"http://127.0.0.1:{console_port(tmp / 'logs' / 'console.log')}"
            deadline = time.monotonic() + 60
            while True:
                try:
                    with urllib.request.urlopen(f"{base}/api/query?after=0&wait=1", timeout=5) as res:
                        if json.load(res).get("available"):
                            break
                except OSError:
                    pass
                assert time.monotonic() < deadline, "console never showed a query\n" + logs(tmp)
                time.sleep(0.3)
            yield probe, base
        finally:
            probe.close()


def _shown(page) -> dict:
    """What the page shows: query id, the confirm note, the defender's side and segment, the strip."""
    return page.evaluate("""() => {
        const d = document.querySelector('.side.defender');
        const cells = [...document.querySelectorAll('#ranking-strip li.rank')];
        return {
            id: Number(document.body.dataset.queryId),
            confirms: Number(document.body.dataset.confirms),
            note: document.getElementById('confirm-note').hidden ? '' : document.getElementById('confirm-note').textContent,
            defender: d ? d.dataset.side : '',
            defenderSegment: d ? Number(d.dataset.segmentId) : 0,
            left: Number(document.getElementById('side-left').dataset.segmentId),
            right: Number(document.getElementById('side-right').dataset.segmentId),
            stripShown: !document.getElementById('ranking').hidden,
            ranks: cells.map((c) => c.dataset.segments),
            open: cells.filter((c) => c.classList.contains('open')).map((c) => Number(c.dataset.rank)),
            defenderRank: cells.filter((c) => c.classList.contains('defender')).map((c) => Number(c.dataset.rank)),
            caption: document.getElementById('ranking-caption').textContent,
        };
    }""")


def _answer(page, side: str) -> dict:
    """Click ``side`` ('left' / 'right') and return the next query as shown."""
    before = int(page.evaluate("document.body.dataset.queryId"))
    page.click(f"#answer-{side}")
    wait_js(page, f"Number(document.body.dataset.queryId) > {before}")
    return _shown(page)


def _other(side: str) -> str:
    return "right" if side == "left" else "left"


def test_chromium_shows_the_ranked_strip_and_counts_a_contradicted_confirmation(insertion_suite) -> None:
    from playwright.sync_api import sync_playwright

    probe, base = insertion_suite
    assert status(probe).method == "insertion"
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        try:
            page = browser.new_page()
            errors: list[str] = []
            page.on("pageerror", lambda exc: errors.append(str(exc)))
            page.goto(base + "/")
            wait_js(page, "document.body.dataset.queryId !== '0'")
            first = _shown(page)
            assert first["confirms"] == 0 and first["stripShown"] and first["ranks"] == []
            assert "starts with this answer" in first["caption"]
            # 1. left better: held; the same pair comes back, sides swapped, with the note
            again = _answer(page, "left")
            assert again["confirms"] == first["id"] and f"query {first['id']}" in again["note"]
            assert (again["left"], again["right"]) == (first["right"], first["left"])
            # 2. the same preference again (now on the right): the list starts, best first
            third = _answer(page, "right")
            assert third["confirms"] == 0 and third["note"] == ""
            assert third["ranks"] == [str(first["left"]), str(first["right"])]
            assert third["open"] == [0, 1] and third["defenderRank"] == [1]  # mid of the whole list
            assert third["defenderSegment"] == first["right"] and "anywhere in the list" in third["caption"]
            # 3. the defender is better, then the confirmation contradicts it: a conflict, dropped
            fourth = _answer(page, third["defender"])
            assert fourth["confirms"] == third["id"]
            fifth = _answer(page, _other(fourth["defender"]))
            dropped = third["left"] if third["defender"] == "right" else third["right"]
            assert fifth["confirms"] == 0 and len(fifth["ranks"]) == 2  # the challenger did not enter
            assert str(dropped) not in fifth["ranks"] and dropped not in (fifth["left"], fifth["right"])
            challenger = fifth["left"] if fifth["defender"] == "right" else fifth["right"]
            wait_js(page, "document.getElementById('st-conflicts').textContent === '1'")
            assert status(probe).conflict_count == 1
            counts = page.evaluate("[...document.querySelectorAll('#counts text')].map((t) => t.textContent)")
            assert counts[counts.index("conflicts") + 1] == "1"
            # 4. the defender is better, confirmed: the challenger ranks last of three
            sixth = _answer(page, fifth["defender"])
            seventh = _answer(page, sixth["defender"])
            assert seventh["confirms"] == 0 and len(seventh["ranks"]) == 3
            assert seventh["ranks"][2] == str(challenger)
            # 5. a new challenger: the defender (rank 2) is better, confirmed; its bracket is now
            # the last rank alone, and the strip shows it
            eighth = _answer(page, seventh["defender"])
            ninth = _answer(page, eighth["defender"])
            assert ninth["confirms"] == 0 and len(ninth["ranks"]) == 3
            assert ninth["open"] == [2] and ninth["defenderRank"] == [2]
            assert ninth["defenderSegment"] == int(ninth["ranks"][2])
            assert "below rank 2: 2 of 4 places left" in ninth["caption"]
            s = status(probe)
            assert (s.feedback_count, s.conflict_count) == (8, 1) and s.query_pending
            assert not errors, errors
        finally:
            browser.close()


def test_terminal_screen_shows_the_strip_and_the_confirm_note(ros_env) -> None:
    from seqrank_ros.console.console_model import ConsoleQuery, ShownRanking, ShownSegment
    from seqrank_ros.console.console_tui import render_query
    from tests.ros.test_console import push_episode

    rng = np.random.default_rng(3)
    sides = []
    for sid in (11, 12):
        obs, actions, _ = push_episode(rng, 6)
        sides.append(ShownSegment(sid, sid, 0, actions[:5], obs))
    ranking = ShownRanking(((4,), (7, 9), (11,), (2,)), 1, 3)
    query = ConsoleQuery(7, sides[0], sides[1], 2, "insertion", 0, confirms=5, ranking=ranking)
    screen = render_query(query, {"feedback_count": 6, "pair_count": 9, "efficiency": 1.5, "conflict_count": 1})
    assert "asked again: the pair of query 5" in screen and "conflicts 1" in screen
    assert "ranking: [1] | [2] <3> | [4]" in screen and "below rank 1, above rank 4: 3 of 5 places left" in screen
    payload = query.to_json(lambda s: None)
    assert payload["confirms"] == 5 and payload["ranking"] == {
        "classes": [[4], [7, 9], [11], [2]], "lo": 1, "hi": 3, "defender_rank": 2, "challenger": 11}


def test_a_ranking_that_does_not_describe_a_list_is_refused(ros_env) -> None:
    from seqrank_interfaces.msg import Query

    from seqrank_ros.console.console_model import ShownRanking

    ok = Query(available=True, query_id=3, method="insertion", ranking=[4, 7, 9], ranking_rank=[0, 1, 1],
               bracket_lo=0, bracket_hi=2)
    assert ShownRanking.from_msg(ok) == ShownRanking(((4,), (7, 9)), 0, 2)
    assert ShownRanking.from_msg(Query(available=True, query_id=3, method="root")) is None
    assert ShownRanking.from_msg(Query(available=True, query_id=3, method="insertion")) == ShownRanking((), 0, 0)
    for bad in (dict(ranking_rank=[0, 2, 2]), dict(ranking_rank=[0, 1]), dict(bracket_hi=3),
                dict(ranking=[4, 7, 7])):
        fields = {"ranking": [4, 7, 9], "ranking_rank": [0, 1, 1], "bracket_lo": 0, "bracket_hi": 2, **bad}
        with pytest.raises(ValueError, match="query 3"):
            ShownRanking.from_msg(Query(available=True, query_id=3, method="insertion", **fields))
