"""Body-rate excitation for identification flights: rate doublets and chirps over a controller.

Owns `ExcitationSpec` (the ``[excitation]`` table of a mission file, validated at load) and
`Excitation`, which turns mission time into an excitation and applies it to the controller's
`RateSetpoint` just before it is sent:

- ``doublet``: on one axis at a time the body-rate setpoint is *replaced* by ``+A`` for
  ``hold_s`` and then ``-A`` for ``hold_s``; the other axes and the thrust stay on the
  controller. A replaced setpoint is an open-loop rate step that the autopilot's rate loop
  answers alone, so the logged response is the inner loop's step response (what
  `hmmpc identify` fits and what the bridge-vs-real overlay compares). The doublet's net
  angle is zero: the vehicle ends near the attitude it started from, and the controller
  takes it back from there.
- ``chirp``: on one axis at a time a sine sweeping ``f0_hz`` -> ``f1_hz`` (exponentially)
  over ``chirp_s`` is *added* to the controller's setpoint. The outer loops keep the attitude;
  the sweep excites the rate loop across frequency.

Axes run in the order given, each ``repeats`` times, the first ``start_s`` into the mission
and the next one ``spacing_s`` after the previous one *ended*. Bounds keep an excitation
from tipping the vehicle: a doublet's half swings at most ``MAX_DOUBLET_ANGLE_RAD``.

FRD body axes (roll = x, pitch = y, yaw = z), rad/s, mission seconds. Pure: no I/O, no clock.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from hmmpc_common.configschema import param
from hmmpc_offboard.errors import ConfigError
from hmmpc_offboard.types import RateSetpoint

__all__ = ["AXES", "Excitation", "ExcitationSpec", "Pulse"]

AXES = ("roll", "pitch", "yaw")
MAX_DOUBLET_ANGLE_RAD = 0.6  # amplitude x hold: the tilt one half of a doublet can build


@dataclass(frozen=True, kw_only=True)
class ExcitationSpec:
    kind: str = param("doublet", choices=("doublet", "chirp"))
    axes: tuple[str, ...] = param(AXES, choices=AXES)
    amplitude_rad_s: tuple[float, ...] = param(
        (1.0, 1.0, 0.8), lo=0.0, hi=4.0, lo_open=True, unit="rad/s", doc="one per axis"
    )
    start_s: float = param(5.0, lo=0.0, hi=3600.0, unit="s")
    spacing_s: float = param(3.0, lo=0.5, hi=600.0, unit="s")
    repeats: int = param(2, lo=1, hi=100)
    hold_s: float = param(0.3, lo=0.02, hi=1.0, unit="s", doc="doublet: each half")
    f0_hz: float = param(0.5, lo=0.05, hi=50.0, unit="Hz", doc="chirp: start frequency")
    f1_hz: float = param(8.0, lo=0.05, hi=50.0, unit="Hz", doc="chirp: end frequency")
    chirp_s: float = param(10.0, lo=0.5, hi=120.0, unit="s", doc="chirp: sweep length")

    def validate(self) -> None:
        if len(self.amplitude_rad_s) != len(self.axes):
            raise ConfigError(
                f"excitation.amplitude_rad_s = {list(self.amplitude_rad_s)}: one value per "
                f"entry of excitation.axes ({len(self.axes)})"
            )
        if self.kind == "doublet":
            for ax, a in zip(self.axes, self.amplitude_rad_s, strict=True):
                if a * self.hold_s > MAX_DOUBLET_ANGLE_RAD:
                    raise ConfigError(
                        f"excitation: {ax} amplitude {a:g} rad/s x hold_s {self.hold_s:g} s "
                        f"= {a * self.hold_s:.2f} rad: at most {MAX_DOUBLET_ANGLE_RAD} rad"
                    )
        elif self.f1_hz <= self.f0_hz:
            raise ConfigError(
                f"excitation.f1_hz = {self.f1_hz!r}: must be above f0_hz = {self.f0_hz!r}"
            )


@dataclass(frozen=True)
class Pulse:
    """One excitation on one axis: ``axis`` 0..2, from ``t0_s`` for ``length_s``."""

    axis: int
    amplitude_rad_s: float
    t0_s: float
    length_s: float


class Excitation:
    """The schedule of a spec and its application to a setpoint (see the module docstring)."""

    def __init__(self, spec: ExcitationSpec) -> None:
        self.spec = spec
        length = 2.0 * spec.hold_s if spec.kind == "doublet" else spec.chirp_s
        pulses: list[Pulse] = []
        t = spec.start_s
        for ax, amp in zip(spec.axes, spec.amplitude_rad_s, strict=True):
            for _ in range(spec.repeats):
                pulses.append(Pulse(AXES.index(ax), float(amp), t, length))
                t += length + spec.spacing_s
        self.pulses = tuple(pulses)

    @property
    def end_s(self) -> float:
        """Mission time the last pulse ends."""
        last = self.pulses[-1]
        return last.t0_s + last.length_s

    def pulse_at(self, t_s: float) -> tuple[Pulse, float] | None:
        """The pulse active at mission time ``t_s`` and its value there (None: none)."""
        for p in self.pulses:
            tau = t_s - p.t0_s
            if 0.0 <= tau < p.length_s:
                return p, self._value(p, tau)
        return None

    def _value(self, p: Pulse, tau: float) -> float:
        s = self.spec
        if s.kind == "doublet":
            return p.amplitude_rad_s if tau < s.hold_s else -p.amplitude_rad_s
        # Exponential sweep: the phase is the integral of f0 (f1/f0)^(tau/T).
        k = math.log(s.f1_hz / s.f0_hz) / s.chirp_s
        phase = 2.0 * math.pi * s.f0_hz * (math.exp(k * tau) - 1.0) / k
        return p.amplitude_rad_s * math.sin(phase)

    def apply(self, out: RateSetpoint, t_s: float) -> tuple[RateSetpoint, int]:
        """The setpoint to send at mission time ``t_s`` and the excited axis (-1: none)."""
        hit = self.pulse_at(t_s)
        if hit is None:
            return out, -1
        p, v = hit
        omega = np.array(out.omega_frd, dtype=float)
        if self.spec.kind == "doublet":
            omega[p.axis] = v
        else:
            omega[p.axis] += v
        return RateSetpoint(omega, out.thrust_n), p.axis
