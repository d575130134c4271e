"""Pure encoding: controller setpoints -> SET_ATTITUDE_TARGET fields.

Owns the setpoint -> wire map (``docs/protocol.md#set_attitude_target``):

- `RateSetpoint` -> type_mask 128 (attitude ignored, all three body rates given: PX4's rate
  path needs roll *and* pitch rates, an ignored yaw rate would leave yaw uncontrolled, and
  ArduCopter rejects partial rate masks), q = identity (ArduCopter checks the quaternion is
  unit length even when it is ignored);
- `AttitudeSetpoint` -> the unit quaternion LOCAL_NED -> BODY_FRD with type_mask 7 (rates
  ignored), or with its feed-forward as the autopilot reads it (``attitude_mask``, the
  profile's): 3 sends the yaw rate (PX4), 0 the three body rates (ArduCopter);
- thrust: newtons -> 0..1 through a `HoverThrustMap` (whose ``max_thrust_n`` makes the
  bound physical: never more than the controller's maximum thrust in newtons through the
  current hover point, never more than its ``norm_max``), or, for ArduCopter without
  GUID_OPTIONS bit 3, a climb-rate command ``0.5 + v_up / (2 v_max)`` (its documented
  semantics), which the caller must have chosen knowingly; that one is clamped to 0..1.

thrust_body (a MAVLink extension pymavlink 2.4.50's dialect lacks) is never used: bit 32
stays clear, so both autopilots read the scalar thrust. The result is a plain dataclass; the
link packs it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from hmmpc_offboard.mavlink.profiles import (
    MASK_ATTITUDE_RATES_FF,
    MASK_ATTITUDE_THRUST,
    MASK_ATTITUDE_YAW_FF,
    MASK_RATES_THRUST,
)
from hmmpc_offboard.mavlink.thrust import HoverThrustMap
from hmmpc_offboard.types import AttitudeSetpoint, RateSetpoint

__all__ = ["AttitudeTarget", "climb_rate_thrust", "encode_setpoint", "level_hover_target"]

_IDENTITY = (1.0, 0.0, 0.0, 0.0)
_ATTITUDE_MASKS = frozenset({MASK_ATTITUDE_THRUST, MASK_ATTITUDE_YAW_FF, MASK_ATTITUDE_RATES_FF})


@dataclass(frozen=True, slots=True)
class AttitudeTarget:
    """SET_ATTITUDE_TARGET payload fields (targets and time are the link's)."""

    type_mask: int
    q: tuple[float, float, float, float]
    body_roll_rate: float
    body_pitch_rate: float
    body_yaw_rate: float
    thrust: float

    def finite(self) -> bool:
        vals = (*self.q, self.body_roll_rate, self.body_pitch_rate, self.body_yaw_rate)
        return all(math.isfinite(v) for v in vals) and math.isfinite(self.thrust)


def _unit(q: np.ndarray) -> tuple[float, float, float, float]:
    n = float(np.linalg.norm(q))
    if not (n > 1e-6 and math.isfinite(n)):
        return _IDENTITY
    qq = np.asarray(q, float) / n
    return (float(qq[0]), float(qq[1]), float(qq[2]), float(qq[3]))


def climb_rate_thrust(climb_up_m_s: float, speed_up_m_s: float, speed_down_m_s: float) -> float:
    """ArduCopter's climb-rate reading of SET_ATTITUDE_TARGET.thrust (0.5 = hold altitude)."""
    if climb_up_m_s >= 0:
        u = 0.5 + climb_up_m_s / (2.0 * speed_up_m_s)
    else:
        u = 0.5 + climb_up_m_s / (2.0 * speed_down_m_s)
    return min(max(u, 0.0), 1.0)


def encode_setpoint(
    sp: RateSetpoint | AttitudeSetpoint,
    thrust_map: HoverThrustMap,
    *,
    thrust_override: float | None = None,
    attitude_mask: int = MASK_ATTITUDE_THRUST,
) -> AttitudeTarget:
    """A controller output -> SET_ATTITUDE_TARGET fields.

    ``thrust_override``: the already-normalised thrust to send instead of mapping
    ``sp.thrust_n`` (the climb-rate mode). ``attitude_mask``: an attitude's type_mask,
    7 (no feed-forward), 3 (its yaw rate) or 0 (its body rates, ``rate_ff_frd``, or the
    yaw rate alone on z where the producer gives none).
    """
    if attitude_mask not in _ATTITUDE_MASKS:
        raise ValueError(f"attitude_mask {attitude_mask}: allowed {sorted(_ATTITUDE_MASKS)}")
    if thrust_override is None:
        thrust = thrust_map.to_norm(sp.thrust_n)
    else:
        # Clamped when finite; a NaN stays NaN so `AttitudeTarget.finite` still catches it.
        thrust = thrust_override
        if math.isfinite(thrust):
            thrust = min(max(thrust, 0.0), 1.0)
    if isinstance(sp, RateSetpoint):
        w = sp.omega_frd
        return AttitudeTarget(
            MASK_RATES_THRUST, _IDENTITY, float(w[0]), float(w[1]), float(w[2]), float(thrust)
        )
    if isinstance(sp, AttitudeSetpoint):
        rates = (0.0, 0.0, 0.0)
        if attitude_mask == MASK_ATTITUDE_YAW_FF:
            rates = (0.0, 0.0, float(sp.yaw_rate_ff_rad_s))
        elif attitude_mask == MASK_ATTITUDE_RATES_FF:
            ff = sp.rate_ff_frd
            if ff is None:
                rates = (0.0, 0.0, float(sp.yaw_rate_ff_rad_s))
            else:
                rates = (float(ff[0]), float(ff[1]), float(ff[2]))
        return AttitudeTarget(attitude_mask, _unit(sp.q_ned_frd), *rates, float(thrust))
    raise TypeError(f"cannot encode {type(sp).__name__} for MAVLink (rate or attitude only)")


def level_hover_target(yaw_rad: float, hover_norm: float) -> AttitudeTarget:
    """Level attitude at the current heading and hover thrust: what the runner streams while
    a safe mode is being requested after its own controller was judged unfit."""
    c, s = math.cos(yaw_rad / 2), math.sin(yaw_rad / 2)
    return AttitudeTarget(MASK_ATTITUDE_THRUST, (c, 0.0, 0.0, s), 0.0, 0.0, 0.0, hover_norm)
