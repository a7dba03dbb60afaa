"""Resumable policy state on disk: the DQN, its replay and the acting loop's counters, in one file.

The policy node writes ``<data_dir>/policy/checkpoint.pt`` every few hundred steps and when it
shuts down, and resumes from it when it starts; a crash loses at most the steps since the last
checkpoint. The file holds

- ``dqn``: :meth:`DQNAgent.state_dict` (online and target networks, Adam state, update counter,
  the replay buffer with its true and training rewards), so ``DQNAgent.load`` and
  ``checkpoint_in`` read it as well;
- ``progress``: :class:`PolicyProgress` (env steps, which place the epsilon schedule, and the next
  episode number);
- ``rng``: the agent's numpy generator state, so a resumed agent explores exactly as the
  uninterrupted one would have.

Writes are atomic (temporary file, ``fsync``, ``rename``, ``fsync`` of the folder): a crash or a
power cut mid-write leaves the previous checkpoint intact, never a torn file. A file that exists
but cannot be used raises :class:`CheckpointError` naming it, and the agent is left untouched.

Beside it, ``<data_dir>/policy/last_episode`` holds the number of the last episode started (a
few bytes, rewritten at every episode start). Steps after the last checkpoint are lost in a
crash, but their episode numbers are already out on /policy/transition: a resumed node starts
after ``last_episode``, so it never reuses an episode number (the preference node refuses a
step 0 of an episode it has seen, and would drop the whole episode).
"""

from __future__ import annotations

import dataclasses
import json
import os
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch

from seqrank_core.dqn import DQNAgent, read_dqn_state
from seqrank_core.paths import DATA_DIR_ENV, resolve_data_dir  # noqa: F401 (re-exported: the data folder's owner)

__all__ = [
    "CheckpointError",
    "PolicyProgress",
    "PolicyResume",
    "atomic_torch_save",
    "atomic_write_bytes",
    "episode_mark_path",
    "read_episode_mark",
    "read_policy_progress",
    "write_episode_mark",
    "load_policy_checkpoint",
    "policy_checkpoint_path",
    "quarantine",
    "resolve_data_dir",
    "resume_policy",
    "save_policy_checkpoint",
]

FORMAT = "seqrank-policy-checkpoint"
VERSION = 1


class CheckpointError(RuntimeError):
    """A checkpoint that exists but cannot be used (truncated, corrupt, or another agent's)."""

    def __init__(self, path: str | os.PathLike[str], reason: str) -> None:
        super().__init__(f"policy checkpoint {path}: {reason}")
        self.path = Path(path)
        self.reason = reason


@dataclass(frozen=True)
class PolicyProgress:
    """Where the acting loop stands; saved beside the agent."""

    total_steps: int = 0
    """Env steps taken so far: the position on the epsilon schedule and the max_steps count."""
    next_episode: int = 0
    """Number of the next episode to start (its reset seed). A checkpoint taken mid-episode
    stores the episode after it, so a resumed run never re-publishes an episode number."""
    schedule_steps: int = 0
    """Length of the run the epsilon schedule was laid out over (for the resume log)."""
    reward_model_version: int = 0
    """Reward model the replay was last relabelled with (informational: the latched
    /reward_model relabels the replay again after a restart)."""

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            if getattr(self, f.name) < 0:
                raise ValueError(f"{f.name} must be >= 0, got {getattr(self, f.name)!r}")


def policy_checkpoint_path(data_dir: str | os.PathLike[str]) -> Path:
    """``<data_dir>/policy/checkpoint.pt``."""
    return Path(data_dir) / "policy" / "checkpoint.pt"


def episode_mark_path(data_dir: str | os.PathLike[str]) -> Path:
    """``<data_dir>/policy/last_episode``."""
    return Path(data_dir) / "policy" / "last_episode"


def atomic_torch_save(obj: Any, path: str | os.PathLike[str]) -> None:
    """``torch.save`` to ``path`` so that readers see the old file or the new one, never a part."""
    _atomic_write(path, lambda f: torch.save(obj, f))


def atomic_write_bytes(data: bytes, path: str | os.PathLike[str]) -> None:
    """Write ``data`` to ``path`` atomically (see :func:`atomic_torch_save`)."""
    _atomic_write(path, lambda f: f.write(data))


def _atomic_write(path: str | os.PathLike[str], write: Any) -> None:
    """Temporary file, fsync, rename over ``path``, fsync of the folder.

    One fixed temporary name per target (``<name>.tmp``): a writer killed mid-write leaves one
    stale file that the next save overwrites, not a growing pile. One writer per path.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    try:
        with open(tmp, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    # The rename is durable only once the folder entry is on disk.
    fd = os.open(path.parent, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def save_policy_checkpoint(path: str | os.PathLike[str], agent: DQNAgent, progress: PolicyProgress) -> None:
    """Write agent (with replay), progress and the agent's rng state to ``path`` atomically."""
    state = {
        "format": FORMAT,
        "version": VERSION,
        "dqn": agent.state_dict(include_replay=True),
        "progress": dataclasses.asdict(progress),
        # JSON: PCG64's 128-bit state integers are not weights-only loadable as Python ints.
        "rng": json.dumps(agent.rng.bit_generator.state),
    }
    atomic_torch_save(state, path)


def load_policy_checkpoint(path: str | os.PathLike[str], agent: DQNAgent) -> PolicyProgress:
    """Restore ``agent`` (networks, optimizer, replay, rng) from ``path``; return the progress.

    Raises :class:`CheckpointError` (and leaves ``agent`` as it was) when the file cannot be
    read or does not fit the agent; ``FileNotFoundError`` when there is no file.
    """
    path = Path(path)
    state = _read_checkpoint(path)
    try:
        progress = PolicyProgress(**{k: int(v) for k, v in state["progress"].items()})
        rng_state = json.loads(state["rng"])
        # Load into a scratch agent first, so a bad file cannot leave ``agent`` half-restored.
        scratch_rng = np.random.Generator(type(agent.rng.bit_generator)(0))
        scratch = DQNAgent(agent.obs_dim, agent.n_actions, agent.config, rng=scratch_rng)
        scratch.load_state_dict(state["dqn"])
        scratch.rng.bit_generator.state = rng_state
    except Exception as exc:  # KeyError, ValueError (shapes), RuntimeError (state_dict sizes)
        raise CheckpointError(path, f"does not fit this policy ({type(exc).__name__}: {exc})") from exc
    agent.load_state_dict(state["dqn"])
    # The configured learning rate wins over the one stored in the Adam state.
    for group in agent.optimizer.param_groups:
        group["lr"] = agent.config.learning_rate
    agent.rng.bit_generator.state = rng_state
    return progress


def read_policy_progress(path: str | os.PathLike[str]) -> PolicyProgress:
    """The counters of the checkpoint at ``path``, without building an agent: the file is
    memory-mapped, so its replay is not read in (for inspection, e.g. ``seqrank doctor``).
    Raises as :func:`load_policy_checkpoint` does."""
    path = Path(path)
    state = _read_checkpoint(path, mmap=True)
    try:
        return PolicyProgress(**{k: int(v) for k, v in state["progress"].items()})
    except Exception as exc:  # KeyError, ValueError, AttributeError
        raise CheckpointError(path, f"no usable progress record ({type(exc).__name__}: {exc})") from exc


def _read_checkpoint(path: Path, mmap: bool = False) -> dict[str, Any]:
    """The checkpoint's dict, its format and version checked; CheckpointError naming ``path``."""
    if not path.is_file():
        raise FileNotFoundError(path)
    try:
        # mmap needs torch's zip format; anything else is not one of ours and fails below.
        state = torch.load(path, map_location="cpu", weights_only=True, mmap=mmap and zipfile.is_zipfile(path))
    except Exception as exc:  # torch raises RuntimeError, EOFError, UnpicklingError... for a bad file
        raise CheckpointError(path, f"unreadable ({type(exc).__name__}: {exc})") from exc
    if not isinstance(state, dict) or state.get("format") != FORMAT:
        found = state.get("format") if isinstance(state, dict) else type(state).__name__
        raise CheckpointError(path, f"not a policy checkpoint (format {found!r})")
    if state.get("version") != VERSION:
        raise CheckpointError(path, f"format version {state.get('version')!r}; this code reads {VERSION}")
    return state


def write_episode_mark(path: str | os.PathLike[str], episode: int) -> None:
    """Record that ``episode`` has started (atomically; see the module docstring)."""
    if episode < 0:
        raise ValueError(f"episode must be >= 0, got {episode}")
    atomic_write_bytes(f"{int(episode)}\n".encode(), path)


def read_episode_mark(path: str | os.PathLike[str]) -> int | None:
    """The last episode started, or None when there is no mark or it is unreadable (the mark only
    prevents reuse of episode numbers: losing it is no reason to stop a robot)."""
    try:
        value = int(Path(path).read_text().strip())
    except (OSError, ValueError):
        return None
    return value if value >= 0 else None


def quarantine(path: str | os.PathLike[str], stamp: str) -> Path:
    """Move a bad checkpoint aside to ``<name>.bad-<stamp>`` (kept for inspection); the new path."""
    path = Path(path)
    target = path.with_name(f"{path.name}.bad-{stamp}")
    os.replace(path, target)
    return target


@dataclass(frozen=True)
class PolicyResume:
    """What :func:`resume_policy` did: where the agent came from and what the operator should read."""

    source: Literal["checkpoint", "checkpoint_in", "fresh"]
    """``checkpoint``: the data-folder resume checkpoint; ``checkpoint_in``: the explicit start
    checkpoint; ``fresh``: new weights (none existed, or a bad one was moved aside)."""
    progress: PolicyProgress
    """Counters to continue from; ``next_episode`` already skips every episode started before."""
    info: tuple[str, ...] = ()
    """Lines for the log at info level, in order."""
    errors: tuple[str, ...] = ()
    """Lines for the log at error level (a bad checkpoint that was moved aside)."""
    quarantined: Path | None = None
    """Where a bad resume checkpoint was moved (``on_bad_checkpoint='fresh'``)."""


def resume_policy(data_dir: str | os.PathLike[str], agent: DQNAgent, checkpoint_in: str | os.PathLike[str] = "",
                  on_bad_checkpoint: str = "fail", stamp: str = "") -> PolicyResume:
    """The restore rule of a policy that acts in ``data_dir``: load ``agent`` in place and say how.

    1. ``<data_dir>/policy/checkpoint.pt`` when it exists: it is the newest state. A file there
       that cannot be used raises :class:`CheckpointError` (``on_bad_checkpoint='fail'``: a
       robot must not silently forget its training) or, with ``'fresh'``, is moved aside to
       ``checkpoint.pt.bad-<stamp>`` and the rule goes on as if it were absent.
    2. else ``checkpoint_in`` (a `seqrank train` result to start from); an explicit request that
       fails raises :class:`CheckpointError` naming that file.
    3. else fresh weights.

    The episode counter then skips past ``<data_dir>/policy/last_episode``, so episode numbers
    already published are never reused. ``agent`` is untouched when this raises.
    """
    if on_bad_checkpoint not in ("fail", "fresh"):
        raise ValueError(f"on_bad_checkpoint must be 'fail' or 'fresh', got {on_bad_checkpoint!r}")
    path = policy_checkpoint_path(data_dir)
    info: list[str] = []
    errors: list[str] = []
    quarantined = None
    source: Literal["checkpoint", "checkpoint_in", "fresh"] = "fresh"
    progress = PolicyProgress()
    loaded = False
    if path.is_file():
        try:
            progress = load_policy_checkpoint(path, agent)
        except CheckpointError as exc:
            if on_bad_checkpoint != "fresh":
                raise CheckpointError(path, f"{exc.reason}. Not starting: move the file away to start over, "
                                            "or set on_bad_checkpoint: fresh") from exc
            quarantined = quarantine(path, stamp or "unknown")
            errors.append(f"{exc}; moved it to {quarantined} and starting over (on_bad_checkpoint: fresh)")
        else:
            loaded, source = True, "checkpoint"
            info.append(f"resumed from {path}: step {progress.total_steps}, episode {progress.next_episode}, "
                        f"replay {len(agent.buffer)} transitions, {agent.update_count} updates")
            if str(checkpoint_in):
                info.append(f"checkpoint_in {checkpoint_in} not loaded: the resume checkpoint is newer")
    if not loaded and str(checkpoint_in):
        try:
            state = read_dqn_state(checkpoint_in)
            # A scratch agent first, so a file of another shape cannot leave ``agent`` half-loaded.
            DQNAgent(agent.obs_dim, agent.n_actions, agent.config,
                     rng=np.random.default_rng(0)).load_state_dict(state)
        except Exception as exc:  # missing, corrupt or another shape: an explicit request failed
            raise CheckpointError(checkpoint_in, f"checkpoint_in cannot be loaded ({exc})") from exc
        agent.load_state_dict(state)
        source = "checkpoint_in"
        info.append(f"loaded checkpoint_in {checkpoint_in} (replay {len(agent.buffer)} transitions); "
                    f"checkpoints go to {path}")
    elif not loaded:
        info.append(f"no checkpoint at {path}: starting fresh")
    last_started = read_episode_mark(episode_mark_path(data_dir))
    if last_started is not None and last_started >= progress.next_episode:
        info.append(f"episodes up to {last_started} were started before; continuing with episode "
                    f"{last_started + 1}")
        progress = dataclasses.replace(progress, next_episode=last_started + 1)
    return PolicyResume(source, progress, tuple(info), tuple(errors), quarantined)
