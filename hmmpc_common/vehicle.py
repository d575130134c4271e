"""Vehicle parameters: the physical quadrotor the plant simulates and controllers design for.

Owns `VehicleParams` (frozen, validated at load from ``configs/vehicles/*.toml``), the
derived quantities every other module must agree on (hover rotor speed, rotor positions),
and the writer back to that file format (`vehicle_toml`).

Conventions: body frame FRD; rotor azimuths in degrees measured from the nose towards the
right wing (clockwise seen from above); rotor direction +1 = spins clockwise seen from above
(positive about the body z axis, which points down), -1 = counter-clockwise. Thrust per rotor
``C_T Omega^2`` along -z_FRD; drag torque on the body ``-direction C_m Omega^2`` about z_FRD.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, fields, replace
from pathlib import Path
from typing import Any

import numpy as np

from hmmpc_common.configschema import from_table, load_toml, param
from hmmpc_common.errors import ConfigError

__all__ = ["VehicleParams", "load_vehicle", "vehicle_toml"]


@dataclass(frozen=True, kw_only=True)
class VehicleParams:
    """Rigid body, rotor and aerodynamic parameters of one quadrotor."""

    name: str = param("quad", doc="human-readable airframe name")
    mass_kg: float = param(lo=0.0, lo_open=True, hi=100.0, unit="kg")
    gravity_m_s2: float = param(9.80665, lo=1.0, hi=30.0, unit="m/s^2")
    inertia_kg_m2: tuple[float, ...] = param(
        lo=0.0, lo_open=True, hi=100.0, unit="kg m^2", length=3, doc="diag(Jxx, Jyy, Jzz)"
    )
    arm_length_m: float = param(lo=0.0, lo_open=True, hi=5.0, unit="m", doc="centre to rotor")
    thrust_coeff_n_s2: float = param(lo=0.0, lo_open=True, hi=1.0, unit="N s^2", doc="C_T")
    torque_coeff_nm_s2: float = param(lo=0.0, lo_open=True, hi=1.0, unit="N m s^2", doc="C_m")
    rotor_inertia_kg_m2: float = param(0.0, lo=0.0, hi=1.0, unit="kg m^2", doc="J_m per rotor")
    rotor_azimuth_deg: tuple[float, ...] = param(
        (45.0, -45.0, -135.0, 135.0), lo=-360.0, hi=360.0, unit="deg", length=4
    )
    rotor_direction: tuple[int, ...] = param((-1, 1, -1, 1), choices=(-1, 1), length=4)
    motor_tau_s: float = param(0.03, lo=0.001, hi=1.0, unit="s", doc="first-order rotor lag")
    rotor_speed_min_rad_s: float = param(0.0, lo=0.0, hi=1.0e4, unit="rad/s")
    rotor_speed_max_rad_s: float = param(lo=1.0, hi=1.0e5, unit="rad/s")
    drag_linear_n_s_m: tuple[float, ...] = param(
        (0.0, 0.0, 0.0), lo=0.0, hi=100.0, unit="N s/m", length=3, doc="body FRD, per axis"
    )
    drag_quadratic_n_s2_m2: tuple[float, ...] = param(
        (0.0, 0.0, 0.0), lo=0.0, hi=100.0, unit="N s^2/m^2", length=3, doc="body FRD"
    )
    drag_angular_nm_s_rad: tuple[float, ...] = param(
        (0.0, 0.0, 0.0), lo=0.0, hi=100.0, unit="N m s/rad", length=3, doc="body FRD, per axis"
    )
    ground_friction_s: float = param(
        0.1, lo=0.001, hi=10.0, unit="s", doc="time constant of sliding velocity decay on ground"
    )

    def validate(self) -> None:
        """Cross-field checks that single-field ranges cannot express."""
        if self.rotor_speed_min_rad_s >= self.rotor_speed_max_rad_s:
            raise ConfigError(
                f"rotor_speed_min_rad_s = {self.rotor_speed_min_rad_s!r}: must be below "
                f"rotor_speed_max_rad_s = {self.rotor_speed_max_rad_s!r}"
            )
        jx, jy, jz = self.inertia_kg_m2
        if jx + jy < jz or jx + jz < jy or jy + jz < jx:
            raise ConfigError(
                f"inertia_kg_m2 = {list(self.inertia_kg_m2)!r}: violates the triangle "
                "inequality of a physical rigid body (Jxx + Jyy >= Jzz, ...)"
            )
        max_thrust = 4.0 * self.thrust_coeff_n_s2 * self.rotor_speed_max_rad_s**2
        if max_thrust <= self.mass_kg * self.gravity_m_s2:
            raise ConfigError(
                f"rotor_speed_max_rad_s = {self.rotor_speed_max_rad_s!r}: maximum thrust "
                f"{max_thrust:.3f} N cannot lift the weight {self.mass_kg * self.gravity_m_s2:.3f}"
                " N; allowed: above sqrt(m g / (4 C_T))"
                f" = {self.hover_rotor_speed_rad_s:.1f} rad/s"
            )
        if sum(self.rotor_direction) != 0:
            raise ConfigError(
                f"rotor_direction = {list(self.rotor_direction)!r}: needs two +1 and two -1 "
                "(otherwise yaw torque cannot be balanced)"
            )

    @property
    def inertia_matrix(self) -> np.ndarray:
        """Diagonal inertia J in FRD, kg m^2."""
        return np.diag(self.inertia_kg_m2)

    @property
    def weight_n(self) -> float:
        return self.mass_kg * self.gravity_m_s2

    @property
    def hover_rotor_speed_rad_s(self) -> float:
        """Rotor speed at which the four rotors carry the weight: sqrt(m g / (4 C_T))."""
        return math.sqrt(self.weight_n / (4.0 * self.thrust_coeff_n_s2))

    @property
    def max_thrust_n(self) -> float:
        return 4.0 * self.thrust_coeff_n_s2 * self.rotor_speed_max_rad_s**2

    @property
    def rotor_positions_frd_m(self) -> np.ndarray:
        """(4, 3) rotor hub positions in FRD, metres."""
        az = np.deg2rad(np.asarray(self.rotor_azimuth_deg))
        d = self.arm_length_m
        return np.column_stack([d * np.cos(az), d * np.sin(az), np.zeros(4)])

    def scaled(self, mass: float = 1.0, inertia: float = 1.0, **changes: Any) -> VehicleParams:
        """A copy with mass and inertia multiplied (robustness sweeps) and fields replaced."""
        out = replace(
            self,
            mass_kg=self.mass_kg * mass,
            inertia_kg_m2=tuple(j * inertia for j in self.inertia_kg_m2),
            **changes,
        )
        out.validate()
        return out


def load_vehicle(path: str | Path) -> VehicleParams:
    """Load ``[vehicle]`` from a TOML file into validated `VehicleParams`."""
    data = load_toml(path)
    if set(data) != {"vehicle"}:
        extra = sorted(set(data) - {"vehicle"})
        raise ConfigError(f"{path}: expected a single [vehicle] table, found {extra or 'none'}")
    try:
        return from_table(VehicleParams, data["vehicle"], prefix="vehicle.")
    except ConfigError as exc:
        raise ConfigError(f"{path}: {exc}") from exc


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):  # before int: bool is an int
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if not math.isfinite(value):
            raise ConfigError(f"{value!r}: not representable in a vehicle file")
        return repr(value)  # shortest text that reads back as the same float
    if isinstance(value, str):
        return json.dumps(value)  # a TOML basic string: JSON's escapes are TOML's
    if isinstance(value, tuple | list):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    raise TypeError(f"vehicle_toml: unsupported value {value!r}")  # pragma: no cover


def vehicle_toml(params: VehicleParams, comment: str = "") -> str:
    """``params`` as a ``[vehicle]`` TOML file that `load_vehicle` reads back equal.

    Every field is written (defaults too, so the file does not change meaning when a default
    does), with its unit as a trailing comment; ``comment`` goes first, each line as ``#``.
    """
    params.validate()
    lines = [f"# {line}".rstrip() for line in comment.splitlines()]
    lines.append("[vehicle]")
    for f in fields(params):
        text = f"{f.name} = {_toml_value(getattr(params, f.name))}"
        unit = f.metadata.get("unit", "")
        lines.append(f"{text:<40} # {unit}" if unit else text)
    return "\n".join(lines) + "\n"
