"""The PX4 v1.17 personality (its rules: the package docstring)."""

from __future__ import annotations

import math

import numpy as np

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
    _HOME_ALT_M,
    _MAX_RATE_SP_RAD_S,
    ATT_ATTITUDE_IGNORE,
    ATT_PITCH_RATE_IGNORE,
    ATT_ROLL_RATE_IGNORE,
    ATT_THROTTLE_IGNORE,
    ATT_THRUST_BODY_SET,
    ATT_YAW_RATE_IGNORE,
    CMD_COMPONENT_ARM_DISARM,
    CMD_DO_SET_MODE,
    CMD_NAV_LAND,
    CMD_NAV_RETURN_TO_LAUNCH,
    CMD_NAV_TAKEOFF,
    FLAG_AUTO_ENABLED,
    FLAG_CUSTOM_MODE_ENABLED,
    FLAG_GUIDED_ENABLED,
    FLAG_SAFETY_ARMED,
    FLAG_STABILIZE_ENABLED,
    LOG_CRITICAL,
    LOG_ERROR,
    LOG_INFO,
    LOG_WARNING,
    MAV_AUTOPILOT_PX4,
    MAV_RESULT_ACCEPTED,
    MAV_RESULT_DENIED,
    MAV_RESULT_TEMPORARILY_REJECTED,
    MAV_RESULT_UNSUPPORTED,
    MAV_STATE_ACTIVE,
    MAV_STATE_CRITICAL,
    MAV_STATE_STANDBY,
    MAV_STATE_UNINIT,
    MAV_TYPE_QUADROTOR,
    PX4_FORCE_MAGIC,
    SEV_CRITICAL,
    SEV_INFO,
    SEV_WARNING,
)
from sim_bridge.autopilot.loops import RateControl, ThrustCurve, px4_torque_per_unit
from sim_bridge.autopilot.modes import (
    PX4_MAIN_ACRO,
    PX4_MAIN_ALTCTL,
    PX4_MAIN_AUTO,
    PX4_MAIN_MANUAL,
    PX4_MAIN_OFFBOARD,
    PX4_MAIN_POSCTL,
    PX4_MAIN_STABILIZED,
    PX4_SUB_LAND,
    PX4_SUB_LOITER,
    PX4_SUB_MISSION,
    PX4_SUB_RTL,
    PX4_SUB_TAKEOFF,
    Px4Mode,
    px4_custom_mode,
)
from sim_bridge.autopilot.params import ParamSpec, _px4_params
from sim_bridge.dynamics import Mixer
from sim_bridge.sensors import Estimate

# ==================================================================================================
# PX4
# ==================================================================================================

# Commander's health checks update a few times a second: v1.17 showed system_status 3 and
# accepted arming ~0.3 s after setpoints started.
_PX4_OFFBOARD_HEALTH_LATENCY_S = 0.3
# Observed: RTL ~1.6 s after the last setpoint with COM_OF_LOSS_T 1.0 s (failsafe state
# machine latency on top of the timeout). The vehicle holds position meanwhile.
_PX4_FAILSAFE_ACTION_DELAY_S = 0.6
_PX4_SELECTABLE = {
    px4_custom_mode(PX4_MAIN_AUTO, PX4_SUB_LOITER): Px4Mode.HOLD,
    px4_custom_mode(PX4_MAIN_AUTO, PX4_SUB_TAKEOFF): Px4Mode.TAKEOFF,
    px4_custom_mode(PX4_MAIN_AUTO, PX4_SUB_LAND): Px4Mode.LAND,
    px4_custom_mode(PX4_MAIN_AUTO, PX4_SUB_RTL): Px4Mode.RTL,
    px4_custom_mode(PX4_MAIN_OFFBOARD, 0): Px4Mode.OFFBOARD,
}


# The offboard-loss actions that end when setpoints return (the mode fallbacks; a
# termination or a disarm does not come back).
_OFFBOARD_LOSS_FAILSAFES = frozenset(
    {"offboard_loss_rtl", "offboard_loss_land", "offboard_loss_hold"}
)


class Px4Autopilot(Autopilot):
    """PX4 v1.17 multicopter personality (SITL without RC)."""

    personality = "px4"
    autopilot_type = MAV_AUTOPILOT_PX4
    force_magic = PX4_FORCE_MAGIC
    param_encoding = "bytewise"

    def __init__(self, vehicle: VehicleParams, mixer: Mixer, **kw: object) -> None:
        self.user_mode = Px4Mode.HOLD  # the mode intention
        self.nav_mode = Px4Mode.HOLD  # what runs (differs during a failsafe)
        self.failsafe: str | None = None
        self._loss_since: float | None = None
        self._stream_start_t = -math.inf
        self._rtl_phase = "climb"
        super().__init__(vehicle, mixer, **kw)  # type: ignore[arg-type]
        # PX4's normalised torque is scaled by its allocator, not by hover authority.
        self.tau_max = px4_torque_per_unit(mixer.matrix, mixer.w2_max)

    @classmethod
    def param_specs(cls, vehicle: VehicleParams, hover: float) -> list[ParamSpec]:
        return _px4_params(vehicle, hover)

    def reset(self, t_s: float, est: Estimate) -> None:
        super().reset(t_s, est)
        self.user_mode = self.nav_mode = Px4Mode.HOLD
        self.failsafe = None
        self._loss_since = None
        self._stream_start_t = -math.inf

    def _apply_params(self) -> None:
        p = self.params
        self.thrust_map = ThrustCurve(self.vehicle.max_thrust_n, p["THR_MDL_FAC"])
        self.att_ctrl.gain = np.array([p["MC_ROLL_P"], p["MC_PITCH_P"], p["MC_YAW_P"]])
        self.att_ctrl.yaw_weight = p["MC_YAW_WEIGHT"]
        self.att_ctrl.rate_limit = np.deg2rad(
            [p["MC_ROLLRATE_MAX"], p["MC_PITCHRATE_MAX"], p["MC_YAWRATE_MAX"]]
        )
        rc = self.rate_ctrl
        if isinstance(rc, RateControl):
            rc.p = np.array([p["MC_ROLLRATE_P"], p["MC_PITCHRATE_P"], p["MC_YAWRATE_P"]])
            rc.i = np.array([p["MC_ROLLRATE_I"], p["MC_PITCHRATE_I"], p["MC_YAWRATE_I"]])
            rc.d = np.array([p["MC_ROLLRATE_D"], p["MC_PITCHRATE_D"], p["MC_YAWRATE_D"]])
            rc.int_lim = np.array([p["MC_RR_INT_LIM"], p["MC_PR_INT_LIM"], p["MC_YR_INT_LIM"]])
            rc.yaw_tq_cutoff_hz = p["MC_YAW_TQ_CUTOFF"]
        self.dgyro_cutoff_hz = p["IMU_DGYRO_CUTOFF"]
        self.vmax_xy_m_s = min(p["MPC_XY_VEL_MAX"], 5.0)
        self.tilt_max_rad = math.radians(p["MPC_TILTMAX_AIR"])

    def _ready_texts(self) -> tuple[str, ...]:
        return ("Ready for takeoff!",)

    # -- observable state --------------------------------------------------------------------------
    def offboard_available(self, t_s: float) -> bool:
        """Setpoints arriving within COM_OF_LOSS_T and live long enough for the health check."""
        return (
            t_s - self.last_sp_t <= self.params["COM_OF_LOSS_T"]
            and t_s - self._stream_start_t >= _PX4_OFFBOARD_HEALTH_LATENCY_S
        )

    def heartbeat(self, t_s: float) -> tuple[int, int, int, int, int]:
        base = FLAG_CUSTOM_MODE_ENABLED | FLAG_AUTO_ENABLED | FLAG_GUIDED_ENABLED
        base |= FLAG_STABILIZE_ENABLED
        if self.flight.armed:
            base |= FLAG_SAFETY_ARMED
            status = MAV_STATE_CRITICAL if self.failsafe else MAV_STATE_ACTIVE
        else:
            status = MAV_STATE_STANDBY if self.arming_check(t_s) is None else MAV_STATE_UNINIT
        return MAV_TYPE_QUADROTOR, MAV_AUTOPILOT_PX4, base, self.nav_mode.custom_mode, status

    def arming_check(self, t_s: float) -> str | None:
        f = self._arming_failure(t_s)
        return None if f is None else f[0]

    def _arming_failure(self, t_s: float) -> tuple[str, str, int, str | None] | None:
        """The first failing health check as PX4 reports it: (message, event name, log
        level, "Preflight Fail" text twin or None), from HealthAndArmingChecks."""
        if not self.booted(t_s):
            return ("No valid local position estimate", "check_modes_local_pos", LOG_ERROR, None)
        if self.params["NAV_DLL_ACT"] > 0 and t_s - self.last_gcs_heartbeat_t > 5.0:
            text = "No connection to the ground control station"
            return (text, "check_rc_dl_no_dllink", LOG_ERROR, f"Preflight Fail: {text}")
        if self.user_mode == Px4Mode.OFFBOARD and not self.offboard_available(t_s):
            return ("No offboard signal", "check_modes_offboard_signal", LOG_ERROR, None)
        if self.nav_mode in (Px4Mode.LAND, Px4Mode.RTL):
            return ("Mode not suitable for arming", "check_modes_cannot_takeoff", LOG_INFO, None)
        return None

    # -- commands ----------------------------------------------------------------------------------
    def command(self, t_s: float, command: int, p: tuple[float, ...]) -> CommandResult | None:
        if command == CMD_COMPONENT_ARM_DISARM:
            return self._cmd_arm(t_s, p)
        if command == CMD_DO_SET_MODE:
            return self._cmd_set_mode(t_s, p)
        if command == CMD_NAV_TAKEOFF:
            return self._select(t_s, Px4Mode.TAKEOFF, takeoff_alt=p[6])
        if command == CMD_NAV_LAND:
            return self._select(t_s, Px4Mode.LAND)
        if command == CMD_NAV_RETURN_TO_LAUNCH:
            return self._select(t_s, Px4Mode.RTL)
        return None

    def _cmd_arm(self, t_s: float, p: tuple[float, ...]) -> CommandResult:
        if not finite(p[0]) or p[0] not in (0.0, 1.0):
            return CommandResult(MAV_RESULT_DENIED, "Arming: invalid param1", invalid=True)
        force = int(p[1]) == PX4_FORCE_MAGIC if math.isfinite(p[1]) else False
        if p[0] == 0.0:
            # MAVSDK's arm_force sends param1 = 0 with 21196: a forced disarm, as PX4 reads it.
            if not self.flight.armed:
                return CommandResult(MAV_RESULT_ACCEPTED)
            if self.flight.in_air and not force:
                return self._reject(
                    t_s, MAV_RESULT_TEMPORARILY_REJECTED, "Disarming denied: not landed"
                )
            self._disarm(t_s, "Disarmed by external command")
            return CommandResult(MAV_RESULT_ACCEPTED)
        if self.flight.armed:
            return CommandResult(MAV_RESULT_ACCEPTED)
        # External force-arm still runs the checks in PX4 (docs/protocol.md#arming): force is
        # not a bypass.
        fail = self._arming_failure(t_s)
        if fail is not None:
            detail, name, level, preflight = fail
            # The health report (events only; some checks add a tab-marked text twin), then
            # Commander's refusal, which is both an event and a tab-marked STATUSTEXT.
            self.emit(
                t_s,
                detail,
                SEV_WARNING,
                event=name,
                log_levels=level << 4 | level,
                statustext=False,
            )
            if preflight is not None:
                self.emit(t_s, preflight + "\t", SEV_WARNING)
            why = "Arming denied: Resolve system health failures first"
            self.emit(
                t_s,
                why + "\t",
                SEV_CRITICAL,
                event="commander_arm_denied_resolve_failures",
                log_levels=LOG_INFO << 4 | LOG_CRITICAL,
            )
            return CommandResult(MAV_RESULT_TEMPORARILY_REJECTED, f"{why} ({detail})", SEV_CRITICAL)
        self._arm(t_s, self._last_est)
        return CommandResult(MAV_RESULT_ACCEPTED)

    def _cmd_set_mode(self, t_s: float, p: tuple[float, ...]) -> CommandResult:
        if not finite(p[0], p[1]) or not (0 <= p[0] <= 255 and 0 <= p[1] <= 255):
            return CommandResult(MAV_RESULT_DENIED, invalid=True)
        base_mode = int(p[0])
        if not base_mode & FLAG_CUSTOM_MODE_ENABLED:
            return self._reject(t_s, MAV_RESULT_UNSUPPORTED, "Only custom modes are supported")
        main = int(p[1])
        sub = int(p[2]) if math.isfinite(p[2]) else 0
        if main == PX4_MAIN_AUTO and sub == 0:
            sub = PX4_SUB_LOITER
        mode = _PX4_SELECTABLE.get(px4_custom_mode(main, sub if main == PX4_MAIN_AUTO else 0))
        if mode is None:
            if main in (
                PX4_MAIN_MANUAL,
                PX4_MAIN_ALTCTL,
                PX4_MAIN_POSCTL,
                PX4_MAIN_ACRO,
                PX4_MAIN_STABILIZED,
            ):
                text = "Switching to mode denied: no manual control input (no RC)"
            elif main == PX4_MAIN_AUTO and sub == PX4_SUB_MISSION:
                text = "Switching to mode denied: no valid mission"
            else:
                text = "Switching to mode denied: unknown mode"
            self.emit(t_s, text, SEV_CRITICAL)
            return CommandResult(MAV_RESULT_TEMPORARILY_REJECTED, text, SEV_CRITICAL)
        res = self._select(t_s, mode)
        # v1.17 ACKs DO_SET_MODE twice, both ACCEPTED (observed on the wire).
        return CommandResult(res.result, res.text, res.severity, duplicate_ack=True)

    def _select(self, t_s: float, mode: Px4Mode, takeoff_alt: float = math.nan) -> CommandResult:
        est = self._last_est
        if mode == Px4Mode.TAKEOFF:
            alt = self.params["MIS_TAKEOFF_ALT"]
            if math.isfinite(takeoff_alt) and est is not None:
                # NAV_TAKEOFF param7 is AMSL; our home sits at the SITL origin altitude.
                rel = takeoff_alt - _HOME_ALT_M
                if 0.5 < rel < 200.0:
                    alt = rel
            self._takeoff_alt = alt
        if mode == Px4Mode.RTL:
            self._rtl_phase = "climb"
        # Selecting any mode clears a failsafe (v1.17 clears on mode change or disarm).
        self.failsafe = None
        self._loss_since = None
        if mode != self.user_mode:
            self.emit(t_s, f"Switched to {mode.name}", SEV_INFO)
        self.user_mode = mode
        self.nav_mode = mode
        self._mode_t = t_s
        self.flight.capture_hold(est)
        if self.flight.in_air and mode == Px4Mode.LAND:
            self.flight.landing = True
        # v1.17 accepts OFFBOARD as an intention even with no setpoints flowing (arming is
        # what gets refused).
        return CommandResult(MAV_RESULT_ACCEPTED)

    # -- setpoints ---------------------------------------------------------------------------------
    def _on_setpoint_accepted(self, t_s: float) -> None:
        self._proof_of_life(t_s)

    def _proof_of_life(self, t_s: float) -> None:
        if t_s - self.last_sp_t > self.params["COM_OF_LOSS_T"]:
            self._stream_start_t = t_s
        self.last_sp_t = t_s

    def _attitude_target(self, t_s: float, m: AttitudeTargetIn) -> tuple[SetpointVerdict, str]:
        type_mask, q, body_rates, thrust, thrust_body = m
        attitude = not type_mask & ATT_ATTITUDE_IGNORE
        rates_given = not (type_mask & ATT_ROLL_RATE_IGNORE) and not (
            type_mask & ATT_PITCH_RATE_IGNORE
        )
        use_thrust_body = bool(type_mask & ATT_THRUST_BODY_SET)
        throttle_ignore = bool(type_mask & ATT_THROTTLE_IGNORE)
        if not attitude and not rates_given:
            # mavlink_receiver publishes nothing: not a setpoint, not proof of life.
            return SetpointVerdict.IGNORED, "neither attitude nor roll+pitch rates given"
        sp = _Setpoint(kind="attitude" if attitude else "rates", raw_type_mask=type_mask)
        sp.raw_q = tuple(q)  # type: ignore[assignment]
        sp.raw_rates = tuple(body_rates)  # type: ignore[assignment]
        sp.raw_thrust = thrust
        if attitude:
            if not finite(*q):
                return SetpointVerdict.INVALID, "non-finite quaternion"
            qa = np.array(q, float)
            n = float(np.linalg.norm(qa))
            if not 0.5 < n < 1.5:
                return SetpointVerdict.INVALID, f"quaternion norm {n:.3g} is not ~1"
            sp.q_d = qa / n
            if not type_mask & ATT_YAW_RATE_IGNORE:
                if not finite(body_rates[2]) or abs(body_rates[2]) > _MAX_RATE_SP_RAD_S:
                    return SetpointVerdict.INVALID, "yaw rate out of range"
                sp.yaw_ff = float(body_rates[2])
            if use_thrust_body:
                if thrust_body is None:
                    tb = (0.0, 0.0, 0.0)  # bit 32 with a truncated extension: zeros
                else:
                    tb = tuple(thrust_body)
                if not finite(*tb) or max(abs(v) for v in tb) > 1.0:
                    return SetpointVerdict.INVALID, "thrust_body out of [-1, 1]"
                # Multicopter: only the body-z component produces collective thrust.
                sp.thrust_n = self.thrust_map.to_newtons(max(0.0, -tb[2]))
            elif not throttle_ignore:
                if not finite(thrust) or not 0.0 <= thrust <= 1.0:
                    return SetpointVerdict.INVALID, f"thrust {thrust!r} out of [0, 1]"
                sp.thrust_n = self.thrust_map.to_newtons(thrust)
            else:
                sp.thrust_n = 0.0  # mask 64 without 32 leaves thrust_body zero
        else:
            rates = []
            for bit, v in zip(
                (ATT_ROLL_RATE_IGNORE, ATT_PITCH_RATE_IGNORE, ATT_YAW_RATE_IGNORE),
                body_rates,
                strict=True,
            ):
                if type_mask & bit:
                    rates.append(math.nan)
                    continue
                if not finite(v) or abs(v) > _MAX_RATE_SP_RAD_S:
                    return SetpointVerdict.INVALID, "body rate out of range"
                rates.append(float(v))
            sp.rates = np.array(rates)
            if not throttle_ignore:
                if not finite(thrust) or not 0.0 <= thrust <= 1.0:
                    return SetpointVerdict.INVALID, f"thrust {thrust!r} out of [0, 1]"
                sp.thrust_n = self.thrust_map.to_newtons(thrust)
            else:
                sp.thrust_n = 0.0
        self.setpoint = sp
        self._proof_of_life(t_s)
        return SetpointVerdict.ACCEPTED, ""

    # -- supervision -------------------------------------------------------------------------------
    def _on_disarmed(self, t_s: float) -> None:
        # Failsafes clear on disarm; the heartbeat returns to the user's intended mode.
        self.failsafe = None
        self._loss_since = None
        self.nav_mode = self.user_mode

    def _supervise(self, t_s: float, est: Estimate) -> None:
        f = self.flight
        p = self.params
        if not f.armed:
            return
        # Auto-disarm: never took off (COM_DISARM_PRFLT) or landed after a flight.
        if not f.has_taken_off and p["COM_DISARM_PRFLT"] > 0:
            if t_s - f.t_armed > p["COM_DISARM_PRFLT"]:
                self._disarm(t_s, "Disarmed by auto preflight disarming")
                return
        if f.has_taken_off and not f.in_air and f.t_landed is not None:
            if p["COM_DISARM_LAND"] >= 0 and t_s - f.t_landed > p["COM_DISARM_LAND"]:
                self._disarm(t_s, "Disarmed by landing")
                return
        # Offboard loss cleared: PX4's failsafe framework returns to the user's intended
        # mode once the condition clears. Seen on real SIH v1.17 (COM_OBL_RC_ACT = Land, a
        # 2 s cut): AUTO.LAND 0.35 s after the failsafe, then OFFBOARD again 0.46 s after
        # setpoints came back, system status back from CRITICAL.
        if (
            self.failsafe in _OFFBOARD_LOSS_FAILSAFES
            and self.user_mode == Px4Mode.OFFBOARD
            and self.offboard_available(t_s)
        ):
            self.failsafe = None
            self._loss_since = None
            self.nav_mode = Px4Mode.OFFBOARD
            self.flight.landing = False
            self.emit(t_s, "Failsafe deactivated: offboard signal regained", SEV_INFO)
        # Offboard loss.
        if self.user_mode == Px4Mode.OFFBOARD and self.failsafe is None:
            if self.offboard_available(t_s) or (
                self.setpoint is not None and (t_s - self.last_sp_t <= p["COM_OF_LOSS_T"])
            ):
                self._loss_since = None
            else:
                if self._loss_since is None:
                    lost_at = self.last_sp_t + p["COM_OF_LOSS_T"]
                    self._loss_since = max(lost_at, f.t_armed, self._mode_t)
                    self.emit(
                        t_s,
                        "Failsafe activated: no offboard signal, holding",
                        SEV_CRITICAL,
                        event="commander_failsafe_enter_generic_hold",
                        log_levels=LOG_WARNING << 4 | LOG_CRITICAL,
                        statustext=False,
                    )
                    self.flight.capture_hold(est)
                if t_s - self._loss_since >= _PX4_FAILSAFE_ACTION_DELAY_S:
                    self._failsafe_action(t_s, est)

    def _failsafe_event(self, t_s: float, action: str) -> None:
        # PX4's failsafe framework reports with events only, no STATUSTEXT.
        self.emit(
            t_s,
            f"Failsafe activated: {action}",
            SEV_CRITICAL,
            event="commander_failsafe_enter_generic",
            log_levels=LOG_CRITICAL << 4 | LOG_CRITICAL,
            statustext=False,
        )

    def _failsafe_action(self, t_s: float, est: Estimate) -> None:
        act = int(self.params["COM_OBL_RC_ACT"])
        self.flight.capture_hold(est)
        if act in (0, 1, 2, 3):
            # Position / Altitude / Stabilized need RC; without it PX4 returns (observed RTL).
            self.nav_mode = Px4Mode.RTL
            self._rtl_phase = "climb"
            self.failsafe = "offboard_loss_rtl"
            self._failsafe_event(t_s, "Return")
        elif act == 4:
            self.nav_mode = Px4Mode.LAND
            self.flight.landing = self.flight.in_air
            self.failsafe = "offboard_loss_land"
            self._failsafe_event(t_s, "Land")
        elif act == 5:
            self.nav_mode = Px4Mode.HOLD
            self.failsafe = "offboard_loss_hold"
            self._failsafe_event(t_s, "Hold")
        elif act == 6:
            self.failsafe = "terminate"
            self._failsafe_event(t_s, "Flight termination")
            self._disarm(t_s, "Flight termination")
        else:
            self.failsafe = "disarm"
            self._disarm(t_s, "Failsafe activated: Disarm")

    # -- demands -----------------------------------------------------------------------------------
    def _demand(self, t_s: float, est: Estimate) -> _Demand:
        f = self.flight
        p = self.params
        up, dn = p["MPC_Z_VEL_MAX_UP"], p["MPC_Z_VEL_MAX_DN"]
        mode = self.nav_mode
        if mode == Px4Mode.OFFBOARD:
            if self._loss_since is not None or self.setpoint is None:
                if not f.in_air:
                    return _Demand("idle")
                return _Demand("position", pos=f.hold_pos, yaw=f.hold_yaw, vmax_up=up, vmax_dn=dn)
            return _setpoint_demand(self.setpoint, up, dn)
        if mode == Px4Mode.HOLD:
            if not f.in_air:
                return _Demand("idle")
            return _Demand("position", pos=f.hold_pos, yaw=f.hold_yaw, vmax_up=up, vmax_dn=dn)
        if mode == Px4Mode.TAKEOFF:
            alt = getattr(self, "_takeoff_alt", p["MIS_TAKEOFF_ALT"])
            target = np.array([f.hold_pos[0], f.hold_pos[1], self.home_ned[2] - alt])
            if f.in_air and abs(est.pos_ned[2] - target[2]) < 0.2:
                self.user_mode = self.nav_mode = Px4Mode.HOLD
                f.hold_pos = target
                self.emit(t_s, "Takeoff complete: Hold", SEV_INFO)
            return _Demand("position", pos=target, yaw=f.hold_yaw, vmax_up=min(up, 1.5), vmax_dn=dn)
        if mode == Px4Mode.LAND:
            return self._land_demand(est, p["MPC_LAND_SPEED"])
        if mode == Px4Mode.RTL:
            return self._rtl_demand(t_s, est)
        return _Demand("idle")

    def _land_demand(self, est: Estimate, speed: float) -> _Demand:
        f = self.flight
        if not f.in_air:
            return _Demand("idle")
        f.landing = True
        # Descend at the land speed, slower near the ground.
        alt = -est.pos_ned[2]
        v = speed if alt > 2.0 else max(0.3, speed * 0.6)
        return _Demand(
            "position",
            pos=np.array([f.hold_pos[0], f.hold_pos[1], est.pos_ned[2]]),
            vel=np.array([0.0, 0.0, v]),
            yaw=f.hold_yaw,
            vmax_up=1.0,
            vmax_dn=v,
        )

    def _rtl_demand(self, t_s: float, est: Estimate) -> _Demand:
        f = self.flight
        p = self.params
        if not f.in_air:
            return _Demand("idle")
        home = self.home_ned
        dist = math.hypot(est.pos_ned[0] - home[0], est.pos_ned[1] - home[1])
        if self._rtl_phase == "climb" and dist < p["RTL_MIN_DIST"]:
            # Close to home: PX4's return cone lets it land in place instead of climbing.
            self._rtl_phase = "land"
            f.hold_pos = est.pos_ned.copy()
        if self._rtl_phase == "climb":
            alt = max(-est.pos_ned[2], p["RTL_RETURN_ALT"])
            target = np.array([est.pos_ned[0], est.pos_ned[1], home[2] - alt])
            if abs(est.pos_ned[2] - target[2]) < 0.5:
                self._rtl_phase = "return"
            return _Demand("position", pos=target, yaw=f.hold_yaw)
        if self._rtl_phase == "return":
            target = np.array([home[0], home[1], est.pos_ned[2]])
            if dist < 1.0:
                self._rtl_phase = "land"
                f.hold_pos = target
            return _Demand("position", pos=target, yaw=f.hold_yaw)
        return self._land_demand(est, p["MPC_LAND_SPEED"])
