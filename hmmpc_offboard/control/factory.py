"""Controller factory: build a named controller stack once from a vehicle model.

Owns the mapping from user-facing names to loop objects composed in a `Cascade`, so the
in-process simulator, the comparison and the MAVLink runner build the same object the same
way. Every stack except ``px4`` flies under the same position MPC at the same rates and
limits (the paper's comparison confounds position and attitude control):

======== ====================== ======================== =======================
name     position (50 Hz)        angle loop (250 Hz)      rate loop (250 Hz)
======== ====================== ======================== =======================
px4      PX4 P / PID             quaternion P             PX4 K-PID
pid      position MPC            quaternion P             PX4 K-PID
adrc     position MPC            linear ADRC -> torques   (none)
lqr      position MPC            LQR law                  rate MPC
hinf     position MPC            H-infinity law           rate MPC
mpc      position MPC            pre-stabilised MPC       rate MPC
                                 around the LQR law
hmmpc    position MPC            pre-stabilised MPC       rate MPC
                                 around the H-inf law
                                 (law = fallback)
======== ====================== ======================== =======================

The rates are the simulator's; ``inner_hz`` moves the angle and rate loops (and their
designs) to the caller's tick, e.g. the runner's 100 Hz setpoint stream.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from hmmpc_offboard.control.adrc import ADRCAttitude, ADRCConfig
from hmmpc_offboard.control.attitude import AngleLoop, AngleLoopConfig
from hmmpc_offboard.control.cascade import Cascade, OutputLevel
from hmmpc_offboard.control.pid import AttitudeP, AttitudePGains, PositionPID, RatePID
from hmmpc_offboard.control.position import PositionMPC, PositionMPCConfig
from hmmpc_offboard.control.rate import RateMPC, RateMPCConfig
from hmmpc_offboard.errors import ConfigError
from hmmpc_offboard.model import NominalModel

__all__ = ["CONTROLLERS", "build_controller"]

CONTROLLERS = ("px4", "pid", "adrc", "lqr", "hinf", "mpc", "hmmpc")


def build_controller(
    name: str,
    model: NominalModel,
    *,
    output: OutputLevel = "torque",
    inner_hz: float = 250.0,
    angle: AngleLoopConfig | None = None,
    position: PositionMPCConfig | None = None,
    rate_max_rad_s: tuple[float, float, float] | None = None,
    accel_limit_frac: float = 0.0,
) -> Cascade:
    """A ready-to-step controller stack: ``u = ctrl.update(state, ref, t)``.

    ``inner_hz`` is the rate at which the caller steps the angle and rate loops (250 Hz in
    the simulator; the setpoint stream's rate over MAVLink). The angle loop is designed
    (discretised, H-infinity and MPC) at exactly that rate: a law designed for 4 ms and
    stepped every 10 ms is not the designed law (at 100 Hz its gains are about 5 % off).
    ``angle`` overrides the angle-loop
    tuning (e.g. ``rate_tau_s`` for an autopilot's rate loop); its ``rate_hz`` is replaced
    by ``inner_hz``. ``position`` overrides the position MPC's tuning (its ``rate_hz`` is
    the position loop's). ``rate_max_rad_s`` (roll, pitch, yaw) replaces the angle loop's
    body-rate setpoint limit (``MC_*RATE_MAX`` for ``px4``/``pid``); ``adrc`` maps angles
    straight to torques and ignores it. ``accel_limit_frac`` > 0 gives the angle MPC
    (``mpc``, ``hmmpc``) the bound ``accel_limit_frac x torque_max / J`` on its predicted
    angular acceleration: the torque authority at hover, which the clipped laws (``lqr``,
    ``hinf``) cannot respect; the other stacks ignore it.
    """
    if not (math.isfinite(accel_limit_frac) and 0.0 <= accel_limit_frac <= 1.0):
        raise ConfigError(f"accel_limit_frac = {accel_limit_frac!r}: allowed [0, 1]")
    if name not in CONTROLLERS:
        raise ConfigError(f"controller = {name!r}: allowed {', '.join(CONTROLLERS)}")
    # The position MPC's model is discretised at its own rate, 50 Hz or the inner rate if
    # the caller ticks slower than that.
    position_hz = min(50.0, inner_hz)
    if name == "px4":
        position = PositionPID(model)
    else:
        pos_cfg = replace(position or PositionMPCConfig(), rate_hz=position_hz)
        position = PositionMPC(model, pos_cfg)
    if name in ("px4", "pid"):
        gains = AttitudePGains()
        if rate_max_rad_s is not None:
            r, p, y = rate_max_rad_s
            gains = replace(gains, rollrate_max_rad_s=r, pitchrate_max_rad_s=p, yawrate_max_rad_s=y)
        attitude, rate = AttitudeP(gains), RatePID(model.torque_max_nm)
    elif name == "adrc":
        if output == "rate":
            raise ConfigError(
                "controller 'adrc' maps angles straight to torques; it has no body-rate "
                "output (use output 'torque' or 'attitude', or another controller)"
            )
        attitude, rate = ADRCAttitude(model, ADRCConfig(rate_hz=inner_hz)), None
    else:
        angle_cfg = replace(angle or AngleLoopConfig(), rate_hz=inner_hz)
        if rate_max_rad_s is not None:
            angle_cfg = replace(angle_cfg, rate_max_rad_s=tuple(rate_max_rad_s))
        if accel_limit_frac > 0.0 and name in ("mpc", "hmmpc"):
            alpha = accel_limit_frac * model.torque_max_nm / model.inertia_kg_m2
            # Hover needs no angular acceleration, so any positive authority keeps the
            # equilibrium feasible; a vehicle without authority on an axis cannot fly.
            if not np.all(alpha > 0.0):
                raise ConfigError(f"accel_limit_frac: torque authority {alpha} rad/s^2 at hover")
            angle_cfg = replace(angle_cfg, accel_max_rad_s2=tuple(float(a) for a in alpha))
        # Over MAVLink (output "rate"/"attitude") the autopilot closes the rate loop.
        rate_mpc = RateMPC(model, RateMPCConfig(rate_hz=inner_hz)) if output == "torque" else None
        attitude, rate = AngleLoop(angle_cfg, mode=name), rate_mpc  # type: ignore[arg-type]
    return Cascade(
        position,
        attitude,
        rate,
        position_hz=position_hz,
        attitude_hz=inner_hz,
        rate_hz=inner_hz,
        output=output,
        name=name,
        hover_thrust_n=model.hover_thrust_n,
    )
