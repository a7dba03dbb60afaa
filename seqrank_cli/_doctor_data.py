"""The data-folder checks of `seqrank doctor`: the folder itself (writable, free space), the label
store and the policy checkpoint, all read without changing a byte.

The label store is never opened in place: even a read-only SQLite connection may create
``-wal``/``-shm`` files beside a WAL database. It is copied (with its WAL) to a temporary folder
that is deleted afterwards, and its lock is looked up in ``/proc/locks`` rather than tried. The
checkpoint is memory-mapped read-only, so its replay buffer is not read.
"""

from __future__ import annotations

import dataclasses
import os
import shutil
import time
from pathlib import Path
from typing import Any

from seqrank_cli._doctor_common import FAIL, OK, ROOT, WARN, Check

_MIN_FREE, _LOW_FREE = 100 * 2**20, 2**30  # FAIL below 100 MiB free, WARN below 1 GiB


def check_data(explicit: str) -> list[Check]:
    """The data folder's line, then (when it is a folder) the label store's and the checkpoint's."""
    try:
        from seqrank_core.checkpoint import DATA_DIR_ENV, resolve_data_dir
    except Exception as exc:  # noqa: BLE001
        return [Check("data", "data dir", FAIL, f"seqrank_core does not import: {exc}", f"{ROOT}/setup.sh --force")]
    data_dir = resolve_data_dir(explicit)
    source = ("--data-dir" if explicit else f"${DATA_DIR_ENV}" if os.environ.get(DATA_DIR_ENV) else "default")
    checks = [_check_data_dir(data_dir, source)]
    if data_dir.is_dir():
        checks += [_check_label_store(data_dir), _check_checkpoint(data_dir)]
    return checks


def _check_data_dir(data_dir: Path, source: str) -> Check:
    details: dict[str, Any] = {"path": str(data_dir), "source": source}
    hint = "pass --data-dir DIR or export SEQRANK_DATA_DIR=DIR (seqrank up --data-dir DIR for a run)"
    existing = data_dir
    while not existing.exists() and existing != existing.parent:
        existing = existing.parent
    for folder in (data_dir, data_dir / "preference", data_dir / "policy"):
        if folder.exists() and not folder.is_dir():
            return Check("data", "data dir", FAIL, f"{folder} is a file, not a folder", f"move {folder} "
                         f"away, or {hint}", details)
        if folder.is_dir() and not os.access(folder, os.W_OK | os.X_OK):
            return Check("data", "data dir", FAIL, f"{folder} is not writable", f"sudo chown -R "
                         f"$(id -un) {folder}, or {hint}", details)
    if not existing.is_dir():
        return Check("data", "data dir", FAIL, f"{data_dir} cannot be created: {existing} is a file",
                     hint, details)
    if existing != data_dir and not os.access(existing, os.W_OK | os.X_OK):
        return Check("data", "data dir", FAIL, f"{data_dir} cannot be created: {existing} is not "
                     "writable", hint, details)
    free = shutil.disk_usage(existing).free
    details["free_bytes"] = free
    where = f"{data_dir} ({source})" + ("" if existing == data_dir else ", not created yet")
    if free < _MIN_FREE:
        return Check("data", "data dir", FAIL, f"{where}: only {_size(free)} free", "free disk space, or " + hint,
                     details)
    if free < _LOW_FREE:
        return Check("data", "data dir", WARN, f"{where}: only {_size(free)} free (checkpoints and bags "
                     "need more)", "free disk space, or " + hint, details)
    return Check("data", "data dir", OK, f"{where}: writable, {_size(free)} free", details=details)


def _check_label_store(data_dir: Path) -> Check:
    from seqrank_core import label_store as ls

    path = ls.label_store_path(data_dir)
    if not path.exists():
        return Check("data", "label store", OK, f"none yet ({path} is created by the preference node)")
    if not path.is_file():
        return Check("data", "label store", FAIL, f"{path} is not a file", f"move {path} away")
    holder = _lock_holder(path.with_name(path.name + ".lock"))
    in_use = f"; in use by {holder}" if holder else ""
    aside = f"mv {path.parent} {path.parent}.bad-{time.strftime('%Y%m%dT%H%M%S')}  (keeps it for recovery)"
    for _attempt in range(3):
        summary, problem, kind = ls.inspect(path)
        if problem is None or not holder:
            break
        time.sleep(0.2)  # a live writer may have checkpointed between our two copies: try again
    details = {"path": str(path), "lock_holder": holder, **(summary or {})}
    if problem is not None:
        if holder and kind == "damaged":
            return Check("data", "label store", WARN, f"{path}: no consistent copy while it is written "
                         f"({problem}){in_use}", "run seqrank doctor again", details)
        fix = {"foreign": f"give the nodes another folder: seqrank up --data-dir NEWDIR, or {aside}",
               "newer": "upgrade seqrank (git pull && ./setup.sh) or use another --data-dir"}.get(kind, aside)
        return Check("data", "label store", FAIL, f"{path}: {problem}{in_use}", fix, details)
    assert summary is not None
    if summary.get("empty"):
        return Check("data", "label store", OK, f"{path}: empty (the preference node will create the "
                     f"tables){in_use}", details=details)
    last = summary.get("last_answer_time")
    when = f", last {_ago(last)}" if last else ""
    return Check("data", "label store", OK,
                 f"{summary['answers']} answers, method {summary['method'] or 'not recorded yet'}, schema "
                 f"{summary['schema_version']}, {_plural(summary['sessions'], 'session')}, {summary['segments']} "
                 f"segments, reward model v{summary['reward_model_version']}{when}{in_use}", details=details)


def _lock_holder(lock: Path) -> str:
    """Who holds the store's lock ('pid N (command)'), '' when no one. Read from /proc/locks, so
    nothing is locked, not even for an instant; without /proc, a shared non-blocking try."""
    try:
        st = lock.stat()
    except OSError:
        return ""
    key = f"{os.major(st.st_dev):02x}:{os.minor(st.st_dev):02x}:{st.st_ino}"
    try:
        entries = Path("/proc/locks").read_text().splitlines()
    except OSError:
        return _lock_holder_by_flock(lock)
    for entry in entries:
        fields = entry.split()
        if "->" in fields or key not in fields:
            continue  # '->' marks a waiter, not the holder
        pid = fields[fields.index(key) - 1]
        try:
            command = Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode().strip()
        except OSError:
            command = ""
        return f"pid {pid}" + (f" ({command[:80]})" if command else "")
    return ""


def _lock_holder_by_flock(lock: Path) -> str:
    import fcntl
    try:
        with open(lock, "rb") as f:
            fcntl.flock(f, fcntl.LOCK_SH | fcntl.LOCK_NB)
            fcntl.flock(f, fcntl.LOCK_UN)
    except BlockingIOError:
        return "another process"
    except OSError:
        return ""
    return ""


def _check_checkpoint(data_dir: Path) -> Check:
    from seqrank_core.checkpoint import CheckpointError, policy_checkpoint_path, read_policy_progress

    path = policy_checkpoint_path(data_dir)
    quarantined = sorted(path.parent.glob(path.name + ".bad-*")) if path.parent.is_dir() else []
    note = f"; {len(quarantined)} bad checkpoint(s) kept beside it" if quarantined else ""
    if not path.exists():
        return Check("data", "policy checkpoint", OK, f"none yet ({path} is written by the policy node){note}")
    fix = (f"mv {path} {path}.bad-{time.strftime('%Y%m%dT%H%M%S')}, or start the policy with "
           "-p on_bad_checkpoint:=fresh (it moves the file aside)")
    try:
        # Memory-mapped: the replay buffer is not read in, only the small progress record.
        progress = dataclasses.asdict(read_policy_progress(path))
    except (CheckpointError, OSError) as exc:
        return Check("data", "policy checkpoint", FAIL, str(exc).splitlines()[0], fix, {"path": str(path)})
    st = path.stat()
    return Check("data", "policy checkpoint", OK, f"{progress.get('total_steps', 0)} steps, next episode "
                 f"{progress.get('next_episode', 0)}, {_size(st.st_size)}, written {_ago(st.st_mtime)}{note}",
                 details={"path": str(path), **progress, "bytes": st.st_size})


def _size(n: float) -> str:
    for unit in ("B", "KiB", "MiB", "GiB"):
        if n < 1024 or unit == "GiB":
            return f"{n:.1f} {unit}" if unit != "B" else f"{int(n)} B"
        n /= 1024
    return f"{n:.1f} TiB"


def _ago(wall: float) -> str:
    seconds = max(0.0, time.time() - float(wall))
    for unit, size in (("d", 86400), ("h", 3600), ("min", 60)):
        if seconds >= size:
            return f"{seconds / size:.0f} {unit} ago"
    return f"{seconds:.0f} s ago"


def _plural(n: int, word: str) -> str:
    return f"{n} {word}" + ("" if n == 1 else "s")
