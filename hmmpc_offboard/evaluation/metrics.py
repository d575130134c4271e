"""Flight metrics of the paper comparison (docs/paper-notes.md#metrics), from a `SimResult`.

Owns the metric definitions and their parameters (`MetricsConfig`, `Event`); pure functions
of arrays: no I/O, no clocks, no randomness.

Definitions (time step dt = the recorded control period; all angles in rad):

- Attitude: ZYX Euler angles of the flown attitude and of the cascade's attitude setpoint
  (`SimResult.q_sp_ned_frd`); error e = wrap_pi(angle - setpoint) per axis (the wrap matters
  for yaw). Per axis: max |angle| (with its signed value, as the paper's Table 3 prints
  -0.038), max |e|, whole run and per event window. Max |yaw| is recorded but meaningless
  on the helix, whose yaw turns through 2 pi: compare yaw by its error.
- Event windows: an event is a disturbance onset (gust start, torque-pulse start); onsets
  closer than ``event_merge_s`` merge into one event. Window i runs from event i to event
  i + 1 (the last one to the end of the run).
- Quiet RMS (per axis): RMS of e over the samples at t >= ``quiet_from_s`` that are not
  within ``quiet_after_s`` after any event onset; NaN when there are none.
- Time to stabilise after an event (per axis): with threshold
  thr = max(``settle_floor_rad``[axis], ``settle_peak_frac`` x window peak |e|,
  ``settle_quiet_mult`` x quiet RMS) (NaN terms ignored), the time from the onset to the
  first sample after which |e| <= thr for the rest of the window; 0 if |e| never exceeds
  thr; NaN ("never") if the last in-bound stretch is shorter than ``min_dwell_s`` or the
  window ends out of bounds.
- Position: e_p = pos - ref_pos (NED). Running RMSE(t_k) = sqrt((1/t_k) sum_{j<=k} e_j^2 dt)
  with t_k = (k + 1) dt (rectangle rule); the whole-run value is its last sample; also the
  "late" RMSE over t >= ``rmse_exclude_s`` (the start transient excluded).
- Control effort: integral of the squared torque command per FRD axis and summed over the
  axes, N^2 m^2 s (sum over ticks of tau^2 dt); and the RMS over ticks and rotors of
  (rotor speed - hover speed) in rad/s, hover speed of the flown plant's parameters.
- Saturation: a rotor counts as saturated on a tick when its speed is within
  ``saturation_tol_frac`` x (max - min) of ``rotor_speed_max_rad_s`` or
  ``rotor_speed_min_rad_s``; the plant's rotor state is used (the mixer clips commands to
  the same limits, so a sustained clipped command drives the state into the band). Reported:
  fraction of ticks with any rotor saturated, and at max / at min separately. A start on the
  ground (rotors at rest) counts as at-min until spin-up.
- Solve time per loop (`SimResult.solve_time_s`): median, p99, max over the recorded ticks
  and the fraction of ticks whose input came from the optimiser. Ticks where a slower loop
  did not run repeat its last value; with loop rates that divide the control rate every
  solve is repeated equally often, so the quantiles are unchanged.
- Tilt: the largest angle between body z and NED down over the run.
- Angle-loop constraint activity: the fraction of ticks on which a limit shaped the angle
  loop's output (`SimResult.angle_constraint_active`; NaN for stacks without that loop).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from hmmpc_common.configschema import param
from hmmpc_offboard.frames import euler_from_quat_array, wrap_pi

if TYPE_CHECKING:
    from hmmpc_common.vehicle import VehicleParams
    from hmmpc_offboard.evaluation.simulate import SimResult

__all__ = [
    "AXES",
    "Event",
    "MetricsConfig",
    "attitude_errors",
    "control_effort",
    "event_windows",
    "max_tilt",
    "merge_events",
    "quiet_mask",
    "rmse",
    "run_metrics",
    "running_rmse",
    "saturation",
    "settle_time",
    "solve_time_stats",
]

AXES = ("roll", "pitch", "yaw")
POS_AXES = ("x_n", "y_e", "z_d")


@dataclasses.dataclass(frozen=True, kw_only=True)
class MetricsConfig:
    """``[metrics]``: parameters of the definitions in the module docstring."""

    rmse_exclude_s: float = param(10.0, lo=0.0, hi=3600.0, unit="s", doc="start excluded")
    settle_floor_rad: tuple[float, ...] = param(
        (0.005, 0.005, 0.01), lo=0.0, hi=1.0, unit="rad", length=3, doc="roll, pitch, yaw"
    )
    settle_peak_frac: float = param(0.02, lo=0.0, hi=1.0, doc="fraction of window peak |e|")
    settle_quiet_mult: float = param(3.0, lo=0.0, hi=100.0, doc="multiple of quiet RMS")
    quiet_from_s: float = param(
        10.0,
        lo=0.0,
        hi=3600.0,
        unit="s",
        doc="quiet RMS from this time on (the start transient excluded)",
    )
    quiet_after_s: float = param(5.0, lo=0.0, hi=3600.0, unit="s", doc="after each onset")
    min_dwell_s: float = param(
        0.5,
        lo=0.0,
        hi=3600.0,
        unit="s",
        doc="settled only if the last in-bound stretch lasts this long; shorter: never (NaN)",
    )
    event_merge_s: float = param(
        0.5,
        lo=0.0,
        hi=60.0,
        unit="s",
        doc="onsets closer than this to their group's first merge into one event",
    )
    saturation_tol_frac: float = param(0.01, lo=0.0, hi=0.5, doc="of the rotor speed range")


@dataclasses.dataclass(frozen=True)
class Event:
    """A disturbance onset: time (s) and a label such as ``"gust"`` or ``"pulse+gust"``."""

    t_s: float
    kind: str


def merge_events(events: Sequence[Event], merge_s: float) -> list[Event]:
    """Sort and merge onsets closer than ``merge_s`` to the first onset of their group."""
    out: list[Event] = []
    for ev in sorted(events, key=lambda e: e.t_s):
        if out and ev.t_s - out[-1].t_s < merge_s:
            kinds = out[-1].kind.split("+")
            if ev.kind not in kinds:
                out[-1] = Event(out[-1].t_s, "+".join([*kinds, ev.kind]))
            continue
        out.append(ev)
    return out


def event_windows(events: Sequence[Event], t_end_s: float) -> list[tuple[float, float]]:
    """[start, end) of each event's window: to the next onset, the last to ``t_end_s``."""
    ts = [e.t_s for e in events]
    return [(t0, ts[i + 1] if i + 1 < len(ts) else t_end_s) for i, t0 in enumerate(ts)]


def attitude_errors(q_ned_frd: np.ndarray, q_sp_ned_frd: np.ndarray) -> tuple[np.ndarray, ...]:
    """(angles, setpoint angles, errors), each (N, 3) [roll, pitch, yaw] in rad; error
    wrapped to [-pi, pi)."""
    ang = euler_from_quat_array(np.asarray(q_ned_frd, float))
    sp = euler_from_quat_array(np.asarray(q_sp_ned_frd, float))
    return ang, sp, np.asarray(wrap_pi(ang - sp))


def quiet_mask(t_s: np.ndarray, events: Sequence[Event], cfg: MetricsConfig) -> np.ndarray:
    """Samples used for the quiet RMS (see module docstring)."""
    m = t_s >= cfg.quiet_from_s
    for ev in events:
        m &= ~((t_s >= ev.t_s) & (t_s < ev.t_s + cfg.quiet_after_s))
    return m


def _rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(x * x))) if x.size else math.nan


def settle_time(
    t_s: np.ndarray,
    err: np.ndarray,
    t0_s: float,
    t1_s: float,
    threshold: float,
    min_dwell_s: float = 0.0,
) -> float:
    """Time from ``t0_s`` until |err| stays <= ``threshold`` up to ``t1_s`` (see module
    docstring): 0 if never out of bounds, NaN if it never stays in for ``min_dwell_s``."""
    m = (t_s >= t0_s) & (t_s < t1_s)
    tw = t_s[m]
    if tw.size == 0:
        return math.nan
    over = np.flatnonzero(np.abs(err[m]) > threshold)
    if over.size == 0:
        return 0.0
    first_in = int(over[-1]) + 1
    if first_in >= tw.size:
        return math.nan
    if t1_s - tw[first_in] < min_dwell_s:
        return math.nan
    return float(tw[first_in] - t0_s)


def running_rmse(t_s: np.ndarray, err: np.ndarray) -> np.ndarray:
    """sqrt((1/t) int_0^t e^2) per column on the sample grid (rectangle rule)."""
    e = np.asarray(err, float)
    e2 = e * e
    n = np.arange(1, len(t_s) + 1, dtype=float)
    # With a uniform step the dt cancels: (sum e^2 dt) / ((k + 1) dt).
    cum = np.cumsum(e2, axis=0)
    return np.sqrt(cum / (n[:, None] if e.ndim == 2 else n))


def rmse(t_s: np.ndarray, err: np.ndarray, t_from_s: float = 0.0) -> np.ndarray:
    """RMSE per column over t >= ``t_from_s`` (NaN if no samples)."""
    m = t_s >= t_from_s
    if not m.any():
        return np.full(np.shape(err)[1:], math.nan)
    e = np.asarray(err, float)[m]
    return np.sqrt(np.mean(e * e, axis=0))


def control_effort(
    t_s: np.ndarray, tau_cmd_nm: np.ndarray, rotor_speed_rad_s: np.ndarray, hover_rad_s: float
) -> dict[str, Any]:
    """Integral of tau^2 per FRD axis (N^2 m^2 s) and RMS rotor-speed deviation from hover."""
    dt = float(t_s[1] - t_s[0]) if len(t_s) > 1 else 0.0
    tau = np.asarray(tau_cmd_nm, float)
    dev = np.asarray(rotor_speed_rad_s, float) - hover_rad_s
    per_axis = np.sum(tau * tau, axis=0) * dt
    return {
        "torque_sq_int_nm2_s": per_axis.tolist(),
        "torque_sq_int_total_nm2_s": float(per_axis.sum()),
        "rotor_dev_rms_rad_s": _rms(dev.ravel()),
    }


def saturation(
    rotor_speed_rad_s: np.ndarray, w_min: float, w_max: float, tol_frac: float
) -> dict[str, float]:
    """Fractions of ticks with any rotor within ``tol_frac`` of the range from a limit."""
    w = np.asarray(rotor_speed_rad_s, float)
    tol = tol_frac * (w_max - w_min)
    hi = np.any(w >= w_max - tol, axis=1)
    lo = np.any(w <= w_min + tol, axis=1)
    n = max(len(w), 1)
    return {
        "any": float(np.count_nonzero(hi | lo)) / n,
        "at_max": float(np.count_nonzero(hi)) / n,
        "at_min": float(np.count_nonzero(lo)) / n,
    }


def solve_time_stats(
    solve_time_s: dict[str, np.ndarray], solve_ok: dict[str, np.ndarray] | None = None
) -> dict[str, dict[str, float]]:
    """Per loop: median, p99, max (s) and the optimiser-ok fraction."""
    out: dict[str, dict[str, float]] = {}
    for name, ts in solve_time_s.items():
        a = np.asarray(ts, float)
        if a.size == 0:
            continue
        ok = None if solve_ok is None else solve_ok.get(name)
        out[name] = {
            "median_s": float(np.median(a)),
            "p99_s": float(np.percentile(a, 99)),
            "max_s": float(a.max()),
            "ok_fraction": math.nan if ok is None else float(np.mean(ok)),
        }
    return out


def max_tilt(q_ned_frd: np.ndarray) -> float:
    """Largest angle between body z and NED down (rad); NaN for an empty or non-finite run."""
    q = np.asarray(q_ned_frd, float)
    if q.size == 0 or not np.all(np.isfinite(q)):
        return math.nan
    n2 = np.sum(q * q, axis=1)
    # cos(tilt) = R[2, 2] = 1 - 2 (x^2 + y^2) for a unit quaternion (normalised here).
    c = 1.0 - 2.0 * (q[:, 1] ** 2 + q[:, 2] ** 2) / n2
    return float(np.arccos(np.clip(c, -1.0, 1.0)).max())


def _peak(x: np.ndarray) -> tuple[float, float]:
    """(max |x|, the signed value where it occurs); NaNs for an empty array."""
    if x.size == 0:
        return math.nan, math.nan
    i = int(np.argmax(np.abs(x)))
    return float(abs(x[i])), float(x[i])


def _axis_event(
    t: np.ndarray,
    a: np.ndarray,
    e: np.ndarray,
    ev: Event,
    window: tuple[float, float],
    floor_rad: float,
    q_rms: float,
    cfg: MetricsConfig,
) -> dict[str, Any]:
    """One axis around one event: its peaks in the window and when it settled."""
    t0, t1 = window
    m = (t >= t0) & (t < t1)
    w_abs, w_peak = _peak(a[m])
    w_err, _ = _peak(e[m])
    terms = [floor_rad, cfg.settle_peak_frac * w_err, cfg.settle_quiet_mult * q_rms]
    thr = max(x for x in terms if math.isfinite(x))
    return {
        "t_s": ev.t_s,
        "kind": ev.kind,
        "window_end_s": t1,
        "max_abs_rad": w_abs,
        "peak_rad": w_peak,
        "max_abs_err_rad": w_err,
        "threshold_rad": thr,
        "settle_s": settle_time(t, e, t0, t1, thr, cfg.min_dwell_s),
    }


def _axis_metrics(
    t: np.ndarray,
    a: np.ndarray,
    e: np.ndarray,
    quiet: np.ndarray,
    evs: Sequence[Event],
    wins: Sequence[tuple[float, float]],
    floor_rad: float,
    cfg: MetricsConfig,
) -> dict[str, Any]:
    """One attitude axis: angle ``a`` and its error ``e`` overall, quiet and per event."""
    max_abs, peak = _peak(a)
    max_err, peak_err = _peak(e)
    q_rms = _rms(e[quiet])
    per_event = [
        _axis_event(t, a, e, ev, w, floor_rad, q_rms, cfg) for ev, w in zip(evs, wins, strict=True)
    ]
    settles = [p["settle_s"] for p in per_event]
    return {
        "max_abs_rad": max_abs,
        "peak_rad": peak,
        "max_abs_err_rad": max_err,
        "peak_err_rad": peak_err,
        "quiet_rms_err_rad": q_rms,
        # Worst event: NaN (never settles) dominates, as a conservative summary.
        "settle_worst_s": (
            math.nan if not settles or any(math.isnan(s) for s in settles) else float(max(settles))
        ),
        "settle_never_count": sum(math.isnan(s) for s in settles),
        "events": per_event,
    }


def _position_metrics(res: SimResult, cfg: MetricsConfig) -> dict[str, Any]:
    """Position error RMSE (whole run and late part) and its largest value per axis."""
    t = res.t_s
    e_pos = res.pos_ned - res.ref_pos_ned
    r_all = rmse(t, e_pos)
    r_late = rmse(t, e_pos, cfg.rmse_exclude_s)
    return {
        "axes": list(POS_AXES),
        "rmse_m": r_all.tolist(),
        "rmse_3d_m": float(np.sqrt(np.sum(r_all**2))),
        "late_from_s": cfg.rmse_exclude_s,
        "rmse_late_m": r_late.tolist(),
        "rmse_3d_late_m": float(np.sqrt(np.sum(r_late**2))),
        "max_abs_err_m": np.max(np.abs(e_pos), axis=0).tolist(),
    }


def run_metrics(
    res: SimResult,
    params: VehicleParams,
    events: Sequence[Event],
    cfg: MetricsConfig | None = None,
) -> dict[str, Any]:
    """All metrics of one run as a JSON-ready nested dict (NaN where undefined).

    ``params`` are the flown plant's (limits and hover speed); ``events`` the disturbance
    onsets (merged here with ``cfg.event_merge_s``; onsets after the run are dropped).
    """
    cfg = cfg or MetricsConfig()
    t = res.t_s
    t_end = float(t[-1] + (t[1] - t[0])) if len(t) > 1 else float(t[-1])
    evs = [e for e in merge_events(events, cfg.event_merge_s) if e.t_s < t_end]
    wins = event_windows(evs, t_end)
    ang, _sp, err = attitude_errors(res.q_ned_frd, res.q_sp_ned_frd)
    quiet = quiet_mask(t, evs, cfg)
    att = {
        axis: _axis_metrics(t, ang[:, k], err[:, k], quiet, evs, wins, cfg.settle_floor_rad[k], cfg)
        for k, axis in enumerate(AXES)
    }
    return {
        "events": [{"t_s": e.t_s, "kind": e.kind} for e in evs],
        "attitude": att,
        "position": _position_metrics(res, cfg),
        "effort": control_effort(
            t, res.tau_cmd_nm, res.rotor_speed_rad_s, params.hover_rotor_speed_rad_s
        ),
        "saturation": saturation(
            res.rotor_speed_rad_s,
            params.rotor_speed_min_rad_s,
            params.rotor_speed_max_rad_s,
            cfg.saturation_tol_frac,
        ),
        "solve_time": solve_time_stats(res.solve_time_s, res.solve_ok),
        "tilt": {"max_rad": max_tilt(res.q_ned_frd)},
        # Fraction of ticks a limit shaped the angle loop's output (NaN: no such loop).
        "angle_constraint_active_frac": (
            math.nan
            if res.angle_constraint_active is None or not len(t)
            else float(np.mean(res.angle_constraint_active))
        ),
        "max_wind_m_s": float(np.max(np.linalg.norm(res.wind_ned, axis=1))) if len(t) else 0.0,
    }
