"""The flight log: one CSV row per runner tick, on disk within ``flush_interval_s``.

Owns the file format and its durability. Rows are buffered in memory and written plus
flushed to the OS at least every ``flush_interval_s`` (0.25 s by default) of wall time, so a
process killed with SIGKILL loses at most that much (the OS keeps what was written; a power
cut is what ``fsync = True`` is for, at a cost per flush). Every cell is numeric (phase and
mode as integer codes) so pandas and PlotJuggler read the file as is; the code tables and
the run's metadata go to a JSON sidecar ``<log>.meta.json``.

Columns are fixed at open; a missing value is written empty (NaN in pandas).
"""

from __future__ import annotations

import json
import math
import os
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

from hmmpc_offboard.errors import ConfigError

__all__ = ["FlightLog", "read_log"]


def _fmt(v: Any) -> str:
    if v is None:
        return ""
    if isinstance(v, bool):
        return "1" if v else "0"
    if isinstance(v, int):
        return str(v)
    f = float(v)
    if not math.isfinite(f):
        return "" if math.isnan(f) else ("inf" if f > 0 else "-inf")
    # 7 significant digits for physical values; times (large magnitudes) keep sub-ms.
    return f"{f:.7g}" if abs(f) < 1e3 else f"{f:.15g}"


class FlightLog:
    """Append-only CSV with bounded loss.

    Parameters
    ----------
    path : the CSV file (parent directories are created).
    columns : column names, fixed for the file.
    meta : written to ``<path>.meta.json`` (and rewritten by `update_meta`).
    flush_interval_s : maximum wall time between a row's `append` and its flush.
    wall : wall clock (injectable for tests).
    """

    def __init__(
        self,
        path: str | Path,
        columns: Sequence[str],
        *,
        meta: Mapping[str, Any] | None = None,
        flush_interval_s: float = 0.25,
        fsync: bool = False,
        wall: Callable[[], float] = time.monotonic,
    ) -> None:
        if not 0 < flush_interval_s <= 0.5:
            raise ValueError(f"flush_interval_s = {flush_interval_s!r}: allowed (0, 0.5] s")
        self.path = Path(path)
        self.columns = list(columns)
        self._index = {c: i for i, c in enumerate(self.columns)}
        self.flush_interval_s = flush_interval_s
        self.fsync = fsync
        self.wall = wall
        self.meta: dict[str, Any] = dict(meta or {})
        self._rows: list[str] = []
        self._fh: Any = None
        self._last_flush = 0.0
        self.rows_written = 0

    def open(self) -> FlightLog:
        """Create the file (and its folder). A path that cannot be a log is a `ConfigError`
        naming it, raised before anything is flown."""
        p = self.path
        if p.is_dir():
            raise ConfigError(f"{p}: is a directory; the flight log needs a file name")
        try:
            p.parent.mkdir(parents=True, exist_ok=True)
            fh = p.open("w", newline="", buffering=1 << 20)
            fh.write(",".join(self.columns) + "\n")
            fh.flush()
        except OSError as exc:
            raise ConfigError(f"{p}: cannot write the flight log: {exc.strerror or exc}") from None
        self._fh = fh
        self._last_flush = self.wall()
        self.update_meta()
        return self

    def update_meta(self, **extra: Any) -> None:
        self.meta.update(extra)
        meta_path = self.path.with_name(self.path.name + ".meta.json")
        tmp = meta_path.with_suffix(".tmp")
        tmp.write_text(json.dumps(self.meta, indent=2, default=str))
        os.replace(tmp, meta_path)

    def append(self, row: Mapping[str, Any]) -> None:
        """Add one row (unknown keys are an error: the columns are the file's contract)."""
        cells = [""] * len(self.columns)
        for k, v in row.items():
            cells[self._index[k]] = _fmt(v)
        self._rows.append(",".join(cells))
        if self.wall() - self._last_flush >= self.flush_interval_s:
            self.flush()

    def tick(self) -> None:
        """Flush if due even without a new row (call from idle loops)."""
        if self._rows and self.wall() - self._last_flush >= self.flush_interval_s:
            self.flush()

    def flush(self) -> None:
        if self._fh is None:
            return
        if self._rows:
            self._fh.write("\n".join(self._rows) + "\n")
            self.rows_written += len(self._rows)
            self._rows.clear()
        self._fh.flush()
        if self.fsync:
            os.fsync(self._fh.fileno())
        self._last_flush = self.wall()

    def close(self) -> None:
        if self._fh is not None:
            self.flush()
            self._fh.close()
            self._fh = None

    def __enter__(self) -> FlightLog:
        return self.open()

    def __exit__(self, *exc: object) -> None:
        self.close()


def read_log(path: str | Path) -> dict[str, Any]:
    """Columns of a flight log as numpy arrays (no pandas needed); a torn last line, as a
    SIGKILL may leave, is dropped."""
    import numpy as np

    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"{p}: no such flight log")
    try:
        lines = p.read_text().splitlines()
    except UnicodeDecodeError:
        raise ConfigError(f"{p}: not a text CSV flight log") from None
    if not lines or not lines[0].strip():
        raise ConfigError(f"{p}: empty (no header line)")
    header = lines[0].split(",")
    rows = [ln.split(",") for ln in lines[1:] if ln]
    if rows and len(rows[-1]) != len(header):
        rows.pop()
    try:
        cells = [[float(c) if c else np.nan for c in r] for r in rows]
        data = np.array(cells, dtype=float).reshape(-1, len(header))
    except ValueError as exc:
        raise ConfigError(f"{p}: not a flight log of numbers ({exc})") from None
    return {h: data[:, i] for i, h in enumerate(header)}
