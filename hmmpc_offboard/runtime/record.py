"""The record of a flight: its result and its log rows, in the logs' vocabulary.

Owns `RunResult`, `LOG_COLUMNS` (one row per tick, the same for both backends) and the
functions that fill them from a `supervisor.FlightSupervisor` (``sup``; typed `Any`: the
supervisor imports this module): the result's stats, the
result as the log's meta records it, and a tick's row. Units SI; positions NED
(``*_ned``), attitudes NED -> FRD (``q_ned_frd``), body rates FRD.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from hmmpc_offboard.frames import euler_from_quat
from hmmpc_offboard.mavlink.encode import AttitudeTarget
from hmmpc_offboard.types import Reference, VehicleState

__all__ = ["LOG_COLUMNS", "RunResult", "log_row", "result_record", "result_stats"]

LOG_COLUMNS = [
    "t_s", "wall_s", "phase", "custom_mode", "armed", "landed_state",
    "pos_n_m", "pos_e_m", "pos_d_m", "vel_n_m_s", "vel_e_m_s", "vel_d_m_s",
    "q_w", "q_x", "q_y", "q_z", "omega_x_rad_s", "omega_y_rad_s", "omega_z_rad_s",
    "roll_rad", "pitch_rad", "yaw_rad",
    "ref_n_m", "ref_e_m", "ref_d_m", "ref_yaw_rad", "err_m",
    "sp_type_mask", "sp_q_w", "sp_q_x", "sp_q_y", "sp_q_z",
    "sp_rate_x_rad_s", "sp_rate_y_rad_s", "sp_rate_z_rad_s", "sp_thrust", "sp_thrust_n",
    "hover_thrust", "controller_fallback", "solve_position_ok", "solve_position_s",
    "solve_attitude_ok", "solve_attitude_s", "ctrl_s", "latency_s", "tick_interval_s",
    "missed_ticks", "rx_bytes", "setpoints_sent", "att_age_s", "pos_age_s",
    "truth_pos_n_m", "truth_pos_e_m", "truth_pos_d_m",
    "truth_vel_n_m_s", "truth_vel_e_m_s", "truth_vel_d_m_s", "truth_err_m",
    "truth_roll_rad", "truth_pitch_rad", "truth_yaw_rad",
    "truth_omega_x_rad_s", "truth_omega_y_rad_s", "truth_omega_z_rad_s",
    "excite_axis", "rtt_s", "telemetry_age_s",
]  # fmt: skip


@dataclass
class RunResult:
    """How a run ended. ``outcome``: completed, failsafe, link_lost, pilot,
    autopilot_failsafe, rebooted, refused, interrupted, aborted."""

    outcome: str
    reason: str
    phase: str
    safe_mode: str | None = None
    confirmed: bool = False
    final_mode: str = ""
    mission_rmse_m: list[float] | None = None
    stats: dict[str, Any] = field(default_factory=dict)
    # Ground truth (SITL): the true trajectory's RMSE vs the reference (N, E, D), or None.
    truth_rmse_m: list[float] | None = None
    # Who chose the final mode, from what the wire showed (`sequence.CHOSEN_BY_*`): hmmpc,
    # the autopilot's failsafe, the pilot or a GCS, unknown, a reboot; "" where none was.
    mode_chosen_by: str = ""

    @property
    def ok(self) -> bool:
        return self.outcome == "completed"


def result_stats(sup: Any, lat: np.ndarray) -> dict[str, Any]:
    """The result's stats (key order is the logs': the meta JSON keeps it; the backend's keys
    slot in between)."""
    return {
        **({"backend": sup.backend_name} if sup.backend_name else {}),
        "ticks": sup.grid.ticks,
        "missed_ticks": sup.grid.missed,
        "max_tick_interval_s": sup.grid.max_interval_s,
        "setpoints_sent": sup.hooks.setpoints_total(),
        **sup.hooks.send_stats(),
        "latency_median_s": float(np.median(lat)),
        "latency_p99_s": float(np.percentile(lat, 99)),
        "hover_thrust": sup.thrust_map.hover_norm,
        "fallback_used": sup.using_fallback,
        **sup.hooks.link_stats(),
        "mission_samples": sup._n_err,
        "mission_start_s": sup.track.t_mission0,
        **sup.hooks.truth_stats(),
    }


def result_record(r: RunResult, with_truth: bool) -> dict[str, Any]:
    """The result as the log's meta records it (``truth_rmse_m`` only ``with_truth``)."""
    d: dict[str, Any] = {
        "outcome": r.outcome, "reason": r.reason, "phase": r.phase,
        "safe_mode": r.safe_mode, "confirmed": r.confirmed, "final_mode": r.final_mode,
        "mode_chosen_by": r.mode_chosen_by,
        "mission_rmse_m": r.mission_rmse_m,
    }  # fmt: skip
    if with_truth:
        d["truth_rmse_m"] = r.truth_rmse_m
    d["stats"] = r.stats
    return d


def log_row(
    sup: Any,
    t: float,
    s: VehicleState | None,
    ref: Reference | None,
    tgt: AttitudeTarget | None,
    infos: dict[str, Any],
    ctrl_s: float,
) -> dict[str, Any]:
    """One tick's log row (`LOG_COLUMNS`): estimate, reference, the setpoint sent (``tgt``;
    None: none), solver results, the backend's autopilot and ground-truth cells."""
    ages = sup.est.ages()
    row: dict[str, Any] = {
        "t_s": t,
        "wall_s": sup.wall(),
        "phase": int(sup.phase),
        **sup.hooks.status_row(),
        "hover_thrust": sup.thrust_map.hover_norm,
        "controller_fallback": sup.using_fallback,
        "ctrl_s": ctrl_s,
        "latency_s": sup.wall() - sup.hooks.attitude_rx_wall() if tgt is not None else None,
        "tick_interval_s": sup.grid.max_interval_s,
        "missed_ticks": sup.grid.missed,
        "setpoints_sent": sup.hooks.setpoints_total(),
        "att_age_s": ages["attitude"],
        "pos_age_s": ages["position"],
        "excite_axis": sup._excite_axis,
    }
    if s is not None:
        rpy = euler_from_quat(s.q_ned_frd)
        for k, v in zip(("pos_n_m", "pos_e_m", "pos_d_m"), s.pos_ned, strict=True):
            row[k] = v
        for k, v in zip(("vel_n_m_s", "vel_e_m_s", "vel_d_m_s"), s.vel_ned, strict=True):
            row[k] = v
        for k, v in zip(("q_w", "q_x", "q_y", "q_z"), s.q_ned_frd, strict=True):
            row[k] = v
        for k, v in zip(
            ("omega_x_rad_s", "omega_y_rad_s", "omega_z_rad_s"), s.omega_frd, strict=True
        ):
            row[k] = v
        row["roll_rad"], row["pitch_rad"], row["yaw_rad"] = (float(x) for x in rpy)
    if ref is not None:
        row["ref_n_m"], row["ref_e_m"], row["ref_d_m"] = (float(x) for x in ref.pos_ned)
        row["ref_yaw_rad"] = ref.yaw_rad
        if s is not None:
            row["err_m"] = float(np.linalg.norm(s.pos_ned - ref.pos_ned))
    sup.hooks.truth_cells(row, t, ref)
    if tgt is not None:
        row["sp_type_mask"] = tgt.type_mask
        row["sp_q_w"], row["sp_q_x"], row["sp_q_y"], row["sp_q_z"] = tgt.q
        row["sp_rate_x_rad_s"] = tgt.body_roll_rate
        row["sp_rate_y_rad_s"] = tgt.body_pitch_rate
        row["sp_rate_z_rad_s"] = tgt.body_yaw_rate
        row["sp_thrust"] = tgt.thrust
        # Climb-rate mode's thrust is a climb-rate command, not a force.
        if not sup.climb_rate_mode:
            row["sp_thrust_n"] = sup.thrust_map.to_newtons(tgt.thrust)
    for key in ("position", "attitude"):
        info = infos.get(key)
        if info is not None:
            row[f"solve_{key}_ok"] = bool(info.ok)
            row[f"solve_{key}_s"] = info.solve_time_s
    return row
