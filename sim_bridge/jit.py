"""Ahead-of-flight compilation of the bundled SITL's numba kernels.

Owns the one list of every compiled kernel the plant, mixer and wind call from Python, each
with the exact signatures the simulator calls it with, and `precompile`, which compiles them
(or loads them from numba's on-disk cache) before anything is flown.

Why: numba compiles a kernel the first time it is *called* with a new signature. A kernel
used only in some phase of a flight (the mixer once armed, the batch Dryden path for wind
files) would otherwise compile mid-flight: 4 s of a frozen bridge on a cold cache, which a
client reads as a dead autopilot. `Bridge.open` (before any link opens), `InProcessSitl`
and `simulate` call `precompile` first, so no flight ever waits for the compiler; a test
flies every path and checks that no kernel gained a signature not listed here.

Cache: numba writes next to the sources (the ``__pycache__`` of each kernel's package:
``sim_bridge/``, ``sim_bridge/wind/``) and, where that is not
writable (a non-editable install in a read-only site-packages), under the user's cache
directory (numba's own fallback); ``NUMBA_CACHE_DIR`` overrides both. `CompileReport`
says which directory was used and whether this run compiled or loaded.

Kernels that other kernels call and Python never does (``_resting``, the Dryden state step)
are compiled into their callers and need no entry.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

from numba import types

from sim_bridge import dynamics, wind

__all__ = ["INTERNAL", "KERNELS", "CompileReport", "declared", "precompile", "signatures"]

_F8 = types.float64
_I8 = types.int64
_V = types.Array(_F8, 1, "C")
_M = types.Array(_F8, 2, "C")
# The Dryden filter matrices are frozen (read-only) arrays: a distinct numba type.
_MRO = types.Array(_F8, 2, "C", readonly=True)

# name -> (dispatcher, signatures). The signatures are what the Python wrappers pass:
# float64 C-contiguous vectors, Python floats (float64) and ints (int64).
KERNELS = {
    "dynamics._rot": (dynamics._rot, ((_F8, _F8, _F8, _F8),)),
    "dynamics._deriv": (dynamics._deriv, ((_V, _V, _V, _V, _V, _V, types.boolean, _V),)),
    "dynamics._integrate": (dynamics._integrate, ((_V, _V, _V, _V, _V, _V, _F8, _I8),)),
    "dynamics._allocate": (dynamics._allocate, ((_M, _F8, _V, _F8, _F8),)),
    # x, p, inverse, w2_min, w2_max, cmd, thrust, tau(3), wind(3), f_ext(3), tau_ext(3), dt, n
    "dynamics._mix_integrate": (
        dynamics._mix_integrate,
        ((_V, _V, _M, _F8, _F8, _V, *([_F8] * 13), _F8, _I8),),
    ),
    "wind._dryden_run_last": (
        wind._dryden_run_last,
        ((_MRO, _MRO, _MRO, _V, _V, _M, _I8, _I8, _V),),
    ),
    "wind._dryden_run": (wind._dryden_run, ((_MRO, _MRO, _MRO, _V, _V, _M, _I8, _I8, _M, _I8),)),
}

# Compiled only as part of the kernels above (never called from Python).
INTERNAL = {
    "dynamics._resting": dynamics._resting,
    "wind._dryden_state_step": wind._dryden_state_step,
}


@dataclass(frozen=True)
class CompileReport:
    """What `precompile` did: ``compiled`` signatures built now, ``loaded`` from the cache."""

    seconds: float
    compiled: int
    loaded: int
    cache_dir: str

    @property
    def first_run(self) -> bool:
        return self.compiled > 0

    def describe(self) -> str:
        if self.compiled == 0 and self.loaded == 0:
            return "plant kernels already compiled in this process"
        if self.compiled:
            return (
                f"compiling the plant (first run only): {self.seconds:.1f} s "
                f"({self.compiled} kernels, cached in {self.cache_dir})"
            )
        return f"plant kernels loaded from the numba cache in {self.seconds:.2f} s"


_done: CompileReport | None = None


def precompile() -> CompileReport:
    """Compile (or load from the cache) every kernel for every listed signature.

    Idempotent: later calls in the same process return at once. Not thread-safe against a
    concurrent first call (numba serialises compilation itself; the report may then count
    the other thread's work).
    """
    global _done
    if _done is not None:
        return CompileReport(0.0, 0, 0, _done.cache_dir)
    t0 = time.perf_counter()
    compiled = loaded = 0
    cache_dir = ""
    for disp, sigs in KERNELS.values():
        for sig in sigs:
            hits = sum(disp.stats.cache_hits.values())
            n_before = len(disp.overloads)
            disp.compile(sig)
            if len(disp.overloads) > n_before:
                if sum(disp.stats.cache_hits.values()) > hits:
                    loaded += 1
                else:
                    compiled += 1
        cache_dir = cache_dir or str(disp.stats.cache_path)
    _done = CompileReport(time.perf_counter() - t0, compiled, loaded, cache_dir)
    return _done


def signatures() -> dict[str, frozenset[str]]:
    """Every kernel's compiled signatures now (tests compare them with `KERNELS`)."""
    return {name: frozenset(str(s) for s in d.signatures) for name, (d, _s) in KERNELS.items()}


def declared() -> dict[str, frozenset[str]]:
    """The signatures `KERNELS` lists, in the form `signatures` reports them."""
    return {name: frozenset(str(tuple(s)) for s in sigs) for name, (_d, sigs) in KERNELS.items()}
