"""`hmmpc simulate --mission FILE`: a mission file flown in-process, and its summary.

The mission (`runtime.missions.load_mission`: any kind, docs/trajectories.md) is placed at
the origin (the take-off point is the simulator's NED origin, on the ground plane) and
flown from its own start: the run begins on the reference at t = 0 (position, velocity,
yaw), airborne, without the take-off a real flight does first. Optional Dryden wind and a
1-cosine gust at mid-run (`scenarios.hover_gust_wind`). NED, SI units.
"""

from __future__ import annotations

import math
import time
from pathlib import Path
from typing import Any

import numpy as np

from hmmpc_common.vehicle import load_vehicle
from hmmpc_offboard.control.factory import build_controller
from hmmpc_offboard.evaluation.scenarios import hover_gust_wind, tilt_rad
from hmmpc_offboard.evaluation.simulate import SimResult, simulate
from hmmpc_offboard.model import NominalModel
from hmmpc_offboard.runtime.missions import load_mission

__all__ = ["mission_run"]


def mission_run(
    mission_path: Path,
    *,
    vehicle_path: Path,
    controller: str = "hmmpc",
    duration_s: float | None = None,
    seed: int = 1,
    w20_m_s: float = 0.0,
    gust_m_s: float = 0.0,
) -> tuple[SimResult, dict[str, Any]]:
    """Fly the mission in-process; returns the history and a summary (RMSE per axis, max
    deviation, max tilt, outcome: ``completed`` or ``lost`` with the reason)."""
    mission = load_mission(mission_path)
    params = load_vehicle(vehicle_path)
    dur = mission.duration_s if duration_s is None else float(duration_s)
    ctrl = build_controller(controller, NominalModel.from_params(params))
    wind = hover_gust_wind(w20_m_s, gust_m_s, 0.5 * dur) if w20_m_s > 0 or gust_m_s > 0 else None
    res = simulate(
        ctrl,
        params,
        mission.placed(np.zeros(3)),
        duration_s=dur,
        rng=np.random.default_rng(seed),
        wind=wind,
        wall_clock=time.perf_counter,
    )
    dev = np.linalg.norm(res.pos_ned - res.ref_pos_ned, axis=1)
    flown = float(len(res.t_s) * (res.t_s[1] - res.t_s[0])) if len(res.t_s) > 1 else 0.0
    summary = {
        "vehicle": params.name,
        "controller": controller,
        "mission": mission.name,
        "duration_s": dur,
        "seed": seed,
        "w20_m_s": w20_m_s,
        "gust_m_s": gust_m_s,
        "outcome": res.outcome,
        "lost_reason": res.lost_reason,
        "lost_t_s": res.lost_t_s,
        "position_rmse_m": res.position_rmse_m().tolist(),
        "position_rmse_3d_m": float(np.sqrt(np.mean(dev**2))) if len(dev) else math.nan,
        "max_deviation_m": float(dev.max()) if len(dev) else math.nan,
        "max_tilt_deg": float(np.degrees(tilt_rad(res.q_ned_frd)).max()) if len(dev) else 0.0,
        "sim_time_s": flown,
        "wall_time_s": res.wall_time_s,
        "realtime_factor": flown / res.wall_time_s if res.wall_time_s > 0 else math.nan,
    }
    return res, summary
