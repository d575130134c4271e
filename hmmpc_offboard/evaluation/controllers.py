"""Which controllers a comparison or a campaign flies: stack names or controller files.

Owns the checks of such a list (`check_entries`: given, known, none twice), the labels its
runs go by (`labels`: the stack name, or a file's stem; unique) and the `ControllerSpec`
each entry is (`specs`, through `runtime.config.load_controller_spec`, the loader ``hmmpc
fly --controller FILE`` uses). An entry ending in ``.toml`` is a controller file
(``configs/controllers/*.toml``); anything else must be a stack name (`CONTROLLERS`).

A label is what the results, the plots, the CSV names and a campaign's ``champion`` /
``pairs`` name a controller by: a stack name is its own label; a file is its stem
(``configs/controllers/hmmpc_px4.toml`` -> ``hmmpc_px4``), or its file name when the stem
is taken (``hmmpc`` and ``configs/controllers/hmmpc.toml`` -> ``hmmpc``, ``hmmpc.toml``).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import replace
from pathlib import Path

from hmmpc_offboard.control.factory import CONTROLLERS, ControllerSpec
from hmmpc_offboard.errors import ConfigError

__all__ = ["check_entries", "is_file", "labels", "specs"]


def is_file(entry: str) -> bool:
    """A controller file (a ``.toml`` path), not a stack name."""
    return entry.endswith(".toml")


def check_entries(entries: Sequence[str]) -> list[str]:
    """The entries, stripped, each a known stack name or a ``.toml`` path, none twice."""
    names = [c.strip() for c in entries if c.strip()]
    allowed = f"allowed: {', '.join(CONTROLLERS)}"
    if not names:
        raise ConfigError(f"controllers: none given; {allowed}, or a controller TOML file")
    bad = [c for c in names if c not in CONTROLLERS and not is_file(c)]
    if bad:
        raise ConfigError(
            f"controllers: unknown {', '.join(repr(c) for c in bad)}; {allowed}, "
            "or a controller TOML file (configs/controllers/*.toml)"
        )
    if len(set(names)) != len(names):
        raise ConfigError(f"controllers: {','.join(names)} names one twice")
    labels(names)
    return names


def labels(entries: Sequence[str]) -> list[str]:
    """Each entry's label (see the module doc); a label two entries would share raises."""
    out: list[str] = []
    taken = {c for c in entries if not is_file(c)}
    for c in entries:
        if not is_file(c):
            out.append(c)
            continue
        p = Path(c)
        label = p.stem if p.stem not in taken else p.name
        if label in taken:
            raise ConfigError(
                f"controllers: {c!r} would be labelled {label!r}, as another one is: "
                "give the files different names"
            )
        taken.add(label)
        out.append(label)
    return out


def specs(
    entries: Sequence[str], resolve: Callable[[str], str | Path] = Path
) -> list[ControllerSpec]:
    """Each entry's spec, labelled (`labels`); ``resolve`` turns a file entry into the path
    to read (a campaign resolves it against the repository and its own folder)."""
    from hmmpc_offboard.runtime.config import load_controller_spec

    out = []
    for c, label in zip(entries, labels(entries), strict=True):
        if not is_file(c):
            out.append(ControllerSpec(c))
            continue
        try:
            spec = load_controller_spec(resolve(c))
        except ConfigError as exc:
            raise ConfigError(f"controllers: {exc}") from exc
        out.append(replace(spec, label=label))
    return out
