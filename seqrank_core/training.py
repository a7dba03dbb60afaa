"""The in-process RLHF loop behind ``seqrank train``: env, DQN, SeqRank sessions, reward model.

One loop, read top to bottom in :func:`train`, over the same two core objects the ROS nodes
drive (``seqrank_core.learner.ActingLearner`` in the policy node,
``seqrank_core.preference_service.PreferenceService`` in the preference node), called in the
order the nodes call them:

1. the learner acts epsilon-greedily, the env pushes, the learner stores ``(s, a, s', done)``
   with its training reward and takes a DQN step when its rule allows;
2. the step reaches the preference service (as ``/policy/transition`` does), which holds the
   session schedule: the first session after ``feedback_start`` transitions, one every
   ``feedback_interval``, until ``feedback_budget`` answers;
3. the scripted teacher answers every query the service offers (as the teacher node does); the
   service augments the answers into pairs (pairwise / sequential / root) and trains the reward
   model after each session;
4. a new reward model relabels the learner's whole replay (PEBBLE, normalised: see
   ``seqrank_core.learner``), as ``/reward_model`` does in the policy node;
5. evaluations of the greedy policy on fixed start states, checkpoints, and at the end
   ``metrics.json`` and ``learning_curve.png``.

``reward="true"`` is the oracle baseline: the DQN trains on the env's true reward and no feedback
is asked. ``init`` fine-tunes a pre-trained DQN with a fresh reward model, as the paper does for
the real arm (pre-train 20,000 steps in MuJoCo, fine-tune 3,000 steps with 0.8K answers).
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import time
import warnings
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from seqrank_core.checkpoint import atomic_torch_save
from seqrank_core.dqn import DQNAgent, DQNConfig, read_dqn_state
from seqrank_core.learner import REWARD_NORMALIZATIONS, REWARD_SOURCES, ActingLearner, LearnerConfig
from seqrank_core.preference_service import PreferenceService
from seqrank_core.preferences import CollectorConfig, PreferenceCollector
from seqrank_core.reward_model import RewardModel, RewardModelConfig, segment_next_observations
from seqrank_core.segments import SegmentConfig
from seqrank_core.teachers import TEACHERS, RecentReturns, TeacherConfig, make_teacher

__all__ = ["TrainConfig", "EnvFactory", "train", "evaluate", "eval_base_seed", "load_checkpoint", "reward_accuracy", "write_learning_curve"]

EnvFactory = Callable[..., Any]
"""``env_factory(profile=str, seed=int) -> gymnasium.Env`` with ``Discrete`` actions and
``info["true_reward"]``, ``info["success"]`` (``sim.make_env`` is the real one)."""

METHODS = ("pairwise", "sequential", "root", "insertion")


@dataclass(frozen=True)
class TrainConfig:
    """One ``seqrank train`` run (every field is a CLI flag: ``--field-name``)."""

    steps: int = 20_000
    """Environment steps (pushes) of the run."""
    method: str = "root"
    """Comparison method: ``pairwise``, ``sequential`` or ``root`` (SeqRank), or ``insertion`` (ours)."""
    teacher: str = "oracle"
    """Scripted B-Pref teacher: oracle, stochastic, mistake, skip, equal or myopic."""
    teacher_beta: float | None = None
    """Override the teacher's Bradley-Terry rationality (<= 0: rational); unset keeps the preset."""
    teacher_gamma: float | None = None
    """Override the teacher's myopic discount in (0, 1]; unset keeps the preset."""
    teacher_eps_mistake: float | None = None
    """Override the teacher's answer-flip probability; unset keeps the preset."""
    teacher_eps_skip: float | None = None
    """Override the skip threshold (fraction of the mean segment return); unset keeps the preset."""
    teacher_eps_equal: float | None = None
    """Override the equal threshold (fraction of the mean segment return); unset keeps the preset."""
    profile: str = "nominal"
    """Sim profile the env is built with (``nominal`` pre-training, ``real`` shifted)."""
    reward: str = "learned"
    """``learned``: DQN trains on the reward model (RLHF); ``true``: on the env reward (oracle)."""
    seed: int = 0
    """Seeds the env, the DQN, the collector, the teacher and the reward model."""
    out_dir: str = "runs/train"
    """Directory for checkpoints, metrics.json and learning_curve.png."""
    init: str | None = None
    """Checkpoint to fine-tune from: loads the DQN weights; the reward model starts afresh (see
    ``init_reward_model``)."""
    init_replay: bool = False
    """With ``init``, also load the checkpoint's replay (off: it holds another profile's dynamics)."""
    init_reward_model: bool = False
    """With ``init``, also start the reward model from the checkpoint's (a warm start: the first
    model is the pre-training's, and each session continues it). Off: a fresh reward model, as
    the paper's fine-tuning (Table 4) does."""
    feedback_budget: int = 800
    """Total teacher answers over the run (the paper's 0.8K)."""
    feedback_start: int = 1_000
    """Env step of the first feedback session (the replay needs varied episodes first)."""
    feedback_interval: int = 250
    """K: env steps between feedback sessions (250: the 800 answers are spent by step ~10,750,
    so the DQN gets half the run on a settled reward model)."""
    answers_per_session: int = 20
    """N: answers per session; the reward model is trained (and the replay relabelled) after each."""
    segment_length: int = 10
    """H: steps per compared segment."""
    segment_sampling: str = "uniform"
    """How the collector draws segments: ``uniform``, ``episode_uniform`` or ``recent``."""
    segment_recent_steps: int = 2_000
    """With ``segment_sampling=recent``: the newest transitions (whole episodes) drawn from."""
    pad_terminal: bool = True
    """Windows may run past a terminated episode's end into its absorbing state (zero reward;
    ``segments.py``): short successful episodes reach the teacher, and r_hat's zero is pinned
    to the value of having ended the episode."""
    carry_ranking: bool = False
    """Keep the ranking tree across sessions (default: a fresh tree per session, as the paper)."""
    insertion_max_list: int = 0
    """insertion only: most segments its ranked list keeps, the oldest evicted beyond (0: no
    limit); with ``carry_ranking`` the bounded list carried across sessions
    (``CollectorConfig.insertion_max_list``)."""
    confirm_fraction: float = 0.0
    """Share of the answers held and asked again (sides swapped) before they enter the ranking;
    a contradicting confirmation is a counted conflict and drops the pair (0: never, the paper;
    ``CollectorConfig.confirm_fraction``)."""
    holdout_fraction: float = 0.1
    """Fraction of labelled pairs held out to report the reward model's held-out accuracy."""
    holdout_by: str = "pair"
    """``pair`` or ``session`` (whole sessions held out; ``CollectorConfig.holdout_by``)."""
    stop_on: str = "pairs"
    """Early stop on all training ``pairs`` or the direct ``answers`` (``CollectorConfig.stop_on``)."""
    min_reward_answers: int = 0
    """The DQN learns only from a reward model trained on at least this many answers (0: from
    the first model; ``seqrank_core.learner.LearnerConfig.min_reward_answers``)."""
    challenger_selection: str = "uniform"
    """``uniform`` (the paper's), or the challenger the reward-model ensemble disputes most of
    ``disagreement_candidates`` draws: ``disagreement`` (its return), ``disagreement_pref`` (its
    preference probability against the defender, B-Pref) or ``disagreement_logit`` (its return
    difference to the defender, imitation); needs ``--reward-model-ensemble-size`` >= 2
    (``CollectorConfig.challenger_selection``)."""
    disagreement_candidates: int = 10
    """Candidates per query of a ``disagreement*`` challenger selection."""
    pessimism_beta: float = 0.0
    """Relabel the DQN replay with mean - beta * std over the reward ensemble's members (0: the
    mean; ``seqrank_core.learner.LearnerConfig.pessimism_beta``)."""
    reward_normalization: str = "scale"
    """How r_hat is normalised over the replay at each relabelling: ``scale`` divides by its std
    (keeps the zero, which the absorbing padding pins to "episode over"); ``standardize`` also
    subtracts the replay mean (the choice without padding, where the offset is arbitrary;
    with it the DQN learned to avoid ending episodes); ``none``: raw r_hat."""
    max_episode_steps: int = 50
    """Episode limit of the env; used only for B-Pref's teacher margin (mean return x H / limit)."""
    eval_interval: int = 2_000
    """Env steps between greedy evaluations (0: only the final one)."""
    eval_episodes: int = 20
    """Episodes per periodic evaluation (fixed start states, the same every time)."""
    final_eval_episodes: int = 50
    """Episodes of the final evaluation (the reported success rate)."""
    success_window: int = 50
    """Training episodes in the moving success rate shown by the progress bar."""
    checkpoint_interval: int = 5_000
    """Env steps between checkpoints (0: only the final one)."""
    save_replay: bool = True
    """Include the DQN replay in checkpoints (needed to resume; about 2 MB per 20k steps)."""
    torch_threads: int = 1
    """torch.set_num_threads for the run (1: small nets, and seeds run in parallel)."""
    eval_workers: int = 1
    """Processes that run the greedy evaluations beside training (1: on a second core; 0: inline,
    between steps). Either way an evaluation sees the policy as it was at its step."""
    env_worker: bool = True
    """Run the training env in a worker process and take each DQN step while the next push runs
    (the two cores overlap). The DQN step of transition t then follows the action of step t+1: a
    policy one gradient step older than in process (``--env-worker false``: strictly sequential).
    The policy node acts as here: it takes the step once the arm's next push is under way."""
    envs: int = 2
    """Training envs stepped side by side, each in its own worker process (with ``env_worker``),
    as ``seqrank up --arms K`` runs K arms for one policy (default 2: the two cores of the machine
    this was measured on; ``--envs 1`` is the one-arm loop the policy node runs). Their pushes run
    in parallel (one core each); the learner takes the envs' transitions in turn (0, 1, ..., K-1,
    0, ...) and acts on each env again as soon as its transition is in, so ``steps`` counts the
    transitions of all envs together. The order is fixed, so a run is deterministic; workers and
    in process (``env_worker=False``) differ only in when the gradient steps run (beside the
    next push, or at once), as with one env. Env 0 is the one-env run's
    env; env k > 0 gets a seed of its own. The envs' episodes interleave in the preference
    replay, as the arms' do in the preference node."""
    dqn: DQNConfig = field(default_factory=DQNConfig)
    """DQN hyper-parameters (CLI: ``--dqn-*``)."""
    reward_model: RewardModelConfig = field(default_factory=lambda: RewardModelConfig(inputs="potential"))
    """Reward model size, form and training schedule (CLI: ``--reward-model-*``). The run's default
    is the transition model (``inputs="potential"``, measured in docs/benchmarks.md); the paper's
    state-action model is ``--reward-model-inputs state_action``."""

    def __post_init__(self) -> None:
        if self.steps < 1:
            raise ValueError(f"steps must be >= 1, got {self.steps!r}")
        if self.method not in METHODS:
            raise ValueError(f"method must be one of {METHODS}, got {self.method!r}")
        if self.teacher not in TEACHERS:
            raise ValueError(f"teacher must be one of {sorted(TEACHERS)}, got {self.teacher!r}")
        if self.reward not in REWARD_SOURCES:
            raise ValueError(f"reward must be one of {REWARD_SOURCES}, got {self.reward!r}")
        if self.reward_normalization not in REWARD_NORMALIZATIONS:
            raise ValueError(
                f"reward_normalization must be one of {REWARD_NORMALIZATIONS}, got {self.reward_normalization!r}"
            )
        for name in ("feedback_budget", "feedback_start", "eval_interval", "checkpoint_interval", "eval_workers"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)!r}")
        for name in ("feedback_interval", "answers_per_session", "max_episode_steps", "success_window",
                     "eval_episodes", "final_eval_episodes", "torch_threads", "envs"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)!r}")
        if self.init_reward_model and not (self.init and self.reward == "learned"):
            raise ValueError("init_reward_model needs init (a checkpoint to take the reward model from) "
                             "and reward 'learned'")
        self.teacher_config()  # validates the overrides (TeacherConfig raises ValueError)
        self.collector_config().check_reward_model()  # validates segment, collector and reward fields
        self.learner_config()  # validates the learner's fields (pessimism_beta)
        if self.reward == "learned" and self.feedback_budget % self.answers_per_session:
            warnings.warn(
                f"feedback_budget {self.feedback_budget} is not a multiple of answers_per_session "
                f"{self.answers_per_session}: the last, partial session never trains the reward model",
                stacklevel=2,
            )

    def teacher_overrides(self) -> dict[str, float]:
        """The teacher parameters set explicitly (B-Pref names)."""
        names = [f.name for f in dataclasses.fields(TeacherConfig)]
        return {n: float(getattr(self, n)) for n in names if getattr(self, n) is not None}

    def teacher_config(self) -> TeacherConfig:
        """The named preset with the overrides applied."""
        return dataclasses.replace(TEACHERS[self.teacher], **self.teacher_overrides())

    def learner_config(self) -> LearnerConfig:
        """The acting learner's config for this run."""
        return LearnerConfig(mode="train", reward_source=self.reward,
                             reward_normalization=self.reward_normalization, total_steps=self.steps,
                             min_reward_answers=self.min_reward_answers, pessimism_beta=self.pessimism_beta)

    def collector_config(self) -> CollectorConfig:
        """The preference collector's config for this run: the session schedule (first session
        after ``feedback_start`` transitions, one every ``feedback_interval``, until
        ``feedback_budget`` answers) is the collector's, as in the preference node."""
        return CollectorConfig(
            method=self.method,
            answers_per_update=self.answers_per_session,
            feedback_start=self.feedback_start,
            session_interval=self.feedback_interval,
            feedback_budget=self.feedback_budget,
            carry_ranking=self.carry_ranking,
            insertion_max_list=self.insertion_max_list,
            confirm_fraction=self.confirm_fraction,
            holdout_fraction=self.holdout_fraction,
            holdout_by=self.holdout_by,
            stop_on=self.stop_on,
            challenger_selection=self.challenger_selection,
            disagreement_candidates=self.disagreement_candidates,
            reward_seed=self.seed,
            segment=SegmentConfig(length=self.segment_length, sampling=self.segment_sampling,
                                  capacity_steps=max(self.steps, self.segment_length),
                                  pad_terminal=self.pad_terminal, recent_steps=self.segment_recent_steps),
            reward=self.reward_model,
        )

    def to_dict(self) -> dict[str, Any]:
        """JSON-able form (``dataclasses.asdict``)."""
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> TrainConfig:
        """Inverse of :meth:`to_dict`."""
        d = dict(d)
        d["dqn"] = DQNConfig(**d.get("dqn", {}))
        d["reward_model"] = RewardModelConfig(**d.get("reward_model", {}))
        return cls(**d)


def eval_base_seed(seed: int) -> int:
    """First reset seed of a run's greedy evaluations: fixed start states, disjoint from training
    (its eval env is built with ``seed + 1``)."""
    return 1_000_000 + 1_000 * seed


def evaluate(agent: DQNAgent, env: Any, episodes: int, base_seed: int) -> dict[str, float]:
    """Greedy episodes from fixed start states (``reset(seed=base_seed + i)``)."""
    wins, returns, lengths = 0, [], []
    for i in range(episodes):
        obs, _ = env.reset(seed=base_seed + i)
        total, length, done = 0.0, 0, False
        while not done:
            obs, _, terminated, truncated, info = env.step(agent.greedy_action(obs))
            total += float(info["true_reward"])
            length += 1
            done = terminated or truncated
        wins += bool(info["success"])
        returns.append(total)
        lengths.append(length)
    return {"success_rate": wins / episodes, "mean_true_return": float(np.mean(returns)),
            "mean_length": float(np.mean(lengths))}


class GreedyPolicy:
    """A frozen copy of a Q-network that acts greedily (what an evaluation needs; picklable)."""

    def __init__(self, agent: DQNAgent) -> None:
        self.obs_dim, self.n_actions = agent.obs_dim, agent.n_actions
        self.hidden_sizes = agent.config.hidden_sizes
        self.weights = {k: v.detach().clone() for k, v in agent.q_network.state_dict().items()}
        self._net = None

    def __getstate__(self) -> dict[str, Any]:
        return {k: v for k, v in self.__dict__.items() if k != "_net"} | {"_net": None}

    def greedy_action(self, obs: np.ndarray) -> int:
        if self._net is None:
            from seqrank_core.dqn import QNetwork

            self._net = QNetwork(self.obs_dim, self.n_actions, self.hidden_sizes)
            self._net.load_state_dict(self.weights)
        with torch.no_grad():
            q = self._net(torch.as_tensor(obs, dtype=torch.float32).reshape(1, -1))
        return int(q.argmax(dim=1).item())


def _evaluation_worker(read_fd: int, write_fd: int) -> None:
    """The evaluation process of :class:`_Evaluations`: reads pickled jobs from ``read_fd``,
    writes pickled results to ``write_fd`` (its own pipes, so nothing printed can garble them)."""
    import pickle
    import traceback

    torch.set_num_threads(1)
    with os.fdopen(read_fd, "rb") as jobs, os.fdopen(write_fd, "wb") as results:
        env_factory, profile, seed = pickle.load(jobs)
        env = env_factory(profile=profile, seed=seed)
        try:
            while True:
                try:
                    job = pickle.load(jobs)
                except EOFError:
                    return
                if job is None:
                    return
                step, policy, episodes, base_seed = job
                try:
                    reply = (step, evaluate(policy, env, episodes, base_seed), None)
                except Exception:  # noqa: BLE001 -- reported to the trainer, which raises it
                    reply = (step, None, traceback.format_exc())
                pickle.dump(reply, results)
                results.flush()
        finally:
            env.close()


def _env_worker(read_fd: int, write_fd: int) -> None:
    """The env process of :class:`_EnvProxy`: runs ``reset``/``step`` commands read from
    ``read_fd`` and writes their pickled results to ``write_fd``."""
    import pickle

    torch.set_num_threads(1)
    with os.fdopen(read_fd, "rb") as commands, os.fdopen(write_fd, "wb") as results:
        env_factory, profile, seed = pickle.load(commands)
        env = env_factory(profile=profile, seed=seed)
        try:
            pickle.dump((env.observation_space, env.action_space), results)
            results.flush()
            while True:
                try:
                    command = pickle.load(commands)
                except EOFError:
                    return
                if command is None:
                    return
                name, arg = command
                try:
                    reply = (env.reset(**arg) if name == "reset" else env.step(arg)), None
                except Exception as exc:  # noqa: BLE001 -- re-raised in the trainer
                    reply = None, exc
                pickle.dump(reply, results)
                results.flush()
        finally:
            env.close()


def _spawn_worker(target: str, first: Any) -> tuple[Any, Any, Any]:
    """A plain child process running ``seqrank_core.training.<target>(read_fd, write_fd)`` over
    two pipes (no multiprocessing helper process outlives the run); ``first`` is sent at once.
    Returns (process, command file, result file)."""
    import pickle
    import subprocess
    import sys

    job_r, job_w = os.pipe()
    res_r, res_w = os.pipe()
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(p for p in sys.path if p)}
    code = f"from seqrank_core.training import {target}; {target}({job_r}, {res_w})"
    try:
        proc = subprocess.Popen([sys.executable, "-c", code], pass_fds=(job_r, res_w), env=env,
                                stdin=subprocess.DEVNULL)
    finally:
        os.close(job_r)
        os.close(res_w)
    commands, results = os.fdopen(job_w, "wb"), os.fdopen(res_r, "rb")
    pickle.dump(first, commands)
    commands.flush()
    return proc, commands, results


def _stop_worker(proc: Any, commands: Any, results: Any) -> None:
    import pickle

    if not commands.closed:
        try:
            pickle.dump(None, commands)
            commands.close()
        except (BrokenPipeError, OSError, ValueError):
            pass
    try:
        proc.wait(10.0)
    except Exception:  # noqa: BLE001 -- TimeoutExpired: it must not outlive the run
        proc.kill()
        proc.wait()
    results.close()


class _EnvProxy:
    """The training env in a worker process (``env_worker``, the second core): ``step_async``
    sends a push and returns at once, so the trainer takes the previous transition's DQN step
    while the physics runs; ``step_wait`` collects it. Same seeds, same pushes as in process."""

    def __init__(self, env_factory: EnvFactory, profile: str, seed: int) -> None:
        import pickle

        self._proc, self._commands, self._results = _spawn_worker("_env_worker", (env_factory, profile, seed))
        try:
            self.observation_space, self.action_space = pickle.load(self._results)
        except EOFError as exc:
            self.close()
            raise RuntimeError(f"the env worker died at start (exit code {self._proc.poll()})") from exc

    def _send(self, name: str, arg: Any) -> None:
        import pickle

        pickle.dump((name, arg), self._commands)
        self._commands.flush()

    def _receive(self) -> Any:
        import pickle

        try:
            reply, error = pickle.load(self._results)
        except EOFError as exc:
            raise RuntimeError(f"the env worker died (exit code {self._proc.poll()})") from exc
        if error is not None:
            raise error
        return reply

    def reset_async(self, **kwargs: Any) -> None:
        self._send("reset", kwargs)

    def step_async(self, action: int) -> None:
        self._send("step", int(action))

    def wait(self) -> Any:
        """The result of the last ``reset_async`` or ``step_async``."""
        return self._receive()

    def reset(self, **kwargs: Any) -> Any:
        self.reset_async(**kwargs)
        return self.wait()

    def close(self) -> None:
        if self._proc is not None:
            _stop_worker(self._proc, self._commands, self._results)
            self._proc = None


class _InlineEnv:
    """An env in this process behind :class:`_EnvProxy`'s calls (``env_worker=False``): the
    ``*_async`` calls run the env at once and ``wait`` hands their result over."""

    def __init__(self, env: Any) -> None:
        self._env, self._result = env, None
        self.observation_space, self.action_space = env.observation_space, env.action_space

    def reset_async(self, **kwargs: Any) -> None:
        self._result = self._env.reset(**kwargs)

    def step_async(self, action: int) -> None:
        self._result = self._env.step(int(action))

    def wait(self) -> Any:
        result, self._result = self._result, None
        return result

    def reset(self, **kwargs: Any) -> Any:
        return self._env.reset(**kwargs)

    def close(self) -> None:
        self._env.close()


def env_seed(seed: int, index: int) -> int:
    """The seed of a run's training env ``index`` (``TrainConfig.envs``): the run's seed for
    env 0, so that one env is the one-env run, and a seed of its own for every other."""
    return seed if index == 0 else int(np.random.SeedSequence([seed, index]).generate_state(1)[0])


class _Evaluations:
    """Greedy evaluations of snapshots of the policy, beside training in a worker process
    (``workers=1``, the second core) or inline (``workers=0``). Each evaluation sees the Q-network
    as it was when it was submitted and resets its own env to fixed seeds, so both modes give the
    same figures; only the wall time differs. The worker is a plain child process over two pipes
    (no multiprocessing helper processes that would outlive the run)."""

    def __init__(self, workers: int, env_factory: EnvFactory, profile: str, seed: int) -> None:
        self.results: list[dict[str, Any]] = []
        self._pending = 0
        self._proc = self._jobs = self._replies = self._env = None
        if not workers:
            self._env = env_factory(profile=profile, seed=seed)
            return
        self._proc, self._jobs, self._replies = _spawn_worker("_evaluation_worker", (env_factory, profile, seed))

    def submit(self, step: int, agent: DQNAgent, episodes: int, base_seed: int) -> None:
        import pickle

        policy = GreedyPolicy(agent)
        if self._proc is None:
            self.results.append({"step": step, **evaluate(policy, self._env, episodes, base_seed)})
            return
        pickle.dump((step, policy, episodes, base_seed), self._jobs)
        self._jobs.flush()
        self._pending += 1

    def collect(self, wait: bool = False) -> list[dict[str, Any]]:
        """Finished evaluations so far, in step order (all of them with ``wait``)."""
        import pickle
        import select

        while self._proc is not None and self._pending and (
                wait or select.select([self._replies], [], [], 0)[0]):
            try:
                step, result, error = pickle.load(self._replies)
            except EOFError as exc:
                raise RuntimeError(f"the evaluation worker died (exit code {self._proc.poll()})") from exc
            self._pending -= 1
            if error:
                raise RuntimeError(f"evaluation at step {step} failed in the worker:\n{error}")
            self.results.append({"step": step, **result})
        self.results.sort(key=lambda r: r["step"])
        return self.results

    def close(self) -> None:
        if self._env is not None:
            self._env.close()
            self._env = None
        if self._proc is not None:
            _stop_worker(self._proc, self._jobs, self._replies)
            self._proc = None


def reward_accuracy(collector: PreferenceCollector, rng: np.random.Generator, n_pairs: int = 2_000) -> float:
    """Reward accuracy (the Table 4 column): over ``n_pairs`` random pairs of H-step windows of
    the run's own replay whose true returns differ, the fraction that the reward model orders as
    the true return does (nan before the first reward model). Unlike the held-out accuracy these
    pairs are not the teacher's: they are drawn uniformly, most of them were never labelled, and
    they cover what the policy actually did."""
    if collector.reward_model_version == 0 or not collector.replay.can_sample():
        return math.nan
    segments = [collector.replay.sample(rng) for _ in range(2 * n_pairs)]
    model = collector.reward_model
    nxt = (np.stack([segment_next_observations(s) for s in segments])
           if model.needs_next_observations else None)
    predicted = model.segment_returns(
        np.stack([s.observations for s in segments]), np.stack([s.actions for s in segments]),
        np.stack([s.mask for s in segments]), nxt)
    true = np.array([s.true_return() for s in segments])
    d_pred, d_true = predicted[0::2] - predicted[1::2], true[0::2] - true[1::2]
    strict = np.abs(d_true) > 1e-9
    if not strict.any():
        return math.nan
    return float(np.mean(np.sign(d_pred[strict]) == np.sign(d_true[strict])))


def load_checkpoint(path: str | Path) -> dict[str, Any]:
    """A checkpoint written by :func:`train`: ``step``, ``config`` and ``metrics`` (decoded from
    JSON), ``dqn`` (:meth:`DQNAgent.state_dict`), ``reward_model`` (``RewardModel.to_bytes()``,
    None for a true-reward run) and ``reward_model_version``."""
    state = torch.load(path, weights_only=True)
    if state.get("format") != 1:
        raise ValueError(f"{path}: not a seqrank train checkpoint (format {state.get('format')!r})")
    state["config"] = json.loads(state["config"])
    state["metrics"] = json.loads(state["metrics"])
    blob = state["reward_model"].numpy().tobytes()
    state["reward_model"] = blob or None
    return state


def _save_checkpoint(path: Path, agent: DQNAgent, collector: PreferenceCollector | None,
                     config: TrainConfig, step: int, metrics: dict[str, Any]) -> None:
    """DQN (+ optimizer, + replay), reward-model bytes and metrics; written atomically."""
    state = {
        "format": 1,
        "step": step,
        "config": json.dumps(config.to_dict()),
        "dqn": agent.state_dict(include_replay=config.save_replay),
        # A uint8 tensor, not bytes: the weights-only unpickler refuses empty ``bytes``.
        "reward_model": torch.frombuffer(bytearray(collector.reward_model.to_bytes()), dtype=torch.uint8)
        if collector else torch.zeros(0, dtype=torch.uint8),
        "reward_model_version": collector.reward_model_version if collector else 0,
        "metrics": json.dumps(_json_safe(metrics)),
    }
    atomic_torch_save(state, path)


def init_reward_model(path: str | Path) -> RewardModel:
    """The reward model of a `seqrank train` checkpoint (``init_reward_model``'s warm start);
    ValueError when the file holds none (a true-reward run) or is not such a checkpoint."""
    try:
        blob = load_checkpoint(path)["reward_model"]
    except (KeyError, RuntimeError) as exc:
        raise ValueError(f"{path}: not a seqrank train checkpoint ({exc})") from None
    if not blob:
        raise ValueError(f"{path} holds no reward model (a run on the true reward?): nothing to warm-start from")
    return RewardModel.from_bytes(blob)


def _load_init(agent_config: DQNConfig, path: str) -> tuple[dict[str, Any], DQNConfig]:
    """The DQN state of a train checkpoint or a ``DQNAgent.save`` file, and a config whose
    network shape matches it (the run's other DQN settings are kept)."""
    dqn_state = read_dqn_state(path)
    saved = tuple(dqn_state["config"]["hidden_sizes"])
    if saved != agent_config.hidden_sizes:
        warnings.warn(f"init checkpoint has hidden_sizes {saved}; using it instead of "
                      f"{agent_config.hidden_sizes}", stacklevel=3)
        agent_config = dataclasses.replace(agent_config, hidden_sizes=saved)
    return dqn_state, agent_config


def _json_safe(x: Any) -> Any:
    """NaN/inf -> None and numpy scalars -> Python, recursively (metrics.json is strict JSON)."""
    if isinstance(x, dict):
        return {k: _json_safe(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_json_safe(v) for v in x]
    if isinstance(x, (np.floating, float)):
        return float(x) if math.isfinite(x) else None
    if isinstance(x, np.integer):
        return int(x)
    return x


def write_learning_curve(metrics: dict[str, Any], path: str | Path) -> None:
    """Success rate (training moving average and greedy evaluations) and answers/pairs vs step."""
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib import pyplot as plt

    ep = metrics["episodes"]
    window = int(metrics["config"]["success_window"])
    fig, (ax_s, ax_f) = plt.subplots(2, 1, figsize=(7, 6), sharex=True, constrained_layout=True)
    if ep["step"]:
        success = np.asarray(ep["success"], dtype=float)
        moving = np.convolve(success, np.ones(window), "full")[: len(success)] / np.minimum(
            np.arange(1, len(success) + 1), window)
        ax_s.plot(ep["step"], moving, label=f"training (last {window} episodes)")
    evals = metrics["evaluations"]
    if evals:
        ax_s.plot([e["step"] for e in evals], [e["success_rate"] for e in evals], "o-", label="greedy evaluation")
    ax_s.set_ylabel("success rate")
    ax_s.set_ylim(-0.02, 1.02)
    ax_s.legend(loc="lower right")
    cfg = metrics["config"]
    if cfg["reward"] == "true":
        ax_s.set_title(f"true reward (oracle baseline), profile {cfg['profile']}, seed {cfg['seed']}")
        ax_f.text(0.5, 0.5, "no feedback: the DQN trains on the true reward", ha="center",
                  va="center", transform=ax_f.transAxes)
    else:
        ax_s.set_title(f"learned reward, method {cfg['method']}, teacher {cfg['teacher']}, "
                       f"profile {cfg['profile']}, seed {cfg['seed']}")
        ax_f.plot(ep["step"], ep["answers"], label="answers")
        ax_f.plot(ep["step"], ep["pairs"], label="labelled pairs")
        ax_f.legend(loc="upper left")
    ax_f.set_xlabel("environment step")
    ax_f.set_ylabel("count")
    fig.savefig(path, dpi=100)
    plt.close(fig)


def train(config: TrainConfig, env_factory: EnvFactory, progress: bool = True,
          on_step: Callable[[int, ActingLearner, PreferenceService | None], None] | None = None) -> dict[str, Any]:
    """Run the RLHF loop (module docstring); returns the metrics also written to metrics.json.

    ``on_step(step, learner, service)`` is called after every step (tests and tools observe the
    loop's decisions with it)."""
    # The env comes from the caller (``seqrank train`` passes ``sim.make_env``): the core never
    # imports the sim, which sits above it.
    from tqdm import tqdm

    torch.set_num_threads(config.torch_threads)
    out = Path(config.out_dir)
    (out / "checkpoints").mkdir(parents=True, exist_ok=True)
    seeds = np.random.SeedSequence(config.seed).spawn(3)
    agent_rng, collector_rng, teacher_rng = (np.random.default_rng(s) for s in seeds)

    overlap = config.env_worker
    envs: list[Any] = []
    evaluations = None
    try:
        for k in range(config.envs):
            seed_k = env_seed(config.seed, k)
            envs.append(_EnvProxy(env_factory, config.profile, seed_k) if overlap
                        else _InlineEnv(env_factory(profile=config.profile, seed=seed_k)))
        evaluations = _Evaluations(min(config.eval_workers, 1), env_factory, config.profile, config.seed + 1)
        eval_seed = eval_base_seed(config.seed)
        obs_dim, n_actions = int(envs[0].observation_space.shape[0]), int(envs[0].action_space.n)

        dqn_config, init_state = config.dqn, None
        if config.init:
            init_state, dqn_config = _load_init(dqn_config, config.init)
        learner = ActingLearner(obs_dim, n_actions, config.learner_config(), dqn_config, rng=agent_rng)
        agent = learner.agent
        if init_state is not None:
            learner.start_from(init_state, load_replay=config.init_replay)

        learned = config.reward == "learned"
        service = teacher = None
        returns = RecentReturns(10)
        if learned:
            # A new collector means a freshly initialised reward model, also when fine-tuning
            # (paper), unless init_reward_model warm-starts it from the checkpoint's.
            # In memory: a run's answers live in its checkpoint, not in a label store.
            warm = None
            if config.init and config.init_reward_model:
                warm = init_reward_model(config.init)
            service = PreferenceService(obs_dim, n_actions, config.collector_config(), collector_rng,
                                        warm_model=warm)
            if service.warm_started:  # acts on the pre-training's reward from the first push
                learner.set_reward_model(service.reward_model, service.reward_model_version,
                                         service.reward_model_answers)
            teacher = make_teacher(config.teacher, **config.teacher_overrides())
        collector = service.collector if service else None

        metrics: dict[str, Any] = {
            "config": config.to_dict(), "obs_dim": obs_dim, "n_actions": n_actions,
            "episodes": {k: [] for k in ("step", "success", "true_return", "length", "answers", "pairs",
                                         "reward_model_version", "reward_heldout_accuracy")},
            "evaluations": [], "reward_updates": [], "summary": {},
        }
        timing = metrics["timing"] = {"env_s": 0.0, "dqn_s": 0.0, "feedback_s": 0.0, "eval_s": 0.0}
        recent = deque(maxlen=config.success_window)
        answers, pairs, heldout = 0, 0, math.nan
        # Per env: its observation, the id of its running episode (ids in order of start, so one
        # env numbers its episodes 0, 1, 2, ...), the step within it and its true return so far.
        n_envs = len(envs)
        episode_ids, next_episode = list(range(n_envs)), n_envs
        ep_steps, ep_returns = [0] * n_envs, [0.0] * n_envs
        episode = 0  # episodes finished
        start = time.perf_counter()
        for k, env in enumerate(envs):
            env.reset_async(seed=env_seed(config.seed, k))
        observations = [env.wait()[0] for env in envs]
        bar = tqdm(total=config.steps, disable=not progress, dynamic_ncols=True, mininterval=0.5,
                   desc=f"train {config.reward}/{config.method}")

        # 1. act and push: every env gets its first action; from then on the envs are served in
        # turn (env 0, 1, ..., K-1, 0, ...): the trainer takes env k's transition, acts on env k
        # again at once, and takes the gradient steps due while the pushes run. In-flight pushes
        # never exceed the run's steps. The order is fixed: without gradient steps a run is the
        # same in workers and in process; with them, in process takes each step at once.
        actions: list[int | None] = [None] * n_envs
        sent = 0

        def push(k: int) -> None:  # env k's next push, while the run has pushes left to send
            nonlocal sent
            if sent < config.steps:
                actions[k] = learner.act(observations[k])
                envs[k].step_async(actions[k])
                sent += 1

        for k in range(n_envs):
            push(k)
        updates_due, step, k = 0, 0, -1
        while step < config.steps:
            k = (k + 1) % n_envs
            t0 = time.perf_counter()
            next_obs, _, terminated, truncated, info = envs[k].wait()
            t1 = time.perf_counter()
            step += 1
            obs, action = observations[k], actions[k]
            true_reward = float(info["true_reward"])
            # store and learn (the learner's own rule for when the DQN may learn).
            updates_due += learner.observe(obs, action, next_obs, terminated, true_reward,
                                           defer_update=overlap).update_due
            t2 = time.perf_counter()
            ep_steps[k], ep_returns[k] = ep_steps[k] + 1, ep_returns[k] + true_reward
            # 2. the step reaches the preference service, as /policy/transition does.
            if learned:
                service.add_transition(episode_ids[k], ep_steps[k] - 1, obs, action, true_reward,
                                       next_obs=next_obs, terminated=terminated, truncated=truncated)
            observations[k] = next_obs
            if terminated or truncated:
                returns.add(ep_returns[k])
                recent.append(bool(info["success"]))
                for key, value in (("step", step), ("success", bool(info["success"])),
                                   ("true_return", ep_returns[k]), ("length", ep_steps[k]),
                                   ("answers", answers), ("pairs", pairs),
                                   ("reward_model_version", learner.reward_model_version),
                                   ("reward_heldout_accuracy", heldout)):
                    metrics["episodes"][key].append(value)
                episode += 1
                episode_ids[k], next_episode = next_episode, next_episode + 1
                ep_steps[k], ep_returns[k] = 0, 0.0
                observations[k], _ = envs[k].reset()  # under a millisecond
                bar.set_postfix(success=f"{np.mean(recent):.2f}", answers=answers, pairs=pairs, refresh=False)

            # 3. the teacher answers every query the service's schedule offers now; 4. a new
            # reward model relabels the replay, as /reward_model does in the policy node.
            if learned:
                while (query := service.get_query()[0]) is not None:  # as the teacher node: margin, answer
                    returns.apply(teacher, query.left.length, config.max_episode_steps)
                    result = service.submit(query.query_id, teacher.answer(query.left, query.right, teacher_rng),
                                            f"teacher:{teacher.name}")
                    assert result.accepted, result.message  # the trainer only answers the pending query
                if service.reward_model_version != learner.reward_model_version:
                    status = service.status()
                    answers, pairs, heldout = status.feedback_count, status.pair_count, status.heldout_accuracy
                    update = learner.set_reward_model(service.reward_model, service.reward_model_version,
                                                      service.reward_model_answers)
                    metrics["reward_updates"].append({
                        "step": step, "version": learner.reward_model_version, "answers": answers,
                        "pairs": pairs, "train_accuracy": status.train_accuracy, "heldout_accuracy": heldout,
                        **update})
                    bar.set_postfix(success=f"{np.mean(recent) if recent else 0:.2f}", answers=answers,
                                    pairs=pairs, refresh=False)
                elif service.collector.feedback_count != answers:
                    answers, pairs = service.collector.feedback_count, service.collector.pair_count
            t4 = time.perf_counter()
            if on_step is not None:
                on_step(step, learner, service)
            if config.eval_interval and step % config.eval_interval == 0 and step < config.steps:
                evaluations.submit(step, agent, config.eval_episodes, eval_seed)
            if config.checkpoint_interval and step % config.checkpoint_interval == 0 and step < config.steps:
                metrics["evaluations"] = list(evaluations.collect())
                _save_checkpoint(out / "checkpoints" / f"step_{step:06d}.pt", agent, collector, config, step,
                                 metrics)
            t5 = time.perf_counter()
            push(k)  # and the gradient steps due, beside it
            while updates_due:
                learner.learn()
                updates_due -= 1
            t6 = time.perf_counter()
            timing["env_s"] += t1 - t0
            timing["dqn_s"] += (t2 - t1) + (t6 - t5)
            timing["feedback_s"] += t4 - t2
            timing["eval_s"] += t5 - t4
            bar.update(1)
        bar.close()

        t0 = time.perf_counter()
        evaluations.submit(config.steps, agent, config.final_eval_episodes, eval_seed)
        metrics["evaluations"] = list(evaluations.collect(wait=True))
        evaluations.close()
        final = metrics["evaluations"][-1]
        timing["eval_s"] += time.perf_counter() - t0
        timing["total_s"] = time.perf_counter() - start
        status = service.status() if service else None
        metrics["summary"] = {
            "steps": config.steps, "episodes": episode, "wall_time_s": timing["total_s"],
            "final_success_rate": final["success_rate"], "final_mean_true_return": final["mean_true_return"],
            "final_mean_length": final["mean_length"],
            "reward_accuracy": reward_accuracy(collector, np.random.default_rng(config.seed + 7)) if collector
            else math.nan,
            "train_success_rate_window": float(np.mean(recent)) if recent else math.nan,
            "answers": status.feedback_count if status else 0, "pairs": status.pair_count if status else 0,
            "efficiency": status.efficiency if status else math.nan,
            "reward_model_version": learner.reward_model_version,
            "reward_train_accuracy": status.train_accuracy if status else math.nan,
            "reward_heldout_accuracy": status.heldout_accuracy if status else math.nan,
        }
        metrics = _json_safe(metrics)
        _save_checkpoint(out / "checkpoint.pt", agent, collector, config, config.steps, metrics)
        (out / "metrics.json").write_text(json.dumps(metrics, indent=1))
        write_learning_curve(metrics, out / "learning_curve.png")
        if service is not None:
            service.close()
    finally:  # no worker outlives the run, also when it fails
        if evaluations is not None:
            evaluations.close()
        for env in envs:
            env.close()
    return metrics

