"""Config dataclasses mapped mechanically to CLI flags and ROS parameters.

Every component has one frozen dataclass with a docstring under each field (CleanRL's ``Args``
style)::

    @dataclass(frozen=True)
    class DQNConfig:
        gamma: float = 0.95
        \"\"\"Discount factor of the TD target.\"\"\"

:func:`field_docs` reads those docstrings; :func:`add_dataclass_arguments` turns the fields into
``argparse`` flags and :func:`dataclass_from_namespace` back into an instance. The ROS side
(``seqrank_ros.params``) uses the same docs as parameter descriptors, so a field is described once.
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import inspect
import textwrap
import typing
from functools import lru_cache
from typing import Any

__all__ = [
    "ConfigField",
    "config_fields",
    "field_docs",
    "add_dataclass_arguments",
    "dataclass_from_namespace",
    "replace_validated",
]

_SCALARS = (bool, int, float, str)


@dataclasses.dataclass(frozen=True)
class ConfigField:
    """One field of a config dataclass, as CLI and ROS parameter code see it."""

    name: str
    type: type
    """Python scalar type (bool, int, float, str), or tuple for a sequence of scalars."""
    default: Any
    doc: str
    element_type: type | None = None
    """Element type when ``type`` is tuple."""


@lru_cache(maxsize=None)
def field_docs(cls: type) -> dict[str, str]:
    """Docstrings written under the fields of dataclass ``cls`` (and its dataclass bases).

    A field may instead carry ``metadata={"doc": ...}``; that wins when both exist.
    """
    docs: dict[str, str] = {}
    for klass in reversed(cls.__mro__):
        if not dataclasses.is_dataclass(klass) or klass is object:
            continue
        try:
            source = textwrap.dedent(inspect.getsource(klass))
        except (OSError, TypeError):
            continue
        class_def = next(
            (n for n in ast.parse(source).body if isinstance(n, ast.ClassDef)), None
        )
        if class_def is None:
            continue
        body = class_def.body
        for stmt, nxt in zip(body, body[1:] + [None]):
            if (
                isinstance(stmt, ast.AnnAssign)
                and isinstance(stmt.target, ast.Name)
                and isinstance(nxt, ast.Expr)
                and isinstance(nxt.value, ast.Constant)
                and isinstance(nxt.value.value, str)
            ):
                docs[stmt.target.id] = inspect.cleandoc(nxt.value.value)
    for f in dataclasses.fields(cls):
        if "doc" in f.metadata:
            docs[f.name] = str(f.metadata["doc"])
    return docs


def _scalar_type(annotation: Any) -> tuple[type, type | None]:
    """Map a resolved annotation to (type, element_type) for scalar or tuple-of-scalar fields."""
    origin = typing.get_origin(annotation)
    args = typing.get_args(annotation)
    if annotation in _SCALARS:
        return annotation, None
    if origin is typing.Literal and args:
        return type(args[0]), None
    if origin in (tuple, list) and args:
        elem = args[0]
        if elem in _SCALARS:
            return tuple, elem
    if origin is typing.Union or str(origin) == "<class 'types.UnionType'>":
        non_none = [a for a in args if a is not type(None)]
        if len(non_none) == 1:
            return _scalar_type(non_none[0])
    raise TypeError(f"unsupported config field type {annotation!r}")


def config_fields(cls: type) -> list[ConfigField]:
    """The scalar (and tuple-of-scalar) fields of ``cls`` with their types, defaults and docs.

    Nested dataclass fields are skipped: each component maps its own config.
    """
    hints = typing.get_type_hints(cls)
    docs = field_docs(cls)
    out: list[ConfigField] = []
    for f in dataclasses.fields(cls):
        if not f.init:
            continue
        annotation = hints[f.name]
        if dataclasses.is_dataclass(annotation):
            continue
        if f.default is not dataclasses.MISSING:
            default = f.default
        elif f.default_factory is not dataclasses.MISSING:  # type: ignore[misc]
            default = f.default_factory()  # type: ignore[misc]
        else:
            default = None
        ftype, elem = _scalar_type(annotation)
        out.append(ConfigField(f.name, ftype, default, docs.get(f.name, ""), elem))
    return out


def _parse_bool(text: str) -> bool:
    lowered = text.strip().lower()
    if lowered in ("1", "true", "yes", "on"):
        return True
    if lowered in ("0", "false", "no", "off"):
        return False
    raise argparse.ArgumentTypeError(f"expected true/false, got {text!r}")


def add_dataclass_arguments(
    parser: argparse.ArgumentParser,
    cls: type,
    prefix: str = "",
    skip: typing.Iterable[str] = (),
    group_title: str | None = None,
    defaults: Any = None,
) -> None:
    """Add one ``--prefix-field-name`` flag per field of ``cls``; defaults stay ``None``.

    Leaving the default ``None`` lets :func:`dataclass_from_namespace` keep the dataclass's own
    default (or the values of its ``base``), so a default is written in one place only; the help
    shows the values of ``defaults`` (an instance of ``cls``) when given, else the class's.
    """
    target: Any = parser.add_argument_group(group_title) if group_title else parser
    skipped = set(skip)
    for cf in config_fields(cls):
        if cf.name in skipped:
            continue
        flag = "--" + (prefix + cf.name).replace("_", "-")
        # argparse %-formats help strings: a literal % in a docstring must be doubled.
        default = getattr(defaults, cf.name) if defaults is not None else cf.default
        help_text = f"{cf.doc} (default: {default!r})".strip().replace("%", "%%")
        dest = prefix + cf.name
        if cf.type is bool:
            target.add_argument(flag, dest=dest, type=_parse_bool, default=None,
                                metavar="BOOL", help=help_text)
        elif cf.type is tuple:
            elem = _parse_bool if cf.element_type is bool else cf.element_type
            target.add_argument(flag, dest=dest, type=elem, nargs="+", default=None,
                                help=help_text)
        else:
            target.add_argument(flag, dest=dest, type=cf.type, default=None, help=help_text)


def dataclass_from_namespace(cls: type, args: argparse.Namespace, prefix: str = "", base: Any = None,
                             **overrides: Any) -> Any:
    """Build ``cls`` from flags added by :func:`add_dataclass_arguments` (unset flags keep the
    class defaults, or the values of ``base``, an instance of ``cls``)."""
    values: dict[str, Any] = {}
    for cf in config_fields(cls):
        value = getattr(args, prefix + cf.name, None)
        if value is not None:
            values[cf.name] = tuple(value) if cf.type is tuple else value
    values.update(overrides)
    return dataclasses.replace(base, **values) if base is not None else cls(**values)


def replace_validated(config: Any, **changes: Any) -> Any:
    """``dataclasses.replace`` that names unknown fields in the error instead of a TypeError."""
    known = {f.name for f in dataclasses.fields(config)}
    unknown = sorted(set(changes) - known)
    if unknown:
        raise ValueError(f"{type(config).__name__} has no field(s) {unknown}; known: {sorted(known)}")
    return dataclasses.replace(config, **changes)
