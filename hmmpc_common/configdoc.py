"""The configuration reference, rendered from the config schema itself.

Owns `render`: given the config files a user edits (`ConfigFile`: which TOML tables each
holds and the frozen dataclass that reads each table), it writes one markdown reference
with every table and key, its type, unit, allowed range, default and what it does. All of
that is read off the dataclasses: the ``param(...)`` metadata of `configschema` (range,
unit, choices, doc), the field's type and default, the class docstring, and, where a field
has no ``doc``, the comment written beside or above it in the source. So the reference
cannot say what the loader does not do: ``docs/config-reference.md`` is this module's
output (``python tools/config_reference.py``), and a test fails when it drifts.

This module imports no config class: the caller passes them (the catalogue of files is
`hmmpc_offboard.evaluation.config_catalog`), so the leaf package stays a leaf.
"""

from __future__ import annotations

import dataclasses
import inspect
import io
import math
import re
import textwrap
import tokenize
import types
import typing
from collections.abc import Iterator, Sequence
from typing import Any

__all__ = ["ConfigFile", "TableSpec", "render"]


@dataclasses.dataclass(frozen=True)
class TableSpec:
    """One TOML table a file holds: its path (``""`` for the file's top level), the class
    that reads it, and a note shown under its heading (e.g. which ``kind`` selects it)."""

    name: str
    cls: type
    note: str = ""


@dataclasses.dataclass(frozen=True)
class ConfigFile:
    """One kind of config file: a title, where such files live, what reads them, a short
    description, its tables, and ``notes`` for keys the schema cannot describe (a key
    read outside ``param(...)``; `render` refuses a note whose key does not exist)."""

    title: str
    where: str
    reader: str
    about: str
    tables: tuple[TableSpec, ...]
    notes: tuple[tuple[str, str], ...] = ()


@dataclasses.dataclass(frozen=True)
class _Row:
    key: str
    kind: str
    unit: str
    allowed: str
    default: str
    what: str


def render(files: Sequence[ConfigFile], *, title: str, intro: str) -> str:
    """The markdown reference of ``files``: a contents list, then per file kind every
    table (nested tables after their parent) and every key."""
    out = [f"# {title}", "", intro.strip(), ""]
    out += [f"- [{f.title}](#{_anchor(f.title)}): `{f.where}`" for f in files]
    for f in files:
        out += ["", f"## {f.title}", "", f"`{f.where}`, read by `{f.reader}`. {f.about.strip()}"]
        notes = dict(f.notes)
        used: set[str] = set()
        seen: set[tuple[str, str]] = set()
        for spec in f.tables:
            for path, cls, note in _tables(spec.name, spec.cls, spec.note):
                if (path, cls.__qualname__) in seen:
                    continue
                seen.add((path, cls.__qualname__))
                out += _table_section(path, cls, note, notes, used)
        if set(notes) - used:
            stale = sorted(set(notes) - used)
            raise ValueError(f"{f.title}: notes for keys the schema does not have: {stale}")
    return "\n".join(out).rstrip() + "\n"


def _tables(path: str, cls: type, note: str) -> Iterator[tuple[str, type, str]]:
    """``(path, cls, note)`` for this table, then each nested table, depth first."""
    yield path, cls, note
    for f in dataclasses.fields(cls):
        sub, many, optional = _nested(cls, f)
        if sub is None:
            continue
        child = f"{path}.{f.name}" if path else f.name
        how = "an array of tables" if many else ("optional" if optional else "")
        yield from _tables(child, sub, how)


def _nested(cls: type, f: dataclasses.Field) -> tuple[type | None, bool, bool]:
    """(nested dataclass, is an array of tables, is optional) of field ``f``."""
    tp, optional = _unwrap(typing.get_type_hints(cls)[f.name])
    many = typing.get_origin(tp) is tuple
    if many:
        tp = typing.get_args(tp)[0]
    if isinstance(tp, type) and dataclasses.is_dataclass(tp):
        return tp, many, optional
    return None, False, False


def _unwrap(tp: Any) -> tuple[Any, bool]:
    """``X | None`` -> (X, True); anything else -> (tp, False)."""
    if typing.get_origin(tp) in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        return args[0], True
    return tp, False


def _table_section(
    path: str, cls: type, note: str, notes: dict[str, str], used: set[str]
) -> list[str]:
    many = note == "an array of tables"
    if not path:
        head = f"top level ({note})" if note else "top level"
        note = ""
    else:
        head = f"`[[{path}]]`" if many else f"`[{path}]`"
    out = ["", f"### {head}", ""]
    doc = _docstring(cls)
    if note and not many:
        doc = f"({note}) {doc}".strip()
    if doc:
        out += [doc, ""]
    plain = [f for f in dataclasses.fields(cls) if _nested(cls, f)[0] is None]
    rows = [_row(path, cls, f, notes, used) for f in plain]
    if not rows:
        out.append("No keys of its own: its tables follow.")
        return out
    out += ["| key | type | unit | allowed | default | what it does |", "|---|---|---|---|---|---|"]
    for r in rows:
        cells = (f"`{r.key}`", r.kind, r.unit, r.allowed, r.default, r.what)
        out.append("| " + " | ".join(_cell(c) for c in cells) + " |")
    return out


def _row(path: str, cls: type, f: dataclasses.Field, notes: dict[str, str], used: set[str]) -> _Row:
    meta = dict(f.metadata)
    tp, optional = _unwrap(typing.get_type_hints(cls)[f.name])
    full = f"{path}.{f.name}" if path else f.name
    what = meta.get("doc") or _comments(cls).get(f.name, "")
    extra = notes.get(full, "")
    used.add(full)
    what = f"{what}; {extra}" if what and extra else (what or extra)
    return _Row(
        key=f.name,
        kind=_kind(tp, meta) + (", optional" if optional else ""),
        unit=meta.get("unit") or "-",
        allowed=_allowed(meta),
        default=_default(f),
        what=what or "-",
    )


def _kind(tp: Any, meta: dict[str, Any]) -> str:
    names = {bool: "bool", int: "integer", float: "number", str: "string"}
    if tp in names:
        return names[tp]
    if typing.get_origin(tp) is tuple:
        args = typing.get_args(tp)
        elem = args[0]
        inner = _kind(elem, {}) if typing.get_origin(elem) is tuple else names.get(elem, "value")
        n = meta.get("length")
        if len(args) > 1 and args[1] is not Ellipsis:
            return "[" + ", ".join(names.get(a, "value") for a in args) + "]"
        return f"{n} x {inner}" if n else f"array of {inner}"
    return getattr(tp, "__name__", str(tp))


def _allowed(meta: dict[str, Any]) -> str:
    if meta.get("choices") is not None:
        return "one of " + ", ".join(_toml(c) for c in meta["choices"])
    lo, hi = meta.get("lo"), meta.get("hi")
    if lo is None and hi is None:
        return "-"
    left = "(" if meta.get("lo_open") else "["
    lo_s = "-inf" if lo is None else f"{lo:g}"
    hi_s = "inf" if hi is None else f"{hi:g}"
    return f"{left}{lo_s}, {hi_s}]"


def _default(f: dataclasses.Field) -> str:
    if f.default is not dataclasses.MISSING:
        value = f.default
    elif f.default_factory is not dataclasses.MISSING:
        value = f.default_factory()
    else:
        return "required"
    if value is None:
        return "unset"
    if isinstance(value, tuple) and not value:
        return "none"
    return _toml(value)


def _toml(value: Any) -> str:
    """``value`` as it would be written in TOML."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return f'"{value}"'
    if isinstance(value, float) and math.isfinite(value):
        return repr(value)
    if isinstance(value, list | tuple):
        return "[" + ", ".join(_toml(v) for v in value) + "]"
    return str(value)


def _docstring(cls: type) -> str:
    """The class's own docstring as one markdown paragraph per paragraph."""
    raw = cls.__dict__.get("__doc__")
    if not raw or raw.startswith(cls.__name__ + "("):  # the dataclass-generated signature
        return ""
    paras = [" ".join(p.split()) for p in inspect.cleandoc(raw).split("\n\n")]
    return _markdown("\n\n".join(p for p in paras if p))


def _comments(cls: type) -> dict[str, str]:
    """Per field name, the comment on its line or the comment block right above it."""
    try:
        src = textwrap.dedent(inspect.getsource(cls))
    except (OSError, TypeError):  # pragma: no cover - classes built at run time
        return {}
    lines = src.splitlines()
    comments: dict[int, str] = {}
    for tok in tokenize.generate_tokens(io.StringIO(src).readline):
        if tok.type == tokenize.COMMENT:
            comments[tok.start[0]] = tok.string.lstrip("#").strip()
    out: dict[str, str] = {}
    names = {f.name for f in dataclasses.fields(cls)}
    field_line = re.compile(r"^    ([A-Za-z_]\w*)\s*:")
    for i, line in enumerate(lines, start=1):
        m = field_line.match(line)
        if m is None or m.group(1) not in names:
            continue
        above: list[str] = []
        j = i - 1
        while j in comments and lines[j - 1].lstrip().startswith("#"):
            above.insert(0, comments[j])
            j -= 1
        text = comments.get(i, "")
        text = " ".join(above) + ((" " + text) if above and text else text)
        if text and "pragma" not in text and "type: ignore" not in text:
            out.setdefault(m.group(1), _markdown(text.strip()))
    return out


def _markdown(text: str) -> str:
    """reST literals (````x````) as markdown code."""
    return re.sub(r"``(.+?)``", r"`\1`", text)


def _cell(text: str) -> str:
    return text.replace("|", "\\|").replace("\n", " ")


def _anchor(title: str) -> str:
    """GitHub's anchor of a heading."""
    s = re.sub(r"[^\w\- ]", "", title.strip().lower())
    return s.replace(" ", "-")
