"""Pairs rebuilt offline from answers that include confirming re-asks (confirm_fraction) match the
online collector's, for every method (pairwise's answers name no defender, as in a bag)."""

from __future__ import annotations

import numpy as np
import pytest

from seqrank_core.preferences import AnswerRecord, CollectorConfig, PreferenceCollector
from seqrank_core.reward_model import RewardModelConfig
from seqrank_core.segments import Label, SegmentConfig
from seqrank_core.teachers import make_teacher


def _as_published(collector: PreferenceCollector) -> list[AnswerRecord]:
    """The answers as ``load_answers`` reads them from /preference/answers: a pairwise query has
    no defender, so the left segment plays it."""
    out = []
    for a in collector.answers:
        if collector.config.method == "pairwise" and a.defender_side == Label.RIGHT:
            a = AnswerRecord(a.query_id, a.session, a.challenger_id, a.defender_id, Label.LEFT, a.label, a.source)
        out.append(a)
    return out


@pytest.mark.parametrize("method", ["pairwise", "sequential", "root", "insertion"])
def test_rebuilt_pairs_follow_the_confirmations(ros_env, method: str) -> None:
    from seqrank_ros.bags.bag_preferences import BagPreferences, rebuild_pairs

    rng = np.random.default_rng(2)
    cfg = CollectorConfig(method=method, answers_per_update=9, confirm_fraction=0.7, train_reward_model=False,
                          segment=SegmentConfig(length=4), reward=RewardModelConfig(hidden=8))
    collector = PreferenceCollector(4, 8, cfg, np.random.default_rng(0))
    for episode in range(30):
        obs = rng.normal(size=(12, 4)).astype(np.float32)
        collector.add_episode(episode, obs, rng.integers(8, size=12), obs.sum(1).astype(np.float32))
    teacher = make_teacher("mistake", teacher_eps_mistake=0.25)
    for _ in range(40):
        assert collector.answer_with(teacher, rng).accepted
    s = collector.status()
    assert s.confirm_count > 3 and s.conflict_count > 0  # the case this covers
    segments = {i: collector.segment(i) for a in collector.answers for i in (a.defender_id, a.challenger_id)}
    prefs = rebuild_pairs(BagPreferences(_as_published(collector), segments), method=method)
    assert sorted(prefs.pairs) == sorted(collector.labelled_pairs())
    auto = rebuild_pairs(BagPreferences(_as_published(collector), segments))
    assert sorted(auto.pairs) == sorted(collector.labelled_pairs())
    assert auto.method == method or (method != "pairwise" and auto.method != "pairwise")
