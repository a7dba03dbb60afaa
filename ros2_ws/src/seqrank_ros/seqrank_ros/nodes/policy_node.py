"""policy node: the DQN acting through /motion/push and learning online from /reward_model.

Observations, rewards and episode ends come from the pose topics (block, target, tool) through
the task (``seqrank_core.task``, which the MuJoCo env uses too); actions are pushes through the
motion node; episodes reset through /sim/reset_episode, or on a real arm (``reset_mode:
operator``) when the operator calls /policy/start_episode after placing the block. Every step
goes out on /policy/transition, every episode on /policy/episode. Acting, the DQN, the learned
reward with its normalisation, relabelling and the rule for when the DQN learns are the core's
``seqrank_core.learner.ActingLearner``, the same object ``seqrank train`` drives; this node
converts messages and waits for the arm. Nothing here imports MuJoCo or gymnasium.

Several arms (``arms`` = K > 1, `seqrank up --arms K`): the node acts on the arms under
``/arm0`` .. ``/arm<K-1>`` (``names.arm_namespace``), one episode loop per arm, each with its own
poses, joints, Push client and reset client, all on the one learner: each push of any arm is
one ``act`` and one ``observe`` of the same DQN and replay, and every transition goes out on the
one /policy/transition with an episode number unique across arms, so the preference node pools
the segments of every arm. Each arm keeps its own time: the stamp of its newest joint state
(every sim, like every driver, has its own clock, so the node itself runs off sim time).

Durability (docs/durability.md): in ``train`` mode the node checkpoints the agent, its replay and
its counters to ``<data_dir>/policy/checkpoint.pt`` every ``checkpoint_interval_steps`` steps and
on a clean shutdown, atomically (``seqrank_core.checkpoint``), and resumes from that file when it
starts. The resume checkpoint wins over ``checkpoint_in`` (it is newer). A checkpoint that cannot
be read stops the node with exit code 1 and the file's path in the log, unless
``on_bad_checkpoint: fresh``. The reward model is not stored: the preference node republishes it
latched, and the first /reward_model after a restart relabels the resumed replay.
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass

import numpy as np
from diagnostic_msgs.msg import DiagnosticStatus
from geometry_msgs.msg import PoseStamped
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup, ReentrantCallbackGroup
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger

from seqrank_core.checkpoint import (CheckpointError, episode_mark_path, policy_checkpoint_path,
                                     resolve_data_dir, resume_policy, write_episode_mark)
from seqrank_core.dqn import DQNConfig
from seqrank_core.learner import ActingLearner, LearnerConfig
from seqrank_core.robot import WORKSPACE_CENTER
from seqrank_core.task import N_ACTIONS, OBS_DIM, TaskConfig, observation_from_state
from seqrank_interfaces.action import Push
from seqrank_interfaces.msg import EpisodeSummary, RewardModel, Transition
from seqrank_interfaces.srv import ResetEpisode
from seqrank_ros.conversions import clock_sec, joint_positions_by_name, time_to_sec, transition_to_msg, yaw_of
from seqrank_ros import names, trace
from seqrank_ros.node_utils import LATCHED, Diagnostics, RaceFreeActionClient, run_node
from seqrank_ros.params import declare_config
from seqrank_ros.validation import check_pose, load_reward_model


#: Seconds a clock must go back for the policy to take it as the arm's driver restarting, not as
#: two messages taken out of order.
CLOCK_BACK_S = 1.0


@dataclass(frozen=True)
class PolicyNodeConfig:
    """Parameters of the policy node beyond the learner's (``LearnerConfig``: mode,
    reward_source, reward_normalization, total_steps), the task's (``task.*``) and the DQN's
    (``dqn.*``)."""

    max_steps: int = 0
    """Stop acting after this many steps (0: run until shut down)."""
    reset_mode: str = "service"
    """``service``: reset through /sim/reset_episode; ``operator``: wait for /policy/start_episode."""
    seed: int = 0
    """Seed of the agent (exploration, network init) and of the episode spawns."""
    push_distance: float = 0.0
    """Push length asked of the motion node (m); 0 uses its default."""
    push_timeout: float = 60.0
    """Wall seconds to wait for one push result before giving up on the episode."""
    data_dir: str = ""
    """Folder of durable state ('' = $SEQRANK_DATA_DIR, else $XDG_DATA_HOME/seqrank, i.e.
    ~/.local/share/seqrank). The node resumes from and checkpoints to <data_dir>/policy/checkpoint.pt."""
    checkpoint_interval_steps: int = 500
    """Steps between checkpoints (train mode; also written on a clean shutdown); 0: at shutdown only."""
    on_bad_checkpoint: str = "fail"
    """A resume checkpoint that cannot be used: ``fail`` (exit 1, the path in the log) or ``fresh``
    (move it aside to checkpoint.pt.bad-<time> and start over)."""
    checkpoint_in: str = ""
    """DQN checkpoint to start from when data_dir holds no resume checkpoint ('' = fresh), e.g. a
    `seqrank train` run's checkpoint.pt; the resume checkpoint wins because it is newer."""
    checkpoint_out: str = ""
    """Extra copy of the resume checkpoint for this run ('' = none), written at the same times."""
    arms: int = 1
    """Arms to act on: 1, the arm's interfaces as named (/joint_states, /motion/push); K > 1, the K
    arms under /arm0 .. /arm<K-1>, one episode at a time on each, one learner for all."""

    def __post_init__(self) -> None:
        if self.arms < 1:
            raise ValueError(f"arms must be >= 1, got {self.arms}")
        if self.arms > 1 and self.reset_mode != "service":
            raise ValueError("reset_mode 'operator' takes one arm (/policy/start_episode starts its episode); "
                             f"got arms={self.arms}")
        if self.reset_mode not in ("service", "operator"):
            raise ValueError(f"reset_mode must be 'service' or 'operator', got {self.reset_mode!r}")
        if self.max_steps < 0 or self.checkpoint_interval_steps < 0:
            raise ValueError(f"max_steps and checkpoint_interval_steps must be >= 0; got "
                             f"{self.max_steps}, {self.checkpoint_interval_steps}")
        if self.on_bad_checkpoint not in ("fail", "fresh"):
            raise ValueError(f"on_bad_checkpoint must be 'fail' or 'fresh', got {self.on_bad_checkpoint!r}")
        if not (math.isfinite(self.push_distance) and self.push_distance >= 0):
            raise ValueError(f"push_distance must be >= 0, got {self.push_distance}")


class _Arm:
    """One arm the node acts on: its interfaces under its namespace (``names.in_arm``), the
    newest state it sent, and the episode it runs."""

    def __init__(self, index: int, namespace: str) -> None:
        self.index, self.namespace = index, namespace
        self.lock = threading.Lock()  # poses, joints and the clock-back flag
        self.fresh = threading.Condition(self.lock)  # notified on every pose (_fresh_poses waits on it)
        self.poses: dict[str, PoseStamped] = {}
        self.clock_went_back = False  # a pose stamped well before the one it replaced (_on_pose)
        self.q = np.zeros(6)
        self.joint_stamp: float | None = None  # stamp of the newest joint state (the arm's time)
        self.episode = 0  # the episode it runs (taken from PolicyNode._take_episode)
        self.in_episode = False  # a transition of self.episode has gone out
        self.updates_due = 0  # DQN steps of its last transition, taken while its next push runs
        self.push: RaceFreeActionClient | None = None
        self.reset = None
        self.thread: threading.Thread | None = None

    def name(self, name: str) -> str:
        return names.in_arm(name, self.namespace)

    @property
    def label(self) -> str:
        return "" if self.namespace == "/" else f"{self.namespace}: "


class PolicyNode(Node):
    def __init__(self) -> None:
        super().__init__("policy")
        self.config = declare_config(self, PolicyNodeConfig)
        self.learner_config = declare_config(self, LearnerConfig)
        self.task = declare_config(self, TaskConfig, prefix="task.")
        self.dqn_config = declare_config(self, DQNConfig, prefix="dqn.")
        self.learner = ActingLearner(OBS_DIM, N_ACTIONS, self.learner_config, self.dqn_config,
                                     np.random.default_rng(self.config.seed))
        self.agent = self.learner.agent
        self.episode = 0  # the next episode number to hand out (_take_episode)
        data_dir = resolve_data_dir(self.config.data_dir)
        self.checkpoint_path = policy_checkpoint_path(data_dir)
        self._episode_mark = episode_mark_path(data_dir)
        self._restore(data_dir)  # raises CheckpointError (logged) for an unusable checkpoint
        self._resume_episode = self.episode  # above every episode whose steps went out
        self._saved_steps = self.learner.steps
        self._state_lock = threading.Lock()  # agent, replay and counters vs. a checkpoint write
        self._episode_lock = threading.Lock()  # hands out episode numbers and writes the mark
        self._model_msg: RewardModel | None = None  # the newest; loaded by a loop thread between pushes
        self._recent_success: list[bool] = []
        self._operator_go = threading.Event()
        group = ReentrantCallbackGroup()
        self.arms = [_Arm(k, names.arm_namespace(k, self.config.arms)) for k in range(self.config.arms)]
        for arm in self.arms:
            # Poses and joints in one mutually exclusive group per arm, so each topic's messages
            # are handled in arrival order: in the reentrant group an older pose could finish
            # after a newer one and replace it (seconds of sim time under a fast sim, and then
            # read as a clock jump).
            state = MutuallyExclusiveCallbackGroup()
            for topic, key in ((names.BLOCK_POSE, "block"), (names.TARGET_POSE, "target"),
                               (names.TCP_POSE, "tool"), (names.BLOCK_POSE_TRUE, "block_true")):
                self.create_subscription(PoseStamped, arm.name(topic),
                                         lambda m, k=key, a=arm: self._on_pose(k, m, a), 10, callback_group=state)
            self.create_subscription(JointState, arm.name(names.JOINT_STATES),
                                     lambda m, a=arm: self._on_joints(m, a), 10, callback_group=state)
            arm.push = RaceFreeActionClient(self, Push, arm.name(names.PUSH_ACTION), callback_group=group)
            arm.reset = self.create_client(ResetEpisode, arm.name(names.RESET_EPISODE), callback_group=group)
        self.create_subscription(RewardModel, names.REWARD_MODEL, self._on_reward_model, LATCHED,
                                 callback_group=group)
        self._transition_pub = self.create_publisher(Transition, names.TRANSITION, 100)
        self._episode_pub = self.create_publisher(EpisodeSummary, names.EPISODE, 10)
        self.create_service(Trigger, names.START_EPISODE, self._on_start_episode, callback_group=group)
        Diagnostics(self, self._diagnostics)
        self._stop = threading.Event()
        for arm in self.arms:
            arm.thread = threading.Thread(target=self._run, args=(arm,), name=f"policy-loop-{arm.index}",
                                          daemon=True)
            arm.thread.start()

    # -- inputs -----------------------------------------------------------------------------------------
    def _on_pose(self, key: str, msg: PoseStamped, arm: _Arm) -> None:
        try:
            check_pose(msg, key)
        except ValueError as exc:  # the last good pose stays
            self.get_logger().warning(f"{arm.label}pose dropped: {exc}", throttle_duration_sec=5.0)
            return
        with arm.lock:
            old = arm.poses.get(key)
            if old is not None and time_to_sec(msg.header.stamp) < time_to_sec(old.header.stamp) - CLOCK_BACK_S:
                # Stamped well before the pose it follows: its publisher's clock went back (a
                # respawned sim starts at 0). Every pose held is of the old clock.
                arm.poses.clear()
                arm.clock_went_back = True
            arm.poses[key] = msg
            arm.fresh.notify_all()

    def _on_joints(self, msg: JointState, arm: _Arm) -> None:
        q = joint_positions_by_name(msg)
        if q is not None:
            with arm.lock:
                arm.q = q
                arm.joint_stamp = time_to_sec(msg.header.stamp)

    def _on_reward_model(self, msg: RewardModel) -> None:
        try:  # loaded once here too: weights that do not load must never reach the loop threads
            load_reward_model(msg, OBS_DIM, N_ACTIONS)
        except ValueError as exc:
            self.get_logger().error(f"reward model v{msg.version} ignored: {exc}", throttle_duration_sec=5.0)
            return
        self._model_msg = msg  # loaded and relabelled by a loop thread, between steps

    def _on_start_episode(self, _req, res: Trigger.Response) -> Trigger.Response:
        if self.config.reset_mode != "operator":
            res.success, res.message = False, "reset_mode is 'service': episodes reset themselves"
        else:
            self._operator_go.set()
            res.success, res.message = True, "starting the next episode"
        return res

    # -- the loop ---------------------------------------------------------------------------------------
    def _wait(self, future, timeout: float):
        done = threading.Event()
        future.add_done_callback(lambda _f: done.set())
        deadline = time.monotonic() + timeout
        while not done.wait(0.1):  # wake up for a shutdown, so close() checkpoints promptly
            if self._stop.is_set() or time.monotonic() >= deadline:
                return None
        return future.result()

    def _fresh_poses(self, arm: _Arm, after: float, timeout: float = 10.0) -> dict[str, PoseStamped] | None:
        """The arm's poses stamped after its time ``after`` (so the observation follows the push).

        Raises RuntimeError when the clock went back meanwhile (the node's, or the poses'):
        the arm's driver restarted (a respawned sim starts its clock at 0 and its scene
        afresh), so no pose of the new clock is "after" and none of the old one is fresh, and
        the episode cannot go on; the next one resets the scene."""
        deadline = time.monotonic() + timeout
        called_at = self._now(arm)  # `after` may be ahead of this clock (a reset's stamp)
        while time.monotonic() < deadline and not self._stop.is_set():
            now = self._now(arm)  # (takes arm.lock with several arms: not inside it)
            with arm.fresh:
                # The look and the wait under one hold of the lock: a pose that came between
                # them would go unnoticed until the next one or the 5 ms. (The 2 to 5 ms waits
                # of 101 of 810 pushes for poses they held were the rounding of "now":
                # conversions.clock_sec.)
                went_back, arm.clock_went_back = arm.clock_went_back, False
                if went_back or now < called_at - CLOCK_BACK_S:
                    raise RuntimeError("the clock went back (the sim restarted?): episode abandoned")
                if all(k in arm.poses and time_to_sec(arm.poses[k].header.stamp) >= after
                       for k in ("block", "target", "tool")):
                    return dict(arm.poses)
                arm.fresh.wait(0.005)  # the next pose, or 5 ms (the clock is looked at between)
        return None

    def _observe(self, poses):
        b, t, tool = poses["block"].pose, poses["target"].pose, poses["tool"].pose
        obs = observation_from_state(np.array([b.position.x, b.position.y]), yaw_of(b),
                                     np.array([t.position.x, t.position.y]),
                                     np.array([tool.position.x, tool.position.y]), WORKSPACE_CENTER)
        truth = poses.get("block_true", poses["block"]).pose  # the true pose where the sim offers it
        block_true = np.array([truth.position.x, truth.position.y])
        target = np.array([t.position.x, t.position.y])
        return obs, block_true, target

    def _now(self, arm: _Arm) -> float:
        """The arm's time. One arm: this node's clock (the sim's /clock under use_sim_time).
        Several: the stamp of the arm's newest joint state, since each sim (and each driver)
        keeps its own clock; this node's clock until the first one arrives."""
        if len(self.arms) > 1:
            with arm.lock:
                if arm.joint_stamp is not None:
                    return arm.joint_stamp
        return clock_sec(self.get_clock())

    @property
    def total_steps(self) -> int:
        """Pushes taken so far, by every arm (the learner's schedule clock)."""
        return self.learner.steps

    @property
    def reward_model_version(self) -> int:
        """The reward model the replay was last relabelled with (0 after a restart too, so the
        latched model relabels the resumed replay)."""
        return self.learner.reward_model_version

    def _maybe_relabel(self) -> None:
        msg = self._model_msg
        if msg is None or msg.version == self.learner.reward_model_version:
            return
        with self._state_lock:
            if msg.version == self.learner.reward_model_version:  # another arm's loop got there first
                return
            self.learner.set_reward_model_bytes(bytes(msg.weights), int(msg.version), int(msg.feedback_count))
        self.get_logger().info(f"reward model v{msg.version}: relabelled {len(self.agent.buffer)} transitions")

    def _run(self, arm: _Arm) -> None:
        # Waited for a second at a time, so that a stop (Ctrl-C before the motion node came)
        # ends the wait; rclpy's signal handler may have shut the context down already, and the
        # next look then raises: a stop, not an error.
        try:
            for _ in range(60):
                if self._stop.is_set():
                    return
                if arm.push.wait_for_server(timeout_sec=1.0):
                    break
            else:
                self.get_logger().error(f"no {arm.name(names.PUSH_ACTION)} action server after 60 s")
                return
        except RuntimeError:  # RCLError: the context is shut down
            if self._stop.is_set() or not self.context.ok():
                return
            raise
        while not self._stop.is_set():
            if self.config.max_steps and self.total_steps >= self.config.max_steps:
                self._learn_due(arm)  # the last transition's (as `seqrank train` ends)
                self.get_logger().info(f"max_steps {self.config.max_steps} reached; idle")
                self._save_checkpoint()
                return
            try:
                self._episode(arm)
            except Exception as exc:  # keep the node alive; the launcher shows the log
                if self._stop.is_set():
                    return
                self.get_logger().error(f"{arm.label}episode {arm.episode} failed: {exc!r}")
                self._end_episode(arm)
                time.sleep(1.0)

    def _take_episode(self, arm: _Arm) -> None:
        """Give the arm the next episode number, and mark it started (so a restart never reuses it)."""
        with self._episode_lock:
            arm.episode, arm.in_episode = self.episode, False
            self.episode += 1
            try:
                write_episode_mark(self._episode_mark, arm.episode)
            except OSError as exc:
                self.get_logger().error(f"{self._episode_mark} not written: {exc}", throttle_duration_sec=60.0)

    def _end_episode(self, arm: _Arm) -> None:
        """The arm's episode is over. One none of whose steps went out gives its number back if
        no arm took a later one (one arm: an episode is numbered by the steps that went out)."""
        with self._episode_lock:
            if not arm.in_episode and self.episode == arm.episode + 1:
                self.episode = arm.episode
            arm.in_episode = False

    def _start_episode(self, arm: _Arm) -> float | None:
        """Start an episode on the arm: its time from which poses show the new scene, or None."""
        if self.config.reset_mode == "operator":
            self.get_logger().info("place the block and call /policy/start_episode")
            while not self._operator_go.wait(0.5):
                if self._stop.is_set():
                    return None
            self._operator_go.clear()
            return self._now(arm)
        if not arm.reset.wait_for_service(timeout_sec=10.0):
            self.get_logger().error(f"no {arm.name(names.RESET_EPISODE)} service")
            return None
        request = ResetEpisode.Request(seed=self.config.seed * 100_003 + arm.episode)
        res = self._wait(arm.reset.call_async(request), 30.0)
        if not (res and res.success):
            return None
        # The reset's own stamp too: this node's clock may lag the sim's, and a pose of the old
        # scene stamped between the two would pass for fresh, and the push after it was
        # planned from the arm before the reset and refused by the controller (about 1 % of the
        # pushes under `seqrank up`). The sim stamps every state after a reset later than every
        # state before it.
        return max(self._now(arm), time_to_sec(res.block_pose.header.stamp))

    def _episode(self, arm: _Arm) -> None:
        trace.mark("policy.episode")
        self._take_episode(arm)
        started = self._start_episode(arm)
        if started is None:
            self._end_episode(arm)
            return
        with arm.lock:  # a restart of the sim before this reset is no reason to abandon it
            arm.clock_went_back = False
        self._maybe_relabel()
        poses = self._fresh_poses(arm, max(started, self._now(arm)))
        if poses is None:
            raise RuntimeError("no fresh block/target/tool poses after the reset")
        obs, block, target = self._observe(poses)
        train = self.learner.training
        true_return = learned_return = 0.0
        eps = 0.0
        success = False
        for step in range(self.task.max_steps):
            if self._stop.is_set():
                return
            with self._state_lock:  # another arm's observe may be training the network
                eps = self.learner.epsilon()
                action = self.learner.act(obs)
            with arm.lock:
                q_before = arm.q.copy()
            # The state the action was chosen from: the motion node plans from one at least as new.
            goal = Push.Goal(heading_bin=action, distance=self.config.push_distance,
                             state_stamp=poses["block"].header.stamp)
            trace.mark("policy.goal")
            handle = self._wait(arm.push.send_goal_async(goal), 10.0)
            trace.mark("policy.accepted")
            if handle is None or not handle.accepted:
                raise RuntimeError("push goal not accepted")
            self._learn_due(arm)  # the last transition's gradient step, while the push runs
            result = self._wait(handle.get_result_async(), self.config.push_timeout)
            trace.mark("policy.result")
            if result is None:
                raise RuntimeError(f"no push result within {self.config.push_timeout} s")
            poses = self._fresh_poses(arm, self._now(arm))
            if poses is None:
                raise RuntimeError("no fresh poses after the push")
            trace.mark("policy.poses")
            next_obs, block_after, target = self._observe(poses)
            outcome = self.task.outcome(block, block_after, target, step + 1)
            block = block_after
            success = outcome.success
            with self._state_lock:
                step_result = self.learner.observe(obs, action, next_obs, outcome.terminated, outcome.reward,
                                                   defer_update=True)
                learned = step_result.learned_reward
                arm.updates_due += step_result.update_due
                arm.in_episode = True
                self._resume_episode = max(self._resume_episode, arm.episode + 1)
                steps = self.total_steps
            trace.mark("policy.observed")
            true_return += outcome.reward
            learned_return += learned
            self._publish_transition(arm, step, obs, action, next_obs, outcome.reward, learned, outcome.terminated,
                                     outcome.truncated, success, bool(result.result.success), q_before)
            interval = self.config.checkpoint_interval_steps
            if interval and steps % interval == 0:
                self._save_checkpoint()
            self._maybe_relabel()
            obs = next_obs
            if outcome.terminated or outcome.truncated:
                break
        summary = EpisodeSummary(episode=arm.episode, length=step + 1, success=success,
                                 evaluation=not train, has_true_return=True, true_return=true_return,
                                 learned_return=learned_return, epsilon=eps, total_steps=self.total_steps,
                                 reward_model_version=self.reward_model_version)
        summary.header.stamp = self.get_clock().now().to_msg()
        self._episode_pub.publish(summary)
        with self._state_lock:
            self._recent_success = (self._recent_success + [success])[-20:]
        self._end_episode(arm)

    def _learn_due(self, arm: _Arm) -> None:
        """The DQN steps due after the arm's last transition. The learner defers them
        (``observe(defer_update=True)``) and the loop takes them once the arm's next push is
        under way, as `seqrank train` takes them while its env worker runs the next push: the
        step of transition t follows the action of step t+1 (one gradient step of policy lag),
        and a push's wall time no longer includes it (2.4 ms of 22 in the one-arm loop,
        docs/benchmarks.md)."""
        with self._state_lock:
            while arm.updates_due:
                self.learner.learn()
                arm.updates_due -= 1

    def _publish_transition(self, arm, step, obs, action, next_obs, reward, learned, terminated,
                            truncated, success, push_ok, q) -> None:
        msg = transition_to_msg(arm.episode, step, obs, action, next_obs, reward, learned, terminated,
                                truncated, success, push_ok, q)
        msg.header.stamp = self.get_clock().now().to_msg()
        self._transition_pub.publish(msg)

    # -- durability -------------------------------------------------------------------------------
    def _restore(self, data_dir) -> None:
        """seqrank_core.checkpoint.resume_policy's rule, logged; a CheckpointError is fatal."""
        log = self.get_logger()
        try:
            resume = resume_policy(data_dir, self.learner.agent, self.config.checkpoint_in,
                                   self.config.on_bad_checkpoint, stamp=time.strftime("%Y%m%dT%H%M%S"))
        except CheckpointError as exc:
            log.fatal(str(exc))
            raise
        for line in resume.errors:
            log.error(line)
        for line in resume.info:
            log.info(line)
        self.learner.steps, self.episode = resume.progress.total_steps, resume.progress.next_episode
        if resume.source == "checkpoint_in":
            self.learner.reset_replay_rewards()  # another run's rewards: true, or zero until a model
        if resume.source == "checkpoint":
            log.info(f"epsilon {self.learner.epsilon():.3f} at step {self.learner.steps} of "
                     f"{self.learner_config.total_steps}")

    def _save_checkpoint(self) -> None:
        """Write the resume checkpoint (and checkpoint_out); train mode only, never fatal."""
        if not self.learner.training:
            return  # an eval run changes nothing worth keeping
        with self._state_lock:
            next_episode = self._resume_episode  # an episode with steps out is never reused
            for path in (self.checkpoint_path, self.config.checkpoint_out):
                if not path:
                    continue
                try:
                    self.learner.save_checkpoint(path, next_episode)
                except Exception as exc:  # noqa: BLE001 -- disk full, read-only folder, a torch error:
                    # the previous file is intact (atomic rename) and the node keeps acting
                    self.get_logger().error(f"checkpoint {path} not written: {exc}",
                                            throttle_duration_sec=60.0)
                    return
            self._saved_steps = self.learner.steps

    def _diagnostics(self):
        rate = float(np.mean(self._recent_success)) if self._recent_success else 0.0
        return DiagnosticStatus.OK, f"episode {self.episode}, {self.total_steps} steps", {
            "mode": self.learner_config.mode, "success_rate_20": f"{rate:.2f}",
            "reward_model_version": self.reward_model_version, "buffer": len(self.agent.buffer),
            "total_steps": self.total_steps, "checkpoint_step": self._saved_steps}

    def close(self) -> None:
        self._stop.set()
        self._operator_go.set()
        for arm in self.arms:
            if arm.thread is not None:
                arm.thread.join(timeout=5.0)
        if self.total_steps > self._saved_steps:
            self._save_checkpoint()


def main(args: list[str] | None = None) -> int:
    try:
        return run_node(PolicyNode, args=args)  # each arm's episode loop has its own thread
    except CheckpointError:
        return 1  # logged by the node with the file's path; the launcher reports the exit


if __name__ == "__main__":
    raise SystemExit(main())
