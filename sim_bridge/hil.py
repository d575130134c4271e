"""The physics side of PX4's simulator interface: plant + wind + raw sensors, per lockstep step.

Owns `HilCore`: what the bridge computes when a real PX4 is the autopilot
(`sim_bridge.px4sim` does the sockets and MAVLink). PX4 sends normalised motor outputs
(HIL_ACTUATOR_CONTROLS); the core holds them over one step (4 ms: PX4's 250 Hz IMU rate, 4
RK4 plant steps of 1 ms), then returns the sensor readings of the new state. No sockets, no
clocks: tests step it directly.

Actuator map (`motor_speed_cmd`): output ``u_i`` in [0, 1] of PX4's motor i drives rotor
i of the vehicle file at ``u_i * rotor_speed_max`` (an ESC that holds speed proportional to
its command, so thrust is ``T_max u^2``: PX4's ``THR_MDL_FAC = 1``). Rotor i's position
and spin come from the vehicle file, and `px4_airframe_params` writes PX4's
``CA_ROTOR*`` geometry from the same file, so PX4's allocator and the plant agree by
construction. Disarmed (HIL_ACTUATOR_CONTROLS mode without the armed flag), every rotor
is commanded to stop.

Faults a real vehicle meets (`HilFaults`): a motor's thrust efficiency (its speed scaled by
sqrt(eta)), a GPS glitch (a position jump for a while), an extra sensor delay (whole steps).

Frames and units: NED world, FRD body, quaternion ``[w, x, y, z]`` body -> world, SI.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import Any

import numpy as np

from hmmpc_common.configschema import from_table, param
from hmmpc_common.vehicle import VehicleParams
from sim_bridge.dynamics import Quadrotor
from sim_bridge.hil_sensors import GpsFix, HilSensorConfig, HilSensors, ImuReading

__all__ = ["HilCore", "HilFaults", "HilStep", "px4_airframe_params"]

MAV_MODE_FLAG_SAFETY_ARMED = 128


@dataclass(frozen=True, kw_only=True)
class HilFaults:
    """``[faults]`` of a px4-sim scenario: each off by default."""

    motor_efficiency: tuple[float, ...] = param(
        (1.0,) * 4,
        lo=0.1,
        hi=1.0,
        length=4,
        doc="per motor output: the fraction of full thrust it can give (its max rotor speed "
        "scaled by the square root); 1: healthy",
    )
    gps_glitch_start_s: float = param(-1.0, lo=-1.0, hi=1e5, unit="s", doc="-1: none")
    gps_glitch_duration_s: float = param(
        5.0, lo=0.0, hi=600.0, unit="s", doc="how long the glitch lasts"
    )
    gps_glitch_offset_m: tuple[float, ...] = param(
        (10.0, 0.0, 0.0),
        lo=-1e3,
        hi=1e3,
        length=3,
        unit="m",
        doc="NED offset added to the GPS position during the glitch",
    )
    sensor_delay_s: float = param(0.0, lo=0.0, hi=0.5, unit="s", doc="IMU / mag / baro")

    @classmethod
    def from_table(cls, table: dict, where: str = "faults.") -> HilFaults:
        return from_table(cls, table, where)


@dataclass(frozen=True)
class HilStep:
    """What one step produced: the time stamp (us since the simulation started, what PX4's
    lockstep clock is set to), the IMU sample, a GPS fix if one is due."""

    time_us: int
    imu: ImuReading
    gps: GpsFix | None


def px4_airframe_params(v: VehicleParams) -> dict[str, float]:
    """PX4 parameters that make its control allocation match the vehicle file's plant.

    ``CA_ROTORi_PX/PY`` (m, FRD) from the rotor positions, ``CA_ROTORi_KM`` the torque-to-
    thrust ratio, positive for a counter-clockwise rotor seen from above (PX4's sign; our
    vehicle files say +1 for clockwise), ``CA_ROTORi_CT`` the rotor's maximum thrust (N),
    ``THR_MDL_FAC = 1`` (thrust quadratic in the output), ``MPC_THR_HOVER`` the hover output.
    """
    pos = v.rotor_positions_frd_m
    t_max = v.thrust_coeff_n_s2 * v.rotor_speed_max_rad_s**2
    km = v.torque_coeff_nm_s2 / v.thrust_coeff_n_s2
    out: dict[str, float] = {"CA_AIRFRAME": 0, "CA_ROTOR_COUNT": 4}
    for i in range(4):
        out[f"CA_ROTOR{i}_PX"] = round(float(pos[i, 0]), 6)
        out[f"CA_ROTOR{i}_PY"] = round(float(pos[i, 1]), 6)
        out[f"CA_ROTOR{i}_KM"] = round(-float(v.rotor_direction[i]) * km, 6)
        out[f"CA_ROTOR{i}_CT"] = round(t_max, 4)
    out["THR_MDL_FAC"] = 1.0
    # Normalised collective thrust at hover with THR_MDL_FAC = 1: T = 4 T_max t.
    out["MPC_THR_HOVER"] = round(v.mass_kg * v.gravity_m_s2 / (4.0 * t_max), 4)
    return out


class HilCore:
    """Plant + wind + sensors, advanced one lockstep step (``step_s``) at a time."""

    def __init__(
        self,
        vehicle: VehicleParams,
        *,
        wind: Any = None,
        sensors: HilSensorConfig | None = None,
        faults: HilFaults | None = None,
        seed: int = 0,
        step_s: float = 0.004,
        plant_dt_s: float = 0.001,
        initial_yaw_rad: float = 0.0,
    ) -> None:
        self.vehicle = vehicle
        self.quad = Quadrotor(vehicle)
        self.wind = wind
        self.sensors = HilSensors(sensors or HilSensorConfig(), step_s)
        self.faults = faults or HilFaults()
        self.seed = seed
        self.step_s = step_s
        self.plant_dt_s = plant_dt_s
        self.n_sub = round(step_s / plant_dt_s)
        if abs(self.n_sub * plant_dt_s - step_s) > 1e-12:
            raise ValueError(f"step_s = {step_s}: must be a whole number of plant steps")
        self.initial_yaw_rad = initial_yaw_rad
        eff = np.asarray(self.faults.motor_efficiency, float)
        self._speed_scale = np.sqrt(eff) * vehicle.rotor_speed_max_rad_s
        self._delay_steps = round(self.faults.sensor_delay_s / step_s)
        self.reset()

    def reset(self) -> None:
        ss = np.random.SeedSequence(self.seed)
        s_sensors, s_wind = ss.spawn(2)
        h = 0.5 * self.initial_yaw_rad
        self.quad.reset(q_ned_frd=[math.cos(h), 0.0, 0.0, math.sin(h)])
        self.sensors.reset(np.random.default_rng(s_sensors))
        if self.wind is not None:
            self.wind.reset(np.random.default_rng(s_wind))
        self.n = 0
        self.rotor_cmd = np.zeros(4)
        self.wind_ned = np.zeros(3)
        self.armed = False
        self._imu_fifo: deque[ImuReading] = deque()

    @property
    def t_s(self) -> float:
        return self.n * self.step_s

    @property
    def time_us(self) -> int:
        # PX4's lockstep clock must never read 0 (its "not set" value): step 0 is 1 step in.
        return (self.n + 1) * round(self.step_s * 1e6)

    def motor_speed_cmd(self, controls: np.ndarray, armed: bool) -> np.ndarray:
        """Rotor speed commands (rad/s) for PX4's normalised motor outputs."""
        if not armed:
            return np.zeros(4)
        u = np.clip(np.nan_to_num(np.asarray(controls[:4], float), nan=0.0), 0.0, 1.0)
        return u * self._speed_scale

    def set_controls(self, controls: np.ndarray, mode: int) -> None:
        self.armed = bool(mode & MAV_MODE_FLAG_SAFETY_ARMED)
        self.rotor_cmd = self.motor_speed_cmd(controls, self.armed)

    def sample(self) -> HilStep:
        """The sensors of the current state (what PX4 reads at `time_us`)."""
        q = self.quad
        f = q.specific_force_frd(self.wind_ned if self.wind is not None else None)
        imu = self.sensors.imu(q.pos_ned, q.q_ned_frd, q.omega_frd, f)
        if self._delay_steps:
            self._imu_fifo.append(imu)
            imu = (
                self._imu_fifo[0]
                if len(self._imu_fifo) <= self._delay_steps
                else self._imu_fifo.popleft()
            )
        gps = None
        if self.sensors.gps_due():
            pos = q.pos_ned
            fl = self.faults
            if (
                fl.gps_glitch_start_s >= 0
                and fl.gps_glitch_start_s
                <= self.t_s
                < fl.gps_glitch_start_s + fl.gps_glitch_duration_s
            ):
                pos = pos + np.asarray(fl.gps_glitch_offset_m, float)
            gps = self.sensors.gps(pos, q.vel_ned)
        return HilStep(self.time_us, imu, gps)

    def step(self) -> None:
        """Advance one lockstep step holding the current rotor commands."""
        q = self.quad
        if self.wind is not None:
            self.wind_ned = np.asarray(self.wind.wind_ned(self.t_s, q.pos_ned, q.vel_ned), float)
            q.step(self.rotor_cmd, self.plant_dt_s, self.n_sub, wind_ned=self.wind_ned)
        else:
            q.step(self.rotor_cmd, self.plant_dt_s, self.n_sub)
        self.n += 1

    def truth(self) -> dict[str, Any]:
        """The plant's state now (HIL_STATE_QUATERNION's content, SI)."""
        q = self.quad
        wind = self.wind_ned if self.wind is not None else None
        return {
            "pos_ned": q.pos_ned.copy(),
            "vel_ned": q.vel_ned.copy(),
            "q_ned_frd": q.q_ned_frd.copy(),
            "omega_frd": q.omega_frd.copy(),
            "accel_ned": q.accel_ned(wind),
            "airspeed_m_s": float(np.linalg.norm(q.vel_ned - self.wind_ned)),
        }
