"""The flight log: one CSV row per runner tick, on disk within ``flush_interval_s``.

Owns the file format and its durability. Rows are buffered in memory and written plus
flushed to the OS at least every ``flush_interval_s`` (0.25 s by default) of wall time, so a
process killed with SIGKILL loses at most that much (the OS keeps what was written; a power
cut is what ``fsync = True`` is for, at a cost per flush). Every cell is numeric (phase and
mode as integer codes) so pandas and PlotJuggler read the file as is; the code tables and
the run's metadata go to a JSON sidecar ``<log>.meta.json``.

Columns are fixed at open; a missing value is written empty (NaN in pandas).

A log must never end a flight: once open, an I/O error on a write, flush or close (a full
disk, EIO, a read-only remount, the file or its folder removed) disables the log, records
the error (`FlightLog.error`, and ``log_error`` in the metadata) and tells ``on_error``
once; later rows are dropped. The sidecar is written atomically (a temporary file in the
same folder, then ``os.replace``); a sidecar write that fails removes its temporary file,
says so on stderr and never raises. Only `open` raises (a `ConfigError`, before anything
is flown).
"""

from __future__ import annotations

import contextlib
import errno as errno_mod
import json
import math
import os
import sys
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

    ``on_error`` (an attribute, None by default) is called once with `error_text` when a
    write fails and the log disables itself.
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
        self.rows_dropped = 0  # rows appended after the log disabled itself
        self.opened = False
        self.disabled = False
        # The first I/O error: {"errno": "ENOSPC", "message": ..., "path": ..., "during": ...}
        self.error: dict[str, Any] | None = None
        self.meta_error: str | None = None  # the last sidecar write that failed
        self.on_error: Callable[[str], None] | None = None

    @property
    def meta_path(self) -> Path:
        return self.path.with_name(self.path.name + ".meta.json")

    @property
    def error_text(self) -> str:
        """The recorded I/O error in one line ("" while none)."""
        e = self.error
        if e is None:
            return ""
        return f"{e['errno']} ({e['message']}) {e['during']} {e['path']}"

    def open(self) -> FlightLog:
        """Create the file (and its folder) and the sidecar. A path that cannot be a log is
        a `ConfigError` naming it, raised before anything is flown."""
        p = self.path
        if p.is_dir():
            raise ConfigError(f"{p}: is a directory; the flight log needs a file name")
        for d in p.parents:  # mkdir(exist_ok=True) would only say "File exists"
            if d.exists():
                if not d.is_dir():
                    raise ConfigError(
                        f"{p}: cannot write the flight log: Not a directory ({d} is a file)"
                    )
                break
        fh = None
        try:
            p.parent.mkdir(parents=True, exist_ok=True)
            fh = p.open("w", newline="", buffering=1 << 20)
            fh.write(",".join(self.columns) + "\n")
            fh.flush()
            self._write_meta()
        except OSError as exc:
            if fh is not None:
                with contextlib.suppress(OSError):
                    fh.close()
            where = exc.filename or p
            raise ConfigError(
                f"{where}: cannot write the flight log: {exc.strerror or exc}"
            ) from None
        self._fh = fh
        self.opened = True
        self._last_flush = self.wall()
        return self

    def update_meta(self, **extra: Any) -> bool:
        """Merge ``extra`` into the metadata and rewrite the sidecar atomically. Never
        raises: a failed write leaves the previous sidecar (no temporary file), is said on
        stderr and kept in `meta_error`. Returns whether it was written."""
        self.meta.update(extra)
        try:
            self._write_meta()
        except OSError as exc:
            self.meta_error = f"{_errno_name(exc)} ({exc.strerror or exc})"
            _warn(f"flight log metadata {self.meta_path} not written: {self.meta_error}")
            return False
        except Exception as exc:  # not JSON-able, ...: the sidecar is not worth a crash
            self.meta_error = f"{type(exc).__name__}: {exc}"
            _warn(f"flight log metadata {self.meta_path} not written: {self.meta_error}")
            return False
        self.meta_error = None
        return True

    def _write_meta(self) -> None:
        """The sidecar, atomically: a temporary file beside it, then ``os.replace``. On an
        error the temporary file is removed and the error raised."""
        meta_path = self.meta_path
        tmp = meta_path.with_name(meta_path.name + ".tmp")
        try:
            text = json.dumps(self.meta, indent=2, default=str)
            with tmp.open("w") as fh:
                fh.write(text)
                fh.flush()
                if self.fsync:
                    os.fsync(fh.fileno())
            os.replace(tmp, meta_path)
        except BaseException:
            with contextlib.suppress(OSError):
                tmp.unlink()
            raise

    def append(self, row: Mapping[str, Any]) -> None:
        """Add one row (unknown keys are an error: the columns are the file's contract)."""
        cells = [""] * len(self.columns)
        for k, v in row.items():
            cells[self._index[k]] = _fmt(v)
        if self.disabled:
            self.rows_dropped += 1
            return
        self._rows.append(",".join(cells))
        if self.wall() - self._last_flush >= self.flush_interval_s:
            self.flush()

    def tick(self) -> None:
        """Flush if due even without a new row (call from idle loops)."""
        if self._rows and self.wall() - self._last_flush >= self.flush_interval_s:
            self.flush()

    def flush(self) -> None:
        """Write the buffered rows and flush them to the OS. An I/O error disables the log
        (see the module doc); it never raises."""
        if self._fh is None or self.disabled:
            return
        try:
            n = len(self._rows)
            if n:
                self._fh.write("\n".join(self._rows) + "\n")
            self._fh.flush()
            fileno = getattr(self._fh, "fileno", None)
            if fileno is not None:
                fd = fileno()
                if self.fsync:
                    os.fsync(fd)
                if os.fstat(fd).st_nlink == 0:  # what was written went nowhere a user sees
                    raise FileNotFoundError(
                        errno_mod.ENOENT, "the log file or its folder was removed", str(self.path)
                    )
        except (OSError, ValueError) as exc:  # ValueError: the file was closed under us
            self._fail(exc, "writing")
            return
        self.rows_written += n
        self._rows.clear()
        self._last_flush = self.wall()

    def close(self) -> None:
        """Flush and close the CSV (the sidecar is `update_meta`'s). Never raises."""
        if self._fh is None:
            return
        self.flush()  # an error here disables the log and closes the file
        fh, self._fh = self._fh, None
        if fh is None:
            return
        try:
            fh.close()
        except (OSError, ValueError) as exc:
            self._fail(exc, "closing")

    def _fail(self, exc: BaseException, during: str) -> None:
        """Disable the log after an I/O error: rows buffered and to come are dropped."""
        self.disabled = True
        self.rows_dropped += len(self._rows)
        self._rows.clear()
        fh, self._fh = self._fh, None
        if fh is not None:
            # Closing flushes Python's buffer again: that fails the same way, and is moot.
            with contextlib.suppress(Exception):
                fh.close()
        if self.error is not None:
            return
        self.error = {
            "errno": _errno_name(exc),
            "message": getattr(exc, "strerror", None) or str(exc),
            "path": str(getattr(exc, "filename", None) or self.path),
            "during": during,
            "rows_written": self.rows_written,
        }
        self.meta["log_error"] = self.error
        if self.on_error is not None:
            try:
                self.on_error(self.error_text)
            except Exception as cb_exc:  # the flight must not end in a log's callback
                _warn(f"flight log error callback failed: {cb_exc!r}")

    def __enter__(self) -> FlightLog:
        return self.open()

    def __exit__(self, *exc: object) -> None:
        self.close()


def _errno_name(exc: BaseException) -> str:
    code = getattr(exc, "errno", None)
    if isinstance(code, int):
        return errno_mod.errorcode.get(code, f"errno {code}")
    return type(exc).__name__


def _warn(text: str) -> None:
    """One line on stderr; a stderr that is gone (a dropped terminal) is not an error."""
    with contextlib.suppress(Exception):
        sys.stderr.write(f"warning: {text}\n")
        sys.stderr.flush()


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
