"""What a comparison scenario builds: the reference, the wind layers, the torque pulses and
the disturbance events the metrics settle against.

Owns `TakeoffHelix` (take-off from rest along quintics, `hmmpc_offboard.trajectory`'s
`quintic_coeffs`, then the helix on the same clock) and the builders reading a
`ScenarioConfig`. The Dryden layer has fixed altitude and airspeed, so a seed gives every
controller the same wind sample path (the comparison's common random numbers).

Conventions: NED/FRD, SI units, simulated time in seconds; yaw in rad about z_NED.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from hmmpc_offboard.evaluation.metrics import Event
from hmmpc_offboard.evaluation.scenario_config import ScenarioConfig
from hmmpc_offboard.evaluation.simulate import TorquePulses
from hmmpc_offboard.frames import wrap_pi
from hmmpc_offboard.trajectory import Helix, quintic_coeffs, quintic_eval
from hmmpc_offboard.types import Reference
from sim_bridge.wind import DrydenConfig, GustConfig, WindConfig, WindSum, build_wind

__all__ = [
    "TakeoffHelix",
    "build_disturbance",
    "build_reference",
    "build_wind_layers",
    "scenario_events",
]


class TakeoffHelix:
    """Take-off from rest at ``start_ned`` (heading ``start_yaw_rad``) to the helix state at
    ``takeoff_s`` along quintics (C2 position, C1 yaw), then the helix on the same clock."""

    def __init__(
        self, helix: Helix, start_ned: Sequence[float], start_yaw_rad: float, takeoff_s: float
    ) -> None:
        if not takeoff_s > 0.0:
            raise ValueError(f"takeoff_s = {takeoff_s!r}: must be > 0")
        self.helix, self.takeoff_s = helix, float(takeoff_s)
        end = helix.at(self.takeoff_s)
        p0 = np.asarray(start_ned, float)
        T = self.takeoff_s
        self._c = [
            quintic_coeffs(p0[i], 0.0, 0.0, end.pos_ned[i], end.vel_ned[i], end.acc_ned[i], T)
            for i in range(3)
        ]
        yaw1 = start_yaw_rad + float(wrap_pi(end.yaw_rad - start_yaw_rad))
        self._cy = quintic_coeffs(start_yaw_rad, 0.0, 0.0, yaw1, end.yaw_rate_rad_s, 0.0, T)

    def at(self, t: float) -> Reference:
        if t >= self.takeoff_s:
            return self.helix.at(t)
        tc = max(t, 0.0)
        pva = [quintic_eval(c, tc) for c in self._c]
        y, yr, _ = quintic_eval(self._cy, tc)
        return Reference(
            t_s=t,
            pos_ned=np.array([s[0] for s in pva]),
            vel_ned=np.array([s[1] for s in pva]),
            acc_ned=np.array([s[2] for s in pva]),
            yaw_rad=float(wrap_pi(y)),
            yaw_rate_rad_s=yr,
        )


def build_reference(cfg: ScenarioConfig, variant: str | None = None) -> Helix | TakeoffHelix:
    start = cfg.start(variant)
    helix = cfg.helix.build()
    if start.takeoff_s > 0.0:
        assert start.pos_ned is not None  # StartConfig.validate
        yaw0 = helix.at(0.0).yaw_rad if start.start_yaw_rad is None else start.start_yaw_rad
        return TakeoffHelix(helix, start.pos_ned, yaw0, start.takeoff_s)
    return helix


def build_wind_layers(cfg: ScenarioConfig) -> WindSum:
    """The enabled layers, named ``dryden`` and ``gust[i]`` (i over enabled gusts)."""
    d = cfg.wind.dryden
    dryden = None
    if d is not None and d.enabled:
        dryden = DrydenConfig(
            w20_m_s=d.w20_m_s,
            altitude_m=d.altitude_m,
            airspeed_m_s=d.airspeed_m_s,
            dt_s=d.dt_s,
            direction_from_deg=d.direction_from_deg,
        )
    gusts = tuple(
        GustConfig(
            t_start_s=g.t_start_s,
            peak_m_s=g.peak_m_s,
            direction_ned=g.direction_ned,
            rise_time_s=g.rise_time_s,
        )
        for g in cfg.wind.gusts
        if g.enabled
    )
    return build_wind(WindConfig(dryden=dryden, gusts=gusts))


def build_disturbance(cfg: ScenarioConfig) -> TorquePulses | None:
    if not cfg.disturbance.enabled:
        return None
    pulses = tuple(
        (p.t_start_s, p.duration_s, tuple(p.tau_frd_nm), (0.0, 0.0, 0.0))
        for p in cfg.disturbance.pulses
        if p.enabled
    )
    return TorquePulses(pulses) if pulses else None


def scenario_events(cfg: ScenarioConfig) -> list[Event]:
    """Disturbance onsets (enabled gust starts and pulse starts), unmerged."""
    evs = [Event(g.t_start_s, "gust") for g in cfg.wind.gusts if g.enabled]
    if cfg.disturbance.enabled:
        evs += [Event(p.t_start_s, "pulse") for p in cfg.disturbance.pulses if p.enabled]
    return sorted(evs, key=lambda e: e.t_s)
