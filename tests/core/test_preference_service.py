"""PreferenceService: a listener that fails never fails what it announces."""

from __future__ import annotations

import numpy as np

from seqrank_core.preference_service import PreferenceService
from seqrank_core.preferences import CollectorConfig
from seqrank_core.reward_model import RewardModelConfig
from seqrank_core.segments import Label, SegmentConfig

OBS_DIM, N_ACTIONS = 4, 3


class _BrokenListener:
    """A transport whose publishers are gone (a node shutting down): every announcement raises."""

    def __init__(self) -> None:
        self.errors: list[str] = []

    def on_query(self, query) -> None:
        raise RuntimeError("publisher's context is invalid")

    def on_answer(self, query, label, source, status) -> None:
        raise RuntimeError("publisher's context is invalid")

    def on_model(self, version, model, status) -> None:
        raise RuntimeError("publisher's context is invalid")

    def on_error(self, message: str) -> None:
        self.errors.append(message)


def test_a_failing_listener_is_reported_and_answers_and_training_go_on(tmp_path) -> None:
    config = CollectorConfig(answers_per_update=2, segment=SegmentConfig(length=2),
                             reward=RewardModelConfig(max_epochs=2))
    listener = _BrokenListener()
    service = PreferenceService(OBS_DIM, N_ACTIONS, config, np.random.default_rng(0),
                                store_path=tmp_path / "labels.sqlite", background=True, listener=listener)
    rng = np.random.default_rng(1)
    for episode in range(4):
        for step in range(4):
            service.add_transition(episode, step, rng.normal(size=OBS_DIM).astype(np.float32),
                                   int(rng.integers(N_ACTIONS)), float(rng.normal()),
                                   truncated=step == 3)
    accepted = []
    for _ in range(4):
        query, why = service.get_query()
        assert query is not None, why
        result = service.submit(query.query_id, Label.LEFT, "test")
        assert result.accepted, result.message  # stored, so acknowledged, whatever the listener did
        accepted.append(query.query_id)
        assert service.wait_for_training(30)
    assert service.reward_model_version >= 1  # the training thread announced and went on
    assert [a.query_id for a in service.store.answers()] == accepted
    assert any("announcing answer failed" in e for e in listener.errors)
    assert any("announcing model failed" in e for e in listener.errors)
    service.close()


class _Listener:
    def __init__(self) -> None:
        self.models: list[int] = []
        self.errors: list[str] = []

    def on_model(self, version, model, status) -> None:
        self.models.append(version)

    def on_error(self, message: str) -> None:
        self.errors.append(message)


def _service_training_on_a_gate(tmp_path, listener):
    """A background service whose first reward-model training waits for ``gate`` to run."""
    import threading

    config = CollectorConfig(answers_per_update=2, segment=SegmentConfig(length=2),
                             reward=RewardModelConfig(max_epochs=2))
    service = PreferenceService(OBS_DIM, N_ACTIONS, config, np.random.default_rng(0),
                                store_path=tmp_path / "labels.sqlite", background=True, listener=listener)
    gate = threading.Event()
    start_training = service.collector.start_training

    def gated_training():
        job = start_training()
        run = job.run
        job.run = lambda: (gate.wait(60), run())[1]
        return job

    service.collector.start_training = gated_training
    rng = np.random.default_rng(1)
    for episode in range(3):
        for step in range(4):
            service.add_transition(episode, step, rng.normal(size=OBS_DIM).astype(np.float32),
                                   int(rng.integers(N_ACTIONS)), float(rng.normal()), truncated=step == 3)
    for _ in range(2):  # one session: its training starts and waits at the gate
        query, why = service.get_query()
        assert query is not None, why
        assert service.submit(query.query_id, Label.LEFT, "test").accepted
    assert service._training is not None and service._training.is_alive()
    return service, gate


def test_a_training_that_ends_while_closing_is_stored_not_announced(tmp_path) -> None:
    import threading

    from seqrank_core.label_store import LabelStore

    listener = _Listener()
    service, gate = _service_training_on_a_gate(tmp_path, listener)
    closer = threading.Thread(target=service.close, kwargs={"timeout": 60})
    closer.start()
    gate.set()
    closer.join(60)
    assert not closer.is_alive()
    assert listener.models == [] and listener.errors == []  # the transport is going away
    with LabelStore(tmp_path / "labels.sqlite") as store:
        assert store.reward_model()[0] == 1  # the next start announces it


def test_close_does_not_wait_long_for_a_training_whose_model_is_then_dropped(tmp_path) -> None:
    import time

    from seqrank_core.label_store import LabelStore

    listener = _Listener()
    service, gate = _service_training_on_a_gate(tmp_path, listener)
    t0 = time.monotonic()
    service.close(timeout=0.2)
    assert time.monotonic() - t0 < 5
    training = service._training
    gate.set()  # it ends after close: nothing stored, announced or started after it
    training.join(60)
    assert not training.is_alive()
    assert listener.models == [] and listener.errors == []
    with LabelStore(tmp_path / "labels.sqlite") as store:
        assert store.reward_model() is None  # the next start trains the session again
        assert len(store.answers()) == 2
