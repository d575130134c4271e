"""What both personalities share: `Autopilot` (modes, arming, offboard / guided rules,
failsafes, the inner loops stepped each update), command results, events, setpoint
bookkeeping, the flight state with its land detector (`_Flight`) and the
SET_POSITION_TARGET_LOCAL_NED path. The position loop's acceleration -> attitude step is
`loops.acc_to_attitude`; a personality's gains and limits come from its parameter table
(`Autopilot.param_specs`, applied by `_apply_params`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import Enum
from typing import NamedTuple

import numpy as np

from hmmpc_common.quat import rot_from_quat as _rotmat
from hmmpc_common.quat import yaw_from_quat as _yaw
from hmmpc_common.vehicle import VehicleParams
from sim_bridge.autopilot.constants import (
    _MAX_RATE_SP_RAD_S,
    ACC_IGNORE,
    ATT_ATTITUDE_IGNORE,
    ATT_PITCH_RATE_IGNORE,
    ATT_ROLL_RATE_IGNORE,
    LANDED_IN_AIR,
    LANDED_LANDING,
    LANDED_ON_GROUND,
    MAV_FRAME_LOCAL_NED,
    POS_FORCE_SET,
    POS_IGNORE,
    POS_YAW_IGNORE,
    POS_YAW_RATE_IGNORE,
    PX4_FORCE_MAGIC,
    SENSOR_ACCEL,
    SENSOR_AHRS,
    SENSOR_ATTITUDE,
    SENSOR_BARO,
    SENSOR_BATTERY,
    SENSOR_GPS,
    SENSOR_GYRO,
    SENSOR_MAG,
    SENSOR_MOTORS,
    SENSOR_PREARM,
    SENSOR_RATE_CONTROL,
    SENSOR_XY,
    SENSOR_YAW,
    SENSOR_Z,
    SEV_CRITICAL,
    SEV_INFO,
    SEV_WARNING,
    VEL_IGNORE,
)
from sim_bridge.autopilot.loops import (
    AttitudeControl,
    RateControl,
    RateController,
    ThrustCurve,
    _PositionControl,
    acc_to_attitude,
)
from sim_bridge.autopilot.params import ParamSpec, ParamStore
from sim_bridge.dynamics import Mixer
from sim_bridge.sensors import Estimate


def finite(*values: float) -> bool:
    """All of ``values`` finite (the first check on any setpoint or command field)."""
    return all(math.isfinite(v) for v in values)


# --- results and events ---------------------------------------------------------------------------


@dataclass(frozen=True)
class CommandResult:
    """Outcome of a COMMAND_LONG / COMMAND_INT: MAV_RESULT plus an optional STATUSTEXT."""

    result: int
    text: str | None = None
    severity: int = SEV_WARNING
    duplicate_ack: bool = False  # PX4 v1.17 ACKs DO_SET_MODE twice
    invalid: bool = False  # a required parameter was NaN / out of range (counted as a drop)


class SetpointVerdict(Enum):
    ACCEPTED = "accepted"  # valid; counts as proof of life (applied if the mode allows)
    IGNORED = "ignored"  # valid but not applicable (e.g. ArduPilot outside GUIDED)
    INVALID = "invalid"  # NaN / out-of-range / malformed: dropped, counted, no state change


@dataclass(frozen=True)
class Event:
    """Something the autopilot tells its links: a STATUSTEXT, a PX4 event, or both.

    ``event``: the libevents name of PX4's EVENT twin (None: STATUSTEXT only);
    ``log_levels``: its (internal << 4) | external levels; ``statustext``: False for PX4
    reports that exist only as events (health checks, failsafes).
    """

    t_s: float
    severity: int
    text: str
    event: str | None = None
    log_levels: int = 0
    statustext: bool = True


@dataclass
class _Setpoint:
    """The latest accepted offboard / guided setpoint, in physical units."""

    kind: str  # "attitude" | "rates" | "position" | "velocity" | "climb_attitude"
    q_d: np.ndarray | None = None
    rates: np.ndarray | None = None  # rad/s, NaN = uncontrolled axis (PX4 ignored yaw)
    yaw_ff: float = math.nan
    thrust_n: float | None = None
    thrust_body_n: np.ndarray | None = None
    climb_rate: float | None = None  # m/s, up positive (ArduPilot thrust semantics)
    pos_ned: np.ndarray | None = None
    vel_ned: np.ndarray | None = None
    acc_ned: np.ndarray | None = None
    yaw: float | None = None
    yaw_rate: float | None = None
    raw_type_mask: int = 0
    raw_q: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)
    raw_rates: tuple[float, float, float] = (0.0, 0.0, 0.0)
    raw_thrust: float = 0.0


@dataclass
class _Demand:
    """What the inner loops are asked to do this step."""

    kind: str  # "idle" | "off" | "position" | "attitude" | "rates"
    pos: np.ndarray | None = None
    vel: np.ndarray | None = None
    acc: np.ndarray | None = None
    yaw: float | None = None
    yaw_rate: float = 0.0
    q_d: np.ndarray | None = None
    rates: np.ndarray | None = None
    yaw_ff: float = math.nan
    thrust_n: float | None = None
    climb_rate: float | None = None
    vmax_up: float = 3.0
    vmax_dn: float = 1.5


# --- the autopilot --------------------------------------------------------------------------------


@dataclass
class _Flight:
    armed: bool = False
    t_armed: float = 0.0
    in_air: bool = False
    has_taken_off: bool = False
    t_low: float | None = None  # since when the vehicle looks landed
    t_landed: float | None = None  # when it touched down after a flight
    landing: bool = False
    hold_pos: np.ndarray = field(default_factory=lambda: np.zeros(3))
    hold_yaw: float = 0.0

    def capture_hold(self, est: Estimate | None) -> None:
        """Hold where the estimate is now (position and heading)."""
        if est is not None:
            self.hold_pos = est.pos_ned.copy()
            self.hold_yaw = _yaw(est.q_ned_frd)

    def update_landed(self, t_s: float, est: Estimate) -> bool:
        """The land detector: in air once armed above 0.3 m, landed after 0.5 s low and
        still. True at the step a touchdown is detected."""
        alt = -est.pos_ned[2]
        if not self.in_air:
            if self.armed and alt > 0.3:
                self.in_air = True
                self.has_taken_off = True
                self.t_low = None
                self.t_landed = None
            return False
        looks_landed = alt < 0.15 and abs(est.vel_ned[2]) < 0.3
        if looks_landed:
            if self.t_low is None:
                self.t_low = t_s
            elif t_s - self.t_low > 0.5:
                self.in_air = False
                self.landing = False
                self.t_landed = t_s
                return True
        else:
            self.t_low = None
        return False


class AttitudeTargetIn(NamedTuple):
    """SET_ATTITUDE_TARGET as the endpoint hands it over (quaternion [w, x, y, z] NED -> FRD,
    body rates rad/s FRD, thrust 0..1, thrust_body None when not sent)."""

    type_mask: int
    q: tuple[float, ...]
    body_rates: tuple[float, ...]
    thrust: float
    thrust_body: tuple[float, float, float] | None


class Autopilot:
    """Shared flight core; personalities override the mode / arming / setpoint rules.

    Parameters
    ----------
    vehicle : the airframe (mass, thrust limits) the controllers assume.
    mixer : the plant's mixer; allocates [thrust, torques] to rotor speeds and gives the
        per-axis torque authority used to scale the normalised rate-loop output.
    boot_time_s : simulated seconds until the estimator is "converged" (health bits, home,
        arming allowed). PX4 v1.17 SITL: ~4.5 s.
    rate_controller : replaces the PX4-style PID (anything with `RateController`'s methods).
    """

    personality = "base"  # the name of its `sim_bridge.personality` entry
    autopilot_type = 0
    force_magic = PX4_FORCE_MAGIC
    param_encoding = "bytewise"  # `ParamStore`'s: how int parameters travel

    def __init__(
        self,
        vehicle: VehicleParams,
        mixer: Mixer,
        *,
        boot_time_s: float = 4.5,
        rate_controller: RateController | None = None,
    ) -> None:
        self.vehicle = vehicle
        self.mixer = mixer
        self.boot_time_s = boot_time_s
        hover = vehicle.weight_n / vehicle.max_thrust_n
        self.params = ParamStore(self.param_specs(vehicle, hover), self.param_encoding)
        self.thrust_map = ThrustCurve(vehicle.max_thrust_n)
        self.att_ctrl = AttitudeControl()
        self.rate_ctrl: RateController = rate_controller or RateControl()
        self.pos_ctrl = _PositionControl()
        self.tau_max = mixer.torque_limits_nm(vehicle.weight_n)
        self.events: list[Event] = []
        self.flight = _Flight()
        self.setpoint: _Setpoint | None = None
        self.last_sp_t = -math.inf
        self.home_ned = np.zeros(3)
        self.home_valid = False
        self.last_gcs_heartbeat_t = -math.inf
        self._omega_prev: np.ndarray | None = None
        self._ang_accel = np.zeros(3)
        self.dgyro_cutoff_hz = 30.0
        self._att_target: tuple[int, np.ndarray, np.ndarray, float] = (
            0,
            np.array([1.0, 0.0, 0.0, 0.0]),
            np.zeros(3),
            0.0,
        )
        self._last_est: Estimate | None = None
        self._ready_announced = False
        self._idle_since: float | None = None
        self._dt = 0.004
        self._mode_t = 0.0
        # Limits of the position loop (`_apply_params` sets them from the personality's).
        self.vmax_xy_m_s = 5.0
        self.tilt_max_rad = math.radians(45.0)
        # Any parameter change re-derives every gain and limit (the tables are small).
        self.params.listeners.append(lambda name, value: self._apply_params())
        self._apply_params()

    # -- hooks for personalities ----------------------------------------------------------------
    @classmethod
    def param_specs(cls, vehicle: VehicleParams, hover: float) -> list[ParamSpec]:
        """The parameter table, in PARAM protocol order (``hover``: the hover thrust 0..1
        the hover-thrust parameters default to)."""
        raise NotImplementedError

    def _apply_params(self) -> None:
        """Set gains and limits from `params` (at boot and on every change)."""
        raise NotImplementedError

    def heartbeat(self, t_s: float) -> tuple[int, int, int, int, int]:
        """(type, autopilot, base_mode, custom_mode, system_status)."""
        raise NotImplementedError

    def arming_check(self, t_s: float) -> str | None:
        """None if arming would be accepted now, else the denial text."""
        raise NotImplementedError

    def _supervise(self, t_s: float, est: Estimate) -> None:
        raise NotImplementedError

    def _demand(self, t_s: float, est: Estimate) -> _Demand:
        raise NotImplementedError

    def command(self, t_s: float, command: int, p: tuple[float, ...]) -> CommandResult | None:
        """Handle an autopilot command (None: not an autopilot command, endpoint decides)."""
        raise NotImplementedError

    def set_attitude_target(
        self,
        t_s: float,
        type_mask: int,
        q: tuple[float, float, float, float],
        body_rates: tuple[float, float, float],
        thrust: float,
        thrust_body: tuple[float, float, float] | None = None,
    ) -> tuple[SetpointVerdict, str]:
        """SET_ATTITUDE_TARGET's fields (thrust_body: the MAVLink extension, None when the
        sender left it out): the personality's verdict (`_attitude_target`)."""
        return self._attitude_target(
            t_s, AttitudeTargetIn(type_mask, tuple(q), tuple(body_rates), thrust, thrust_body)
        )

    def _attitude_target(self, t_s: float, m: AttitudeTargetIn) -> tuple[SetpointVerdict, str]:
        raise NotImplementedError

    # -- shared API --------------------------------------------------------------------------------
    def emit(
        self,
        t_s: float,
        text: str,
        severity: int = SEV_INFO,
        *,
        event: str | None = None,
        log_levels: int = 0,
        statustext: bool = True,
    ) -> None:
        self.events.append(Event(t_s, severity, text, event, log_levels, statustext))

    def _reject(self, t_s: float, result: int, text: str) -> CommandResult:
        """A refused command: the ACK result plus the STATUSTEXT event explaining it."""
        self.emit(t_s, text, SEV_CRITICAL)
        return CommandResult(result, text, SEV_CRITICAL)

    def drain_events(self) -> list[Event]:
        out, self.events = self.events, []
        return out

    @property
    def armed(self) -> bool:
        return self.flight.armed

    def booted(self, t_s: float) -> bool:
        return t_s >= self.boot_time_s

    def local_position_valid(self, t_s: float) -> bool:
        """Whether LOCAL_POSITION_NED / ODOMETRY are sent (PX4: always, from boot)."""
        return True

    def _ready_texts(self) -> tuple[str, ...]:
        """STATUSTEXTs when the estimator has converged (position valid, armable)."""
        return ()

    def gcs_heartbeat(self, t_s: float) -> None:
        self.last_gcs_heartbeat_t = t_s

    def landed_state(self) -> int:
        f = self.flight
        if not f.in_air:
            return LANDED_ON_GROUND
        if f.landing:
            return LANDED_LANDING
        return LANDED_IN_AIR

    def sys_status_sensors(self, t_s: float) -> tuple[int, int, int]:
        """(present, enabled, health) SYS_STATUS bitmasks with MAVSDK's health bits."""
        base = SENSOR_GYRO | SENSOR_ACCEL | SENSOR_MAG | SENSOR_BARO | SENSOR_AHRS
        ctrl = SENSOR_RATE_CONTROL | SENSOR_ATTITUDE | SENSOR_YAW | SENSOR_Z | SENSOR_XY
        present = base | SENSOR_GPS | ctrl | SENSOR_MOTORS | SENSOR_BATTERY | SENSOR_PREARM
        enabled = present
        health = base | ctrl | SENSOR_MOTORS | SENSOR_BATTERY
        if self.booted(t_s):
            health |= SENSOR_GPS
        if self.arming_check(t_s) is None or self.flight.armed:
            health |= SENSOR_PREARM
        return present, enabled, health

    def attitude_target(self) -> tuple[int, np.ndarray, np.ndarray, float]:
        """What the attitude loop is tracking: (type_mask, q, body_rates, thrust 0..1)."""
        return self._att_target

    def reset(self, t_s: float, est: Estimate) -> None:
        self.flight = _Flight(hold_pos=est.pos_ned.copy(), hold_yaw=_yaw(est.q_ned_frd))
        self.home_ned = est.pos_ned.copy()
        self.home_valid = False
        self.setpoint = None
        self.last_sp_t = -math.inf
        self._omega_prev = None
        self._idle_since = None
        self.rate_ctrl.reset()
        self.pos_ctrl.reset()

    # -- arming helpers ----------------------------------------------------------------------------
    def _arm(
        self, t_s: float, est: Estimate | None, text: str = "Armed by external command"
    ) -> None:
        f = self.flight
        f.armed = True
        f.t_armed = t_s
        f.has_taken_off = False
        f.t_landed = None
        self.rate_ctrl.reset()
        self.pos_ctrl.reset()
        if est is not None:
            # Home is set on arming, as both autopilots do.
            self.home_ned = est.pos_ned.copy()
            f.hold_pos = est.pos_ned.copy()
            f.hold_yaw = _yaw(est.q_ned_frd)
        self.emit(t_s, text, SEV_INFO)

    def _disarm(self, t_s: float, why: str) -> None:
        if not self.flight.armed:
            return
        self.flight.armed = False
        self.flight.landing = False
        self.rate_ctrl.reset()
        self.pos_ctrl.reset()
        self.emit(t_s, why, SEV_INFO)
        self._on_disarmed(t_s)

    def _on_disarmed(self, t_s: float) -> None:
        """Personality hook: clear failsafes etc."""

    # -- the loop ----------------------------------------------------------------------------------
    def update(self, t_s: float, dt_s: float, est: Estimate) -> np.ndarray:
        """One inner-loop step: supervise, run the active mode's controllers, mix.

        Returns rotor speed commands (rad/s, shape (4,)).
        """
        self._last_est = est
        self._dt = dt_s
        if self.booted(t_s) and not self.home_valid:
            self.home_valid = True
            self.home_ned = est.pos_ned.copy()
        if self.booted(t_s) and not self._ready_announced:
            self._ready_announced = True
            for text in self._ready_texts():
                self.emit(t_s, text, SEV_INFO)
        # Angular acceleration for the D term: the unfiltered gyro differentiated, then
        # low-passed (PX4: IMU_DGYRO_CUTOFF, first order).
        gyro = est.omega_frd if est.omega_raw_frd is None else est.omega_raw_frd
        if self._omega_prev is not None and dt_s > 0.0:
            raw = (gyro - self._omega_prev) / dt_s
            a = dt_s / (dt_s + 1.0 / (2.0 * math.pi * self.dgyro_cutoff_hz))
            self._ang_accel = self._ang_accel + a * (raw - self._ang_accel)
        self._omega_prev = np.array(gyro, float)

        if self.flight.update_landed(t_s, est):
            self.emit(t_s, "Landing detected", SEV_INFO)
        self._supervise(t_s, est)
        if not self.flight.armed:
            self._att_target = (0, est.q_ned_frd.copy(), np.zeros(3), 0.0)
            return np.zeros(4)
        demand = self._demand(t_s, est)
        return self._control(t_s, dt_s, est, demand)

    def _control(self, t_s: float, dt_s: float, est: Estimate, d: _Demand) -> np.ndarray:
        veh = self.vehicle
        landed = not self.flight.in_air
        if d.kind == "off":
            return np.zeros(4)
        self._idle_since = (
            (self._idle_since if self._idle_since is not None else t_s)
            if (d.kind == "idle")
            else None
        )
        if d.kind == "idle":
            self._att_target = (0, est.q_ned_frd.copy(), np.zeros(3), 0.05)
            return self.mixer.allocate(0.05 * self.thrust_map.max_thrust_n, np.zeros(3))
        q = est.q_ned_frd
        if d.kind == "position" or (d.kind == "attitude" and d.climb_rate is not None):
            if d.kind == "position":
                vmax_xy = self.vmax_xy_m_s
                acc = self.pos_ctrl.update(
                    est, d.pos, d.vel, d.acc, dt_s, vmax_xy, d.vmax_up, d.vmax_dn, landed
                )
                yaw = self.flight.hold_yaw if d.yaw is None else d.yaw
                q_d, thrust_n = acc_to_attitude(veh, acc, yaw, self.tilt_max_rad)
                yaw_ff = d.yaw_rate
            else:
                # Climb-rate thrust: the attitude comes from the client, the collective from
                # a vertical velocity loop (ArduPilot's default SET_ATTITUDE_TARGET meaning).
                vel = np.array([est.vel_ned[0], est.vel_ned[1], -float(d.climb_rate)])
                acc = self.pos_ctrl.update(
                    est, None, vel, None, dt_s, 1e9, d.vmax_up, d.vmax_dn, landed
                )
                assert d.q_d is not None
                q_d = d.q_d
                tilt_cos = max(0.5, _rotmat(q)[2, 2])
                thrust_n = veh.mass_kg * (veh.gravity_m_s2 - acc[2]) / tilt_cos
                yaw_ff = d.yaw_ff
            if (
                landed
                and d.kind == "position"
                and (d.pos is None or d.pos[2] > -0.2 + est.pos_ned[2])
            ):
                # Target on or below the ground: stay spooled at idle, do not push into it.
                if d.vel is None or d.vel[2] >= 0.0:
                    self.pos_ctrl.reset()
                    self._att_target = (0, est.q_ned_frd.copy(), np.zeros(3), 0.05)
                    return self.mixer.allocate(0.05 * self.thrust_map.max_thrust_n, np.zeros(3))
            rate_sp = self.att_ctrl.update(q, q_d, yaw_ff)
            if d.kind == "attitude" and d.rates is not None:
                rate_sp = rate_sp + d.rates
            mask = ATT_ROLL_RATE_IGNORE | ATT_PITCH_RATE_IGNORE
        elif d.kind == "attitude":
            assert d.q_d is not None
            q_d = d.q_d
            rate_sp = self.att_ctrl.update(q, q_d, d.yaw_ff)
            if d.rates is not None:
                rate_sp = rate_sp + d.rates
            thrust_n = float(d.thrust_n or 0.0)
            mask = ATT_ROLL_RATE_IGNORE | ATT_PITCH_RATE_IGNORE
        else:  # rates
            assert d.rates is not None
            rate_sp = np.array(d.rates, float)
            q_d = q.copy()
            thrust_n = float(d.thrust_n or 0.0)
            mask = ATT_ATTITUDE_IGNORE
        thrust_n = min(max(thrust_n, 0.0), self.thrust_map.max_thrust_n)
        rate = est.omega_frd
        uncontrolled = ~np.isfinite(rate_sp)
        rate_sp_f = np.where(uncontrolled, rate, rate_sp)
        u = self.rate_ctrl.update(rate, rate_sp_f, self._ang_accel, dt_s, landed)
        u = np.where(uncontrolled, 0.0, u)
        tau = u * self.tau_max
        rates_tm = np.where(uncontrolled, 0.0, rate_sp)
        self._att_target = (mask, q_d, rates_tm, self.thrust_map.to_norm(thrust_n))
        return self.mixer.allocate(thrust_n, tau)

    # Hooks of the setpoint path that differ by personality (SET_POSITION_TARGET_LOCAL_NED).
    def set_position_target_local_ned(
        self,
        t_s: float,
        type_mask: int,
        frame: int,
        pos: tuple[float, float, float],
        vel: tuple[float, float, float],
        acc: tuple[float, float, float],
        yaw: float,
        yaw_rate: float,
    ) -> tuple[SetpointVerdict, str]:
        """SET_POSITION_TARGET_LOCAL_NED (both personalities): position and/or velocity;
        the personality decides acceptance (`_accepts_position_target`) and what an
        accepted setpoint means to it (`_on_setpoint_accepted`)."""
        if frame != MAV_FRAME_LOCAL_NED:
            return SetpointVerdict.INVALID, f"frame {frame} not supported (only LOCAL_NED)"
        use_pos = (type_mask & POS_IGNORE) == 0
        use_vel = (type_mask & VEL_IGNORE) == 0
        use_acc = (type_mask & ACC_IGNORE) == 0 and not type_mask & POS_FORCE_SET
        if not (use_pos or use_vel):
            return SetpointVerdict.INVALID, "position and velocity both ignored (unsupported)"
        sp = _Setpoint(kind="position" if use_pos else "velocity", raw_type_mask=type_mask)
        if use_pos:
            if not finite(*pos) or max(abs(v) for v in pos) > 1.0e4:
                return SetpointVerdict.INVALID, "position out of range"
            sp.pos_ned = np.array(pos, float)
        if use_vel:
            if not finite(*vel) or max(abs(v) for v in vel) > 50.0:
                return SetpointVerdict.INVALID, "velocity out of range"
            sp.vel_ned = np.array(vel, float)
        if use_acc:
            if not finite(*acc) or max(abs(v) for v in acc) > 50.0:
                return SetpointVerdict.INVALID, "acceleration out of range"
            sp.acc_ned = np.array(acc, float)
        if not type_mask & POS_YAW_IGNORE:
            if not finite(yaw):
                return SetpointVerdict.INVALID, "yaw not finite"
            sp.yaw = float(yaw)
        if not type_mask & POS_YAW_RATE_IGNORE:
            if not finite(yaw_rate) or abs(yaw_rate) > _MAX_RATE_SP_RAD_S:
                return SetpointVerdict.INVALID, "yaw rate out of range"
            sp.yaw_rate = float(yaw_rate)
        if not self._accepts_position_target():
            return SetpointVerdict.IGNORED, "not in GUIDED"
        self.setpoint = sp
        self._on_setpoint_accepted(t_s)
        return SetpointVerdict.ACCEPTED, ""

    def _accepts_position_target(self) -> bool:
        return True

    def _on_setpoint_accepted(self, t_s: float) -> None:
        self.last_sp_t = t_s


def climb_attitude_demand(sp: _Setpoint, up: float, dn: float) -> _Demand:
    """An attitude (and rates) with a climb-rate command instead of thrust (ArduCopter)."""
    return _Demand(
        "attitude", q_d=sp.q_d, rates=sp.rates, climb_rate=sp.climb_rate, vmax_up=up, vmax_dn=dn
    )


def _setpoint_demand(sp: _Setpoint, up: float, dn: float) -> _Demand:
    if sp.kind == "attitude":
        return _Demand(
            "attitude", q_d=sp.q_d, yaw_ff=sp.yaw_ff, thrust_n=sp.thrust_n, rates=sp.rates
        )
    if sp.kind == "climb_attitude":
        return climb_attitude_demand(sp, up, dn)
    if sp.kind == "rates":
        return _Demand("rates", rates=sp.rates, thrust_n=sp.thrust_n)
    return _Demand(
        "position",
        pos=sp.pos_ned,
        vel=sp.vel_ned,
        acc=sp.acc_ned,
        yaw=sp.yaw,
        yaw_rate=sp.yaw_rate or 0.0,
        vmax_up=up,
        vmax_dn=dn,
    )
