"""The data folder: one owner of where durable state lives (``SEQRANK_DATA_DIR``).

Pure standard library, so the launcher, ``seqrank up``, the doctor and every node resolve the
folder the same way without importing torch. The policy checkpoint (``seqrank_core.checkpoint``)
and the label store (``seqrank_core.label_store``) live in sub-folders of it.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path

__all__ = ["DATA_DIR_ENV", "resolve_data_dir"]

#: Environment variable naming the data folder (the launcher sets it for every node).
DATA_DIR_ENV = "SEQRANK_DATA_DIR"


def resolve_data_dir(explicit: str | os.PathLike[str] = "", environ: Mapping[str, str] | None = None) -> Path:
    """The folder durable state lives in: ``explicit``, else ``$SEQRANK_DATA_DIR``, else
    ``$XDG_DATA_HOME/seqrank`` (``~/.local/share/seqrank`` when XDG_DATA_HOME is unset, empty or
    relative, as the XDG base-directory spec says)."""
    env = os.environ if environ is None else environ
    if str(explicit):
        return Path(explicit).expanduser()
    if env.get(DATA_DIR_ENV):
        return Path(env[DATA_DIR_ENV]).expanduser()
    xdg = env.get("XDG_DATA_HOME", "")
    base = Path(xdg) if xdg and os.path.isabs(xdg) else Path(env.get("HOME") or Path.home()) / ".local" / "share"
    return base / "seqrank"
