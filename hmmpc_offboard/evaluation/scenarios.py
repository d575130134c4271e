"""Canned in-process flights used by the CLI, tests and benchmarks.

Owns the hover-and-gust scenario (hover at 10 m in light Dryden turbulence with one
1-cosine gust) and its summary metrics. NED/FRD, SI units, simulated time.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from hmmpc_common.vehicle import VehicleParams, load_vehicle
from hmmpc_offboard.control.factory import build_controller
from hmmpc_offboard.evaluation.simulate import SimResult, simulate
from hmmpc_offboard.model import NominalModel
from hmmpc_offboard.trajectory import Hover
from sim_bridge.wind import DrydenWind, OneMinusCosineGust, WindSum

__all__ = ["hover_gust_run", "hover_gust_wind", "tilt_rad"]

HOVER_ALT_M = 10.0
GUST_RISE_S = 1.0


def hover_gust_wind(
    w20_m_s: float, gust_m_s: float, gust_t_s: float, direction_ned=(0.6, 0.8, 0.0)
) -> WindSum:
    """Dryden (relative-airspeed mode, vehicle altitude) plus one full 1-cosine gust."""
    # 100 Hz turbulence samples: the spectrum above ~5 Hz carries no energy a quadrotor feels.
    layers: dict[str, Any] = {"dryden": DrydenWind(w20_m_s, dt_s=0.01)}
    if gust_m_s > 0:
        layers["gust"] = OneMinusCosineGust(gust_t_s, gust_m_s, direction_ned, GUST_RISE_S)
    return WindSum(layers)


def tilt_rad(q_ned_frd: np.ndarray) -> np.ndarray:
    """Angle between body z and world down for an (N, 4) quaternion array."""
    x, y = q_ned_frd[:, 1], q_ned_frd[:, 2]
    return np.arccos(np.clip(1.0 - 2.0 * (x * x + y * y), -1.0, 1.0))


def hover_gust_run(
    *,
    vehicle_path: Path | None = None,
    params: VehicleParams | None = None,
    controller: str = "px4",
    duration_s: float = 60.0,
    seed: int = 1,
    w20_m_s: float = 7.71666,
    gust_m_s: float = 3.0,
    wall_clock: Callable[[], float] | None = None,
) -> tuple[SimResult, dict[str, Any]]:
    """Hover at 10 m for ``duration_s`` with the gust at mid-run; returns history + summary."""
    if params is None:
        if vehicle_path is None:
            raise ValueError("give vehicle_path or params")
        params = load_vehicle(vehicle_path)
    if not (math.isfinite(duration_s) and 1.0 <= duration_s <= 3600.0):
        raise ValueError(f"duration_s = {duration_s!r}: allowed [1, 3600] s")
    gust_t = 0.5 * duration_s
    ctrl = build_controller(controller, NominalModel.from_params(params))
    wind = hover_gust_wind(w20_m_s, gust_m_s, gust_t)
    res = simulate(
        ctrl,
        params,
        Hover(pos_ned=(0.0, 0.0, -HOVER_ALT_M)),
        duration_s=duration_s,
        rng=np.random.default_rng(seed),
        wind=wind,
        wall_clock=wall_clock,
    )
    dev = np.linalg.norm(res.pos_ned - res.ref_pos_ned, axis=1)
    quiet = (res.t_s < gust_t) | (res.t_s > gust_t + 2 * GUST_RISE_S + 5.0)
    summary = {
        "vehicle": params.name,
        "controller": controller,
        "duration_s": duration_s,
        "seed": seed,
        "w20_m_s": w20_m_s,
        "gust_m_s": gust_m_s,
        "gust_t_s": gust_t,
        "position_rmse_m": res.position_rmse_m().tolist(),
        "max_deviation_m": float(dev.max()),
        "max_deviation_quiet_m": float(dev[quiet].max()),
        "max_tilt_deg": float(np.degrees(tilt_rad(res.q_ned_frd)).max()),
        "max_wind_m_s": float(np.linalg.norm(res.wind_ned, axis=1).max()),
        "sim_time_s": duration_s,
        "wall_time_s": res.wall_time_s,
        "realtime_factor": duration_s / res.wall_time_s if res.wall_time_s > 0 else float("nan"),
    }
    return res, summary
