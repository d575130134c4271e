"""The bundled SITL flown in-process as a real SITL's stand-in: one flight per bridge profile.

Owns `fly_bridge`: a mission flown by the runner against `runtime.simlink.InProcessSitl`
(lockstep, as fast as the CPU allows, real MAVLink frames) with a bridge profile
(``configs/bridge/*.toml``: what makes the bridge behave like PX4 SIH or ArduCopter SITL),
logged like a real flight (hmmpc's flight-log columns) so `realsitl.metrics` and
`realsitl.doublets` score both the same way (``benchmarks/bridge_vs_real.py``, the bridge
fidelity tests).
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import Any

from hmmpc_common.vehicle import load_vehicle
from hmmpc_offboard.model import NominalModel
from hmmpc_offboard.runtime.config import RunnerConfig, load_runner_config
from hmmpc_offboard.runtime.flightlog import FlightLog
from hmmpc_offboard.runtime.missions import load_mission
from hmmpc_offboard.runtime.runner import LOG_COLUMNS, Runner
from hmmpc_offboard.runtime.simlink import InProcessSitl
from sim_bridge.profile import load_bridge_profile
from sim_bridge.sensors import SensorConfig

__all__ = ["fly_bridge"]


def fly_bridge(
    vehicle: Path,
    mission: Path,
    controller: Path | None,
    profile: Path | None,
    seed: int,
    csv: Path,
    *,
    ideal_sensors: bool = False,
) -> dict[str, Any]:
    """One flight of ``mission`` on the bridge with ``profile`` and ``seed``, logged to
    ``csv``: its outcome and reason. ``ideal_sensors``: the profile's sensors and estimator
    errors off (the autopilot's estimate is the truth), its autopilot and link kept."""
    veh = load_vehicle(vehicle)
    cfg = load_runner_config(controller) if controller is not None else RunnerConfig()
    bcfg = load_bridge_profile(profile, seed=seed)
    if ideal_sensors:
        bcfg = replace(bcfg, sensors=SensorConfig.ideal())
    sitl = InProcessSitl(veh, config=bcfg)
    log = FlightLog(csv, LOG_COLUMNS, wall=sitl.wall)
    r = Runner(sitl.make_link(), NominalModel.from_params(veh), load_mission(mission), cfg,
               log=log, wall=sitl.wall)  # fmt: skip
    res = r.run()
    return {"outcome": res.outcome, "reason": res.reason, "csv": str(csv)}
