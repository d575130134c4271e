"""The compiled (numba) steps of the Dryden filter bank.

`_dryden_run` (batch: every output) and `_dryden_run_last` (hot path: the last output only)
share the state step `_dryden_state_step`, inlined into both, so both paths give the same
bits. `sim_bridge.jit` lists them with the signatures `DrydenWind` calls them with. The
three stay in one file: numba's cache of a caller is keyed on its own source file, so an
inlined kernel edited in another file would not invalidate it.
"""

from __future__ import annotations

from numba import njit


@njit(cache=True, inline="always")
def _dryden_state_step(ad, ld, x, tmp, noise, row):  # pragma: no cover - compiled
    """x <- ad @ x + ld @ noise[row]."""
    nx = x.shape[0]
    for i in range(nx):
        s = 0.0
        for j in range(nx):
            s += ad[i, j] * x[j]
        for j in range(nx):
            s += ld[i, j] * noise[row, j]
        tmp[i] = s
    for i in range(nx):
        x[i] = tmp[i]


@njit(cache=True)
def _dryden_run(ad, ld, cn, x, tmp, noise, row0, n, out, out_row0):  # pragma: no cover - compiled
    """Advance x by n steps on noise rows row0.. and write every NED output to out.

    The batch path (`DrydenWind.generate`); `_dryden_run_last` is the same arithmetic
    (same loops, no fastmath) for the hot path, so both give the same bits.
    """
    for k in range(n):
        _dryden_state_step(ad, ld, x, tmp, noise, row0 + k)
        for r in range(3):
            s = 0.0
            for j in range(x.shape[0]):
                s += cn[r, j] * x[j]
            out[out_row0 + k, r] = s


@njit(cache=True)
def _dryden_run_last(ad, ld, cn, x, tmp, noise, row0, n, out):  # pragma: no cover - compiled
    """As `_dryden_run`, writing only the last output to ``out`` (shape (3,))."""
    for k in range(n):
        _dryden_state_step(ad, ld, x, tmp, noise, row0 + k)
    for r in range(3):
        s = 0.0
        for j in range(x.shape[0]):
            s += cn[r, j] * x[j]
        out[r] = s
