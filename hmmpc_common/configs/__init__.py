"""The configuration files shipped with the package, and the one resolver of a config value.

Owns where the bundled configs live (this package's data: ``<kind>/<name>``, e.g.
``vehicles/x500.toml``; found through `importlib.resources`, so an installed wheel finds
them as a source checkout does, where ``configs/`` is a symlink to this folder), the list
of them (`names`) and `resolve`, which turns what a user typed into a file:

(a) an existing path wins (relative to the working directory, then to ``base``, the folder
    of the file that names it: a scenario naming its vehicle);
(b) else ``configs/<kind>/<file>`` (the path every document uses) or a bare name of the
    given kind (``x500``, ``x500.toml``) is the packaged file;
(c) else a `ConfigError` naming the value, the kinds and the names available.

`copy_to` writes editable copies of every packaged file (``hmmpc configs copy DIR``).
Nothing here imports numpy or either side of the project.
"""

from __future__ import annotations

import argparse
import shutil
from collections.abc import Callable
from importlib import resources
from pathlib import Path

from hmmpc_common.errors import ConfigError

__all__ = ["KINDS", "SUFFIXES", "arg", "copy_to", "default", "names", "packaged", "resolve", "root"]

# The folders of the package data: what each kind of file configures.
KINDS = (
    "bridge",  # bridge profiles: sim-bridge run --profile
    "campaigns",  # hmmpc campaign
    "controllers",  # hmmpc fly --controller
    "missions",  # hmmpc fly --mission (TOML, or a waypoint CSV)
    "px4sim",  # sim-bridge px4-sim --config
    "scenarios",  # hmmpc compare --scenario
    "vehicles",  # --vehicle
    "wind",  # --wind
)
# A bare name tries these suffixes, in order.
SUFFIXES = (".toml", ".csv")
# Package data that is documentation, not a config (listed and copied, never resolved to).
_DOCS = (".md",)


def root() -> Path:
    """The packaged configs' folder on the file system."""
    top = resources.files(__name__)
    if not isinstance(top, Path):  # a zip import: the loaders read files by path
        raise ConfigError(f"the packaged configs are not on the file system ({top})")
    return top


def names(kind: str) -> list[str]:
    """The packaged files of ``kind``, sorted (file names with their suffix)."""
    _check_kind(kind)
    folder = root() / kind
    return sorted(p.name for p in folder.iterdir() if p.is_file() and not p.name.startswith("."))


def packaged(kind: str, name: str) -> Path:
    """The packaged file ``kind/name`` (``name`` with or without its suffix)."""
    _check_kind(kind)
    folder = root() / kind
    tries = [name] if Path(name).suffix else [name + s for s in SUFFIXES]
    for n in tries:
        if "/" not in n and "\\" not in n and (folder / n).is_file():
            return folder / n
    raise ConfigError(f"{kind} {name!r}: no such packaged file; known: {', '.join(_stems(kind))}")


def resolve(value: str | Path, kind: str, base: str | Path | None = None) -> Path:
    """The file ``value`` names (see the module docstring for the three cases)."""
    _check_kind(kind)
    text = str(value)
    if not text.strip():
        raise ConfigError(f"{kind}: empty path")
    p = Path(text).expanduser()
    if p.exists():  # a directory or a device too: its loader says what is wrong with it
        return p
    if base is not None and not p.is_absolute() and (Path(base) / p).exists():
        return Path(base) / p
    parts = p.parts
    if len(parts) == 3 and parts[0] == "configs" and parts[1] in KINDS:
        folder_kind, name = parts[1], parts[2]  # the path names its own kind
    elif len(parts) == 1 and not p.is_absolute():
        folder_kind, name = kind, parts[0]
    else:
        folder_kind, name = "", ""
    if folder_kind and name:
        try:
            return packaged(folder_kind, name)
        except ConfigError:
            pass
    raise ConfigError(
        f"{kind} {text!r}: file not found, nor a packaged config (configs/<kind>/<file> or a "
        f"bare name; kinds: {', '.join(KINDS)}); known: {', '.join(_stems(kind))} (packaged "
        f"{kind}; hmmpc configs list)"
    )


def arg(kind: str) -> Callable[[str], str]:
    """argparse type: a config file of ``kind`` (`resolve`), as a string path. argparse runs
    it on a string default too, so a default names a packaged file the same way."""
    _check_kind(kind)

    def parse(text: str) -> str:
        try:
            return str(resolve(text, kind))
        except ConfigError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None

    parse.__name__ = f"{kind} file"
    return parse


def default(kind: str, name: str) -> str:
    """A CLI default: the packaged file ``kind/name``, as a string path."""
    return str(packaged(kind, name))


def copy_to(dest: str | Path, *, force: bool = False) -> list[Path]:
    """Copy every packaged file to ``dest/<kind>/<name>``; returns the files written.
    An existing file is refused (nothing is written) unless ``force``."""
    dest = Path(dest)
    pairs = [(root() / kind / n, dest / kind / n) for kind in KINDS for n in names(kind)]
    existing = [d for _, d in pairs if d.exists()]
    if existing and not force:
        raise ConfigError(
            f"{existing[0]} exists ({len(existing)} of {len(pairs)} files would be "
            "overwritten): choose an empty directory, or --force"
        )
    for src, dst in pairs:
        dst.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(src, dst)
    return [d for _, d in pairs]


def _stems(kind: str) -> list[str]:
    """The names a user may type for ``kind``: stems, or the file name when the suffix is
    not a config's (documentation is left out)."""
    out = []
    for n in names(kind):
        p = Path(n)
        if p.suffix in _DOCS:
            continue
        out.append(p.stem if p.suffix == ".toml" else n)
    return out


def _check_kind(kind: str) -> None:
    if kind not in KINDS:
        raise ConfigError(f"config kind {kind!r}: allowed {', '.join(KINDS)}")
