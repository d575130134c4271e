"""The pieces of one flight both backends are assembled from (`FlightParts`), what a backend
hands back (`PreparedFlight`), and the flight log with the run's metadata (`flight_log`).

`runtime.app` builds the parts once from the user's inputs; `app._prepare_pymavlink` and
`mavsdk_flight.prepare_mavsdk` each turn them into a link and a flight object. Neither
backend imports the other, nor `app`. Which design is flown, and who chose it, is
``FlightParts.design`` (`runtime.designs`): the log's metadata says so (`design_meta`).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from hmmpc_offboard.mavlink.connection import ConnectionSpec
from hmmpc_offboard.model import NominalModel
from hmmpc_offboard.runtime.config import RunnerConfig
from hmmpc_offboard.runtime.designs import DesignChoice
from hmmpc_offboard.runtime.flightlog import FlightLog
from hmmpc_offboard.runtime.missions import Mission
from hmmpc_offboard.runtime.phases import Phase
from hmmpc_offboard.runtime.supervisor import LOG_COLUMNS, FlightSupervisor, RunResult

__all__ = ["FlightParts", "PreparedFlight", "design_meta", "flight_log"]


@dataclass(frozen=True)
class FlightParts:
    """What every flight is made of, whatever the backend. ``opts`` is `app.FlyOptions`;
    ``design``: where ``cfg`` came from (None: not said)."""

    opts: Any
    spec: ConnectionSpec
    model: NominalModel
    cfg: RunnerConfig
    mission: Mission
    progress: Callable[[dict[str, Any]], None] | None
    design: DesignChoice | None = None


@dataclass(frozen=True)
class PreparedFlight:
    """A backend's flight, ready to run: ``run()`` flies it, ``close()`` releases the link.
    ``banner`` names the backend in the start line ("" for the default); ``design``: the
    design flown when the backend chose it (None: `FlightParts.design`)."""

    flight: FlightSupervisor
    target: str
    run: Callable[[], RunResult]
    close: Callable[[], None]
    banner: str = ""
    design: DesignChoice | None = None


def flight_log(parts: FlightParts, connect: str, *, backend: str | None = None) -> FlightLog | None:
    """The unopened `FlightLog` for ``opts.log`` (None: no log) with the run's metadata;
    ``backend`` leads the metadata when given (the MAVSDK backend's logs say so)."""
    opts = parts.opts
    if opts.log is None:
        return None
    meta = {
        **({"backend": backend} if backend is not None else {}),
        "connect": connect,
        "vehicle": str(opts.vehicle),
        **design_meta(parts),
        "mission": parts.mission.name,
        "mission_duration_s": parts.mission.duration_s,
        "time_scale": opts.time_scale,
        "started_unix_s": time.time(),
        "phase_codes": {p.name: int(p) for p in Phase},
    }
    return FlightLog(opts.log, LOG_COLUMNS, meta=meta)


def design_meta(parts: FlightParts) -> dict[str, Any]:
    """The log's metadata about the design flown: the stack, the whole configuration, its
    file and who chose it (``controller_chosen_by``: "user" | "autopilot")."""
    chosen = {} if parts.design is None else parts.design.meta()
    return {"controller": parts.cfg.controller, "runner_config": repr(parts.cfg), **chosen}
