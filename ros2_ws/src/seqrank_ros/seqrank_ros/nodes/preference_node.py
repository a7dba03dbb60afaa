"""preference node: SeqRank queries and answers over services, around one PreferenceService.

Segments come from /policy/transition; the segment replay, the comparison method, the session
schedule, the labelled pairs, the durable label store and reward-model training all live in
``seqrank_core.preference_service.PreferenceService`` (the object ``seqrank train`` drives in
process). This node converts messages to service calls and publishes what the service announces.

Every accepted answer is in ``<data_dir>/preference/labels.sqlite`` (``seqrank_core.label_store``)
before ``SubmitPreference`` acknowledges it, and so is each new pending query; on start the node
resumes from that file: the same session, the same pending query, the latest reward model.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import math
from dataclasses import dataclass, replace

import numpy as np
from diagnostic_msgs.msg import DiagnosticStatus
from rclpy.node import Node

from seqrank_core.checkpoint import resolve_data_dir
from seqrank_core.label_store import LabelStoreError, label_store_path
from seqrank_core.preference_service import PreferenceService
from seqrank_core.preferences import CollectorConfig
from seqrank_core.reward_model import RewardModelConfig
from seqrank_core.segments import Label, SegmentConfig
from seqrank_core.task import N_ACTIONS, OBS_DIM
from seqrank_interfaces.msg import Preference, Query, RewardModel, Transition
from seqrank_interfaces.srv import GetQuery, GetStatus, SubmitPreference
from seqrank_ros.conversions import ranking_to_msg, segment_to_msg, transition_from_msg
from seqrank_ros import names
from seqrank_ros.node_utils import LATCHED, Diagnostics, run_node
from seqrank_ros.params import declare_config
from seqrank_ros.validation import REWARD_MODEL_FORMAT, check_answer_source


@dataclass(frozen=True)
class PreferenceNodeConfig:
    """Parameters of the preference node beyond the collector's own."""

    obs_dim: int = OBS_DIM
    """Observation size of /policy/transition (the task's, ``seqrank_core.task.OBS_DIM``)."""
    n_actions: int = N_ACTIONS
    """Number of heading bins (``seqrank_core.task.N_ACTIONS``)."""
    seed: int = 0
    """Seed of segment sampling, sides and reward-model training."""
    data_dir: str = ""
    """Folder of durable state ('' = $SEQRANK_DATA_DIR, else $XDG_DATA_HOME/seqrank, i.e.
    ~/.local/share/seqrank). Every accepted answer is stored in <data_dir>/preference/labels.sqlite
    before it is acknowledged, and the node resumes from that file when it starts."""
    reward_model_in: str = ""
    """A `seqrank train` checkpoint whose reward model is the first one here (a warm start for
    fine-tuning: published as v1 at once, and each session continues it); '' = a fresh reward
    model, as the paper's fine-tuning does. Used only while the label store holds no trained
    model (a resumed run keeps its own)."""

    def __post_init__(self) -> None:
        if not 0 < self.obs_dim <= 1000:
            raise ValueError(f"obs_dim must be in 1..1000, got {self.obs_dim}")
        if not 1 < self.n_actions <= 255:
            raise ValueError(f"n_actions must be in 2..255, got {self.n_actions}")


_LIBC = None


def release_freed_memory() -> bool:
    """Give the heap pages that ``free`` kept back to the OS (glibc's ``malloc_trim(0)``, over
    every malloc arena); False where there is no glibc. Called after each reward-model training:
    a training's tensors (activations and gradients of batches of up to 256 segments) are freed
    when it ends, but glibc keeps those pages in its arenas, and as the training set grows each
    larger training left a higher peak resident, so the node grew in steps (383 -> 470 MiB in a
    30-minute soak). It changes no value, only which free pages stay mapped. It runs in the
    training thread with the service lock held: 3.7 ms median, 12 ms at most, measured."""
    global _LIBC
    if _LIBC is None:
        try:
            libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
            _LIBC = libc if hasattr(libc, "malloc_trim") else False
        except OSError:
            _LIBC = False
    if not _LIBC:
        return False
    _LIBC.malloc_trim(0)
    return True


def _f32(x: float) -> float:
    return float(x) if math.isfinite(x) else float("nan")


class PreferenceNode(Node):
    def __init__(self) -> None:
        super().__init__("preference")
        self.config = declare_config(self, PreferenceNodeConfig)
        segment = declare_config(self, SegmentConfig, prefix="segment.")
        reward = declare_config(self, RewardModelConfig, prefix="reward.")
        collector_cfg = replace(declare_config(self, CollectorConfig), segment=segment, reward=reward)
        store_path = label_store_path(resolve_data_dir(self.config.data_dir))
        self._query_pub = self.create_publisher(Query, names.PENDING_QUERY, LATCHED)
        self._answer_pub = self.create_publisher(Preference, names.ANSWERS, 100)
        self._model_pub = self.create_publisher(RewardModel, names.REWARD_MODEL, LATCHED)
        try:  # trains in a worker thread, so the services answer while it trains
            warm = None
            if self.config.reward_model_in:
                from seqrank_core.training import init_reward_model

                warm = init_reward_model(self.config.reward_model_in)
            self.service = PreferenceService(self.config.obs_dim, self.config.n_actions, collector_cfg,
                                             np.random.default_rng(self.config.seed), store_path,
                                             background=True, listener=self, warm_model=warm)
            if self.service.warm_started:
                self.get_logger().info(f"reward model v1 warm-started from {self.config.reward_model_in}")
        except (LabelStoreError, ValueError, OSError) as exc:
            self.get_logger().fatal(str(exc))
            raise SystemExit(f"preference node: {exc}") from exc
        self.method = collector_cfg.method
        self.create_subscription(Transition, names.TRANSITION, self._on_transition, 100)
        self.create_service(GetQuery, names.GET_QUERY, self._on_get_query)
        self.create_service(SubmitPreference, names.SUBMIT, self._on_submit)
        self.create_service(GetStatus, names.STATUS, self._on_status)
        Diagnostics(self, self._diagnostics)
        self._query_pub.publish(Query(available=False, method=self.method))
        self._log_resume(store_path, self.service.changed)
        self.service.start()  # latched model and pending query; a session a crash left untrained
        self.get_logger().info(f"preference node ready: method {self.method}, "
                               f"{collector_cfg.answers_per_update} answers per reward update, "
                               f"segments of {segment.length} steps, label store {store_path}")

    def _log_resume(self, path, changed: list[str]) -> None:
        s = self.service.status()
        if s.feedback_count == 0 and s.pending_query_id == 0:
            self.get_logger().info(f"label store {path}: nothing to resume, starting fresh")
            return
        self.get_logger().info(
            f"resumed from {path}: {s.feedback_count} answers -> {s.pair_count} pairs, session "
            f"{s.session_index} ({s.session_answers}/{s.answers_per_update} answers), pending query "
            f"{s.pending_query_id or 'none'}, reward model v{s.reward_model_version}")
        if changed:
            self.get_logger().warning(f"settings changed since the stored run: {', '.join(changed)}; "
                                      "new answers follow the new settings")

    def close(self) -> None:
        """Called by run_node on shutdown."""
        self.service.close()

    # -- messages in ------------------------------------------------------------------------------
    def _on_transition(self, msg: Transition) -> None:
        try:
            self.service.add_transition(**transition_from_msg(msg, self.config.obs_dim, self.config.n_actions))
        except ValueError as exc:
            self.service.bad_transitions += 1
            self.get_logger().error(f"transition ignored: {exc}", throttle_duration_sec=5.0)

    def _on_get_query(self, _req, res: GetQuery.Response) -> GetQuery.Response:
        query, why = self.service.get_query()
        res.method = self.method
        if query is None:
            res.available, res.message = False, why
            return res
        self._fill_query(res, query)
        res.message = f"query {query.query_id}: which segment is better?"
        return res

    def _on_submit(self, req: SubmitPreference.Request, res: SubmitPreference.Response):
        try:  # before the service: a bad source is refused like a bad id, nothing changes
            check_answer_source(str(req.source))
        except ValueError as exc:
            s = self.service.status()
            res.accepted, res.message = False, f"answer refused: {exc}"
            res.feedback_count, res.pair_count = s.feedback_count, s.pair_count
            self.get_logger().warning(res.message, throttle_duration_sec=5.0)
            return res
        result = self.service.submit(int(req.query_id), int(req.label), str(req.source))
        res.accepted, res.message = result.accepted, result.message
        res.feedback_count, res.pair_count = result.feedback_count, result.pair_count
        if not result.accepted:
            self.get_logger().warning(f"answer refused: {result.message}")
        return res

    def _on_status(self, _req, res: GetStatus.Response) -> GetStatus.Response:
        with self.service.lock:
            s = self.service.status()
            method = self.service.collector.method
            graph_size = len(method.graph)
            root = getattr(method, "root", None)
        res.method = s.method
        res.feedback_count, res.pair_count = s.feedback_count, s.pair_count
        res.efficiency = float(s.efficiency)
        res.segment_count = s.segment_count
        res.reward_model_version = s.reward_model_version
        res.conflict_count, res.skip_count, res.equal_count = s.conflict_count, s.skip_count, s.equal_count
        res.session, res.answers_per_session, res.session_feedback = (
            s.session_index, s.answers_per_update, s.session_answers)
        res.query_pending = s.pending_query_id != 0
        res.pending_query_id = s.pending_query_id
        res.reward_train_accuracy = _f32(s.train_accuracy)
        res.reward_heldout_accuracy = _f32(s.heldout_accuracy)
        res.root_segment_id = int(root) if root is not None else 0
        res.tree_size = graph_size
        res.message = (f"{s.feedback_count} answers -> {s.pair_count} pairs "
                       f"(x{s.efficiency:.2f}), reward model v{s.reward_model_version}")
        return res

    # -- messages out: the service's listener -------------------------------------------------------
    def on_query(self, query) -> None:
        msg = Query()
        self._fill_query(msg, query)
        self._query_pub.publish(msg)

    def on_answer(self, query, label: int, source: str, status) -> None:
        msg = Preference(query_id=query.query_id, label=int(label), source=source,
                         left=segment_to_msg(query.left), right=segment_to_msg(query.right),
                         feedback_count=status.feedback_count, pair_count=status.pair_count,
                         conflict_count=status.conflict_count, session=query.session)
        msg.defender = self._defender(query)
        msg.header.stamp = self.get_clock().now().to_msg()
        self._answer_pub.publish(msg)

    def on_model(self, version: int, model, s) -> None:
        msg = RewardModel(version=version, format=REWARD_MODEL_FORMAT, obs_dim=self.config.obs_dim,
                          n_actions=self.config.n_actions, ensemble_size=int(model.config.ensemble_size),
                          weights=model.to_bytes(), feedback_count=self.service.reward_model_answers,
                          pair_count=s.pair_count, train_accuracy=_f32(s.train_accuracy),
                          heldout_accuracy=_f32(s.heldout_accuracy))
        msg.header.stamp = self.get_clock().now().to_msg()
        self._model_pub.publish(msg)
        self.get_logger().info(f"reward model v{version}: {s.pair_count} pairs, train accuracy "
                               f"{s.train_accuracy:.3f}, held-out {s.heldout_accuracy:.3f}")
        release_freed_memory()  # the finished training's freed tensors (release_freed_memory)

    def on_error(self, message: str) -> None:
        self.get_logger().error(message, throttle_duration_sec=5.0)

    def _defender(self, query) -> int:
        """Query.DEFENDER_* of a core query (pairwise comparison has no defender)."""
        if self.method == "pairwise":
            return Query.DEFENDER_NONE
        return Query.DEFENDER_LEFT if query.defender_side == Label.LEFT else Query.DEFENDER_RIGHT

    def _fill_query(self, msg, query) -> None:
        msg.available = True
        msg.query_id = query.query_id
        msg.left = segment_to_msg(query.left)
        msg.right = segment_to_msg(query.right)
        msg.defender = self._defender(query)
        msg.method = self.method
        msg.session = query.session
        msg.confirms_query_id = query.confirms
        ranking_to_msg(msg, query.ranking)

    def _diagnostics(self):
        s = self.service.status()
        store = self.service.store
        level, message = DiagnosticStatus.OK, f"{s.feedback_count} answers, {s.pair_count} pairs"
        if store.last_error:
            level, message = DiagnosticStatus.ERROR, f"label store failing: {store.last_error}"
        return level, message, {
            "method": s.method, "efficiency": f"{s.efficiency:.3f}", "replay_steps": s.replay_steps,
            "label_store": str(store.path),
            "reward_model_version": s.reward_model_version, "conflicts": s.conflict_count,
            "bad_transitions": self.service.bad_transitions}


def main(args: list[str] | None = None) -> int:
    return run_node(PreferenceNode, args=args)


if __name__ == "__main__":
    raise SystemExit(main())
