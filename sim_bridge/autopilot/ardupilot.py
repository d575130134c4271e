"""The ArduCopter 4.7 personality (its rules: the package docstring).

Body rates in GUIDED run through ArduCopter's own loops, not the shared PX4-style ones: its
attitude controller's rate input (`loops.ArduAttitudeControl`), AC_PID's rate PID
(`loops.ArduRateControl`) and AP_MotorsMatrix's torque scale, in ArduCopter's loop order;
their parameters (ATC_*) are in the parameter table. Attitude setpoints and the position
modes keep the shared angle loop with ArduCopter's ATC_ANG_*_P gains, on the same rate PID.
"""

from __future__ import annotations

import math

import numpy as np

from hmmpc_common.quat import quat_from_euler as _quat_from_euler
from hmmpc_common.quat import rot_from_quat as _rotmat
from hmmpc_common.quat import yaw_from_quat as _yaw
from hmmpc_common.vehicle import VehicleParams
from sim_bridge.autopilot.base import (
    AttitudeTargetIn,
    Autopilot,
    CommandResult,
    SetpointVerdict,
    _Demand,
    _Setpoint,
    _setpoint_demand,
    finite,
)
from sim_bridge.autopilot.constants import (
    ARDUPILOT_FORCE_ARM_MAGIC,
    ATT_ATTITUDE_IGNORE,
    ATT_PITCH_RATE_IGNORE,
    ATT_ROLL_RATE_IGNORE,
    ATT_THROTTLE_IGNORE,
    ATT_YAW_RATE_IGNORE,
    CMD_COMPONENT_ARM_DISARM,
    CMD_DO_SET_MODE,
    CMD_NAV_LAND,
    CMD_NAV_RETURN_TO_LAUNCH,
    CMD_NAV_TAKEOFF,
    FLAG_CUSTOM_MODE_ENABLED,
    FLAG_GUIDED_ENABLED,
    FLAG_SAFETY_ARMED,
    FLAG_STABILIZE_ENABLED,
    MAV_AUTOPILOT_ARDUPILOTMEGA,
    MAV_RESULT_ACCEPTED,
    MAV_RESULT_DENIED,
    MAV_RESULT_FAILED,
    MAV_RESULT_UNSUPPORTED,
    MAV_STATE_ACTIVE,
    MAV_STATE_BOOT,
    MAV_STATE_STANDBY,
    MAV_TYPE_QUADROTOR,
    PX4_FORCE_MAGIC,
    SEV_CRITICAL,
    SEV_INFO,
    SEV_WARNING,
)
from sim_bridge.autopilot.loops import (
    ArduAttitudeControl,
    ArduRateControl,
    RateControl,
    ThrustCurve,
    ardupilot_torque_per_unit,
)
from sim_bridge.autopilot.modes import CopterMode
from sim_bridge.autopilot.params import ParamSpec, _ardupilot_params
from sim_bridge.autopilot.px4 import _MAX_RATE_SP_RAD_S
from sim_bridge.dynamics import Mixer
from sim_bridge.sensors import Estimate

# ==================================================================================================
# ArduCopter
# ==================================================================================================

_COPTER_ARMABLE = {CopterMode.GUIDED, CopterMode.GUIDED_NOGPS, CopterMode.LOITER}
# Modes whose requires_GPS() is true (ArduCopter mode.h): Copter::set_mode refuses them
# until position_ok() (EKF origin set, absolute position valid). GUIDED_NOGPS, LAND,
# STABILIZE and ALT_HOLD do not need it.
_COPTER_NEEDS_POSITION = {CopterMode.GUIDED, CopterMode.LOITER, CopterMode.BRAKE, CopterMode.RTL}


def _loop_params() -> list[ParamSpec]:
    """The attitude / rate loop parameters ArduCopter 4.7's loops are modelled with (defaults
    and ranges: AC_AttitudeControl.cpp, AC_AttitudeControl_Multi.h, AC_PID's tables)."""
    specs = [
        ParamSpec("ATC_ACCEL_R_MAX", 110000.0, 0.0, 180000.0, unit="cdeg/s^2"),
        ParamSpec("ATC_ACCEL_P_MAX", 110000.0, 0.0, 180000.0, unit="cdeg/s^2"),
        ParamSpec("ATC_ACCEL_Y_MAX", 27000.0, 0.0, 72000.0, unit="cdeg/s^2"),
        ParamSpec("ATC_RATE_FF_ENAB", 1, 0, 1, True, doc="body-rate feed-forward"),
        ParamSpec("ATC_RATE_R_MAX", 0.0, 0.0, 1080.0, unit="deg/s", doc="0: no limit"),
        ParamSpec("ATC_RATE_P_MAX", 0.0, 0.0, 1080.0, unit="deg/s", doc="0: no limit"),
        ParamSpec("ATC_RATE_Y_MAX", 0.0, 0.0, 1080.0, unit="deg/s", doc="0: no limit"),
        ParamSpec("ATC_ANGLE_BOOST", 1, 0, 1, True, doc="throttle / cos(tilt)"),
    ]
    for ax, flte in (("RLL", 0.0), ("PIT", 0.0), ("YAW", 2.5)):
        specs += [
            ParamSpec(f"ATC_RAT_{ax}_FF", 0.0, 0.0, 0.5),
            ParamSpec(f"ATC_RAT_{ax}_FLTT", 20.0, 0.0, 100.0, unit="Hz", doc="target low-pass"),
            ParamSpec(f"ATC_RAT_{ax}_FLTE", flte, 0.0, 100.0, unit="Hz", doc="error low-pass"),
            ParamSpec(f"ATC_RAT_{ax}_FLTD", 20.0, 0.0, 100.0, unit="Hz", doc="D low-pass"),
        ]
    return specs


class ArduCopterAutopilot(Autopilot):
    """ArduCopter 4.7 personality (GUIDED / GUIDED_NOGPS offboard)."""

    personality = "ardupilot"
    autopilot_type = MAV_AUTOPILOT_ARDUPILOTMEGA
    force_magic = ARDUPILOT_FORCE_ARM_MAGIC
    param_encoding = "c_cast"

    def __init__(self, vehicle: VehicleParams, mixer: Mixer, **kw: object) -> None:
        self.mode = CopterMode.STABILIZE
        self._guided_timed_out = False
        self._takeoff_target: float | None = None
        self._aligned_announced = False
        # ArduCopter's own loops for body-rate input (see `_control`); an injected rate
        # controller replaces the PID as in the PX4 personality.
        self.att_ap = ArduAttitudeControl()
        self._ap_active = False
        # One loop of ArduCopter's order (see `_control`): the rates and thrust received,
        # and the rate target and throttle its attitude controller computed, last loop.
        self._ap_rates_in = np.zeros(3)
        self._ap_target = np.zeros(3)
        self._ap_thrust = 0.0
        kw["rate_controller"] = kw.get("rate_controller") or ArduRateControl()
        super().__init__(vehicle, mixer, **kw)  # type: ignore[arg-type]
        # A unit of ArduCopter's roll / pitch / yaw output is a motor-thrust change, not
        # hover's symmetric authority (AP_MotorsMatrix's factors).
        self.tau_max = ardupilot_torque_per_unit(mixer.matrix, mixer.w2_max)

    def _ahrs_ready_t(self) -> float:
        return min(self.boot_time_s, 2.0)

    def position_ok(self, t_s: float) -> bool:
        """EKF origin set and absolute position valid (ArduCopter's position_ok())."""
        return self.booted(t_s)

    def local_position_valid(self, t_s: float) -> bool:
        # GCS_MAVLINK::send_local_position sends nothing without the EKF origin.
        return self.position_ok(t_s)

    def _ready_texts(self) -> tuple[str, ...]:
        # What ArduCopter 4.x SITL says once GPS and the EKF origin are in (no PX4-style
        # "Ready for takeoff"; "pre-arm good" is MAVProxy's own text, not the autopilot's).
        return ("EKF3 IMU0 origin set", "EKF3 IMU0 is using GPS")

    def update(self, t_s: float, dt_s: float, est: Estimate) -> np.ndarray:
        if not self._aligned_announced and t_s >= self._ahrs_ready_t():
            self._aligned_announced = True
            self.emit(t_s, "EKF3 IMU0 tilt alignment complete", SEV_INFO)
        return super().update(t_s, dt_s, est)

    @classmethod
    def param_specs(cls, vehicle: VehicleParams, hover: float) -> list[ParamSpec]:
        return _ardupilot_params(vehicle, hover) + _loop_params()

    def reset(self, t_s: float, est: Estimate) -> None:
        super().reset(t_s, est)
        self.mode = CopterMode.STABILIZE
        self._guided_timed_out = False
        self._takeoff_target = None
        self._ap_active = False

    def _apply_params(self) -> None:
        p = self.params
        self.thrust_map = ThrustCurve(self.vehicle.max_thrust_n, max(0.0, p["MOT_THST_EXPO"]))
        self.att_ctrl.gain = np.array([p["ATC_ANG_RLL_P"], p["ATC_ANG_PIT_P"], p["ATC_ANG_YAW_P"]])
        self.att_ctrl.yaw_weight = 1.0
        rc = self.rate_ctrl
        if isinstance(rc, RateControl):
            rc.p = np.array([p["ATC_RAT_RLL_P"], p["ATC_RAT_PIT_P"], p["ATC_RAT_YAW_P"]])
            rc.i = np.array([p["ATC_RAT_RLL_I"], p["ATC_RAT_PIT_I"], p["ATC_RAT_YAW_I"]])
            rc.d = np.array([p["ATC_RAT_RLL_D"], p["ATC_RAT_PIT_D"], p["ATC_RAT_YAW_D"]])
            rc.int_lim = np.array(
                [p["ATC_RAT_RLL_IMAX"], p["ATC_RAT_PIT_IMAX"], p["ATC_RAT_YAW_IMAX"]]
            )
        if isinstance(rc, ArduRateControl):
            axes = ("RLL", "PIT", "YAW")
            rc.p = np.array([p[f"ATC_RAT_{a}_P"] for a in axes])
            rc.i = np.array([p[f"ATC_RAT_{a}_I"] for a in axes])
            rc.d = np.array([p[f"ATC_RAT_{a}_D"] for a in axes])
            rc.ff = np.array([p[f"ATC_RAT_{a}_FF"] for a in axes])
            rc.int_lim = np.array([p[f"ATC_RAT_{a}_IMAX"] for a in axes])
            rc.filt_t_hz = np.array([p[f"ATC_RAT_{a}_FLTT"] for a in axes])
            rc.filt_e_hz = np.array([p[f"ATC_RAT_{a}_FLTE"] for a in axes])
            rc.filt_d_hz = np.array([p[f"ATC_RAT_{a}_FLTD"] for a in axes])
        ap = self.att_ap
        ap.angle_p = self.att_ctrl.gain.copy()
        ap.accel_max = (
            np.radians([p["ATC_ACCEL_R_MAX"], p["ATC_ACCEL_P_MAX"], p["ATC_ACCEL_Y_MAX"]]) / 100.0
        )
        ap.rate_ff = bool(p["ATC_RATE_FF_ENAB"])
        ap.rate_max = np.radians([p["ATC_RATE_R_MAX"], p["ATC_RATE_P_MAX"], p["ATC_RATE_Y_MAX"]])
        ap.yaw_rate_p = p["ATC_RAT_YAW_P"]
        self.tilt_max_rad = math.radians(p["ANGLE_MAX"] / 100.0)

    def _accepts_position_target(self) -> bool:
        return self.in_guided()  # silently ignored outside GUIDED / GUIDED_NOGPS

    def in_guided(self) -> bool:
        return self.mode in (CopterMode.GUIDED, CopterMode.GUIDED_NOGPS)

    def heartbeat(self, t_s: float) -> tuple[int, int, int, int, int]:
        base = FLAG_CUSTOM_MODE_ENABLED | FLAG_STABILIZE_ENABLED
        if self.in_guided():
            base |= FLAG_GUIDED_ENABLED
        if self.flight.armed:
            base |= FLAG_SAFETY_ARMED
            status = MAV_STATE_ACTIVE
        else:
            status = MAV_STATE_STANDBY if t_s >= 1.0 else MAV_STATE_BOOT
        return MAV_TYPE_QUADROTOR, MAV_AUTOPILOT_ARDUPILOTMEGA, base, self.mode.value, status

    def arming_check(self, t_s: float) -> str | None:
        if self.mode not in _COPTER_ARMABLE:
            if self.mode == CopterMode.STABILIZE:
                return "Arm: Throttle not calibrated / no RC in STABILIZE"
            return "Arm: Mode not armable"
        if not self.position_ok(t_s) and self.mode != CopterMode.GUIDED_NOGPS:
            return "PreArm: Need Position Estimate"
        if t_s < self._ahrs_ready_t():
            return "PreArm: AHRS not healthy"
        return None

    def command(self, t_s: float, command: int, p: tuple[float, ...]) -> CommandResult | None:
        est = self._last_est
        if command == CMD_COMPONENT_ARM_DISARM:
            if not finite(p[0]) or p[0] not in (0.0, 1.0):
                return CommandResult(MAV_RESULT_DENIED, invalid=True)
            magic = int(p[1]) if math.isfinite(p[1]) else 0
            if p[0] == 0.0:
                if self.flight.in_air and magic != PX4_FORCE_MAGIC:
                    return self._reject(t_s, MAV_RESULT_FAILED, "Disarm: vehicle in air")
                self._disarm(t_s, "Disarming motors")
                return CommandResult(MAV_RESULT_ACCEPTED)
            if self.flight.armed:
                return CommandResult(MAV_RESULT_ACCEPTED)
            why = None if magic == ARDUPILOT_FORCE_ARM_MAGIC else self.arming_check(t_s)
            if why is not None:
                self.emit(t_s, why, SEV_CRITICAL)
                return CommandResult(MAV_RESULT_FAILED, why, SEV_CRITICAL)
            self._arm(t_s, est, "Arming motors")
            return CommandResult(MAV_RESULT_ACCEPTED)
        if command == CMD_DO_SET_MODE:
            if not finite(p[0], p[1]) or not (0 <= p[0] <= 255 and 0 <= p[1] <= 255):
                return CommandResult(MAV_RESULT_DENIED, invalid=True)
            if not int(p[0]) & FLAG_CUSTOM_MODE_ENABLED:
                return CommandResult(MAV_RESULT_DENIED)
            try:
                mode = CopterMode(int(p[1]))
            except ValueError:
                return self._reject(t_s, MAV_RESULT_UNSUPPORTED, "Mode change failed: unsupported")
            return self._set_mode(t_s, mode)
        if command == CMD_NAV_TAKEOFF:
            if not self.in_guided() or not self.flight.armed or self.flight.in_air:
                return self._reject(
                    t_s, MAV_RESULT_FAILED, "Takeoff: not armed in GUIDED on ground"
                )
            alt = p[6] if math.isfinite(p[6]) and 0.5 <= p[6] <= 1000.0 else 2.5
            self._takeoff_target = alt
            self.setpoint = None
            return CommandResult(MAV_RESULT_ACCEPTED)
        if command == CMD_NAV_LAND:
            return self._set_mode(t_s, CopterMode.LAND)
        if command == CMD_NAV_RETURN_TO_LAUNCH:
            return self._set_mode(t_s, CopterMode.RTL)
        return None

    def _set_mode(self, t_s: float, mode: CopterMode) -> CommandResult:
        if mode == CopterMode.STABILIZE and self.flight.armed:
            return self._reject(t_s, MAV_RESULT_FAILED, "Mode change failed: no RC for STABILIZE")
        if mode in _COPTER_NEEDS_POSITION and not self.position_ok(t_s):
            # Copter::mode_change_failed: a WARNING STATUSTEXT; the ACK is FAILED.
            text = f"Mode change to {mode.name} failed: requires position"
            self.emit(t_s, text, SEV_WARNING)
            return CommandResult(MAV_RESULT_FAILED, text, SEV_WARNING)
        if mode != self.mode:
            self.emit(t_s, f"Mode {mode.name}", SEV_INFO)
        self.mode = mode
        self.flight.capture_hold(self._last_est)
        self.setpoint = None
        self._guided_timed_out = False
        self._takeoff_target = None
        if mode == CopterMode.LAND and self.flight.in_air:
            self.flight.landing = True
        return CommandResult(MAV_RESULT_ACCEPTED)

    def _attitude_target(self, t_s: float, m: AttitudeTargetIn) -> tuple[SetpointVerdict, str]:
        type_mask, q, body_rates, thrust, _ = m  # ArduCopter does not read thrust_body
        # Field validity first: a NaN packet is dropped and counted in any mode.
        if not finite(*q, *body_rates) or not finite(thrust):
            return SetpointVerdict.INVALID, "non-finite field"
        if not self.in_guided():
            return SetpointVerdict.IGNORED, "SET_ATTITUDE_TARGET outside GUIDED is ignored"
        if type_mask & ATT_THROTTLE_IGNORE:
            return SetpointVerdict.IGNORED, "throttle ignored: rejected by ArduCopter"
        sp = _Setpoint(kind="climb_attitude", raw_type_mask=type_mask)
        sp.raw_q, sp.raw_rates, sp.raw_thrust = tuple(q), tuple(body_rates), thrust  # type: ignore[assignment]
        if type_mask & ATT_ATTITUDE_IGNORE:
            sp.q_d = None
        else:
            qa = np.array(q, float)
            if abs(float(qa @ qa) - 1.0) >= 1e-3:
                return SetpointVerdict.INVALID, "quaternion not unit length"
            sp.q_d = qa
        ign = type_mask & (ATT_ROLL_RATE_IGNORE | ATT_PITCH_RATE_IGNORE | ATT_YAW_RATE_IGNORE)
        if ign == 0:
            if max(abs(v) for v in body_rates) > _MAX_RATE_SP_RAD_S:
                return SetpointVerdict.INVALID, "body rate out of range"
            sp.rates = np.array(body_rates, float)
        elif ign != 7:
            return SetpointVerdict.INVALID, "partial rate mask rejected by ArduCopter"
        if sp.q_d is None and sp.rates is None:
            return SetpointVerdict.INVALID, "neither attitude nor rates given"
        if self.params["GUID_OPTIONS"] and int(self.params["GUID_OPTIONS"]) & 8:
            if not -1.0 <= thrust <= 1.0:
                return SetpointVerdict.INVALID, f"thrust {thrust!r} out of [-1, 1]"
            sp.kind = "attitude" if sp.q_d is not None else "rates"
            sp.thrust_n = self.thrust_map.to_newtons(max(0.0, thrust))
        else:
            if not -1.0 <= thrust <= 1.0:
                return SetpointVerdict.INVALID, f"thrust {thrust!r} out of range"
            th = min(max(thrust, 0.0), 1.0)
            up = self.params["WPNAV_SPEED_UP"] / 100.0
            dn = self.params["WPNAV_SPEED_DN"] / 100.0
            sp.climb_rate = (th - 0.5) * 2.0 * (up if th > 0.5 else dn)
            if sp.q_d is None:
                # Rates with a climb rate: integrate the rates into an attitude target.
                est = self._last_est
                sp.q_d = est.q_ned_frd.copy() if est is not None else np.array([1.0, 0, 0, 0])
                sp.kind = "climb_rates"
        self.setpoint = sp
        self.last_sp_t = t_s
        self._guided_timed_out = False
        self._takeoff_target = None
        return SetpointVerdict.ACCEPTED, ""

    def _on_setpoint_accepted(self, t_s: float) -> None:
        super()._on_setpoint_accepted(t_s)
        self._takeoff_target = None  # a position target replaces the take-off's

    def _supervise(self, t_s: float, est: Estimate) -> None:
        f = self.flight
        if not f.armed:
            return
        delay = self.params["DISARM_DELAY"]
        if delay > 0 and not f.in_air and self._idle_since is not None:
            # Auto-disarm after DISARM_DELAY on the ground at idle throttle.
            if t_s - self._idle_since > delay:
                self._disarm(t_s, "Disarming motors (auto disarm)")
                return
        if f.has_taken_off and not f.in_air and f.t_landed is not None:
            if self.mode in (CopterMode.LAND, CopterMode.RTL) and t_s - f.t_landed > 1.0:
                self._disarm(t_s, "Land complete: disarming")
                return
        sp = self.setpoint
        if (
            self.in_guided()
            and sp is not None
            and sp.kind in ("climb_attitude", "climb_rates", "attitude", "rates")
            and not self._guided_timed_out
            and t_s - self.last_sp_t > self.params["GUID_TIMEOUT"]
        ):
            # GUID_TIMEOUT: level out and hold altitude, stay in GUIDED (no mode failsafe).
            self._guided_timed_out = True
            self.emit(t_s, "Guided: attitude target timed out, levelling", SEV_WARNING)

    def _demand(self, t_s: float, est: Estimate) -> _Demand:
        f = self.flight
        p = self.params
        up, dn = p["WPNAV_SPEED_UP"] / 100.0, p["WPNAV_SPEED_DN"] / 100.0
        if self.mode == CopterMode.LAND or self.mode == CopterMode.RTL:
            if self.mode == CopterMode.RTL:
                home = self.home_ned
                if math.hypot(*(est.pos_ned[:2] - home[:2])) > 2.0:
                    alt = max(-est.pos_ned[2], p["RTL_ALT"] / 100.0)
                    return _Demand(
                        "position", pos=np.array([home[0], home[1], home[2] - alt]), yaw=f.hold_yaw
                    )
            if not f.in_air:
                return _Demand("idle")
            f.landing = True
            v = p["LAND_SPEED"] / 100.0
            return _Demand(
                "position",
                pos=np.array([f.hold_pos[0], f.hold_pos[1], est.pos_ned[2]]),
                vel=np.array([0.0, 0.0, v]),
                yaw=f.hold_yaw,
                vmax_dn=v,
            )
        if self.mode in (CopterMode.LOITER, CopterMode.BRAKE) or (
            self.in_guided() and self.setpoint is None
        ):
            if self._takeoff_target is not None:
                target = np.array(
                    [f.hold_pos[0], f.hold_pos[1], self.home_ned[2] - self._takeoff_target]
                )
                return _Demand("position", pos=target, yaw=f.hold_yaw, vmax_up=up, vmax_dn=dn)
            if not f.in_air:
                return _Demand("idle")
            return _Demand("position", pos=f.hold_pos, yaw=f.hold_yaw, vmax_up=up, vmax_dn=dn)
        if self.in_guided() and self.setpoint is not None:
            sp = self.setpoint
            if self._guided_timed_out:
                level = _quat_from_euler(0.0, 0.0, _yaw(est.q_ned_frd))
                return _Demand("attitude", q_d=level, climb_rate=0.0, vmax_up=up, vmax_dn=dn)
            if sp.kind == "climb_rates":
                # Body rates with a climb rate: ArduCopter's rate input (`_control`), the
                # collective from the vertical velocity loop.
                return _Demand(
                    "rates", rates=sp.rates, climb_rate=sp.climb_rate, vmax_up=up, vmax_dn=dn
                )
            if sp.kind == "climb_attitude":
                if sp.climb_rate is not None and sp.climb_rate <= 0.0 and not f.in_air:
                    return _Demand("idle")
                return _setpoint_demand(sp, up, dn)
            return _setpoint_demand(sp, up, dn)
        return _Demand("idle")

    # -- ArduCopter's body-rate path -------------------------------------------------------------
    def _control(self, t_s: float, dt_s: float, est: Estimate, d: _Demand) -> np.ndarray:
        """Body rates in GUIDED run through ArduCopter's attitude controller
        (`ArduAttitudeControl`: acceleration-limited into an attitude target, which the angle
        P loop plus rate feed-forward follows) before the rate PID; every other demand is the
        shared path's (PX4-style angle loop with ArduCopter's gains)."""
        if d.kind != "rates" or d.rates is None:
            self._ap_active = False
            return super()._control(t_s, dt_s, est, d)
        q, omega = est.q_ned_frd, est.omega_frd
        landed = not self.flight.in_air
        ap = self.att_ap
        rates = np.asarray(d.rates, float)
        fresh = not self._ap_active or landed
        if fresh:
            # Entering the rate input, or on the ground (ArduCopter relaxes its attitude
            # controller while landed): the target starts at the current attitude and rates.
            ap.reset(q, omega)
            self._ap_active = True
            self._ap_rates_in = rates
        # ArduCopter's loop order: the rate PID and the motor output run first, on what the
        # flight mode's attitude controller computed the loop before; its links are read
        # after the flight mode, so a setpoint received now acts on the attitude target
        # next loop. Two loops (5 ms at 400 Hz) from a setpoint to the rate PID.
        ap.input_rate_bf(self._ap_rates_in, dt_s)
        self._ap_rates_in = rates
        target = ap.run(q, omega, dt_s)
        rate_sp = target if fresh else self._ap_target
        self._ap_target = target
        veh = self.vehicle
        if d.climb_rate is not None:
            vel = np.array([est.vel_ned[0], est.vel_ned[1], -float(d.climb_rate)])
            acc = self.pos_ctrl.update(
                est, None, vel, None, dt_s, 1e9, d.vmax_up, d.vmax_dn, landed
            )
            thrust_in = veh.mass_kg * (veh.gravity_m_s2 - acc[2]) / max(0.5, _rotmat(q)[2, 2])
        else:
            thrust_in = float(d.thrust_n or 0.0)
            if self.params["ATC_ANGLE_BOOST"]:
                # set_throttle_out(..., apply_angle_boost): throttle / cos(tilt), fading to 0
                # past 84 deg of tilt (ArduCopter's get_throttle_boosted).
                cos_tilt = float(_rotmat(q)[2, 2])
                thrust_in *= min(max(10.0 * cos_tilt, 0.0), 1.0) / min(max(cos_tilt, 0.1), 1.0)
        thrust_now = min(max(thrust_in, 0.0), self.thrust_map.max_thrust_n)
        thrust_n = thrust_now if fresh else self._ap_thrust
        self._ap_thrust = thrust_now
        u = self.rate_ctrl.update(omega, rate_sp, self._ang_accel, dt_s, landed)
        tau = u * self.tau_max
        # ArduCopter's ATTITUDE_TARGET: its attitude target and target rates, mask 0.
        self._att_target = (
            0,
            ap.q_target.copy(),
            ap.ang_vel_target.copy(),
            self.thrust_map.to_norm(float(d.thrust_n or thrust_n)),
        )
        return self.mixer.allocate(thrust_n, tau)
