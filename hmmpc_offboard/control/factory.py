"""Controller factory: build a controller stack once from a vehicle model and a spec.

Owns `ControllerSpec` (a stack name and its angle- and position-loop tuning: what a
comparison flies and labels) and the mapping from stack names to the loop objects composed
in a `Cascade` (`_STACKS`, one builder per name), so the in-process simulator, the
comparison and the MAVLink runner build the same object the same way. Every stack except
``px4`` flies under the same position MPC at the same rates and limits (the paper's
comparison confounds position and attitude control):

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
designs) to the caller's tick, e.g. the runner's 100 Hz setpoint stream. A new stack is one
builder in `_STACKS` (and, for a new angle-loop mode, one entry in `attitude.MODES`).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np

from hmmpc_offboard.control.adrc import ADRCAttitude, ADRCConfig
from hmmpc_offboard.control.attitude import MODES, AngleLoop, AngleLoopConfig
from hmmpc_offboard.control.cascade import Cascade, OutputLevel
from hmmpc_offboard.control.pid import AttitudeP, AttitudePGains, PositionPID, RatePID
from hmmpc_offboard.control.position import PositionMPC, PositionMPCConfig
from hmmpc_offboard.control.rate import RateMPC, RateMPCConfig
from hmmpc_offboard.errors import ConfigError
from hmmpc_offboard.model import NominalModel

__all__ = ["CONTROLLERS", "ControllerSpec", "as_spec", "build_controller"]

# Rates are not tuning: the caller's ticks set them (`build_controller(inner_hz=)`), so a
# spec keeps the classes' default rates and two specs that fly the same compare equal.
_ANGLE_HZ = AngleLoopConfig().rate_hz
_POSITION_HZ = PositionMPCConfig().rate_hz


@dataclass(frozen=True)
class ControllerSpec:
    """A controller stack (``name``, one of `CONTROLLERS`) and its loops' tuning.

    ``angle`` tunes the angle loop of the law / MPC stacks (``lqr``, ``hinf``, ``mpc``,
    ``hmmpc``), ``position`` the position MPC of every stack but ``px4``; a stack ignores
    the tuning of a loop it does not have. ``label`` names its runs in a comparison (the
    stack name by default; the file stem for a controller file, `runtime.config.
    load_controller_spec`); it is not part of equality: equal specs fly the same.
    """

    name: str
    angle: AngleLoopConfig = field(default_factory=AngleLoopConfig)
    position: PositionMPCConfig = field(default_factory=PositionMPCConfig)
    label: str = field(default="", compare=False)

    def __post_init__(self) -> None:
        if self.name not in _STACKS:
            raise ConfigError(f"controller = {self.name!r}: allowed {', '.join(CONTROLLERS)}")
        if self.angle.rate_hz != _ANGLE_HZ:
            object.__setattr__(self, "angle", replace(self.angle, rate_hz=_ANGLE_HZ))
        if self.position.rate_hz != _POSITION_HZ:
            object.__setattr__(self, "position", replace(self.position, rate_hz=_POSITION_HZ))
        if not self.label:
            object.__setattr__(self, "label", self.name)

    @property
    def is_default(self) -> bool:
        """The stack with its default tuning, labelled by its name (what a bare name is)."""
        return self.label == self.name and self == ControllerSpec(self.name)


def as_spec(controller: str | ControllerSpec) -> ControllerSpec:
    """A stack name as its default spec; a spec as it is."""
    return controller if isinstance(controller, ControllerSpec) else ControllerSpec(controller)


@dataclass(frozen=True)
class _Build:
    """What a stack's builder gets: the spec and the caller's options (`build_controller`)."""

    spec: ControllerSpec
    model: NominalModel
    output: OutputLevel
    inner_hz: float
    rate_max_rad_s: tuple[float, float, float] | None
    accel_limit_frac: float


def _position_mpc(b: _Build, position_hz: float) -> PositionMPC:
    return PositionMPC(b.model, replace(b.spec.position, rate_hz=position_hz))


def _position_pid(b: _Build, position_hz: float) -> PositionPID:
    return PositionPID(b.model)


def _quaternion_p(b: _Build) -> tuple[AttitudeP, RatePID]:
    gains = AttitudePGains()
    if b.rate_max_rad_s is not None:
        r, p, y = b.rate_max_rad_s
        gains = replace(gains, rollrate_max_rad_s=r, pitchrate_max_rad_s=p, yawrate_max_rad_s=y)
    return AttitudeP(gains), RatePID(b.model.torque_max_nm)


def _adrc(b: _Build) -> tuple[ADRCAttitude, None]:
    if b.output == "rate":
        raise ConfigError(
            "controller 'adrc' maps angles straight to torques; it has no body-rate "
            "output (use output 'torque' or 'attitude', or another controller)"
        )
    return ADRCAttitude(b.model, ADRCConfig(rate_hz=b.inner_hz)), None


def _angle_loop(b: _Build) -> tuple[AngleLoop, RateMPC | None]:
    name, model = b.spec.name, b.model
    angle_cfg = replace(b.spec.angle, rate_hz=b.inner_hz)
    if b.rate_max_rad_s is not None:
        angle_cfg = replace(angle_cfg, rate_max_rad_s=tuple(b.rate_max_rad_s))
    # The acceleration bound: the caller's fraction, else, for the planned form (which is
    # built around it) without a bound of its own, the config's: limits from the airframe.
    # A law with `law_slew_clip` gets the same bound, as a clip (the like-for-like).
    frac = b.accel_limit_frac
    planned = MODES[name].mpc and angle_cfg.mpc_form == "planned"
    clipped = not MODES[name].mpc and angle_cfg.law_slew_clip
    if frac == 0.0 and angle_cfg.accel_max_rad_s2 is None and (planned or clipped):
        frac = angle_cfg.accel_limit_frac
    if frac > 0.0 and (MODES[name].mpc or clipped):
        alpha = frac * model.torque_max_nm / model.inertia_kg_m2
        # Hover needs no angular acceleration, so any positive authority keeps the
        # equilibrium feasible; a vehicle without authority on an axis cannot fly.
        if not np.all(alpha > 0.0):
            raise ConfigError(f"accel_limit_frac: torque authority {alpha} rad/s^2 at hover")
        angle_cfg = replace(angle_cfg, accel_max_rad_s2=tuple(float(a) for a in alpha))
    # Over MAVLink (output "rate"/"attitude") the autopilot closes the rate loop.
    rate_mpc = RateMPC(model, RateMPCConfig(rate_hz=b.inner_hz)) if b.output == "torque" else None
    return AngleLoop(angle_cfg, mode=name), rate_mpc  # type: ignore[arg-type]


# name -> (position loop, angle + rate loops). Dict order is `CONTROLLERS`' order.
_STACKS: dict[str, tuple[Callable[[_Build, float], object], Callable[[_Build], tuple]]] = {
    "px4": (_position_pid, _quaternion_p),
    "pid": (_position_mpc, _quaternion_p),
    "adrc": (_position_mpc, _adrc),
    **{mode: (_position_mpc, _angle_loop) for mode in ("lqr", "hinf", "mpc", "hmmpc")},
}
CONTROLLERS = tuple(_STACKS)


def build_controller(
    controller: str | ControllerSpec,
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

    ``controller``: a stack name (its default tuning) or a `ControllerSpec`. ``inner_hz``
    is the rate at which the caller steps the angle and rate loops (250 Hz in the
    simulator; the setpoint stream's rate over MAVLink). The angle loop is designed
    (discretised, H-infinity and MPC) at exactly that rate: a law designed for 4 ms and
    stepped every 10 ms is not the designed law (at 100 Hz its gains are about 5 % off).
    ``angle`` overrides the spec's angle-loop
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
    spec = as_spec(controller)
    if angle is not None:
        spec = replace(spec, angle=angle)
    if position is not None:
        spec = replace(spec, position=position)
    b = _Build(spec, model, output, inner_hz, rate_max_rad_s, accel_limit_frac)
    build_position, build_inner = _STACKS[spec.name]
    # The position MPC's model is discretised at its own rate, 50 Hz or the inner rate if
    # the caller ticks slower than that.
    position_hz = min(50.0, inner_hz)
    position_loop = build_position(b, position_hz)
    attitude, rate = build_inner(b)
    return Cascade(
        position_loop,
        attitude,
        rate,
        position_hz=position_hz,
        attitude_hz=inner_hz,
        rate_hz=inner_hz,
        output=output,
        name=spec.name,
        hover_thrust_n=model.hover_thrust_n,
    )
