"""Identify the autopilot's inner loop from a flight log: what the angle loop is designed for.

Owns the fit, per body axis, of the response of the measured body rate ``omega`` to the
body-rate setpoint ``u`` the log says was sent, as a pure delay of ``n`` samples plus a
first-order lag with gain ``k``::

    omega[j+1] = a omega[j] + b u[j-n],   tau = -dt / ln(a),   k = b / (1 - a)

by least squares for every delay up to ``max_delay_s``, keeping the delay with the best
fit (R^2 of the one-step prediction). ``dt`` is the log's median tick: telemetry-driven
ticks are not exactly uniform, which the fit ignores. Also the hover thrust (normalised
thrust the autopilot needed, over the log's steady hover rows) and a `[runner.angle]`
snippet a user can paste into a controller file.

What the fit cannot tell apart: a delay from an unmodelled second-order lag of similar
phase; a rate loop that saturates (its rows are kept). The R^2 says how much to trust it.

Input: the columns of an hmmpc flight log (`runtime.flightlog.read_log`), SI units, FRD body
axes, seconds. Pure: arrays in, numbers out.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["AxisFit", "Identification", "angle_tuning_toml", "fit_rate_response", "identify"]

MASK_RATES_THRUST = 128  # the setpoints whose body rates the autopilot was asked to follow
_FLYING_PHASES = (5, 6)  # TAKEOFF, MISSION (`runtime.phases.Phase`)
# What the angle-loop configuration accepts (`runtime.config.AngleTuning`).
_TAU_RANGE_S = (0.001, 1.0)
_DELAY_MAX_S = 0.25
_TRUSTED_R2 = 0.8


@dataclass(frozen=True)
class AxisFit:
    axis: str
    delay_s: float
    tau_s: float
    gain: float
    r2: float
    samples: int

    @property
    def trusted(self) -> bool:
        return self.r2 >= _TRUSTED_R2 and _TAU_RANGE_S[0] <= self.tau_s <= _TAU_RANGE_S[1]


@dataclass(frozen=True)
class Identification:
    dt_s: float
    axes: tuple[AxisFit, ...]
    hover_thrust: float | None  # normalised 0..1 (None: no steady hover in the log)
    rows: int


def fit_rate_response(
    u: np.ndarray, omega: np.ndarray, dt_s: float, *, axis: str = "", max_delay_s: float = 0.2
) -> AxisFit:
    """Delay + first-order lag from ``u`` (setpoints) to ``omega`` (measured), one axis."""
    u, omega = np.asarray(u, float), np.asarray(omega, float)
    best: tuple[float, int, float, float] | None = None
    for n in range(round(max_delay_s / dt_s) + 1):
        y, w, x = omega[n + 1 :], omega[n:-1], u[: len(u) - n - 1]
        if len(y) < 20:
            break
        a_mat = np.column_stack([w, x])
        coef, *_ = np.linalg.lstsq(a_mat, y, rcond=None)
        r = y - a_mat @ coef
        var = float(np.var(y))
        r2 = 1.0 - float(np.var(r)) / var if var > 0 else 0.0
        if best is None or r2 > best[0]:
            best = (r2, n, float(coef[0]), float(coef[1]))
    if best is None:
        return AxisFit(axis, math.nan, math.nan, math.nan, 0.0, len(u))
    r2, n, a, b = best
    tau = -dt_s / math.log(a) if 0.0 < a < 1.0 else math.nan
    gain = b / (1.0 - a) if a != 1.0 else math.nan
    return AxisFit(axis, n * dt_s, tau, gain, r2, len(u))


def identify(cols: dict[str, np.ndarray], *, max_delay_s: float = 0.2) -> Identification:
    """Fit the three axes and the hover thrust from a flight log's columns."""
    keep = np.isin(cols["phase"], _FLYING_PHASES) & (cols["sp_type_mask"] == MASK_RATES_THRUST)
    t = cols["t_s"][keep]
    if len(t) < 50:
        raise ValueError(
            f"{len(t)} rows of body-rate setpoints in flight: at least 50 are needed (a log "
            "of `hmmpc fly` with output = 'rate')"
        )
    dt = float(np.median(np.diff(t)))
    axes = []
    for ax in "xyz":
        u = cols[f"sp_rate_{ax}_rad_s"][keep]
        w = cols[f"omega_{ax}_rad_s"][keep]
        ok = np.isfinite(u) & np.isfinite(w)
        axes.append(fit_rate_response(u[ok], w[ok], dt, axis=ax, max_delay_s=max_delay_s))
    return Identification(dt, tuple(axes), _hover_thrust(cols), int(keep.sum()))


def _hover_thrust(cols: dict[str, np.ndarray]) -> float | None:
    """Median normalised thrust over mission rows that hover (slow, nearly level)."""
    mission = cols["phase"] == 6
    speed = np.sqrt(sum(cols[f"vel_{a}_m_s"] ** 2 for a in "ned"))
    level = np.hypot(cols["roll_rad"], cols["pitch_rad"]) < 0.1
    rows = mission & (speed < 0.3) & level & np.isfinite(cols["sp_thrust"])
    return float(np.median(cols["sp_thrust"][rows])) if rows.sum() >= 50 else None


def angle_tuning_toml(ident: Identification, defaults: tuple[float, float, float]) -> str:
    """The ``[runner.angle]`` lines for this inner loop. An axis whose fit is not trusted
    keeps its default lag (said in a comment); the delay is the largest trusted roll /
    pitch delay (the design takes one delay for all axes)."""
    taus, notes = [], []
    for fit, default in zip(ident.axes, defaults, strict=True):
        if fit.trusted:
            taus.append(round(fit.tau_s, 4))
        else:
            taus.append(default)
            notes.append(f"# {fit.axis}: fit not trusted (R^2 {fit.r2:.2f}): kept {default} s")
    delays = [f.delay_s for f in ident.axes[:2] if f.trusted]
    delay = round(min(max(delays), _DELAY_MAX_S), 4) if delays else 0.0
    lines = [
        "[runner.angle]",
        f"rate_tau_s = [{taus[0]}, {taus[1]}, {taus[2]}]  # identified lag (roll, pitch, yaw)",
        f"rate_delay_s = {delay}  # identified pure delay (roll / pitch)",
        *notes,
    ]
    return "\n".join(lines) + "\n"
