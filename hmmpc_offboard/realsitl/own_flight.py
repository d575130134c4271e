"""The baselines of the real-SITL flights (`realsitl.px4`, `realsitl.ardupilot`): the
autopilot's own position controller (PX4's mc_pos_control, ArduCopter's GUIDED), flown
offboard.

Owns `OwnFlight` (alias `Px4OwnFlight`), a small pymavlink client that flies a hmmpc mission
on the autopilot its `OwnProfile` describes (`PX4`, `ARDUCOPTER`) by streaming
SET_POSITION_TARGET_LOCAL_NED (position + velocity + acceleration + yaw; yaw rate
ignored) from the same reference hmmpc flies: `load_mission`, placed at the take-off point
(`Mission.placed`), reached by the runner's take-off rule (`Transition.for_speed` from where
the vehicle stands at ``takeoff_speed_m_s``, then ``settle_s`` of hover before the mission
clock runs; `supervisor.FlightSupervisor._begin_takeoff` and `sequence.schedule_step`).

Sequence: heartbeat -> SET_MESSAGE_INTERVAL (ATTITUDE_QUATERNION 250 Hz, LOCAL_POSITION_NED
50 Hz, EXTENDED_SYS_STATE 5 Hz, SYS_STATUS 2 Hz) -> a valid estimate, booted and pre-arm
checks not failing (hmmpc's conditions) -> ``prestream_s`` of hold setpoints ->
OFFBOARD (MAV_CMD_DO_SET_MODE, custom main mode 6) -> arm -> take-off -> mission -> AUTO.LAND
(main 4, sub 6) -> disarm. A mode PX4 leaves OFFBOARD for on its own while flying is a
failsafe: the flight ends there, landing.

ArduCopter (`ARDUCOPTER`, `fly_ap_own`): the same sequence with GUIDED (DO_SET_MODE param2 =
4) and LAND (9), except the take-off. GUIDED's position controller does not leave the ground
(landed, `ModeGuided::pos_control_run` only idles the motors), so ArduCopter's own take-off
(MAV_CMD_NAV_TAKEOFF, straight up to the mission's start height) climbs first, without
setpoints; then the take-off rule's `Transition` from where it stands to the start (across
and the turn: hmmpc's `Takeoff` also climbs first), ``settle_s``, the mission. Its wait for a
valid estimate is long: no LOCAL_POSITION_NED before its EKF origin is set (GPS, ~40 s).

The log is a CSV with hmmpc's flight-log columns (`supervisor.LOG_COLUMNS`; the cells it has
no counterpart for stay empty), one row per ATTITUDE_QUATERNION once a position has
arrived, with hmmpc's own decoding and state fusion (`mavlink.decode`, `StateEstimator`:
position carried to the attitude time with its velocity), so both controllers are scored
from the same kind of state. ``phase`` uses hmmpc's `Phase` numbers (6 = MISSION).

NED, SI units; ``t_s`` and the reference clock are autopilot time (``time_boot_ms``);
timeouts are wall time.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

os.environ.setdefault("MAVLINK20", "1")  # before pymavlink

from pymavlink import mavutil

from hmmpc_offboard.estimation import StateEstimator
from hmmpc_offboard.frames import euler_from_quat
from hmmpc_offboard.mavlink.decode import (
    Health,
    Heartbeat,
    LandedState,
    StatusText,
    StatusTextAssembler,
    decode,
)
from hmmpc_offboard.runtime.flightlog import FlightLog
from hmmpc_offboard.runtime.missions import Mission, PlacedMission, Transition, load_mission
from hmmpc_offboard.runtime.phases import Phase
from hmmpc_offboard.runtime.supervisor import LOG_COLUMNS
from hmmpc_offboard.trajectory import Hover
from hmmpc_offboard.types import Reference, VehicleState

__all__ = [
    "ARDUCOPTER",
    "PX4",
    "OwnFlight",
    "OwnProfile",
    "Px4OwnFlight",
    "fly_ap_own",
    "fly_px4_own",
]

MSG_SYS_STATUS, MSG_ATTITUDE_QUATERNION, MSG_LOCAL_POSITION_NED = 1, 31, 32
MSG_EXTENDED_SYS_STATE = 245
MAV_STATE_STANDBY = 3
MAV_CMD_DO_SET_MODE, MAV_CMD_COMPONENT_ARM_DISARM, MAV_CMD_SET_MESSAGE_INTERVAL = 176, 400, 511
MAV_CMD_NAV_TAKEOFF = 22
MAV_LANDED_STATE_IN_AIR = 2
MAV_FRAME_LOCAL_NED = 1
# Bits of SET_POSITION_TARGET_LOCAL_NED.type_mask that mark a field ignored: only yaw rate
# (2048) is; force (512) clear means the acceleration fields are accelerations.
TYPE_MASK_PVA_YAW = 2048
PX4_OFFBOARD = 6 << 16
PX4_AUTO_LAND = (4 << 16) | (6 << 24)
SETPOINT_PERIOD_S = 0.01  # 100 Hz of autopilot time, hmmpc's tick rate
# The autopilot's own climb is done within these of the start height and vertical speed:
# ArduCopter's take-off ends within 1 % of its stopping distance (`AutoTakeoff::run`).
CLIMB_TOL_M, CLIMB_VEL_TOL_M_S = 0.15, 0.2
CLIMB_TIMEOUT_S = 60.0


def _main_sub(custom_mode: int) -> tuple[int, int]:
    return (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF


def _px4_mode_text(custom_mode: int) -> str:
    ms = _main_sub(custom_mode)
    return f"{ms[0]}.{ms[1]}"


@dataclass(frozen=True)
class OwnProfile:
    """What `OwnFlight` does differently per autopilot (see the module doc)."""

    autopilot: str  # in event texts and reasons
    controller: str  # the log's meta "controller"
    offboard: str  # the offboard mode's name, in reasons
    mode_mask: int  # the HEARTBEAT custom_mode bits that name a mode
    offboard_mode: int  # custom_mode & mode_mask in the offboard mode
    land_mode: int
    set_offboard: tuple[float, ...]  # MAV_CMD_DO_SET_MODE param1..
    set_land: tuple[float, ...]
    native_takeoff: bool  # the autopilot climbs to the start height itself (NAV_TAKEOFF)
    mode_text: Callable[[int], str]


PX4 = OwnProfile(
    autopilot="PX4",
    controller="px4-own",
    offboard="OFFBOARD",
    mode_mask=0xFFFF0000,
    offboard_mode=PX4_OFFBOARD,
    land_mode=PX4_AUTO_LAND,
    set_offboard=(1.0, 6.0),
    set_land=(1.0, 4.0, 6.0),
    native_takeoff=False,
    mode_text=_px4_mode_text,
)
# ArduCopter's custom_mode is the mode number; DO_SET_MODE param2 = that number.
ARDUCOPTER = OwnProfile(
    autopilot="ArduCopter",
    controller="ap-own",
    offboard="GUIDED",
    mode_mask=0xFFFFFFFF,
    offboard_mode=4,
    land_mode=9,
    set_offboard=(1.0, 4.0),
    set_land=(1.0, 9.0),
    native_takeoff=True,
    mode_text=str,
)


class OwnFlight:
    """One offboard position-setpoint flight of ``mission`` on ``profile``'s autopilot (see
    the module doc).

    ``run()`` returns a result dict like hmmpc's log result: outcome (completed, failsafe,
    refused, link_lost, timeout), reason, mission_rmse_m (N, E, D; estimate vs reference),
    events (autopilot time, text) and stats.
    """

    def __init__(
        self,
        mission: Mission,
        log_path: str | Path,
        *,
        connect: str = "udpin:0.0.0.0:14540",
        takeoff_speed_m_s: float = 1.0,
        settle_s: float = 3.0,
        prestream_s: float = 1.5,
        att_hz: float = 250.0,
        pos_hz: float = 50.0,
        progress: Callable[[str], None] | None = None,
        profile: OwnProfile = PX4,
        start_at_autopilot_s: float = 0.0,
    ) -> None:
        self.mission = mission
        # hmmpc's `start_at_autopilot_s`: on the ground until the autopilot's clock reads it.
        self.start_at_autopilot_s = start_at_autopilot_s
        self.profile = profile
        self.log = FlightLog(log_path, LOG_COLUMNS, meta={"controller": profile.controller})
        self.connect = connect.replace("://", ":")
        self.takeoff_speed_m_s = takeoff_speed_m_s
        self.settle_s = settle_s
        self.prestream_s = prestream_s
        self.rates = {MSG_ATTITUDE_QUATERNION: att_hz, MSG_LOCAL_POSITION_NED: pos_hz}
        self.progress = progress or (lambda _s: None)
        self.est = StateEstimator()
        self.texts = StatusTextAssembler()
        self.phase = Phase.SETUP
        self.events: list[tuple[float, str]] = []
        self.hb: Heartbeat | None = None
        self.landed_state = 0
        self.prearm_ok: bool | None = None
        self.target = (1, 1)
        self.conn: Any = None
        self._phase_w = time.monotonic()
        self._phase_t: float | None = None  # autopilot time the phase's reference starts
        self._hold: Hover | None = None
        self._takeoff: Transition | None = None
        self._placed: PlacedMission | None = None
        self._ground_d = math.nan  # native take-off: where it armed and the start height (D)
        self._climb_to_d = math.nan
        self._acks: dict[int, int] = {}  # command -> its last COMMAND_ACK result
        self._t_mission0: float | None = None
        self._next_sp_t = -math.inf
        self._last_att_w = -math.inf
        self._last_cmd_w = -math.inf
        self._attempts = 0
        self._sq = [0.0, 0.0, 0.0]
        self._n = 0
        self.setpoints_sent = 0
        self.result: dict[str, Any] | None = None

    # -- plumbing ---------------------------------------------------------------------------
    def _event(self, text: str) -> None:
        t = self.est.t_newest_s
        self.events.append((t if math.isfinite(t) else 0.0, text))
        self.progress(text)

    def _enter(self, ph: Phase) -> None:
        self.phase = ph
        self._phase_w = time.monotonic()
        self._attempts = 0
        self._last_cmd_w = -math.inf
        self._event(f"phase {ph.name}")

    def _finish(self, outcome: str, reason: str) -> None:
        if self.result is None:
            self.result = {"outcome": outcome, "reason": reason, "phase": self.phase.name}
            self._event(f"end: {outcome}: {reason}")

    def _command(self, cmd: int, *params: float) -> None:
        p = [*params, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0][:7]
        self.conn.mav.command_long_send(*self.target, cmd, 0, *p)

    def _mode_is(self, custom: int) -> bool:
        return self.hb is not None and (self.hb.custom_mode & self.profile.mode_mask) == custom

    def _armed(self) -> bool:
        return self.hb is not None and self.hb.armed

    def _heartbeat_out(self) -> None:
        self.conn.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_GCS, 8, 0, 0, 0)

    # -- connection and telemetry -----------------------------------------------------------
    def _open(self, timeout_s: float) -> bool:
        self.conn = mavutil.mavlink_connection(
            self.connect, source_system=245, source_component=190
        )
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            m = self.conn.recv_match(type="HEARTBEAT", blocking=True, timeout=0.5)
            if m is not None and m.type != mavutil.mavlink.MAV_TYPE_GCS:
                self.target = (m.get_srcSystem(), m.get_srcComponent())
                self._heartbeat_out()
                status = ((MSG_EXTENDED_SYS_STATE, 5.0), (MSG_SYS_STATUS, 2.0))
                for msg_id, hz in (*self.rates.items(), *status):
                    self._command(MAV_CMD_SET_MESSAGE_INTERVAL, float(msg_id), 1e6 / hz)
                return True
        return False

    def _ingest(self, m: Any) -> bool:
        """One message in; True when it was an attitude sample (a log row is due)."""
        kind = m.get_type()
        if kind == "COMMAND_ACK":
            self._acks[m.command] = m.result
            if m.result != 0:
                self._event(f"command {m.command} answered {m.result}")
            return False
        if kind in ("ODOMETRY", "ATTITUDE", "HIGHRES_IMU", "SCALED_IMU"):
            return False  # only the two requested streams feed the estimate (see module doc)
        d = decode(m)
        if isinstance(d, Heartbeat):
            if d.sysid == self.target[0] and d.compid == self.target[1]:
                if self.hb is not None and d.custom_mode != self.hb.custom_mode:
                    self._event(f"mode {self.profile.mode_text(d.custom_mode)}")
                self.hb = d
        elif isinstance(d, LandedState):
            self.landed_state = d.landed_state
        elif isinstance(d, Health):
            self.prearm_ok = d.prearm_ok
        elif isinstance(d, StatusText):
            for st in self.texts.feed((m.get_srcSystem(), m.get_srcComponent()), d, 0.0):
                self._event(f"{self.profile.autopilot} [{st.severity}] {st.text}")
        elif d is not None and getattr(d, "kind", None) in ("attitude", "position"):
            self.est.update(d)
            if d.kind == "attitude" and kind == "ATTITUDE_QUATERNION":
                self._last_att_w = time.monotonic()
                return True
        return False

    # -- reference and setpoints ------------------------------------------------------------
    def _reference(self, t: float) -> Reference | None:
        if self.phase == Phase.MISSION and self._placed is not None:
            assert self._t_mission0 is not None
            return self._placed.at(t - self._t_mission0)
        if self.phase == Phase.TAKEOFF and self._takeoff is not None:
            if self._phase_t is None:
                self._phase_t = t
            return self._takeoff.at(t - self._phase_t)
        if self._hold is not None and self.phase in (Phase.PRESTREAM, Phase.SET_MODE, Phase.ARM):
            return self._hold.at(t)
        offboard = self._mode_is(self.profile.offboard_mode)
        if self._hold is not None and self.phase == Phase.LAND and offboard:
            # Until AUTO.LAND is confirmed: PX4 fails safe after COM_OF_LOSS_T without setpoints.
            return self._hold.at(t)
        return None

    def _send_setpoint(self, t: float, ref: Reference) -> None:
        p, v, a = ref.pos_ned, ref.vel_ned, ref.acc_ned
        self.conn.mav.set_position_target_local_ned_send(
            int(t * 1e3) & 0xFFFFFFFF, *self.target, MAV_FRAME_LOCAL_NED, TYPE_MASK_PVA_YAW,
            *(float(x) for x in p), *(float(x) for x in v), *(float(x) for x in a),
            float(ref.yaw_rad), 0.0,
        )  # fmt: skip
        self.setpoints_sent += 1

    def _log_row(self, s: VehicleState, ref: Reference | None) -> None:
        hb = self.hb
        ages = self.est.ages()
        row: dict[str, Any] = {
            "t_s": s.t_s,
            "wall_s": time.monotonic(),
            "phase": int(self.phase),
            "custom_mode": hb.custom_mode if hb else None,
            "armed": self._armed(),
            "landed_state": self.landed_state,
            "setpoints_sent": self.setpoints_sent,
            "att_age_s": ages["attitude"],
            "pos_age_s": ages["position"],
        }
        names = (
            ("pos_n_m", "pos_e_m", "pos_d_m", s.pos_ned),
            ("vel_n_m_s", "vel_e_m_s", "vel_d_m_s", s.vel_ned),
            ("omega_x_rad_s", "omega_y_rad_s", "omega_z_rad_s", s.omega_frd),
            ("roll_rad", "pitch_rad", "yaw_rad", euler_from_quat(s.q_ned_frd)),
        )
        for a, b, c, vec in names:
            row[a], row[b], row[c] = (float(x) for x in vec)
        row["q_w"], row["q_x"], row["q_y"], row["q_z"] = (float(x) for x in s.q_ned_frd)
        if ref is not None:
            row["ref_n_m"], row["ref_e_m"], row["ref_d_m"] = (float(x) for x in ref.pos_ned)
            row["ref_yaw_rad"] = ref.yaw_rad
            e = s.pos_ned - ref.pos_ned
            row["err_m"] = float(math.sqrt(float(e @ e)))
            if self.phase == Phase.MISSION:
                for i in range(3):
                    self._sq[i] += float(e[i]) ** 2
                self._n += 1
        self.log.append(row)

    def _on_attitude(self) -> None:
        s = self.est.state()
        if s is None:
            return
        t = s.t_s
        self._schedule(t, s)
        ref = self._reference(t)
        if ref is not None and t >= self._next_sp_t - 1e-4:
            self._send_setpoint(t, ref)
            # On a fixed grid (as hmmpc's ticks): samples come every 4 ms (SIH's loop), so
            # "10 ms since the last" would send every 12 ms.
            late = t - self._next_sp_t > SETPOINT_PERIOD_S
            self._next_sp_t = (t if late else self._next_sp_t) + SETPOINT_PERIOD_S
        self._log_row(s, ref)

    # -- the sequence -----------------------------------------------------------------------
    def _schedule(self, t: float, s: VehicleState) -> None:
        """Transitions on autopilot time (take-off -> mission -> land), as hmmpc's runner."""
        if self.phase == Phase.WAIT_ESTIMATE and self._ready() and t >= self.start_at_autopilot_s:
            self._hold_here(s)
            self._enter(Phase.PRESTREAM)
        elif self.phase == Phase.ARM and self._armed():
            self._begin_takeoff(s)
        elif self.phase == Phase.TAKEOFF and self._takeoff is None and self._climbed(s):
            self._begin_move(s)
        elif self.phase == Phase.TAKEOFF and self._phase_t is not None:
            assert self._takeoff is not None
            if t - self._phase_t >= self._takeoff.T + self.settle_s:
                self._t_mission0 = t
                self._enter(Phase.MISSION)
        elif self.phase == Phase.MISSION and self._t_mission0 is not None:
            if t - self._t_mission0 >= self.mission.duration_s:
                self._finish("completed", "mission complete")
                self._hold_here(s)
                self._enter(Phase.LAND)

    def _ready(self) -> bool:
        """hmmpc's sequence's conditions to go ahead: booted (STANDBY heartbeat or pre-arm
        checks passing) and pre-arm checks not failing."""
        hb = self.hb
        booted = hb is not None and (hb.system_status >= MAV_STATE_STANDBY or bool(self.prearm_ok))
        return booted and self.prearm_ok is not False

    def _hold_here(self, s: VehicleState) -> None:
        yaw = float(euler_from_quat(s.q_ned_frd)[2])
        self._hold = Hover(tuple(float(x) for x in s.pos_ned), yaw)  # type: ignore[arg-type]

    def _begin_takeoff(self, s: VehicleState) -> None:
        if self.profile.native_takeoff:
            self._begin_climb(s)
            return
        origin = s.pos_ned.copy()
        self._placed = self.mission.placed(origin)
        start = self._placed.at(0.0)
        yaw0 = float(euler_from_quat(s.q_ned_frd)[2])
        self._takeoff = Transition.for_speed(
            s.pos_ned, start.pos_ned, yaw0, start.yaw_rad, self.takeoff_speed_m_s
        )
        self._phase_t = None  # the next attitude sample starts the transition's clock
        self._enter(Phase.TAKEOFF)

    # -- native take-off (ArduCopter) -------------------------------------------------------
    def _begin_climb(self, s: VehicleState) -> None:
        """The autopilot's own climb to the start height (no setpoints meanwhile: one would
        end ArduCopter's take-off sub-mode); `_manage_climb` sends the command."""
        self._placed = self.mission.placed(s.pos_ned.copy())
        self._ground_d = float(s.pos_ned[2])
        self._climb_to_d = float(self._placed.at(0.0).pos_ned[2])
        self._takeoff = None
        self._phase_t = None
        self._enter(Phase.TAKEOFF)

    def _climbed(self, s: VehicleState) -> bool:
        return (
            s.pos_ned[2] <= self._climb_to_d + CLIMB_TOL_M
            and abs(float(s.vel_ned[2])) < CLIMB_VEL_TOL_M_S
            and self.landed_state == MAV_LANDED_STATE_IN_AIR
        )

    def _begin_move(self, s: VehicleState) -> None:
        """Climbed: the take-off rule's transition from here to the start (across, turn)."""
        assert self._placed is not None
        start = self._placed.at(0.0)
        yaw0 = float(euler_from_quat(s.q_ned_frd)[2])
        self._takeoff = Transition.for_speed(
            s.pos_ned, start.pos_ned, yaw0, start.yaw_rad, self.takeoff_speed_m_s
        )
        self._phase_t = None
        self._event(f"climbed to {-float(s.pos_ned[2]):.2f} m up: across to the start")

    def _manage_climb(self, now: float, age: float, retry: bool) -> None:
        if not self._armed():
            self._finish("failsafe", f"{self.profile.autopilot} disarmed before the climb")
            self._enter(Phase.LAND)
        elif age > CLIMB_TIMEOUT_S:
            self._finish("failsafe", f"climb not done in {CLIMB_TIMEOUT_S:g} s")
            self._hold = None
            self._enter(Phase.LAND)
        elif self._acks.get(MAV_CMD_NAV_TAKEOFF) != 0 and retry and self._attempts < 5:
            # param7: altitude above home, which ArduCopter set where it armed.
            height = self._ground_d - self._climb_to_d
            self._command(MAV_CMD_NAV_TAKEOFF, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, height)
            self._attempts, self._last_cmd_w = self._attempts + 1, now

    def _manage(self) -> None:
        """Wall-time side of the sequence: commands, their retries, timeouts, failsafes."""
        now = time.monotonic()
        age = now - self._phase_w
        retry = now - self._last_cmd_w >= 1.0
        ph, pro = self.phase, self.profile
        if ph == Phase.WAIT_ESTIMATE and age > 120.0:
            self._finish(
                "refused",
                f"not ready in 120 s (stale: {self.est.stale_sources()}, "
                f"pre-arm ok: {self.prearm_ok})",
            )
        elif ph == Phase.PRESTREAM and age >= self.prestream_s:
            self._enter(Phase.SET_MODE)
        elif ph == Phase.SET_MODE:
            if self._mode_is(pro.offboard_mode):
                self._enter(Phase.ARM)
            elif retry and self._attempts < 5:
                self._command(MAV_CMD_DO_SET_MODE, *pro.set_offboard)
                self._attempts, self._last_cmd_w = self._attempts + 1, now
            elif retry:
                self._finish("refused", f"{pro.offboard} not confirmed after 5 requests")
        elif ph == Phase.ARM and not self._armed():
            if retry and self._attempts < 10:
                self._command(MAV_CMD_COMPONENT_ARM_DISARM, 1.0)
                self._attempts, self._last_cmd_w = self._attempts + 1, now
            elif retry:
                self._finish("refused", "not armed after 10 requests")
        elif ph in (Phase.TAKEOFF, Phase.MISSION) and not self._mode_is(pro.offboard_mode):
            mode = pro.mode_text(self.hb.custom_mode if self.hb else 0)
            self._finish("failsafe", f"{pro.autopilot} left {pro.offboard} for mode {mode}")
            self._hold = None  # PX4 flies its own failsafe mode now; we only ask it to land
            self._enter(Phase.LAND)
        elif ph == Phase.TAKEOFF and self._takeoff is None:
            self._manage_climb(now, age, retry)  # native take-off only: PX4's is set at once
        elif ph == Phase.LAND:
            self._manage_land(now, age, retry)
        if self.phase != Phase.LAND and now - self._last_att_w > 2.0 and self._last_att_w > 0:
            self._finish("link_lost", "no ATTITUDE_QUATERNION for 2 s")
            self._enter(Phase.LAND)

    def _manage_land(self, now: float, age: float, retry: bool) -> None:
        if now - self._last_att_w > 10.0:
            self._event("no telemetry for 10 s while landing: giving up")
            self._enter(Phase.DONE)
        elif not self._armed() and self.hb is not None:
            self._finish("completed", "landed")  # no-op after mission complete
            self._enter(Phase.DONE)
        elif not self._mode_is(self.profile.land_mode) and retry and self._attempts < 10:
            self._command(MAV_CMD_DO_SET_MODE, *self.profile.set_land)
            self._attempts, self._last_cmd_w = self._attempts + 1, now
        elif age > 150.0:
            self._event("still armed 150 s after the land request: giving up")
            self._enter(Phase.DONE)

    def run(self, connect_timeout_s: float = 30.0) -> dict[str, Any]:
        self.log.open()
        try:
            if not self._open(connect_timeout_s):
                self._finish("link_lost", f"no heartbeat in {connect_timeout_s:g} s")
                return self._close()
            self._enter(Phase.WAIT_ESTIMATE)
            last_hb = time.monotonic()
            while self.phase != Phase.DONE:
                m = self.conn.recv_match(blocking=True, timeout=0.005)
                while m is not None:
                    if self._ingest(m):
                        self._on_attitude()
                    m = self.conn.recv_match(blocking=False)
                if time.monotonic() - last_hb >= 1.0:
                    self._heartbeat_out()
                    last_hb = time.monotonic()
                self._manage()
                self.log.tick()
                if self.result is not None and self.phase not in (Phase.LAND, Phase.DONE):
                    self._enter(Phase.DONE)  # refused / never flew: nothing to land
        finally:
            if self.result is None:
                self._finish("interrupted", "run ended before the flight did")
        return self._close()

    def _close(self) -> dict[str, Any]:
        assert self.result is not None
        n = self._n
        self.result["mission_rmse_m"] = [math.sqrt(x / n) for x in self._sq] if n else None
        self.result["stats"] = {
            "mission_samples": n,
            "mission_start_s": self._t_mission0,
            "setpoints_sent": self.setpoints_sent,
            "estimator_rejected": dict(self.est.rejected),
        }
        self.log.update_meta(events=self.events, result=self.result)
        self.log.close()
        self.result["events"] = list(self.events)
        if self.conn is not None:
            self.conn.close()
        return self.result


Px4OwnFlight = OwnFlight  # the name benchmarks/real_sitl.py and earlier notes use


def fly_px4_own(mission_path: str | Path, log_path: str | Path, **kw: Any) -> dict[str, Any]:
    """Fly ``mission_path`` with PX4's own position controller; the result dict."""
    return Px4OwnFlight(load_mission(mission_path), log_path, **kw).run()


def fly_ap_own(mission_path: str | Path, log_path: str | Path, **kw: Any) -> dict[str, Any]:
    """Fly ``mission_path`` with ArduCopter's own GUIDED position controller (``connect``
    defaults to ArduCopter SITL's SERIAL0, ``tcp:127.0.0.1:5760``); the result dict."""
    kw.setdefault("connect", "tcp:127.0.0.1:5760")
    return OwnFlight(load_mission(mission_path), log_path, profile=ARDUCOPTER, **kw).run()
