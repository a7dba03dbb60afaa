"""The preference service: one object for the preference side of RLHF, whatever asks and answers.

:class:`PreferenceService` holds the :class:`~seqrank_core.preferences.PreferenceCollector`
(segment replay with its optional display columns, comparison method, session schedule, pending
query, labelled pairs, reward model), the durable :class:`~seqrank_core.label_store.LabelStore`
(or none: in memory), and reward-model training (inline, or in a worker thread so queries keep
being served while it trains). ``seqrank train`` drives it in process with a scripted teacher;
the preference node converts messages to and from exactly these calls:

- ``add_transition(...)`` for each step the policy publishes (``/policy/transition``);
- ``get_query()`` / ``submit(query_id, label, source)`` / ``status()`` (the three services);
- the listener's ``on_query``, ``on_answer`` and ``on_model`` say what to publish
  (``/preference/pending_query``, ``/preference/answers``, ``/reward_model``).

When to train the reward model is decided here, once: after every session that ended with at
least one labelled pair (a session's answers are ``answers_per_update``), on all pairs so far.
Every accepted answer is in the store before ``submit`` returns it accepted; a new pending query
is stored before it is served; each new model is stored before it is announced. All calls are
thread-safe (one lock); the listener is called with the lock held, from the calling thread or
from the training thread.
"""

from __future__ import annotations

import math
import threading
from pathlib import Path
from typing import Protocol

import numpy as np

from seqrank_core.preferences import CollectorConfig, PreferenceCollector, Query, Status, SubmitResult
from seqrank_core.reward_model import RewardModel
from seqrank_core.teachers import ScriptedTeacher

__all__ = ["PreferenceService", "ServiceListener"]


class ServiceListener(Protocol):
    """What a transport publishes when the service's state changes (every method optional)."""

    def on_query(self, query: Query) -> None:
        """A new pending query (stored)."""

    def on_answer(self, query: Query, label: int, source: str, status: Status) -> None:
        """An accepted (stored) answer to ``query``."""

    def on_model(self, version: int, model: RewardModel, status: Status) -> None:
        """A new reward model (stored, when there is a store)."""

    def on_error(self, message: str) -> None:
        """Something failed that the service survives (a training, a store write)."""


class PreferenceService:
    """Collector, durable answers, background reward training (module docstring).

    Args:
        obs_dim, n_actions: the task's sizes (``seqrank_core.task``).
        config: the collector's config; its ``train_reward_model`` says whether sessions train.
        rng: the collector's randomness (segment draws, sides, training splits and seeds).
        store_path: the label store's file; None keeps everything in memory (``seqrank train``).
        background: train in a worker thread (the node) instead of inside ``submit``.
        listener: told of new queries, answers and models.

    Raises:
        LabelStoreError: the store cannot be opened or resumed (nothing is changed on disk).
    """

    def __init__(self, obs_dim: int, n_actions: int, config: CollectorConfig, rng: np.random.Generator,
                 store_path: str | Path | None = None, background: bool = False,
                 listener: ServiceListener | None = None, warm_model: RewardModel | None = None) -> None:
        from dataclasses import replace

        self.lock = threading.RLock()
        self._train_sessions = config.train_reward_model
        config = replace(config, train_reward_model=False)  # trained here, not inside submit
        self.listener = listener
        self.background = background
        self.store = None
        self.changed: list[str] = []  #: config fields that differ from the resumed run
        if store_path is not None:
            from seqrank_core.label_store import LabelStore

            self.store = LabelStore(store_path)
            try:
                self.collector, self.changed = self.store.open_collector(obs_dim, n_actions, config, rng)
            except BaseException:
                self.store.close()
                raise
        else:
            self.collector = PreferenceCollector(obs_dim, n_actions, config, rng)
        #: True when ``warm_model`` became this service's first reward model (CollectorConfig
        #: aside: a fine-tuning run's option, see PreferenceCollector.warm_start).
        self.warm_started = False
        if warm_model is not None and self.collector.reward_model_version == 0:
            try:
                self.collector.warm_start(warm_model)
            except BaseException:
                if self.store is not None:
                    self.store.close()
                raise
            self.warm_started = True
        stored = self.store.reward_model() if self.store is not None else None
        self._trained_sessions = stored[2] if stored else 0  # sessions a finished or running training covers
        self._training: threading.Thread | None = None
        self._closing = False  # close() was called: the transport is going away
        self._closed = False  # close() is done: nothing more is trained or stored
        self._announced_query = 0
        self.bad_transitions = 0
        #: Answers the current reward model was trained on (what /reward_model carries).
        self.reward_model_answers = sum(a.session < self._trained_sessions for a in self.collector.answers)

    # ----------------------------------------------------------------------------- lifecycle
    def start(self) -> None:
        """Announce the resumed state (pending query, model) and train a session whose
        training a crash interrupted; call once the listener can publish."""
        with self.lock:
            query = self.collector.pending_query
            if query is not None:
                self._announce_query(query)
            if self.collector.reward_model_version:
                self._notify("on_model", self.collector.reward_model_version, self.collector.reward_model,
                             self.collector.status())
            self._maybe_train()

    def close(self, timeout: float = 1.0) -> None:
        """Wait briefly for a running training, then close the store (idempotent).

        A training that ends within ``timeout`` is stored but not announced (the transport is
        going away; the next start announces it); one still running then is left to end on its
        own (a daemon thread): its model is neither stored nor announced. No other training
        starts. Nothing durable is lost: every answer is stored, and the next start trains the
        session again, as after a crash. A long wait here made a node on Ctrl-C overrun the
        launcher's grace and get SIGKILLed instead (a first training importing torch's
        optimizer machinery on a busy machine)."""
        self._closing = True  # a training finishing meanwhile is stored, not announced
        thread = self._training
        if thread is not None and thread is not threading.current_thread():
            thread.join(timeout)
        with self.lock:
            self._closed = True
            if self.store is not None:
                self.store.close()

    def wait_for_training(self, timeout: float | None = None) -> bool:
        """Block until no training runs (True) or ``timeout`` passes (False)."""
        thread = self._training
        if thread is not None:
            thread.join(timeout)
            return not thread.is_alive()
        return True

    # --------------------------------------------------------------------------------- inputs
    def add_transition(self, episode: int, step: int, obs: np.ndarray, action: int,
                       true_reward: float | None, next_obs: np.ndarray | None = None,
                       joints: np.ndarray | None = None, terminated: bool = False,
                       truncated: bool = False) -> None:
        """One policy step (and the episode's end when ``terminated`` or ``truncated``).
        Raises ValueError for a step that does not fit (nothing changes)."""
        if true_reward is not None and not math.isfinite(true_reward):
            raise ValueError("true_reward is not finite")
        with self.lock:
            self.collector.add_transition(episode, step, obs, action, true_reward, next_obs, joints)
            if terminated or truncated:
                # A terminated episode's windows may run into its absorbing state
                # (SegmentConfig.pad_terminal); a time limit never pads.
                self.collector.end_episode(episode, bool(terminated), next_obs)
            self._announce_new_query()

    # ------------------------------------------------------------------------------- services
    def get_query(self) -> tuple[Query | None, str]:
        """The pending query once it is stored (created if needed), else (None, why)."""
        with self.lock:
            try:
                query = self.store.get_query(self.collector) if self.store is not None \
                    else self.collector.get_query()
            except Exception as exc:  # LabelStoreError: served once it is stored
                self._notify("on_error", str(exc))
                return None, f"{exc} (the query is served once it is stored)"
            if query is None:
                return None, self.collector.query_unavailable_reason()
            self._announce_query(query)
            return query, ""

    def submit(self, query_id: int, label: int, source: str) -> SubmitResult:
        """Answer the pending query; refused with a message (nothing changes) for a bad id or
        label, or when the answer cannot be stored."""
        with self.lock:
            pending = self.collector.pending_query
            if self.store is not None:
                result = self.store.submit(self.collector, query_id, label, source)
            else:
                result = self.collector.submit(query_id, label, source)
            if result.accepted and pending is not None:
                self._notify("on_answer", pending, int(label), str(source), self.collector.status())
                self._maybe_train()
                self._announce_new_query()
            return result

    def status(self) -> Status:
        """The collector's counts and the last training's accuracies."""
        with self.lock:
            return self.collector.status()

    def answer_with(self, teacher: ScriptedTeacher, rng: np.random.Generator) -> SubmitResult | None:
        """A scripted teacher answers the pending query in process (None: no query available)."""
        query, _ = self.get_query()
        if query is None:
            return None
        return self.submit(query.query_id, teacher.answer(query.left, query.right, rng), f"teacher:{teacher.name}")

    @property
    def reward_model_version(self) -> int:
        """Version of the current reward model (0: none yet)."""
        return self.collector.reward_model_version

    @property
    def reward_model(self) -> RewardModel:
        """The current reward model."""
        return self.collector.reward_model

    # -------------------------------------------------------------------------------- training
    def _maybe_train(self) -> None:
        """After a session ends, train on every pair so far (lock held)."""
        c = self.collector
        session = c.status().session_index
        if (self._closing or not self._train_sessions or session <= self._trained_sessions or c.pair_count == 0
                or (self._training is not None and self._training.is_alive()
                    and self._training is not threading.current_thread())):
            return
        job = c.start_training()
        self._trained_sessions = session
        if self.background:
            self._training = threading.Thread(target=self._train, args=(job,), name="reward-training", daemon=True)
            self._training.start()
        else:
            self._train(job)

    def _train(self, job) -> None:
        try:
            job.run()
        except Exception as exc:  # keep serving; the next session retries
            with self.lock:
                self._trained_sessions -= 1
                self._notify("on_error", f"reward-model training failed: {exc!r}")
            return
        with self.lock:
            if self._closed:  # finished after close(): the next start trains this session again
                return
            self.collector.finish_training(job)
            self.reward_model_answers = job.feedback_count
            version = self.collector.reward_model_version
            try:
                if self.store is not None:
                    self.store.save_reward_model(self.collector, self._trained_sessions)
            except Exception as exc:  # LabelStoreError
                # Not announced: a restart would retrain this session into a different model
                # under the same version number. The answers are stored; the next session's
                # model (or a restart's retraining) is stored and announced instead.
                self._notify("on_error", f"{exc}; reward model v{version} not published")
            else:
                if not self._closing:  # the next start announces the stored model
                    self._notify("on_model", version, self.collector.reward_model, self.collector.status())
            self._maybe_train()  # sessions that ended meanwhile

    # ------------------------------------------------------------------------------- listener
    def _announce_new_query(self) -> None:
        if self.listener is not None and hasattr(self.listener, "on_query"):
            self.get_query()  # creates (and stores) the next query, announced once

    def _announce_query(self, query: Query) -> None:
        if query.query_id != self._announced_query:
            self._announced_query = query.query_id
            self._notify("on_query", query)

    def _notify(self, event: str, *args) -> None:
        """Tell the listener; a listener that fails is reported (``on_error``), never raised:
        what it announces is stored already, and the training thread must go on (a node
        shutting down fails to publish a model that finished training meanwhile)."""
        hook = getattr(self.listener, event, None) if self.listener is not None else None
        if hook is None:
            return
        try:
            hook(*args)
        except Exception as exc:  # noqa: BLE001 - see above
            if event != "on_error":
                self._notify("on_error", f"announcing {event[3:]} failed: {exc!r}")
