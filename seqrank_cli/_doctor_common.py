"""What every part of ``seqrank doctor`` shares: the report line and its statuses.

``doctor`` imports its check groups (``_doctor_data``, ``_doctor_ros``) and they import this,
never ``doctor`` itself, so the modules form no import loop.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
OK, WARN, FAIL = "OK", "WARN", "FAIL"


@dataclass
class Check:
    """One line of the report."""

    group: str
    name: str
    status: str
    message: str
    fix: str = ""
    details: dict[str, Any] = field(default_factory=dict)


def version_of(dist: str) -> str:
    """The installed version of a distribution."""
    from importlib import metadata
    try:
        return metadata.version(dist)
    except metadata.PackageNotFoundError:
        return "(version unknown)"
