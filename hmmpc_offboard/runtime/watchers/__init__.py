"""Failsafe rules judged on every control tick, as small pure watchers in a list.

Owns the watcher contract and the registry. A watcher is built once from the run's
`RunnerConfig` and stepped on each control tick of a flying phase with a `TickView` (the
state estimate, the setpoint about to be sent, the position relative to the take-off
point); it returns a `Verdict` when its rule is broken, else None. No clocks, no I/O: the
supervisor (`runtime.supervisor`) turns a verdict into the sequence's failsafe, the same in
both backends.

Order matters and is the registry's: the first verdict ends the tick's checks (its
failsafe leaves the flying phase). `ControllerHealth` is judged before them: it switches to
the fallback controller before it fails safe, so it is the supervisor's, not a verdict.

A new rule: one module here with its watcher, its config field (`runtime.config`), one line
in `WATCHERS`, and its test. Units SI; attitudes NED -> FRD (``q_ned_frd``), body rates FRD.
"""

from __future__ import annotations

from collections.abc import Callable

from hmmpc_offboard.runtime.config import RunnerConfig
from hmmpc_offboard.runtime.watchers.base import TickView, Verdict, Watcher
from hmmpc_offboard.runtime.watchers.controller import ControllerHealth
from hmmpc_offboard.runtime.watchers.geofence import GeofenceWatch
from hmmpc_offboard.runtime.watchers.limits import BodyRateWatch, TiltWatch
from hmmpc_offboard.runtime.watchers.rotation import RotationWatcher

__all__ = [
    "WATCHERS",
    "BodyRateWatch",
    "ControllerHealth",
    "GeofenceWatch",
    "RotationWatcher",
    "TickView",
    "TiltWatch",
    "Verdict",
    "Watcher",
    "build_watchers",
]

# The rules, in the order they judge a tick.
WATCHERS: tuple[Callable[[RunnerConfig], Watcher], ...] = (
    TiltWatch.from_config,
    BodyRateWatch.from_config,
    GeofenceWatch.from_config,
    RotationWatcher.from_config,
)


def build_watchers(cfg: RunnerConfig) -> list[Watcher]:
    """Every rule of `WATCHERS`, built for ``cfg``."""
    return [make(cfg) for make in WATCHERS]
