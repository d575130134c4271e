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
"""

from __future__ import annotations

from hmmpc_offboard.control.adrc import ADRCAttitude
from hmmpc_offboard.control.attitude import AngleLoop
from hmmpc_offboard.control.cascade import Cascade, OutputLevel
from hmmpc_offboard.control.pid import AttitudeP, PositionPID, RatePID
from hmmpc_offboard.control.position import PositionMPC
from hmmpc_offboard.control.rate import RateMPC
from hmmpc_offboard.errors import ConfigError
from hmmpc_offboard.model import NominalModel

__all__ = ["CONTROLLERS", "build_controller"]

CONTROLLERS = ("px4", "pid", "adrc", "lqr", "hinf", "mpc", "hmmpc")


def build_controller(name: str, model: NominalModel, *, output: OutputLevel = "torque") -> Cascade:
    """A ready-to-step controller stack: ``u = ctrl.update(state, ref, t)``."""
    if name not in CONTROLLERS:
        raise ConfigError(f"controller = {name!r}: allowed {', '.join(CONTROLLERS)}")
    position = PositionPID(model) if name == "px4" else PositionMPC(model)
    if name in ("px4", "pid"):
        attitude, rate = AttitudeP(), RatePID(model.torque_max_nm)
    elif name == "adrc":
        if output == "rate":
            raise ConfigError(
                "controller 'adrc' maps angles straight to torques; it has no body-rate "
                "output (use output 'torque' or 'attitude', or another controller)"
            )
        attitude, rate = ADRCAttitude(model), None
    else:
        attitude, rate = AngleLoop(mode=name), RateMPC(model)  # type: ignore[arg-type]
    return Cascade(
        position,
        attitude,
        rate,
        position_hz=50.0,
        attitude_hz=250.0,
        rate_hz=250.0,
        output=output,
        name=name,
        hover_thrust_n=model.hover_thrust_n,
    )
