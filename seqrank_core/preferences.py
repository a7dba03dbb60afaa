"""PreferenceCollector: the whole preference-side state machine.

The ROS preference node is a thin wrapper around one collector (``GetQuery``,
``SubmitPreference``, ``GetStatus``); the in-process trainer drives the same object with a
scripted teacher. The collector owns the segment replay, the comparison method, the pending
query, answer validation, the labelled pairs, the reward model and its training.

Sessions (SeqRank, Sec. 3): answers are grouped into sessions of N = ``answers_per_update``
answers; after each session the reward model is trained on all labelled pairs so far and
``reward_model_version`` goes up. With the paper's setting a session ranks M = N + 1 fresh
segments (one defender to start, then one new challenger per answer). What carries over to
the next session: the labelled pairs of all earlier sessions (the training set only grows),
the reward model, the replay, the query-id counter and every count. What does not (unless
``carry_ranking=True``): the ranking itself. A new session starts a new tree from segments
drawn from the *current* replay, which the policy has meanwhile refilled; carrying an old
root over would keep comparing fresh segments against an ever-better old champion, so most
challengers would lose and each answer would add only about one pair.

Confirming re-asks (``confirm_fraction`` > 0, off by default): a share of the answers is held
and the same pair asked again, sides swapped, before the answer enters the ranking
(``seqrank_core.confirmation``); with 0 the queries and the rng draws are exactly as without.

Disagreement sampling (``challenger_selection="disagreement"``, off by default): the challenger
is the most disputed of a few uniform candidates under the reward-model ensemble (B-Pref's
disagreement sampling, here choosing the challenger). It changes only which segments are drawn:
the log names them, so a restore replays it without drawing.

Persistence: the answer log is the source of truth. ``state_dict()`` is JSON-able (segments
as lists, model weights base64); ``from_state_dict`` replays the log through the same
comparison code and rebuilds the trees, closure and counters exactly.
"""

from __future__ import annotations

import base64
import warnings
from dataclasses import asdict, dataclass, field
from typing import Any, Callable

import numpy as np

from seqrank_core.comparison import METHODS, ComparisonMethod, RankingView, make_method
from seqrank_core.confirmation import CONFIRMED, DECLINED, DISAGREED, confirms, resolve
from seqrank_core.reward_model import (PairDataset, RewardModel, RewardModelConfig, TrainReport,
                                        segment_next_observations)
from seqrank_core.segments import Label, Segment, SegmentConfig, SegmentReplay
from seqrank_core.teachers import ScriptedTeacher

__all__ = [
    "CHALLENGER_SELECTIONS",
    "AnswerRecord",
    "CollectorConfig",
    "RewardTraining",
    "PreferenceCollector",
    "Query",
    "Status",
    "SubmitResult",
]


CHALLENGER_SELECTIONS = ("uniform", "disagreement", "disagreement_pref", "disagreement_logit")


def _dispute(diff: np.ndarray, selection: str) -> np.ndarray:
    """Per candidate, how much the members disagree on a comparison, from ``diff`` = R_a - R_b
    ([members, candidates]): the std of R_a - R_b itself (``disagreement_logit``) or of the
    preference probability sigmoid(R_a - R_b) (otherwise, B-Pref's measure)."""
    score = diff if selection == "disagreement_logit" else 0.5 * (1.0 + np.tanh(0.5 * diff))
    return score.std(0)


@dataclass(frozen=True)
class CollectorConfig:
    """Preference collection and reward-model update schedule."""

    method: str = "root"
    """Comparison method: ``pairwise``, ``sequential``, ``root`` or ``insertion``."""
    answers_per_update: int = 20
    """N: answers per session; the reward model is trained after each session."""
    carry_ranking: bool = False
    """Keep the ranking tree across sessions (default: a fresh tree per session, as the paper)."""
    insertion_max_list: int = 0
    """insertion only: most segments its ranked list keeps, the oldest evicted beyond (0: no
    limit); with ``carry_ranking`` this bounds the list carried across sessions."""
    confirm_fraction: float = 0.0
    """Share of the answers (LEFT, RIGHT, EQUAL) held back and asked again, sides swapped, as
    the next query; the held answer enters the ranking only if the confirmation repeats it, and
    a contradicting one counts as a conflict and drops the pair (``seqrank_core.confirmation``).
    0: never (the paper's methods, unchanged); 1: every answer that has room for its
    confirmation in the session and the feedback budget."""
    train_reward_model: bool = True
    """Train the reward model at the end of each session."""
    reinit_reward_model: bool = False
    """Re-initialise the reward model before each training (else continue from the last)."""
    holdout_fraction: float = 0.1
    """Fraction of the labelled pairs held out to report held-out pair accuracy."""
    holdout_by: str = "pair"
    """How the held-out data is drawn: ``pair`` (a random ``holdout_fraction`` of all labelled
    pairs: they share segments with training pairs, which flatters a method whose closure
    restates its answers) or ``session`` (every pair of a random ``holdout_fraction`` of the
    finished sessions, none of whose segments is trained on; needs a fresh ranking per session)."""
    stop_on: str = "pairs"
    """What the early stop (``RewardModelConfig.target_accuracy``) measures: ``pairs`` (all
    training pairs, the closure included) or ``answers`` (the teacher's direct answers only, so
    a method with many implied pairs does not stop earlier or later for that reason)."""
    reward_seed: int = 0
    """Seed of the reward model's initial weights."""
    feedback_start: int = 0
    """Transitions fed before the first query is asked (0: as soon as two windows exist)."""
    session_interval: int = 0
    """Transitions fed between the starts of two sessions, so each session ranks segments of a
    newer policy (the trainer's ``feedback_interval``); 0 starts the next session at once."""
    feedback_budget: int = 0
    """Answers after which no more queries are asked (0: no limit)."""
    max_draw_attempts: int = 20
    """Draws tried to find a window new to the session; after that no query is made yet."""
    challenger_selection: str = "uniform"
    """How a fresh challenger is drawn: ``uniform`` (from the segment replay, the paper's) or
    ``disagreement`` (B-Pref's disagreement sampling: of ``disagreement_candidates`` uniform
    windows, the one whose predicted return the reward-model ensemble disputes most, std over
    members; a query of two fresh segments, every pairwise one, takes the candidate pair with the
    largest std of the predicted preference probability). Two variants score the comparison the
    challenger will actually be asked, against its defender: ``disagreement_pref`` (B-Pref's
    measure: the std over members of P(challenger beats defender) = sigmoid(R_c - R_d)) and
    ``disagreement_logit`` (imitation's ``ActiveSelectionFragmenter`` with
    ``uncertainty_on="logit"``: the std of R_c - R_d); for two fresh segments they score the
    candidate pairs the same way. Every ``disagreement*`` needs ``reward.ensemble_size >= 2`` and
    is uniform until the first reward model."""
    disagreement_candidates: int = 10
    """``disagreement``: candidate windows (pairs, for two fresh segments) drawn per query."""
    segment: SegmentConfig = field(default_factory=SegmentConfig)
    """Segment length H, sampling and replay capacity."""
    reward: RewardModelConfig = field(default_factory=RewardModelConfig)
    """Reward model size and training schedule."""

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise ValueError(f"method must be one of {sorted(METHODS)}, got {self.method!r}")
        if self.insertion_max_list < 0 or (self.insertion_max_list and self.method != "insertion"):
            raise ValueError(f"insertion_max_list must be >= 0, and 0 unless method is insertion; "
                             f"got {self.insertion_max_list} with method {self.method!r}")
        if self.answers_per_update < 1:
            raise ValueError(f"answers_per_update must be >= 1, got {self.answers_per_update}")
        if not 0.0 <= self.confirm_fraction <= 1.0:  # also refuses NaN
            raise ValueError(f"confirm_fraction must be in [0, 1], got {self.confirm_fraction}")
        if not 0.0 <= self.holdout_fraction < 1.0:
            raise ValueError(f"holdout_fraction must be in [0, 1), got {self.holdout_fraction}")
        if self.holdout_by not in ("pair", "session"):
            raise ValueError(f"holdout_by must be 'pair' or 'session', got {self.holdout_by!r}")
        if self.holdout_by == "session" and self.carry_ranking:
            raise ValueError("holdout_by='session' needs a fresh ranking per session (carry_ranking=False)")
        if self.stop_on not in ("pairs", "answers"):
            raise ValueError(f"stop_on must be 'pairs' or 'answers', got {self.stop_on!r}")
        for name in ("feedback_start", "session_interval", "feedback_budget"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        if self.max_draw_attempts < 1:
            raise ValueError(f"max_draw_attempts must be >= 1, got {self.max_draw_attempts}")
        if self.challenger_selection not in CHALLENGER_SELECTIONS:
            raise ValueError(f"challenger_selection must be one of {CHALLENGER_SELECTIONS}, "
                             f"got {self.challenger_selection!r}")
        if self.disagreement_candidates < 1:
            raise ValueError(f"disagreement_candidates must be >= 1, got {self.disagreement_candidates}")

    def check_reward_model(self) -> None:
        """The checks that need ``reward`` as it will be used. Not in ``__post_init__``: a node
        declares the collector's own fields first, with the default ``reward``, and sets the
        declared ``reward.*`` after (``PreferenceCollector`` and ``TrainConfig`` call this)."""
        if self.challenger_selection.startswith("disagreement") and self.reward.ensemble_size < 2:
            raise ValueError(f"challenger_selection={self.challenger_selection!r} needs an ensemble to disagree: "
                             f"reward.ensemble_size must be >= 2, got {self.reward.ensemble_size}")
        if self.reinit_reward_model and self.reward.keep_optimizer:
            warnings.warn("reward.keep_optimizer with reinit_reward_model: each re-initialised model "
                          "starts with a fresh optimiser, so nothing is kept", stacklevel=3)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> CollectorConfig:
        """Inverse of ``dataclasses.asdict``."""
        d = dict(d)
        d["segment"] = SegmentConfig(**d.get("segment", {}))
        d["reward"] = RewardModelConfig(**d.get("reward", {}))
        return cls(**d)


@dataclass(frozen=True)
class Query:
    """A pending comparison. ``defender_side`` is the side (LEFT/RIGHT) showing the defender;
    it is drawn at random so position bias does not correlate with the method."""

    query_id: int
    left: Segment
    right: Segment
    defender_side: Label
    session: int
    confirms: int = 0
    """Not 0: this query asks the pair of that (held) query again, to confirm its answer."""
    ranking: RankingView | None = None
    """The method's ranked list and this challenger's open bracket (insertion; else None)."""


@dataclass(frozen=True)
class SubmitResult:
    """Answer to ``submit`` (mirrors ``SubmitPreference.srv``)."""

    accepted: bool
    message: str
    feedback_count: int
    pair_count: int


@dataclass(frozen=True)
class Status:
    """Answer to ``status`` (a superset of ``GetStatus.srv``)."""

    method: str
    feedback_count: int  #: accepted answers, skips included
    pair_count: int  #: labelled pairs after augmentation
    efficiency: float  #: pair_count / feedback_count (0 before the first answer)
    segment_count: int  #: segments that entered a ranking
    conflict_count: int  #: answers that contradicted an existing pair or the held answer they confirm
    skip_count: int
    equal_count: int
    reward_model_version: int  #: 0 until the first training
    train_accuracy: float  #: of the last training (nan before)
    heldout_accuracy: float
    session_index: int
    session_answers: int  #: answers in the current session
    answers_per_update: int
    replay_steps: int
    pending_query_id: int  #: 0 when no query is pending
    confirm_count: int  #: confirming queries answered (``confirm_fraction``)
    confirmed_count: int  #: held answers their confirmation repeated (they entered the ranking)
    held_query_id: int  #: the answer held for its confirmation (0: none)


@dataclass(frozen=True)
class AnswerRecord:
    """One accepted answer: the log entry replayed on restore."""

    query_id: int
    session: int
    defender_id: int
    challenger_id: int
    defender_side: Label
    label: Label  #: as submitted (relative to left/right)
    source: str

    def relative_label(self) -> Label:
        """The label relative to (defender, challenger)."""
        if self.label in (Label.EQUAL, Label.SKIP) or self.defender_side == Label.LEFT:
            return self.label
        return Label.RIGHT if self.label == Label.LEFT else Label.LEFT


_NAN = float("nan")
#: What a confirming answer did to the held one (``SubmitResult.message``).
_OUTCOMES = {CONFIRMED: "is confirmed and enters the ranking",
             DECLINED: "is not confirmed (skip): the pair is dropped",
             DISAGREED: "is contradicted (a conflict): the pair is dropped"}


@dataclass
class RewardTraining:
    """A reward-model training taken out of the collector (see ``start_training``)."""

    model: RewardModel
    train: PairDataset
    heldout: PairDataset | None
    seed: int
    feedback_count: int  #: answers the training data comes from
    report: TrainReport | None = None
    stop_data: PairDataset | None = None  #: what the early stop measures (None: ``train``)

    def run(self) -> TrainReport:
        """Fit the model (touches nothing but this job)."""
        self.report = self.model.train(self.train, np.random.default_rng(self.seed), self.heldout,
                                       stop_data=self.stop_data)
        return self.report


class PreferenceCollector:
    """Queries, answers, augmented pairs and reward-model updates (see module docstring)."""

    def __init__(
        self,
        obs_dim: int,
        n_actions: int,
        config: CollectorConfig | None = None,
        rng: np.random.Generator | None = None,
    ) -> None:
        self.config = config or CollectorConfig()
        self.config.check_reward_model()
        self.rng = rng if rng is not None else np.random.default_rng(0)
        self.obs_dim, self.n_actions = obs_dim, n_actions
        self.replay = SegmentReplay(obs_dim, n_actions, self.config.segment)
        self.reward_model = self._new_reward_model()
        self._segments: dict[int, Segment] = {}  # every segment ever shown in a query
        self._answers: list[AnswerRecord] = []
        self._pending: Query | None = None
        self._next_query_id = 1  # 0 is never a valid id
        self._reset_ranking()
        self.reward_model_version = 0
        self.last_train: TrainReport | None = None

    def _new_reward_model(self) -> RewardModel:
        return RewardModel(self.obs_dim, self.n_actions, self.config.reward, self.config.reward_seed)

    def _reset_ranking(self) -> None:
        self._method: ComparisonMethod = make_method(self.config.method, self.config.insertion_max_list)
        self._session_windows: set[tuple[int, int]] = set()  # windows used this session
        self._past_pairs: list[tuple[int, int, float]] = []
        self._past_conflicts = self._past_segments = 0
        self._session = self._session_answers = 0
        self._steps_fed = 0  # transitions fed so far (the schedule's clock)
        self._last_session_start: int | None = None  # _steps_fed when the last finished session began
        self._session_started_at: int | None = None  # _steps_fed when the current session began
        self._skips = self._equals = 0
        self._held: AnswerRecord | None = None  # an answer waiting for its confirming query
        self._confirms = self._confirmed = self._disagreements = 0
        self._last_outcome = ""  # of the last confirmation (confirmation.CONFIRMED, ...)

    # ------------------------------------------------------------------ feeding
    def add_transition(
        self, episode: int, step: int, obs: np.ndarray, action: int, true_reward: float | None,
        next_obs: np.ndarray | None = None, joints: np.ndarray | None = None,
    ) -> None:
        """Feed one step to the segment replay (``next_obs`` and ``joints``: its optional
        display columns, ``SegmentReplay.add_transition``)."""
        self.replay.add_transition(episode, step, obs, action, true_reward, next_obs, joints)
        self._steps_fed += 1

    def end_episode(self, episode: int, terminated: bool, final_obs: np.ndarray | None = None) -> None:
        """Close an episode; a terminated one may be padded with its absorbing state
        (``SegmentReplay.end_episode``)."""
        self.replay.end_episode(episode, terminated, final_obs)

    def add_episode(
        self, episode: int, observations: np.ndarray, actions: np.ndarray,
        true_rewards: np.ndarray | None = None,
    ) -> None:
        """Feed a whole episode."""
        self.replay.add_episode(episode, observations, actions, true_rewards)

    # ------------------------------------------------------------------ queries
    @property
    def method(self) -> ComparisonMethod:
        """The current session's comparison method (and its graph)."""
        return self._method

    def get_query(self) -> Query | None:
        """The pending query, creating one if needed; None while the replay holds no
        segment of length H (``query_unavailable_reason`` says why)."""
        if self._pending is not None:
            return self._pending
        if self._held is not None:
            return self._confirming_query(self._held)
        if not self.replay.can_sample() or self._schedule_wait():
            return None
        defender_id = self._method.defender()
        challenger_id = self._method.challenger()
        taken = set(self._session_windows)
        if defender_id is None and challenger_id is None and self._by_disagreement():
            pair = self._draw_disputed_pair(taken)
            if pair is None:
                return None
            defender, challenger = pair
        else:
            if defender_id is None:
                defender = self._draw(taken)
                if defender is None:
                    return None
            else:
                defender = self._segments[defender_id]
            taken.add((defender.episode, defender.start_step))
            # The challenger is always a window new to this session (M = N + 1 segments per
            # session): comparing a window with itself, or re-asking a ranked one, adds nothing.
            # A method may pin it instead (insertion: the segment whose bracket is still open).
            if challenger_id is not None:
                challenger = self._segments[challenger_id]
            elif self._by_disagreement():
                challenger = self._draw_disputed(taken, defender)
            else:
                challenger = self._draw(taken)
            if challenger is None:
                return None
        for seg in (defender, challenger):
            self._session_windows.add((seg.episode, seg.start_step))
            self._segments[seg.segment_id] = seg
        if self._session_answers == 0 and self._session_started_at is None:
            self._session_started_at = self._steps_fed
        side = Label.LEFT if self.rng.random() < 0.5 else Label.RIGHT
        left, right = (defender, challenger) if side == Label.LEFT else (challenger, defender)
        self._pending = Query(self._next_query_id, left, right, side, self._session,
                              ranking=self._method.ranking_view())
        self._next_query_id += 1
        return self._pending

    def _confirming_query(self, held: AnswerRecord) -> Query:
        """The held answer's pair again, sides swapped (no draw: position bias is countered and
        the rng stream of the other queries is the same as without confirmation)."""
        defender, challenger = self._segments[held.defender_id], self._segments[held.challenger_id]
        side = Label.RIGHT if held.defender_side == Label.LEFT else Label.LEFT
        left, right = (defender, challenger) if side == Label.LEFT else (challenger, defender)
        self._pending = Query(self._next_query_id, left, right, side, self._session,
                              confirms=held.query_id, ranking=self._method.ranking_view())
        self._next_query_id += 1
        return self._pending

    @property
    def pending_query(self) -> Query | None:
        """The query waiting for an answer, without creating one."""
        return self._pending

    def _schedule_wait(self) -> str:
        """Why the feedback schedule holds the next query back ('' when it does not)."""
        cfg = self.config
        if cfg.feedback_budget and self.feedback_count >= cfg.feedback_budget:
            return f"the feedback budget of {cfg.feedback_budget} answers is spent"
        if self._session_answers or self._session_started_at is not None:
            return ""  # inside a session: keep asking
        if self._steps_fed < cfg.feedback_start:
            return f"feedback starts after {cfg.feedback_start} transitions ({self._steps_fed} so far)"
        last = self._last_session_start
        if last is not None and self._steps_fed - last < cfg.session_interval:
            return (f"next session after {cfg.session_interval} new transitions "
                    f"({self._steps_fed - last} since the last one began)")
        return ""

    def query_unavailable_reason(self) -> str:
        """Human-readable reason ``get_query`` returns None ('' when a query is pending)."""
        if self._pending is not None:
            return ""
        waiting = self._schedule_wait()
        if waiting:
            return waiting
        if not self.replay.can_sample():
            return (
                f"no segment of {self.config.segment.length} steps yet: the replay holds "
                f"{self.replay.n_steps} steps in {self.replay.n_episodes} episodes"
            )
        return (
            f"waiting for new segments: no window of the replay ({self.replay.n_steps} steps in "
            f"{self.replay.n_episodes} episodes) is new to this session after "
            f"{self.config.max_draw_attempts} draws"
        )

    def _draw(self, taken: set[tuple[int, int]]) -> Segment | None:
        """A segment whose window is not in ``taken`` (None after ``max_draw_attempts`` tries)."""
        for _ in range(self.config.max_draw_attempts):
            seg = self.replay.sample(self.rng)
            if (seg.episode, seg.start_step) not in taken:
                return seg
        return None

    def _by_disagreement(self) -> bool:
        """Whether fresh segments are chosen by ensemble disagreement now (a model exists)."""
        return self.config.challenger_selection.startswith("disagreement") and self.reward_model_version > 0

    def _candidates(self, taken: set[tuple[int, int]], count: int) -> list[Segment]:
        """Up to ``count`` uniform draws, windows new to ``taken`` and distinct."""
        seen, found = set(taken), []
        for _ in range(count):
            seg = self._draw(seen)
            if seg is None:
                break
            seen.add((seg.episode, seg.start_step))
            found.append(seg)
        return found

    def _member_returns(self, segments: list[Segment]) -> np.ndarray | None:
        """float[k, S]: each ensemble member's predicted return of ``segments`` (None when the
        model cannot score them: a potential model and a segment without its next state)."""
        nxt = np.stack([segment_next_observations(s) for s in segments])
        if self.reward_model.needs_next_observations and not np.all(np.isfinite(nxt)):
            return None
        return self.reward_model.member_segment_returns(
            np.stack([s.observations for s in segments]), np.stack([s.actions for s in segments]).astype(np.int64),
            np.stack([s.mask for s in segments]), nxt).astype(np.float64)

    def _draw_disputed(self, taken: set[tuple[int, int]], defender: Segment) -> Segment | None:
        """The challenger the ensemble disputes most, of ``disagreement_candidates`` uniform
        windows: by the std over the members of its predicted return (``disagreement``), of
        P(it beats ``defender``) (``disagreement_pref``) or of R_c - R_d (``disagreement_logit``)."""
        found = self._candidates(taken, self.config.disagreement_candidates)
        if len(found) < 2:
            return found[0] if found else None
        selection = self.config.challenger_selection
        returns = self._member_returns(found if selection == "disagreement" else [*found, defender])
        if returns is None:
            return found[0]
        score = (returns.std(0) if selection == "disagreement"
                 else _dispute(returns[:, :-1] - returns[:, -1:], selection))  # R_c - R_d per member
        return found[int(np.argmax(score))]

    def _draw_disputed_pair(self, taken: set[tuple[int, int]]) -> tuple[Segment, Segment] | None:
        """Two fresh segments as B-Pref's disagreement sampling picks a pair: of
        ``disagreement_candidates`` uniform pairs, the one whose predicted preference
        probability sigmoid(R_a - R_b) has the largest std over the members (of R_a - R_b
        itself with ``disagreement_logit``)."""
        found = self._candidates(taken, 2 * self.config.disagreement_candidates)
        n_pairs = len(found) // 2
        if n_pairs == 0:
            return None
        returns = self._member_returns(found[: 2 * n_pairs]) if n_pairs > 1 else None
        best = 0
        if returns is not None:
            best = int(np.argmax(_dispute(returns[:, 0::2] - returns[:, 1::2], self.config.challenger_selection)))
        return found[2 * best], found[2 * best + 1]

    # ------------------------------------------------------------------ answers
    def submit(self, query_id: int, label: int, source: str = "",
               before_accept: Callable[[AnswerRecord], None] | None = None) -> SubmitResult:
        """Answer the pending query. Refused (state unchanged) for an unknown, stale or
        repeated ``query_id`` or a label outside 1..4.

        ``before_accept(record)`` runs once the answer is applied and before it is acknowledged
        (``seqrank_core.label_store`` writes it to disk there). If it raises, the answer is
        refused with the exception's message and the collector is exactly as before the call.
        """
        try:
            lab = Label(int(label))
        except (TypeError, ValueError):
            return self._refuse(
                f"label {label!r} is not one of LEFT=1, RIGHT=2, EQUAL=3, SKIP=4"
            )
        try:
            qid = int(query_id)
        except (TypeError, ValueError):
            return self._refuse(f"query id {query_id!r} is not an integer")
        pending = self._pending
        if pending is None or qid != pending.query_id:
            if 0 < qid < self._next_query_id:
                now = f"the pending query is {pending.query_id}" if pending else "call get_query"
                return self._refuse(f"query {qid} was already answered ({now})")
            latest = self._next_query_id - 1
            return self._refuse(
                f"unknown query id {qid}: no such query was issued (latest is {latest})"
            )
        if pending.defender_side == Label.LEFT:
            defender, challenger = pending.left, pending.right
        else:
            defender, challenger = pending.right, pending.left
        record = AnswerRecord(
            pending.query_id, self._session, defender.segment_id, challenger.segment_id,
            pending.defender_side, lab, str(source),
        )
        undo = self._undo_point()
        hold = self._should_hold(record)
        self._apply(record, train=False, hold=hold)  # trained below, once the answer is safely accepted
        self._pending = None
        if before_accept is not None:
            try:
                before_accept(record)
            except Exception as exc:  # the hook's failure refuses the answer; nothing changes
                self._roll_back(undo)
                return self._refuse(f"answer to query {qid} not accepted: {exc}")
        if (self._session != undo["session"] and self.config.train_reward_model
                and self.pair_count > 0):
            self.train_reward_model()  # same pairs and rng draws as training before the session bump
        message = "accepted"
        if hold:
            message = "accepted; held until the next query, the same pair, confirms it"
        elif pending.confirms:
            message = f"accepted; the answer to query {pending.confirms} " + _OUTCOMES[self._last_outcome]
        return SubmitResult(True, message, self.feedback_count, self.pair_count)

    def _should_hold(self, record: AnswerRecord) -> bool:
        """Whether a new answer waits for a confirming query (``confirm_fraction``). Only when
        its confirmation fits in the session and the feedback budget, so a session never ends
        and the budget never runs out with an answer held. Draws from the rng only for a
        fraction strictly between 0 and 1."""
        cfg, fraction = self.config, self.config.confirm_fraction
        if fraction <= 0.0 or self._held is not None or record.label == Label.SKIP:
            return False
        if self._session_answers + 2 > cfg.answers_per_update:
            return False
        if cfg.feedback_budget and self.feedback_count + 2 > cfg.feedback_budget:
            return False
        return fraction >= 1.0 or bool(self.rng.random() < fraction)

    def _undo_point(self) -> dict[str, Any]:
        """What ``_roll_back`` needs besides the answer log (which it replays)."""
        return {"answers": len(self._answers), "session": self._session, "pending": self._pending,
                "held": self._held.query_id if self._held else 0,
                "steps_fed": self._steps_fed, "session_started_at": self._session_started_at,
                "last_session_start": self._last_session_start,
                "session_windows": set(self._session_windows)}

    def _roll_back(self, undo: dict[str, Any]) -> None:
        """Undo answers applied after ``undo`` by replaying the log before them."""
        self.replay_answers(self._answers[: undo["answers"]], session=undo["session"], held=undo["held"])
        self._pending = undo["pending"]
        self._steps_fed = undo["steps_fed"]
        self._session_started_at = undo["session_started_at"]
        self._last_session_start = undo["last_session_start"]
        self._session_windows = undo["session_windows"]

    def _refuse(self, message: str) -> SubmitResult:
        return SubmitResult(False, message, self.feedback_count, self.pair_count)

    def _apply(self, record: AnswerRecord, train: bool, count_sessions: bool = True,
               hold: bool = False) -> None:
        held = self._held
        if held is not None:  # the confirming answer decides what enters (confirmation.resolve)
            if not confirms(held, record):
                raise ValueError(f"query {record.query_id} should confirm the answer to query "
                                 f"{held.query_id} (the same pair), but pairs segments "
                                 f"{record.defender_id} and {record.challenger_id}")
            label, self._last_outcome = resolve(held.relative_label(), record.relative_label())
            self._method.record(held.defender_id, held.challenger_id, label)
            self._held = None
            self._confirms += 1
            self._confirmed += self._last_outcome == CONFIRMED
            self._disagreements += self._last_outcome == DISAGREED
        elif hold:
            self._held = record  # enters the ranking only once confirmed
        else:
            self._method.record(record.defender_id, record.challenger_id, record.relative_label())
        self._answers.append(record)
        for segment_id in (record.defender_id, record.challenger_id):
            seg = self._segments.get(segment_id)  # already there live; rebuilt when replaying
            if seg is not None:
                self._session_windows.add((seg.episode, seg.start_step))
        self._skips += record.label == Label.SKIP
        self._equals += record.label == Label.EQUAL
        self._session_answers += 1
        if count_sessions and self._session_answers >= self.config.answers_per_update:
            self._end_session(train)

    def _end_session(self, train: bool) -> None:
        if self._held is not None:  # _should_hold leaves room for the confirmation in the session
            raise ValueError(f"session {self._session} cannot end with the answer to query "
                             f"{self._held.query_id} waiting for its confirmation")
        if train and self.config.train_reward_model and self.pair_count > 0:
            self.train_reward_model()
        self._session += 1
        self._session_answers = 0
        self._last_session_start, self._session_started_at = self._session_started_at, None
        if not self.config.carry_ranking:
            graph = self._method.graph
            self._past_pairs.extend(graph.pairs())
            self._past_conflicts += graph.conflict_count
            self._past_segments += len(graph)
            self._method = make_method(self.config.method, self.config.insertion_max_list)
            self._session_windows = set()

    def answer_with(self, teacher: ScriptedTeacher, rng: np.random.Generator) -> SubmitResult | None:
        """Let a scripted teacher answer the pending query (None if no query is available)."""
        query = self.get_query()
        if query is None:
            return None
        return self.submit(query.query_id, teacher.answer(query.left, query.right, rng), teacher.name)

    # ------------------------------------------------------------------ reward
    def pair_dataset(self) -> PairDataset:
        """All labelled pairs over a table of their segments."""
        return PairDataset.from_pairs(self.labelled_pairs(), self._segments,
                                      self.config.segment.length, self.obs_dim)

    def train_reward_model(self) -> TrainReport:
        """Train on every labelled pair now (held-out split per ``holdout_fraction``)."""
        job = self.start_training()
        job.run()
        return self.finish_training(job)

    def start_training(self) -> RewardTraining:
        """Snapshot what a training needs, so that it can run without holding the collector.

        The ROS node trains in a worker thread while it keeps answering queries: it calls this
        under its lock, ``job.run()`` outside it, then :meth:`finish_training` under the lock.
        """
        data = self.pair_dataset()
        if data.n_pairs == 0:
            raise ValueError("no labelled pairs yet")
        model = self._new_reward_model() if self.config.reinit_reward_model else self.reward_model.copy()
        if self.config.holdout_by == "session":
            train_rows, held_rows = self._session_split(data)
        else:
            order = self.rng.permutation(data.n_pairs)
            n_hold = int(round(self.config.holdout_fraction * data.n_pairs))
            n_hold = min(n_hold, data.n_pairs - 1)
            train_rows, held_rows = order[n_hold:], order[:n_hold]
        held = data.subset(held_rows) if len(held_rows) else None
        stop = self._direct_answers(data, train_rows) if self.config.stop_on == "answers" else None
        seed = int(self.rng.integers(2**63 - 1))
        return RewardTraining(model, data.subset(train_rows), held, seed, self.feedback_count, stop_data=stop)

    def _pair_keys(self, data: PairDataset) -> list[tuple[int, int]]:
        """(left segment id, right segment id) of every pair of ``data`` (its table is sorted ids)."""
        ids = sorted({i for a, b, _ in self.labelled_pairs() for i in (a, b)})
        return [(ids[int(a)], ids[int(b)]) for a, b in zip(data.left, data.right)]

    def _session_split(self, data: PairDataset) -> tuple[np.ndarray, np.ndarray]:
        """Rows of the training and held-out pairs when whole sessions are held out."""
        session_of = {}
        for record in self._answers:
            for sid in (record.defender_id, record.challenger_id):
                session_of.setdefault(sid, record.session)
        keys = self._pair_keys(data)
        pair_session = np.array([session_of.get(a, -1) for a, _ in keys])
        sessions = np.unique(pair_session[pair_session >= 0])
        n_hold = int(round(self.config.holdout_fraction * len(sessions)))
        if len(sessions) >= 2:
            n_hold = min(max(n_hold, 1), len(sessions) - 1)
        else:
            n_hold = 0
        held_sessions = self.rng.choice(sessions, size=n_hold, replace=False) if n_hold else np.array([], int)
        held = np.isin(pair_session, held_sessions)
        return np.flatnonzero(~held), np.flatnonzero(held)

    def _direct_answers(self, data: PairDataset, train_rows: np.ndarray) -> PairDataset | None:
        """The training pairs that are a teacher's own answers (not implied by the closure)."""
        direct = {(r.defender_id, r.challenger_id) for r in self._answers if r.label != Label.SKIP}
        direct |= {(b, a) for a, b in direct}
        keys = self._pair_keys(data)
        rows = np.array([i for i in train_rows if keys[int(i)] in direct], dtype=np.int64)
        return data.subset(rows) if len(rows) else None

    def warm_start(self, model: RewardModel) -> None:
        """Start from ``model`` (a reward model trained elsewhere, e.g. in pre-training) as
        version 1, before any training of this collector: queries, the policy's relabelling and
        the next trainings (which continue the current model) all build on it. The paper
        re-initialises instead; this is the fine-tuning option ``init_reward_model``.

        Raises:
            ValueError: a model was trained here already, or ``model`` does not fit the
                collector (its observation size, actions or input form).
        """
        if self.reward_model_version:
            raise ValueError(f"warm start needs a collector with no reward model yet (it has v{self.reward_model_version})")
        mine = self.reward_model
        if (model.obs_dim, model.n_actions) != (mine.obs_dim, mine.n_actions):
            raise ValueError(f"warm-start reward model is for obs_dim {model.obs_dim}, {model.n_actions} actions; "
                             f"this collector has {mine.obs_dim}, {mine.n_actions}")
        if model.config.inputs != mine.config.inputs:
            raise ValueError(f"warm-start reward model has inputs {model.config.inputs!r}; this collector's "
                             f"reward.inputs is {mine.config.inputs!r}")
        self.reward_model = model
        self.reward_model_version = 1

    def finish_training(self, job: RewardTraining) -> TrainReport:
        """Install a finished :class:`RewardTraining` as the current model (version + 1)."""
        if job.report is None:
            raise ValueError("the training job has not run")
        self.reward_model = job.model
        self.last_train = job.report
        self.reward_model_version += 1
        return job.report

    def reward_fn(self, obs: np.ndarray, actions: np.ndarray, next_obs: np.ndarray | None = None) -> np.ndarray:
        """Per-step rewards from the current model (zeros before the first training)."""
        if self.reward_model_version == 0:
            return np.zeros(np.asarray(actions).shape[0], dtype=np.float32)
        return self.reward_model.step_rewards(obs, actions, next_obs)

    # ------------------------------------------------------------------ status
    def labelled_pairs(self) -> list[tuple[int, int, float]]:
        """``(left_id, right_id, target)``: 1.0 = left preferred, 0.5 = tie."""
        return self._past_pairs + list(self._method.graph.pairs())

    def segment(self, segment_id: int) -> Segment:
        """A segment that was shown in a query."""
        return self._segments[segment_id]

    @property
    def feedback_count(self) -> int:
        """Accepted answers."""
        return len(self._answers)

    @property
    def pair_count(self) -> int:
        """Labelled pairs."""
        return len(self._past_pairs) + self._method.graph.pair_count

    @property
    def answers(self) -> list[AnswerRecord]:
        """The answer log (source of truth for persistence)."""
        return list(self._answers)

    def status(self) -> Status:
        """Counts and the last training's accuracies."""
        n = self.feedback_count
        rep = self.last_train
        return Status(
            method=self.config.method,
            feedback_count=n,
            pair_count=self.pair_count,
            efficiency=self.pair_count / n if n else 0.0,
            segment_count=self._past_segments + len(self._method.graph),
            conflict_count=self._past_conflicts + self._method.graph.conflict_count + self._disagreements,
            skip_count=self._skips,
            equal_count=self._equals,
            reward_model_version=self.reward_model_version,
            train_accuracy=rep.train_accuracy if rep else _NAN,
            heldout_accuracy=rep.heldout_accuracy if rep else _NAN,
            session_index=self._session,
            session_answers=self._session_answers,
            answers_per_update=self.config.answers_per_update,
            replay_steps=self.replay.n_steps,
            pending_query_id=self._pending.query_id if self._pending else 0,
            confirm_count=self._confirms,
            confirmed_count=self._confirmed,
            held_query_id=self._held.query_id if self._held else 0,
        )

    # ------------------------------------------------------------- persistence
    def replay_answers(self, answers: list[AnswerRecord], session: int | None = None,
                       held: int = 0) -> None:
        """Rebuild rankings, closure and counters from an answer log (no training; the
        reward model is restored from its bytes). Every referenced segment must be known.

        Session boundaries follow the log (each record's ``session``), so answers given under
        another ``answers_per_update`` are never regrouped; ``session`` is the session the
        collector was in after the last answer (None: close it if the last answer filled it).
        Confirmations are read from the log whatever ``confirm_fraction`` is now: a record
        followed by one with the same pair was held, and ``held`` names the last record when it
        still waits for its confirmation (``session_state()["held_query_id"]``).
        """
        missing = {i for a in answers for i in (a.defender_id, a.challenger_id)} - set(self._segments)
        if missing:
            raise ValueError(f"answer log references unknown segments {sorted(missing)[:10]}")
        if held and (not answers or answers[-1].query_id != held):
            raise ValueError(f"the held answer {held} is not the last one of the answer log")
        self._reset_ranking()
        self._answers = []
        for i, record in enumerate(answers):
            if record.session < self._session:
                raise ValueError(f"answer log out of order: query {record.query_id} of session "
                                 f"{record.session} follows session {self._session}")
            while self._session < record.session:
                self._end_session(train=False)
            if self._held is None and i + 1 < len(answers):
                hold = confirms(record, answers[i + 1]) and record.label != Label.SKIP
            else:
                hold = self._held is None and record.query_id == held
            self._apply(record, train=False, count_sessions=False, hold=hold)
        if held and self._held is None:
            raise ValueError(f"the held answer {held} is already confirmed in the answer log")
        if session is None:
            if self._session_answers >= self.config.answers_per_update:
                self._end_session(train=False)
        else:
            while self._session < session:
                self._end_session(train=False)

    def session_state(self) -> dict[str, Any]:
        """The JSON-able state that replaying the answer log does not rebuild (counters, the
        schedule clock, the pending query by segment ids), plus checks of what it does."""
        p = self._pending
        return {
            "next_query_id": self._next_query_id,
            "next_segment_id": self.replay.next_segment_id,
            "pending": None if p is None else {
                "query_id": p.query_id, "left_id": p.left.segment_id,
                "right_id": p.right.segment_id, "defender_side": int(p.defender_side),
                "session": p.session, "confirms": p.confirms,
            },
            "steps_fed": self._steps_fed,
            "session_started_at": self._session_started_at,
            "last_session_start": self._last_session_start,
            "session": self._session,
            "session_answers": self._session_answers,
            "held_query_id": self._held.query_id if self._held else 0,
            "feedback_count": self.feedback_count,
            "reward_model_version": self.reward_model_version,
        }

    def state_dict(self) -> dict[str, Any]:
        """JSON-able snapshot: config, answer log, segments, pending query, model."""
        return {
            "format": 1,
            "obs_dim": self.obs_dim,
            "n_actions": self.n_actions,
            "config": asdict(self.config),
            **self.session_state(),
            "segments": [s.to_dict() for s in self._segments.values()],
            "answers": [
                {**asdict(a), "defender_side": int(a.defender_side), "label": int(a.label)}
                for a in self._answers
            ],
            "last_train": None if self.last_train is None else asdict(self.last_train),
            "reward_model": base64.b64encode(self.reward_model.to_bytes()).decode("ascii"),
        }

    @classmethod
    def from_state_dict(cls, state: dict[str, Any], rng: np.random.Generator) -> PreferenceCollector:
        """Rebuild a collector from :meth:`state_dict` (the replay starts empty; without a
        ``reward_model`` entry the model is the config's fresh one)."""
        if state.get("format") != 1:
            raise ValueError(f"unsupported collector state format {state.get('format')!r}")
        obj = cls(state["obs_dim"], state["n_actions"], CollectorConfig.from_dict(state["config"]), rng)
        for d in state["segments"]:
            seg = Segment.from_dict(d)
            obj._segments[seg.segment_id] = seg
        obj.replay.reserve_ids(state["next_segment_id"])
        answers = [
            AnswerRecord(**{**a, "defender_side": Label(a["defender_side"]), "label": Label(a["label"])})
            for a in state["answers"]
        ]
        obj.replay_answers(answers, session=state.get("session"), held=int(state.get("held_query_id") or 0))
        obj._next_query_id = int(state["next_query_id"])
        obj._steps_fed = int(state.get("steps_fed", 0))
        obj._session_started_at = state.get("session_started_at")
        obj._last_session_start = state.get("last_session_start")
        if state.get("reward_model") is not None:
            obj.reward_model = RewardModel.from_bytes(base64.b64decode(state["reward_model"]))
        obj.reward_model_version = int(state["reward_model_version"])
        if state.get("last_train") is not None:
            obj.last_train = TrainReport(**state["last_train"])
        p = state["pending"]
        if p is not None:
            obj._pending = Query(
                int(p["query_id"]), obj._segments[p["left_id"]], obj._segments[p["right_id"]],
                Label(p["defender_side"]), int(p["session"]), confirms=int(p.get("confirms", 0)),
                ranking=obj._method.ranking_view(),
            )
            for seg in (obj._pending.left, obj._pending.right):
                obj._session_windows.add((seg.episode, seg.start_step))
        return obj
