"""Identify the autopilot's inner loop from a flight log: what the angle loop is designed for.

Owns the fit, per body axis, of the response of the measured body rate ``omega`` to the
body-rate setpoint ``u`` the log says was sent, as a pure delay of ``n`` samples plus a
first-order lag with gain ``k``::

    omega[j+1] = a omega[j] + b u[j-n],   tau = -dt / ln(a),   k = b / (1 - a)

by least squares for every delay up to ``max_delay_s``, keeping the delay with the best
fit (R^2 of the one-step prediction). The angle loop is designed for one delay on every
axis (the best-fitting trusted roll / pitch axis's), so each axis is fitted again at that
delay (`Identification.design`) and its lag is taken from there: the same phase split the
design will use (a free fit of real PX4 SIH split roll as 72 ms of delay and 27 ms of lag,
pitch as 48 and 75; at the design's 48 ms roll's lag is 36 ms). ``dt`` is the log's
median tick: telemetry-driven ticks are not exactly uniform, which the fit ignores. Also
the hover thrust (normalised thrust the autopilot needed, over the log's steady hover
rows), a `[runner.angle]` snippet a user can paste into a controller file, and the files
`hmmpc fly` takes with what the log identified folded in: a vehicle file
(`identified_vehicle`: the hover thrust fixes the rotors' full-command speed, see there)
and a full controller file (`identified_controller_toml`: the base controller with the
identified lag and delay).

What the fit cannot tell apart: a delay from an unmodelled second-order lag of similar
phase; a rate loop that saturates (its rows are kept). The R^2 says how much to trust it.

Input: the columns of an hmmpc flight log (`runtime.flightlog.read_log`), SI units, FRD body
axes, seconds. Pure: arrays in, numbers and file text out (the caller writes the files).
"""

from __future__ import annotations

import json
import math
import textwrap
import tomllib
from dataclasses import dataclass, fields, is_dataclass, replace
from typing import Any

import numpy as np

from hmmpc_common.configschema import from_table
from hmmpc_common.errors import ConfigError
from hmmpc_common.vehicle import VehicleParams, vehicle_toml
from hmmpc_offboard.runtime.config import RunnerConfig

__all__ = [
    "TRUSTED_R2",
    "AxisFit",
    "Identification",
    "angle_tuning_toml",
    "design_delay",
    "fit_rate_response",
    "hover_throttle",
    "identified_controller_toml",
    "identified_vehicle",
    "identified_vehicle_toml",
    "identify",
    "provenance",
    "untrusted_axes",
]

MASK_RATES_THRUST = 128  # the setpoints whose body rates the autopilot was asked to follow
_FLYING_PHASES = (5, 6)  # TAKEOFF, MISSION (`runtime.phases.Phase`)
# What the angle-loop configuration accepts (`runtime.config.AngleTuning`).
_TAU_RANGE_S = (0.001, 1.0)
_DELAY_MAX_S = 0.25
TRUSTED_R2 = 0.8  # the least R^2 of a fit a file is written from (without --force)
# The angle loop's design model is a unity-gain lag: an axis that answers with a gain outside
# this range (PX4 SIH's yaw: 0.29 at +40 % inertia) is not that model, and its fitted lag
# would tell the design it is fast. Its lag is not used (the default's is kept).
LAG_GAIN_RANGE = (0.6, 1.6)
_AXIS_NAMES = {"x": "roll", "y": "pitch", "z": "yaw"}
# The hover thrust the runtime accepts (`mavlink.thrust.HoverThrustMap`).
_HOVER_RANGE = (0.05, 0.95)
_HOVER_MIN_ROWS = 50
_REQUIRED = ("t_s", "phase", "sp_type_mask")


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
        return self.r2 >= TRUSTED_R2 and _TAU_RANGE_S[0] <= self.tau_s <= _TAU_RANGE_S[1]


@dataclass(frozen=True)
class Identification:
    dt_s: float
    axes: tuple[AxisFit, ...]
    hover_thrust: float | None  # normalised 0..1 (None: no steady hover in the log)
    rows: int
    hover_rows: int = 0  # the steady hover rows the hover thrust is the median of
    hover_iqr: tuple[float, float] | None = None  # their 25th and 75th percentiles
    # Each axis fitted again at the design's one delay (`design_delay`); empty: not fitted
    # (no trusted roll / pitch axis, or built without the log), the free fits are used.
    design: tuple[AxisFit, ...] = ()


def fit_rate_response(
    u: np.ndarray,
    omega: np.ndarray,
    dt_s: float,
    *,
    axis: str = "",
    max_delay_s: float = 0.2,
    delay_s: float | None = None,
) -> AxisFit:
    """Delay + first-order lag from ``u`` (setpoints) to ``omega`` (measured), one axis;
    with ``delay_s`` the lag at that delay (whole ticks) instead of the best delay."""
    u, omega = np.asarray(u, float), np.asarray(omega, float)
    best: tuple[float, int, float, float] | None = None
    delays = range(round(max_delay_s / dt_s) + 1)
    if delay_s is not None:
        delays = range(round(delay_s / dt_s), round(delay_s / dt_s) + 1)
    for n in delays:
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
    need = [*_REQUIRED, *(f"{k}_{a}_rad_s" for a in "xyz" for k in ("sp_rate", "omega"))]
    missing = [c for c in need if c not in cols]
    if missing:
        raise ValueError(
            f"the log has no column {', '.join(missing)}: a log of `hmmpc fly` (or a PX4 "
            "ULog) with body-rate setpoints is needed"
        )
    keep = np.isin(cols["phase"], _FLYING_PHASES) & (cols["sp_type_mask"] == MASK_RATES_THRUST)
    t = cols["t_s"][keep]
    if len(t) < 50:
        raise ValueError(
            f"{len(t)} rows of body-rate setpoints in flight: at least 50 are needed (a log "
            "of `hmmpc fly` with output = 'rate')"
        )
    dt = float(np.median(np.diff(t)))
    data, axes = [], []
    for ax in "xyz":
        u = cols[f"sp_rate_{ax}_rad_s"][keep]
        w = cols[f"omega_{ax}_rad_s"][keep]
        ok = np.isfinite(u) & np.isfinite(w)
        data.append((ax, u[ok], w[ok]))
        axes.append(fit_rate_response(u[ok], w[ok], dt, axis=ax, max_delay_s=max_delay_s))
    delay = design_delay(axes)
    design = () if delay is None else tuple(
        fit_rate_response(u, w, dt, axis=ax, delay_s=delay) for ax, u, w in data
    )  # fmt: skip
    hover, n_hover, iqr = _hover_thrust(cols)
    return Identification(dt, tuple(axes), hover, int(keep.sum()), n_hover, iqr, design)


def design_delay(axes: tuple[AxisFit, ...] | list[AxisFit]) -> float | None:
    """The one delay the angle loop is designed for: the best-fitting (highest R^2) trusted
    roll / pitch axis's, at most the angle loop's limit (None: neither is trusted). The two
    are the same loop on a symmetric airframe; the larger of them, once the rule, took
    roll's 72 ms (R^2 0.88) over pitch's 48 ms (0.96) on real SIH at +40 % inertia, and the
    tuned hover lost 15 % on pitch."""
    trusted = [f for f in axes[:2] if f.trusted]
    if not trusted:
        return None
    return round(min(max(trusted, key=lambda f: f.r2).delay_s, _DELAY_MAX_S), 4)


def _hover_thrust(
    cols: dict[str, np.ndarray],
) -> tuple[float | None, int, tuple[float, float] | None]:
    """Median normalised thrust over mission rows that hover (slow, nearly level), the
    number of those rows and their interquartile range."""
    need = ["sp_thrust", "roll_rad", "pitch_rad", *(f"vel_{a}_m_s" for a in "ned")]
    if any(c not in cols for c in need):
        return None, 0, None
    mission = cols["phase"] == 6
    speed = np.sqrt(sum(cols[f"vel_{a}_m_s"] ** 2 for a in "ned"))
    level = np.hypot(cols["roll_rad"], cols["pitch_rad"]) < 0.1
    rows = mission & (speed < 0.3) & level & np.isfinite(cols["sp_thrust"])
    n = int(rows.sum())
    if n < _HOVER_MIN_ROWS:
        return None, n, None
    u = cols["sp_thrust"][rows]
    q25, q75 = np.percentile(u, [25, 75])
    return float(np.median(u)), n, (float(q25), float(q75))


def angle_tuning_toml(
    ident: Identification, defaults: tuple[float, float, float], *, default_delay_s: float = 0.0
) -> str:
    """The ``[runner.angle]`` lines for this inner loop. An axis whose fit is not trusted,
    or whose gain is outside `LAG_GAIN_RANGE`, keeps its default lag (said in a comment);
    the delay is `design_delay` (the design takes one delay for all axes),
    ``default_delay_s`` when neither roll nor pitch is trusted. A trusted axis's lag is its
    fit at that delay (`Identification.design`; its free fit when there is none)."""
    taus, notes = [], []
    lo, hi = LAG_GAIN_RANGE
    at_delay = ident.design or ident.axes
    for free, fit, default in zip(ident.axes, at_delay, defaults, strict=True):
        if free.trusted and not (fit.trusted or fit is free):
            taus.append(default)
            notes.append(
                f"# {fit.axis}: at the design's delay the lag {1e3 * fit.tau_s:.1f} ms fits "
                f"with R^2 {fit.r2:.2f}: kept {default} s"
            )
        elif free.trusted and not lo <= fit.gain <= hi:
            taus.append(default)
            notes.append(
                f"# {fit.axis}: gain {fit.gain:.2f} outside [{lo:g}, {hi:g}], not a unity-gain "
                f"lag: kept {default} s"
            )
        elif free.trusted:
            taus.append(round(fit.tau_s, 4))
        else:
            taus.append(default)
            notes.append(f"# {fit.axis}: fit not trusted (R^2 {free.r2:.2f}): kept {default} s")
    delay = design_delay(ident.axes)
    if delay is None:
        delay = default_delay_s
        notes.append(f"# roll / pitch fits not trusted: kept the delay {default_delay_s} s")
    lines = [
        "[runner.angle]",
        f"rate_tau_s = [{taus[0]}, {taus[1]}, {taus[2]}]  # lag at that delay (roll, pitch, yaw)",
        f"rate_delay_s = {delay}  # identified pure delay (roll / pitch)",
        *notes,
    ]
    return "\n".join(lines) + "\n"


def untrusted_axes(ident: Identification, *, min_r2: float = TRUSTED_R2) -> list[str]:
    """One line per axis whose fit is not trusted, saying which and why. ``min_r2`` may
    only be stricter than `TRUSTED_R2` (`hmmpc tune --min-r2`): below it a fit is never
    trusted."""
    min_r2 = max(min_r2, TRUSTED_R2)
    out = []
    for f in ident.axes:
        if f.trusted and f.r2 >= min_r2:
            continue
        why = []
        if not f.r2 >= min_r2:
            why.append(f"R^2 {f.r2:.3f} < {min_r2:g}")
        if not _TAU_RANGE_S[0] <= f.tau_s <= _TAU_RANGE_S[1]:
            lo, hi = (1e3 * x for x in _TAU_RANGE_S)
            why.append(f"lag {1e3 * f.tau_s:.1f} ms outside [{lo:g}, {hi:g}] ms")
        out.append(f"{_AXIS_NAMES.get(f.axis, f.axis)} ({f.axis}): {', '.join(why)}")
    return out


def _require_trusted(ident: Identification, force: bool, what: str) -> None:
    bad = untrusted_axes(ident)
    if bad and not force:
        raise ValueError(
            f"{what} not written: the rate-loop fit is not trusted ({'; '.join(bad)}). Fly a "
            "log with more rate-setpoint motion, or pass --force to write it anyway"
        )


def provenance(ident: Identification, log_name: str, log_sha256: str = "") -> str:
    """Comment lines (without ``#``) saying which log and what fit quality a file came from."""
    digest = f" (sha256 {log_sha256[:16]})" if log_sha256 else ""
    lines = [
        f"Identified by `hmmpc identify` from {log_name}{digest}:",
        f"{ident.rows} rows of body-rate setpoints in flight, tick {1e3 * ident.dt_s:.1f} ms.",
    ]
    for f in ident.axes:
        lines.append(
            f"  {_AXIS_NAMES.get(f.axis, f.axis):5} rate loop: delay {1e3 * f.delay_s:.1f} ms, "
            f"lag {1e3 * f.tau_s:.1f} ms, gain {f.gain:.2f}, R^2 {f.r2:.3f}"
            f"{'' if f.trusted else ' (NOT TRUSTED)'}"
        )
    if ident.design:
        at = f"at the design's one delay, {1e3 * ident.design[0].delay_s:.1f} ms: lag " + ", ".join(
            f"{_AXIS_NAMES.get(f.axis, f.axis)} {1e3 * f.tau_s:.1f} ms (R^2 {f.r2:.3f})"
            for f in ident.design
        )
        lines += textwrap.wrap(at, 93, initial_indent="  ", subsequent_indent="    ")
    if ident.hover_thrust is not None and ident.hover_iqr is not None:
        lines.append(
            f"  hover thrust {ident.hover_thrust:.4f} (median of {ident.hover_rows} steady "
            f"hover rows; interquartile {ident.hover_iqr[0]:.4f}-{ident.hover_iqr[1]:.4f})"
        )
    else:
        lines.append(f"  hover thrust: none ({ident.hover_rows} steady hover rows)")
    bad = untrusted_axes(ident)
    if bad:
        forced = "Written with --force although not trusted: " + "; ".join(bad)
        lines += textwrap.wrap(forced, 95, subsequent_indent="  ")
    return "\n".join(lines)


def hover_throttle(vehicle: VehicleParams) -> float:
    """The normalised thrust the vehicle file predicts at hover: weight / max thrust.

    That is the map every consumer of the file uses: the runtime's fallback seed of
    `HoverThrustMap` (the model's hover / max thrust), the bridge's MPC_THR_HOVER /
    MOT_THST_HOVER, and SIH's thrust, linear in the command up to the maximum.
    """
    return vehicle.weight_n / vehicle.max_thrust_n


def identified_vehicle(base: VehicleParams, hover_thrust: float) -> VehicleParams:
    """``base`` with its full-command rotor speed set so that it hovers at ``hover_thrust``.

    The log measures one ratio, weight / max thrust; of the parameters behind it, the mass
    is weighed and ``C_T`` (with ``C_m``) describes the propeller, which set the hover rotor
    speed and the yaw-torque-per-thrust ratio the log says nothing about. What the
    normalised command scales is the rotor's speed at full command, so that is what moves:
    ``w_max = sqrt(m g / (4 C_T u_hover))``. The torque limits follow it (a motor that
    lifts less at full command also drags less), which keeps the mixer consistent.
    """
    lo, hi = _HOVER_RANGE
    if not (lo <= hover_thrust <= hi and math.isfinite(hover_thrust)):
        raise ValueError(
            f"identified hover thrust {hover_thrust!r}: outside [{lo}, {hi}], what the "
            "runtime accepts; no vehicle file from it"
        )
    w_max = math.sqrt(base.weight_n / (4.0 * base.thrust_coeff_n_s2 * hover_thrust))
    out = replace(base, rotor_speed_max_rad_s=w_max)
    try:
        out.validate()
    except ConfigError as exc:
        raise ConfigError(
            f"identified hover thrust {hover_thrust:.4f} needs rotor_speed_max_rad_s = "
            f"{w_max:.1f} rad/s, which the base vehicle cannot take: {exc}"
        ) from exc
    return out


def identified_vehicle_toml(
    base: VehicleParams,
    ident: Identification,
    *,
    base_name: str,
    log_name: str,
    sha256: str = "",
    force: bool = False,
) -> tuple[str, VehicleParams]:
    """The vehicle file's text and the parameters it loads as (checked by reading it back
    through the schema, so what is written is what `load_vehicle` will give). A log whose
    rate-loop fit is not trusted is refused unless ``force``: such a log is rarely the
    steady, well-tracked flight a hover thrust should come from."""
    _require_trusted(ident, force, "vehicle file")
    if ident.hover_thrust is None:
        raise ValueError(
            f"no steady hover in the log ({ident.hover_rows} MISSION rows slower than 0.3 m/s "
            f"and within 0.1 rad of level; {_HOVER_MIN_ROWS} are needed): the hover thrust, "
            "and so a vehicle file, cannot be identified from it"
        )
    out = identified_vehicle(base, ident.hover_thrust)
    old, new = base.rotor_speed_max_rad_s, out.rotor_speed_max_rad_s
    change = (
        f"Changed: rotor_speed_max_rad_s {old:.6g} -> {new:.6g} rad/s (max thrust "
        f"{base.max_thrust_n:.4g} -> {out.max_thrust_n:.4g} N), so that weight / max thrust, "
        f"the hover throttle this file predicts, is the identified {hover_throttle(out):.4f} "
        f"({base_name}: {hover_throttle(base):.4f}). Mass, C_T (hover rotor speed "
        f"{out.hover_rotor_speed_rad_s:.1f} rad/s) and C_m are kept: the log cannot tell them "
        "apart. The rate-loop fit goes into a controller file's [runner.angle] "
        "(`hmmpc identify --controller-out`), not here."
    )
    comment = "\n".join(
        [
            f"Vehicle file: {base_name} with the hover thrust identified from a flight log.",
            provenance(ident, log_name, sha256),
            *textwrap.wrap(change, 95, subsequent_indent="  "),
        ]
    )
    text = vehicle_toml(out, comment)
    back = from_table(VehicleParams, tomllib.loads(text)["vehicle"], prefix="vehicle.")
    if back != out:  # pragma: no cover - vehicle_toml writes floats by repr
        raise AssertionError("the vehicle file does not read back as written")
    return text, back


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):  # before int: bool is an int
        return "true" if value else "false"
    if isinstance(value, int | float):
        return repr(value)  # floats: the shortest text that reads back the same
    if isinstance(value, str):
        return json.dumps(value)  # a TOML basic string: JSON's escapes are TOML's
    if isinstance(value, tuple | list):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    raise TypeError(f"unsupported config value {value!r}")  # pragma: no cover


def _config_toml(name: str, obj: Any) -> list[str]:
    """A config dataclass as TOML tables: scalars first, nested dataclasses as sub-tables."""
    head, subs = [f"[{name}]"], []
    for f in fields(obj):
        value = getattr(obj, f.name)
        if is_dataclass(value):
            subs += ["", *_config_toml(f"{name}.{f.name}", value)]
        elif value is None:
            # TOML has no null: an unset optional key stays out (it loads back as None).
            head.append(f"# {f.name}: unset")
        else:
            text = f"{f.name} = {_toml_value(value)}"
            unit = f.metadata.get("unit", "")
            head.append(f"{text:<40} # {unit}" if unit else text)
    return head + subs


def identified_controller_toml(
    base: RunnerConfig,
    ident: Identification,
    *,
    base_name: str,
    log_name: str,
    sha256: str = "",
    force: bool = False,
) -> tuple[str, RunnerConfig]:
    """A full controller file: ``base`` with the identified ``[runner.angle]`` lag and delay
    (with ``force``, an axis not trusted keeps the base's), every key written out; and what
    it loads as."""
    _require_trusted(ident, force, "controller file")
    snippet = angle_tuning_toml(
        ident,
        base.angle.rate_tau_s,  # type: ignore[arg-type]
        default_delay_s=base.angle.rate_delay_s,
    )
    angle = tomllib.loads(snippet)["runner"]["angle"]
    out = replace(
        base,
        angle=replace(
            base.angle,
            rate_tau_s=tuple(float(x) for x in angle["rate_tau_s"]),
            rate_delay_s=float(angle["rate_delay_s"]),
        ),
    )
    old, new = base.angle, out.angle
    comment = [
        f"Controller file: {base_name} with the rate loop identified from a flight log.",
        *provenance(ident, log_name, sha256).splitlines(),
        f"Changed: runner.angle.rate_tau_s {list(old.rate_tau_s)} -> {list(new.rate_tau_s)} s,",
        f"  runner.angle.rate_delay_s {old.rate_delay_s} -> {new.rate_delay_s} s"
        " (the best-fitting trusted roll / pitch delay; each lag fitted at it).",
        *(line[2:] for line in snippet.splitlines() if line.startswith("# ")),
    ]
    text = "\n".join([*(f"# {c}".rstrip() for c in comment), *_config_toml("runner", out)]) + "\n"
    back = from_table(RunnerConfig, tomllib.loads(text)["runner"], prefix="runner.")
    if back != out:  # pragma: no cover - floats are written by repr
        raise AssertionError("the controller file does not read back as written")
    return text, back
