"""Read a PX4 ULog (.ulg) as the columns of an hmmpc flight log, for `hmmpc identify`.

Owns the mapping of PX4's uORB topics onto the column names `identify.identify` reads, so a
log the autopilot wrote itself (a flight by hmmpc, or by anything else that flew body-rate
setpoints in OFFBOARD) is identified exactly as our own CSV log is:

============================  =============================================================
column                        from
============================  =============================================================
``t_s``                       ``vehicle_rates_setpoint.timestamp`` (autopilot boot time, s):
                              the time base every other topic is resampled onto
``sp_rate_{x,y,z}_rad_s``     ``vehicle_rates_setpoint.roll / pitch / yaw`` (FRD, rad/s)
``sp_thrust``                 ``-vehicle_rates_setpoint.thrust_body[2]`` (normalised 0..1:
                              PX4's body z points down, so upward thrust is negative)
``omega_{x,y,z}_rad_s``       ``vehicle_angular_velocity.xyz[0..2]`` (FRD, rad/s)
``phase``                     6 (MISSION) where ``vehicle_status.nav_state`` is OFFBOARD (14)
                              and ``vehicle_land_detected.landed`` is false, else 0 (the ULog
                              cannot tell hmmpc's take-off from its mission)
``sp_type_mask``              128 (body rates + thrust) where ``vehicle_control_mode`` has
                              the rate loop on and the attitude loop off, else 7 (attitude)
``vel_{n,e,d}_m_s``           ``vehicle_local_position.vx / vy / vz`` (NED, m/s)
``roll_rad``, ``pitch_rad``   ``vehicle_attitude.q`` ([w, x, y, z], FRD -> NED), ZYX Euler
============================  =============================================================

Resampling is a zero-order hold: each row takes the latest message of each topic published
at or before the setpoint's timestamp, which is what our own log records per tick (the last
measurement known when the setpoint left). Rows before a topic's first message get NaN
(flags: off). Only instance 0 of each topic is read. PX4's logger keeps the setpoint at
~50 Hz (one every 8-32 ms), so the fit's tick is ~20 ms: delays come in 20 ms steps, and its
R^2 (a one-step prediction) is that of a 20 ms step, not of our log's ~10 ms tick.

`vehicle_local_position` and `vehicle_attitude` only serve the hover-thrust estimate: without
them those columns are NaN and no hover thrust is reported. The other topics are required; a
missing one is a `ConfigError` naming the file and the topic.

`columns_from_topics` is the pure part (arrays in, arrays out); `read_ulog` parses the file.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from hmmpc_offboard.errors import ConfigError
from hmmpc_offboard.frames import euler_from_quat_array
from hmmpc_offboard.identify import MASK_RATES_THRUST

__all__ = ["NAV_STATE_OFFBOARD", "REQUIRED_TOPICS", "columns_from_topics", "read_ulog"]

NAV_STATE_OFFBOARD = 14  # vehicle_status.nav_state (PX4 msg/VehicleStatus.msg)
MASK_ATTITUDE_THRUST = 7  # SET_ATTITUDE_TARGET type_mask when body rates are ignored
_PHASE_FLYING = 6  # runtime.phases.Phase.MISSION
_PHASE_OTHER = 0

# topic -> the fields read from it
REQUIRED_TOPICS: dict[str, tuple[str, ...]] = {
    "vehicle_rates_setpoint": ("timestamp", "roll", "pitch", "yaw", "thrust_body[2]"),
    "vehicle_angular_velocity": ("timestamp", "xyz[0]", "xyz[1]", "xyz[2]"),
    "vehicle_status": ("timestamp", "nav_state"),
    "vehicle_control_mode": (
        "timestamp",
        "flag_control_rates_enabled",
        "flag_control_attitude_enabled",
    ),
    "vehicle_land_detected": ("timestamp", "landed"),
}
OPTIONAL_TOPICS: dict[str, tuple[str, ...]] = {
    "vehicle_local_position": ("timestamp", "vx", "vy", "vz"),
    "vehicle_attitude": ("timestamp", "q[0]", "q[1]", "q[2]", "q[3]"),
}
_TOPICS = {**REQUIRED_TOPICS, **OPTIONAL_TOPICS}

Topics = dict[str, dict[str, np.ndarray]]


def _hold(t_src_us: np.ndarray, values: np.ndarray, t_us: np.ndarray) -> np.ndarray:
    """Zero-order hold: the latest ``values`` at or before each ``t_us`` (NaN before the
    first)."""
    idx = np.searchsorted(t_src_us, t_us, side="right") - 1
    out = np.asarray(values, float)[np.clip(idx, 0, None)]
    out[idx < 0] = np.nan
    return out


def _sorted(topic: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    # Messages of one topic are logged in publication order; a stable sort only guards
    # against a log whose writer reordered them.
    order = np.argsort(topic["timestamp"], kind="stable")
    return {k: np.asarray(v)[order] for k, v in topic.items()}


def columns_from_topics(topics: Topics, *, source: str = "ULog") -> dict[str, np.ndarray]:
    """hmmpc flight-log columns from ULog topics (``{topic: {field: array}}``, timestamps in
    microseconds); ``source`` names the log in errors."""
    for name in REQUIRED_TOPICS:
        if name not in topics or len(topics[name].get("timestamp", ())) == 0:
            raise ConfigError(f"{source}: no topic {name!r} (needed for `hmmpc identify`)")
    for name, fields in _TOPICS.items():
        missing = [f for f in fields if name in topics and f not in topics[name]]
        if missing:
            raise ConfigError(f"{source}: topic {name!r} has no field {missing[0]!r}")
    tp = {name: _sorted(data) for name, data in topics.items() if name in _TOPICS}

    sp = tp["vehicle_rates_setpoint"]
    t_us = sp["timestamp"].astype(np.int64)
    keep = np.concatenate([[True], np.diff(t_us) > 0])  # one row per instant
    t_us = t_us[keep]
    sp = {k: v[keep] for k, v in sp.items()}
    cols: dict[str, np.ndarray] = {"t_s": t_us * 1e-6}
    for ax, field in zip("xyz", ("roll", "pitch", "yaw"), strict=True):
        cols[f"sp_rate_{ax}_rad_s"] = sp[field].astype(float)
    cols["sp_thrust"] = -sp["thrust_body[2]"].astype(float)

    av = tp["vehicle_angular_velocity"]
    for i, ax in enumerate("xyz"):
        cols[f"omega_{ax}_rad_s"] = _hold(av["timestamp"], av[f"xyz[{i}]"], t_us)

    def flag(topic: str, field: str) -> np.ndarray:
        v = _hold(tp[topic]["timestamp"], tp[topic][field], t_us)
        return np.nan_to_num(v, nan=0.0)

    offboard = flag("vehicle_status", "nav_state") == NAV_STATE_OFFBOARD
    # Before the first land-detector message the vehicle counts as landed.
    landed = np.nan_to_num(
        _hold(
            tp["vehicle_land_detected"]["timestamp"], tp["vehicle_land_detected"]["landed"], t_us
        ),
        nan=1.0,
    )
    cols["phase"] = np.where(offboard & (landed == 0), _PHASE_FLYING, _PHASE_OTHER).astype(float)
    rates_only = (flag("vehicle_control_mode", "flag_control_rates_enabled") != 0) & (
        flag("vehicle_control_mode", "flag_control_attitude_enabled") == 0
    )
    cols["sp_type_mask"] = np.where(rates_only, MASK_RATES_THRUST, MASK_ATTITUDE_THRUST).astype(
        float
    )

    lp = tp.get("vehicle_local_position")
    for a, field in zip("ned", ("vx", "vy", "vz"), strict=True):
        cols[f"vel_{a}_m_s"] = (
            _hold(lp["timestamp"], lp[field], t_us) if lp else np.full(len(t_us), np.nan)
        )
    att = tp.get("vehicle_attitude")
    if att:
        q = np.column_stack([_hold(att["timestamp"], att[f"q[{i}]"], t_us) for i in range(4)])
        euler = euler_from_quat_array(q)
        cols["roll_rad"], cols["pitch_rad"] = euler[:, 0], euler[:, 1]
    else:
        cols["roll_rad"] = cols["pitch_rad"] = np.full(len(t_us), np.nan)
    return cols


def read_ulog(path: str | Path) -> dict[str, np.ndarray]:
    """The hmmpc flight-log columns of a PX4 ULog file (see the module docstring)."""
    from pyulog import ULog  # only `hmmpc identify FILE.ulg` needs it
    from pyulog.exceptions import ULogException

    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"{p}: no such ULog file")
    names = list(_TOPICS)
    try:
        ulog = ULog(str(p), names, disable_str_exceptions=True)
    except (ULogException, ValueError, IndexError) as exc:
        raise ConfigError(f"{p}: not a readable ULog ({exc})") from None
    topics: Topics = {}
    for d in ulog.data_list:
        if d.multi_id == 0 and d.name in names:
            topics[d.name] = dict(d.data)
    return columns_from_topics(topics, source=str(p))
