"""The offboard runner: fly a controller over a MAVLink `Link`, safely.

Owns the flight state machine and every watchdog around the pure controller::

    SETUP (heartbeat, hover-thrust param, GUID_OPTIONS, stream rates)
      -> WAIT_ESTIMATE (fresh attitude + position, vehicle disarmed)
      -> PRESTREAM (idle setpoints >= prestream_s: proof of life before the mode switch)
      -> SET_MODE (OFFBOARD / GUIDED) -> ARM -> TAKEOFF (quintic to the mission start, settle)
      -> MISSION -> LAND (autopilot land mode) -> DONE (disarmed)

Every step's ACK is checked and every state change is confirmed from the autopilot's
HEARTBEAT (custom_mode, armed bit), not from the ACK alone: PX4 v1.17 ACKs DO_SET_MODE twice
and accepts OFFBOARD it cannot yet fly. A refused step is retried a bounded number of times
and then reported with the ACK result and the autopilot's STATUSTEXTs.

Failsafes (any flight phase): telemetry stale; link lost; controller non-finite or failing
``solver_failures`` ticks in a row (-> fallback controller, then the safe mode); tilt or rate
beyond limits; geofence breach; the pilot or GCS (or the autopilot's own failsafe) changes
the mode -> stop streaming at once and never fight it; Ctrl-C -> land (second -> hold and
exit). Each requests the configured safe mode and confirms it from the heartbeat; while it
is pending the runner streams a level, hover-thrust attitude (or keeps its controller
holding position, where the controller is not the problem).

Ground truth (SITL only, ``ground_truth = true``): the simulator's true state
(HIL_STATE_QUATERNION) is requested, mapped into the local frame through HOME_POSITION,
logged beside the estimate (``truth_*`` columns) and scored against the reference
(`RunResult.truth_rmse_m`). It is kept apart from the telemetry samples: it never reaches
the estimator, the controller or any failsafe.

Time: the loop is driven by telemetry. Setpoints go out on a fixed-rate grid of autopilot
time (`TickGrid`), computed as soon as the telemetry that completes a tick arrives;
watchdog timeouts run on wall time x ``time_scale`` (see `runtime.clock`).

What does not depend on the link (controller health and fallback, tilt / rate / geofence
limits, references, the take-off -> mission schedule, the result, progress and log rows) is
`supervisor.FlightSupervisor`'s, shared with the MAVSDK backend.
"""

from __future__ import annotations

import gc
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from hmmpc_offboard.control.cascade import Cascade
from hmmpc_offboard.estimation import TelemetrySample
from hmmpc_offboard.mavlink.decode import (
    Ack,
    GroundTruth,
    Health,
    Heartbeat,
    HomePosition,
    LandedState,
    Px4Event,
    StatusText,
)
from hmmpc_offboard.mavlink.encode import AttitudeTarget, climb_rate_thrust, encode_setpoint
from hmmpc_offboard.mavlink.link import Link, PendingCommand
from hmmpc_offboard.mavlink.profiles import (
    GUID_OPTIONS_SET_ATTITUDE_TARGET_THRUST,
    MASK_RATES_THRUST,
    AutopilotProfile,
    make_profile,
)
from hmmpc_offboard.mavlink.thrust import HoverThrustEstimator
from hmmpc_offboard.model import NominalModel
from hmmpc_offboard.runtime.config import RunnerConfig
from hmmpc_offboard.runtime.flightlog import FlightLog
from hmmpc_offboard.runtime.missions import Mission
from hmmpc_offboard.runtime.supervisor import (
    FLYING,
    LOG_COLUMNS,
    FlightSupervisor,
    Phase,
    RunResult,
)
from hmmpc_offboard.types import Reference, VehicleState

# LOG_COLUMNS, Phase and RunResult live in `supervisor` (shared with the MAVSDK backend);
# this module keeps exporting them: it is where callers have always imported them from.
__all__ = ["LOG_COLUMNS", "Phase", "RunResult", "Runner"]

MSG_ATTITUDE_QUATERNION, MSG_LOCAL_POSITION_NED, MSG_HIGHRES_IMU = 31, 32, 105
MSG_EXTENDED_SYS_STATE, MSG_SYS_STATUS = 245, 1
MSG_HIL_STATE_QUATERNION, MSG_HOME_POSITION = 115, 242
PROBE_ARM_S = 5.0
BOOT_WAIT_S = 30.0
RETRY_INTERVAL_S = 1.0


@dataclass
class _ModeRequest:
    mode: str
    purpose: str
    pending: PendingCommand | None = None
    attempts: int = 0
    sent_at: float = -math.inf
    first_at: float = -math.inf
    acks: list[str] = field(default_factory=list)


class Runner(FlightSupervisor):
    """Flies ``mission`` with ``config.controller`` over ``link``.

    Parameters
    ----------
    link : an open `Link` (socket or in-memory).
    model : the controller's nominal vehicle model.
    mission : what to fly after take-off.
    config : controller, rates, limits, failsafes, geofence.
    log : an unopened `FlightLog` with `LOG_COLUMNS` (or None).
    controller_factory : ``name -> Cascade``; default `build_controller` with the configured
        output level. Tests inject misbehaving controllers here.
    time_scale : the SITL's real-time factor (1 on a vehicle).
    ardupilot_gps : ArduCopter: fly GUIDED (True) or GUIDED_NOGPS.
    progress : called about once per second of watchdog time with a status dict.
    """

    def __init__(
        self,
        link: Link,
        model: NominalModel,
        mission: Mission,
        config: RunnerConfig | None = None,
        *,
        log: FlightLog | None = None,
        controller_factory: Callable[[str], Cascade] | None = None,
        time_scale: float = 1.0,
        ardupilot_gps: bool = True,
        wall: Callable[[], float] = time.monotonic,
        progress: Callable[[dict[str, Any]], None] | None = None,
        connect_timeout_s: float = 30.0,
    ) -> None:
        self.link = link
        super().__init__(
            model,
            mission,
            config,
            log=log,
            controller_factory=controller_factory,
            time_scale=time_scale,
            wall=wall,
            progress=progress,
            connect_timeout_s=connect_timeout_s,
        )
        self.ardupilot_gps = ardupilot_gps
        self.profile: AutopilotProfile | None = None
        self._speed_up_m_s, self._speed_dn_m_s = 2.5, 1.5
        self._mode_req: _ModeRequest | None = None
        self._arm_pending: PendingCommand | None = None
        self._arm_attempts = 0
        self._arm_sent_at = -math.inf
        self._arm_acks: list[str] = []
        self._disarm_attempts = 0
        self._disarm_sent_at = -math.inf
        self._disarm_first_wall = math.inf
        self._new_attitude = False
        self._last_att_wall = -math.inf
        self._att_rx_wall = 0.0
        self.landed_state = 0
        self.health: Health | None = None
        self.home: HomePosition | None = None
        self.truth: GroundTruth | None = None  # newest sample (never fed to control)
        self._truth_ned: np.ndarray | None = None
        self._truth_sq_err = np.zeros(3)
        self._truth_n = 0
        self.truth_samples = 0
        self._last_tick_wall = -math.inf
        self.setpoints_sent = 0
        self._statustext_mark = 0
        self._said: dict[str, float] = {}  # autopilot text -> wall time last logged
        self._failsafe_reason = ""
        self._outcome_pending = ""
        self._link_lost_at = 0.0
        self._last_target: AttitudeTarget | None = None

    # -- public ---------------------------------------------------------------------------------
    def run(self) -> RunResult:
        """Setup, then loop until the run ends. Returns the `RunResult`."""
        try:
            self.setup()
            # Everything built so far lives for the whole flight: move it out of the
            # collector's view so a full collection cannot pause a tick for tens of ms.
            gc.collect()
            gc.freeze()
            while self.step(0.002):
                pass
        finally:
            self.close()
        assert self.result is not None
        return self.result

    def close(self) -> None:
        self._close_log()

    # -- setup (blocking; nothing streams yet) ------------------------------------------------
    def setup(self) -> None:
        link = self.link
        if self.log is not None and self.log._fh is None:
            self.log.open()
        # Build (design, OSQP set-up) before talking: a stall on a live link reads as a loss.
        self.ctrl = self._factory(self.cfg.controller)
        for note in getattr(self.ctrl, "design_notes", ()):
            self._event(f"controller design: {note}")
            if self.progress is not None:
                self.progress({"note": f"controller design: {note}"})
        if self.cfg.fallback != "none" and self.cfg.fallback != self.cfg.controller:
            self.fallback = self._factory(self.cfg.fallback)
        self._check_mission_in_fence()
        hb = link.wait_heartbeat(self.connect_timeout_s)
        self.profile = make_profile(hb.autopilot, gps=self.ardupilot_gps)
        link.profile = self.profile
        self._event(
            f"connected: system {hb.sysid}, {self.profile.name}, mode "
            f"{self.profile.mode_name(hb.custom_mode)}"
        )
        hover = link.read_param(self.profile.hover_param)
        if link.signing and link.stats.signed_ok == 0 and link.mav.signing.badsig_count > 0:
            # Its heartbeats pass as "unsigned allowed", nothing else verifies: flying on
            # would only end later in "no healthy estimate".
            self._finish(
                "refused", "signing: no frame from the autopilot verified" + link.signing_hint()
            )
            return
        if hover is None or not 0.05 <= hover <= 0.95:
            self._event(
                f"{self.profile.hover_param} = {hover!r} unusable: seeding hover thrust 0.5"
            )
            hover = 0.5
        self.thrust_map.set_hover_norm(hover)
        self._event(f"hover thrust {hover:.3f} from {self.profile.hover_param}")
        if self.cfg.hover_estimator:
            self.hte = HoverThrustEstimator(hover, gravity_m_s2=self.model.gravity_m_s2)
        if self.profile.name == "ardupilot":
            guid = link.read_param("GUID_OPTIONS")
            has_bit = guid is not None and (int(guid) & GUID_OPTIONS_SET_ATTITUDE_TARGET_THRUST)
            if not has_bit:
                if self.cfg.ardupilot_thrust != "climb-rate":
                    self._finish(
                        "refused",
                        f"ArduCopter GUID_OPTIONS = {guid!r}: bit 3 (8) is not set, so "
                        "SET_ATTITUDE_TARGET thrust would be read as a climb-rate command. Set "
                        "it (e.g. 'param set GUID_OPTIONS 8') or choose ardupilot_thrust = "
                        "'climb-rate' to fly its climb-rate mode knowingly",
                    )
                    return
                self.climb_rate_mode = True
                up = link.read_param("WPNAV_SPEED_UP")
                dn = link.read_param("WPNAV_SPEED_DN")
                self._speed_up_m_s = (up or 250.0) / 100.0
                self._speed_dn_m_s = (dn or 150.0) / 100.0
                self._event(
                    "ArduCopter climb-rate thrust mode (GUID_OPTIONS bit 3 clear): "
                    f"v_up {self._speed_up_m_s} m/s, v_down {self._speed_dn_m_s} m/s"
                )
        for msg_id, hz in (
            (MSG_ATTITUDE_QUATERNION, self.cfg.rate_hz),
            (MSG_LOCAL_POSITION_NED, self.cfg.position_rate_hz),
            (MSG_HIGHRES_IMU, 50.0),
            (MSG_EXTENDED_SYS_STATE, 5.0),
            (MSG_SYS_STATUS, 2.0),
        ):
            p = link.command(511, float(msg_id), 1e6 / hz, timeout_s=1.5)
            if not p.accepted:
                self._event(f"SET_MESSAGE_INTERVAL {msg_id} at {hz:g} Hz: {p.describe()}")
        if self.cfg.ground_truth:
            # At the tick rate: each tick's state then has a truth sample of the same time.
            hz = self.cfg.rate_hz
            p = link.command(511, float(MSG_HIL_STATE_QUATERNION), 1e6 / hz, timeout_s=1.5)
            self._event(
                f"ground truth (HIL_STATE_QUATERNION) at {hz:g} Hz: {p.describe()}"
                + ("" if p.accepted else " (no truth columns)")
            )
            link.command(512, float(MSG_HOME_POSITION), timeout_s=0.5)  # origin of the frame
        self._enter(Phase.WAIT_ESTIMATE)

    # -- loop -----------------------------------------------------------------------------------
    def step(self, timeout_s: float = 0.0) -> bool:
        """One loop iteration. Returns False once the run has ended."""
        if self.result is not None:
            return False
        for d in self.link.poll(timeout_s):
            self._ingest(d)
        if self._new_attitude:
            self._new_attitude = False
            t = self.est.t_newest_s
            if self.grid.due(t):
                self._tick(t)
        now = self.clock.watchdog_s()
        self._manage(now)
        self._untimed_stream(now)
        self.link.service()
        if self.log is not None:
            self.log.tick()
        self._report_progress(now)
        return self.result is None

    def _ingest(self, d: Any) -> None:
        if isinstance(d, TelemetrySample):
            if not self.est.update(d):
                return  # implausible: its source goes stale, the stale failsafe acts
            if d.kind in ("attitude", "odometry"):
                self._new_attitude = True
                self._last_att_wall = self.wall()
                self._att_rx_wall = self._last_att_wall
            elif d.kind == "imu" and self.hte is not None and d.accel_frd is not None:
                # landed_state 0: no EXTENDED_SYS_STATE
                self._feed_hover_estimator(d, self._phase_age_t(d.t_s), self.landed_state)
        elif isinstance(d, GroundTruth):
            self._on_truth(d)
        elif isinstance(d, HomePosition):
            self.home = d
        elif isinstance(d, LandedState):
            self.landed_state = d.landed_state
        elif isinstance(d, Health):
            self.health = d
        elif isinstance(d, StatusText | Px4Event):
            # PX4 says many things twice (an EVENT and its STATUSTEXT twin): log each once.
            now = self.wall()
            last = self._said.get(d.text)
            self._said[d.text] = now
            if last is None or now - last > 2.0:
                self._event(f"autopilot: {d.text}")
        elif isinstance(d, Heartbeat):
            # The pilot (or a GCS, or the autopilot's failsafe) took over: stop before the
            # next tick can send another setpoint.
            p = self.profile
            if p is not None and self.phase in (Phase.ARM, *FLYING) and self.result is None:
                if d.custom_mode != p.custom_mode(p.offboard_mode):
                    self._pilot(d, f"during {self.phase.name.lower()}")
        elif isinstance(d, Ack):
            pass  # the link matches ACKs

    def _on_truth(self, g: GroundTruth) -> None:
        """Keep the newest truth sample and score it: it goes nowhere near the estimator."""
        self.truth = g
        self.truth_samples += 1
        if self.home is None:
            self._truth_ned = None  # no frame yet: HOME_POSITION ties geodetic to local
            return
        self._truth_ned = g.local_ned(self.home)
        if self.phase == Phase.MISSION and self._hold_ref is None and self._placed is not None:
            assert self._t_mission0 is not None
            tm = g.t_s - self._t_mission0
            if 0.0 <= tm <= self.mission.duration_s:
                e = self._truth_ned - self._placed.at(tm).pos_ned
                self._truth_sq_err += e * e
                self._truth_n += 1

    def _phase_age_t(self, t: float) -> float:
        return 0.0 if self._phase_t is None else t - self._phase_t

    # -- the tick: state -> setpoint ------------------------------------------------------------
    def _tick(self, t: float) -> None:
        state = self._tick_state(t)
        target: AttitudeTarget | None = None
        ref: Reference | None = None
        ctrl_s = math.nan
        infos: dict[str, Any] = {}
        ph = self.phase
        if ph in (Phase.PRESTREAM, Phase.SET_MODE, Phase.ARM):
            target = AttitudeTarget(MASK_RATES_THRUST, (1.0, 0.0, 0.0, 0.0), 0.0, 0.0, 0.0, 0.0)
            if ph == Phase.PRESTREAM and self._phase_age_t(t) >= self.cfg.prestream_s:
                self._request_mode(self.profile.offboard_mode, "offboard")  # type: ignore[union-attr]
                self._enter(Phase.SET_MODE)
        elif self.streaming and self._stream_kind == "control" and state is not None:
            ref, ctrl, out, infos, ctrl_s = self._run_controller(t, state)
            override = self._climb_rate(state, ref) if self.climb_rate_mode else None
            target = encode_setpoint(out, self.thrust_map, thrust_override=override)
            if self.phase in FLYING:
                self._controller_health(ctrl, infos, target)
            if self.phase in FLYING and self.result is None:
                self._flight_checks(state)
            if self._stream_kind == "level":  # a check above just judged the output unfit
                target = self._level_target(state)
        elif self.streaming and (self._stream_kind == "level" or state is None):
            target = self._level_target(state)
        self._score(state, ref)
        if target is not None and self.streaming and self.result is None:
            if not target.finite():
                target = self._level_target(state)
            self.link.send_attitude_target(target, round(t * 1000))
            self.setpoints_sent += 1
            self._last_target = target
            self._last_tick_wall = self.clock.watchdog_s()
            if self.hte is not None:
                self.hte.command(target.thrust, t)
            self.latencies_s.append(self.wall() - self._att_rx_wall)
        self._schedule(t)
        self._log_row(t, state, ref, target if self.streaming else None, infos, ctrl_s)

    def _climb_rate(self, state: VehicleState, ref: Reference) -> float:
        # ArduCopter climb-rate mode: its own altitude controller closes the loop, we feed it
        # the reference climb rate plus a proportional altitude correction.
        climb = -float(ref.vel_ned[2]) + 1.0 * float(state.pos_ned[2] - ref.pos_ned[2])
        return climb_rate_thrust(climb, self._speed_up_m_s, self._speed_dn_m_s)

    # -- state machine outside ticks ----------------------------------------------------------
    def _manage(self, now: float) -> None:
        if self.result is not None:
            return
        fs = self.cfg.failsafe
        hb = self.link.heartbeat
        ph = self.phase
        if self.interrupts:
            self._on_interrupt()
            if self.result is not None:
                return
        # link lost: no heartbeat for link_timeout_s (watchdog time)
        hb_age = self.link.heartbeat_age_s() * self.clock.time_scale
        # Once the autopilot flies the landing itself, a lost link changes nothing we do.
        landing_itself = ph == Phase.LAND and self._mode_req is None
        if (
            ph not in (Phase.SETUP, Phase.LINK_LOST)
            and not landing_itself
            and hb_age > fs.link_timeout_s
        ):
            self._on_link_lost(now, hb_age)
            return
        if ph == Phase.LINK_LOST:
            self._manage_link_lost(now)
            return
        if ph == Phase.DISARM:
            self._manage_disarm(now, hb)
            return
        if ph == Phase.WAIT_ESTIMATE:
            if self.est.state() is not None and hb is not None:
                if hb.armed:
                    self._finish(
                        "aborted", "the vehicle is already armed: start on the ground, disarmed"
                    )
                    return
                if not self._booted(hb) and now - self._phase_w < BOOT_WAIT_S:
                    return
                self.streaming, self._stream_kind = True, "idle"
                # Tick statistics count the stream: the setup's blocking reads (params,
                # intervals) leave a backlog that is not a missed setpoint.
                self.grid.reset()
                self._enter(Phase.PRESTREAM)
            elif now - self._phase_w > self._estimate_wait_s():
                self._finish(
                    "aborted",
                    f"no healthy estimate within {self._estimate_wait_s():g} s: stale "
                    f"{', '.join(self.est.stale_sources()) or 'heartbeat'}"
                    + (f" ({self.est.last_rejection})" if self.est.last_rejection else "")
                    + self.link.signing_hint(),
                )
            return
        if ph in (Phase.PRESTREAM, Phase.SET_MODE, Phase.ARM, *FLYING, Phase.LAND):
            if self.streaming and self._telemetry_stale():
                if ph in FLYING or ph == Phase.LAND:
                    self._failsafe(f"telemetry stale: {self._stale_text()}", "level")
                else:
                    self._ground_abort(
                        "aborted", f"telemetry stale before take-off: {self._stale_text()}"
                    )
                return
        assert hb is not None and self.profile is not None
        offboard = self.profile.custom_mode(self.profile.offboard_mode)
        if ph == Phase.SET_MODE:
            self._manage_mode_request(now, on_confirm=lambda: self._begin_arm(now))
            return
        if ph == Phase.ARM:
            if hb.custom_mode != offboard:
                self._pilot(hb, "while arming")
                return
            self._manage_arm(now, hb)
            return
        if ph in FLYING:
            if hb.custom_mode != offboard:
                self._pilot(hb, f"during {ph.name.lower()}")
            elif not hb.armed:  # TAKEOFF starts only after a heartbeat showed armed
                self.streaming = False
                self._finish(
                    "aborted",
                    "the autopilot disarmed the vehicle in flight",
                    safe=None,
                    confirmed=False,
                )
            return
        if ph == Phase.LAND:
            self._manage_land(now, hb)
            return
        if ph == Phase.FAILSAFE:
            self._manage_failsafe(now, hb)

    def _estimate_wait_s(self) -> float:
        """How long WAIT_ESTIMATE waits. ArduCopter sends no LOCAL_POSITION_NED before its EKF
        origin is set (GPS lock, part of what its ~40 s pre-arm waits for): as long as the
        pre-arm timeout there; PX4 has a local position within ~1 s."""
        if self.profile is not None and self.profile.name == "ardupilot":
            return max(30.0, self.cfg.failsafe.prearm_timeout_s)
        return 30.0

    def _booted(self, hb: Heartbeat) -> bool:
        """The autopilot finished booting: a STANDBY heartbeat or passing pre-arm checks.
        PX4 left in OFFBOARD without setpoints reports neither until setpoints flow, so that
        case goes ahead; after BOOT_WAIT_S the runner goes ahead anyway (arming decides)."""
        assert self.profile is not None
        if hb.custom_mode == self.profile.custom_mode(self.profile.offboard_mode):
            return True
        return hb.system_status >= 3 or bool(self.health and self.health.prearm_ok)

    def _prearm_pending(self) -> bool:
        """SYS_STATUS reports PREARM_CHECK and it does not pass yet (MAVSDK's is_armable).
        Checked in the offboard mode: ArduCopter's checks depend on the mode."""
        return self.health is not None and self.health.prearm_ok is False

    def _untimed_stream(self, now: float) -> None:
        """Keep the level setpoint flowing when telemetry (which drives ticks) has stopped."""
        if not (self.streaming and self._stream_kind == "level" and self.result is None):
            return
        if now - self._last_tick_wall < 2.0 / self.cfg.rate_hz:
            return
        tgt = self._level_target(None)
        t_ms = round(max(self.est.t_newest_s, 0.0) * 1000)
        self.link.send_attitude_target(tgt, t_ms)
        self.setpoints_sent += 1
        self._last_tick_wall = now

    # -- mode requests --------------------------------------------------------------------------
    def _request_mode(self, mode: str, purpose: str) -> None:
        now = self.clock.watchdog_s()
        self._mode_req = _ModeRequest(mode, purpose, first_at=now)
        self._statustext_mark = len(self.events)
        self._send_mode(now)

    def _send_mode(self, now: float) -> None:
        r = self._mode_req
        assert r is not None
        r.attempts += 1
        r.sent_at = now
        r.pending = self.link.set_mode(r.mode)
        self._event(f"request {r.mode} ({r.purpose}), attempt {r.attempts}")

    def _mode_confirmed(self) -> bool:
        hb, r = self.link.heartbeat, self._mode_req
        assert r is not None and self.profile is not None
        return hb is not None and hb.custom_mode == self.profile.custom_mode(r.mode)

    def _manage_mode_request(self, now: float, on_confirm: Callable[[], None]) -> None:
        r = self._mode_req
        assert r is not None
        if self._mode_confirmed():
            self._event(f"{r.mode} confirmed by heartbeat")
            self._mode_req = None
            on_confirm()
            return
        p = r.pending
        if p is not None and p.done:
            desc = p.describe()
            if not r.acks or r.acks[-1] != desc:
                r.acks.append(desc)
        rejected = p is not None and p.done and not p.accepted
        if rejected or now - r.sent_at >= self.cfg.failsafe.mode_confirm_s:
            if r.attempts < self.cfg.failsafe.mode_attempts:
                if now - r.sent_at >= RETRY_INTERVAL_S:
                    self._send_mode(now)
            elif now - r.sent_at >= (RETRY_INTERVAL_S if rejected else 0.0):
                self._mode_failed(r)

    def _mode_failed(self, r: _ModeRequest) -> None:
        texts = self._autopilot_texts()
        why = (
            f"{r.mode} not confirmed after {r.attempts} attempts (ACK: "
            f"{', '.join(r.acks) or 'none'}){texts}"
        )
        if r.purpose == "offboard":
            self.streaming = False
            self._finish("refused", f"autopilot refused {r.mode}: {why}")
        elif r.purpose == "land":
            self._event(why)
            self._failsafe(f"land mode refused: {why}", "control", request=True)
        else:
            self.streaming = False
            self._finish(
                self._outcome_pending or "failsafe",
                f"{self._failsafe_reason}; safe mode {why}",
                safe=r.mode,
                confirmed=False,
            )

    def _autopilot_texts(self) -> str:
        texts = [e for _, e in self.events[self._statustext_mark :] if e.startswith("autopilot:")]
        # A refusal that is really a signing mismatch says so (otherwise it reads "ACK: none").
        return (("; " + " | ".join(texts[-3:])) if texts else "") + self.link.signing_hint()

    # -- arming ---------------------------------------------------------------------------------
    def _begin_arm(self, now: float) -> None:
        self._enter(Phase.ARM)
        self._statustext_mark = len(self.events)
        if not self._prearm_pending():
            self._send_arm(now)
        else:
            self._event("waiting for the pre-arm checks (SYS_STATUS)")

    def _send_arm(self, now: float) -> None:
        self._arm_attempts += 1
        self._arm_sent_at = now
        self._arm_pending = self.link.arm(True)
        self._event(f"arm, attempt {self._arm_attempts}")

    def _manage_arm(self, now: float, hb: Heartbeat) -> None:
        if hb.armed:
            self._event("armed (heartbeat)")
            self._begin_takeoff()
            return
        if self._arm_attempts == 0:
            wait_s = now - self._phase_w
            if not self._prearm_pending():
                self._send_arm(now)
            elif wait_s > self.cfg.failsafe.prearm_timeout_s:
                acks = f" (probe ARM: {', '.join(self._arm_acks)})" if self._arm_acks else ""
                self._ground_abort(
                    "refused",
                    "the autopilot's pre-arm checks did not pass within "
                    f"{self.cfg.failsafe.prearm_timeout_s:g} s in "
                    f"{self.profile.offboard_mode}{acks}{self._autopilot_texts()}",  # type: ignore[union-attr]
                )
            elif wait_s > PROBE_ARM_S and self._arm_pending is None:
                # One early ARM makes the autopilot say why it is not ready (STATUSTEXT);
                # if it arms after all, fine: the heartbeat decides.
                self._event("pre-arm still failing: one probe ARM to learn why")
                self._arm_pending = self.link.arm(True)
            elif self._arm_pending is not None and self._arm_pending.done:
                d = self._arm_pending.describe()
                if d not in self._arm_acks:
                    self._arm_acks.append(d)
            return
        p = self._arm_pending
        if p is not None and p.done:
            d = p.describe()
            if not self._arm_acks or self._arm_acks[-1] != d:
                self._arm_acks.append(d)
        rejected = p is not None and p.done and not p.accepted
        if rejected or now - self._arm_sent_at >= self.cfg.failsafe.mode_confirm_s:
            if self._arm_attempts < self.cfg.failsafe.arm_attempts:
                if now - self._arm_sent_at >= RETRY_INTERVAL_S:
                    self._send_arm(now)
            elif now - self._arm_sent_at >= (RETRY_INTERVAL_S if rejected else 0.0):
                self._ground_abort(
                    "refused",
                    f"arming refused after {self._arm_attempts} attempts (ACK: "
                    f"{', '.join(self._arm_acks) or 'none'}){self._autopilot_texts()}",
                )

    # -- abort on the ground ---------------------------------------------------------------------
    def _ground_abort(self, outcome: str, reason: str) -> None:
        """End a run that stops before take-off. Once an arm command has gone out the vehicle
        may be armed (a late ACK, a slow heartbeat): then it is disarmed, and the disarm
        confirmed from the heartbeat, before the run reports; an autopilot that will not
        disarm is sent to its land mode. Nothing is streamed meanwhile: a level setpoint
        carries hover thrust, which on the ground is a take-off."""
        self.streaming = False
        hb = self.link.heartbeat
        arm_sent = self._arm_attempts > 0 or self._arm_pending is not None
        if not (arm_sent or (hb is not None and hb.armed)):
            self._finish(outcome, reason)
            return
        self._outcome_pending, self._failsafe_reason = outcome, reason
        self._disarm_attempts = 0
        self._disarm_sent_at = -math.inf
        self._disarm_first_wall = math.inf
        self._event(f"abort after an arm command ({reason}): disarming")
        self._enter(Phase.DISARM)

    def _manage_disarm(self, now: float, hb: Heartbeat | None) -> None:
        assert self.profile is not None
        # Only a heartbeat that left after our first DISARM counts: an older one showing
        # "disarmed" may predate an ARM that is about to take effect.
        fresh = (
            hb is not None
            and self._disarm_attempts > 0
            and (self.link.heartbeat_wall or -math.inf) > self._disarm_first_wall
        )
        if fresh and not hb.armed:  # type: ignore[union-attr]
            self._finish(
                self._outcome_pending,
                f"{self._failsafe_reason}; disarmed (confirmed by heartbeat)",
                safe="disarm",
                confirmed=True,
            )
            return
        if now - self._disarm_sent_at < RETRY_INTERVAL_S:
            return
        if self._disarm_attempts < self.cfg.failsafe.arm_attempts:
            if self._disarm_attempts == 0:
                self._disarm_first_wall = self.link.wall()
            self._disarm_attempts += 1
            self._disarm_sent_at = now
            self.link.arm(False)
            self._event(f"disarm, attempt {self._disarm_attempts}")
            return
        # It will not disarm: its own land mode brings it down and disarms it.
        self._failsafe_reason += f"; disarm refused {self._disarm_attempts} times"
        self._enter(Phase.FAILSAFE)
        self._request_mode(self.profile.land_mode, "safe")

    # -- landing --------------------------------------------------------------------------------
    def _begin_land(self, outcome: str, why: str) -> None:
        s = self._last_state
        if s is not None:
            self._hold_at(s)
        self._outcome_pending = outcome
        self._failsafe_reason = why
        self._enter(Phase.LAND)
        assert self.profile is not None
        self._request_mode(self.profile.land_mode, "land")

    def _manage_land(self, now: float, hb: Heartbeat) -> None:
        assert self.profile is not None
        if self._mode_req is not None:
            land_cm = self.profile.custom_mode(self.profile.land_mode)
            offb = self.profile.custom_mode(self.profile.offboard_mode)
            if hb.custom_mode not in (land_cm, offb):
                self._pilot(hb, "while landing")
                return
            self._manage_mode_request(now, on_confirm=self._land_confirmed)
            return
        if not hb.armed:
            self._event("disarmed: landed")
            self._finish(
                self._outcome_pending,
                self._failsafe_reason,
                safe=self.profile.land_mode,
                confirmed=True,
            )
            return
        self._disarm_if_grounded(now, self.landed_state)
        if now - self._phase_w > self.cfg.land_timeout_s:
            self._finish(
                self._outcome_pending,
                f"{self._failsafe_reason}; still armed "
                f"{self.cfg.land_timeout_s:g} s after {self.profile.land_mode}",
                safe=self.profile.land_mode,
                confirmed=True,
            )

    def _land_confirmed(self) -> None:
        # The autopilot flies the landing: stop streaming (PX4 ignores setpoints outside
        # OFFBOARD; ArduCopter ignores them outside GUIDED).
        self.streaming = False
        self._phase_w = self.clock.watchdog_s()

    # -- failsafes ------------------------------------------------------------------------------
    def _failsafe(self, reason: str, stream: str, *, request: bool = True) -> None:
        if self.phase == Phase.FAILSAFE or self.result is not None:
            return
        assert self.profile is not None
        self._event(f"FAILSAFE: {reason}")
        self._failsafe_reason = reason
        if self._outcome_pending not in ("link_lost", "interrupted"):
            self._outcome_pending = "failsafe"
        self._stream_kind = stream
        self.streaming = True
        self._enter(Phase.FAILSAFE)
        mode = self.profile.safe_mode(self.cfg.failsafe.safe_mode)  # type: ignore[arg-type]
        self._request_mode(mode, "safe")

    def _manage_failsafe(self, now: float, hb: Heartbeat) -> None:
        assert self.profile is not None and self._mode_req is not None
        offb = self.profile.custom_mode(self.profile.offboard_mode)
        if not self._mode_confirmed() and hb.custom_mode != offb:
            # Someone else (pilot, GCS, the autopilot's own failsafe) chose a mode: never
            # fight it. It is the safe mode now.
            name = self.profile.mode_name(hb.custom_mode)
            self.streaming = False
            self._event(f"autopilot now in {name} (not requested by us): accepted")
            self._finish(
                self._outcome_pending or "failsafe",
                self._failsafe_reason,
                safe=name,
                confirmed=True,
            )
            return

        def confirmed() -> None:
            self.streaming = False
            r_mode = self.profile.mode_name(hb.custom_mode)  # type: ignore[union-attr]
            self._finish(
                self._outcome_pending or "failsafe",
                self._failsafe_reason,
                safe=r_mode,
                confirmed=True,
            )

        self._manage_mode_request(now, on_confirm=confirmed)

    def _pilot(self, hb: Heartbeat, when: str) -> None:
        assert self.profile is not None
        # Stop at once: a setpoint after the pilot took over could fight the pilot.
        self.streaming = False
        name = self.profile.mode_name(hb.custom_mode)
        self._event(f"mode changed to {name} {when}: stopped streaming")
        self._finish(
            "pilot",
            f"mode changed to {name} {when} by the pilot, a GCS or the "
            "autopilot's failsafe: control handed over",
            safe=name,
            confirmed=True,
        )

    def _on_link_lost(self, now: float, hb_age: float) -> None:
        # Nothing we send is known to arrive and we have no fresh state: stop streaming, so
        # the autopilot's own offboard-loss failsafe (COM_OBL_RC_ACT / GUID_TIMEOUT) applies,
        # and wait for the link to come back to request and confirm the safe mode.
        self._event(f"LINK LOST: no heartbeat for {hb_age:.1f} s")
        if self.phase == Phase.DISARM:
            self._finish(
                self._outcome_pending,
                f"{self._failsafe_reason}; link lost ({hb_age:.1f} s without heartbeat) "
                "before the disarm was confirmed: the vehicle may still be armed",
                safe="disarm",
                confirmed=False,
            )
            return
        was_flying = self.phase in (*FLYING, Phase.LAND, Phase.FAILSAFE, Phase.ARM)
        self.streaming = False
        if not was_flying:
            self._finish(
                "link_lost", f"link lost ({hb_age:.1f} s without heartbeat) before take-off"
            )
            return
        self._failsafe_reason = f"link lost ({hb_age:.1f} s without heartbeat)"
        self._mode_req = None  # whatever was pending is moot; re-decided when the link returns
        self._link_lost_at = now
        self._enter(Phase.LINK_LOST)

    def _manage_link_lost(self, now: float) -> None:
        assert self.profile is not None
        hb = self.link.heartbeat
        fresh = self.link.heartbeat_age_s() * self.clock.time_scale < 1.5
        if hb is not None and fresh:
            offb = self.profile.custom_mode(self.profile.offboard_mode)
            if hb.custom_mode != offb:
                name = self.profile.mode_name(hb.custom_mode)
                self._event(f"link back: autopilot in {name} (its own failsafe): accepted")
                self._finish("link_lost", self._failsafe_reason, safe=name, confirmed=True)
                return
            self._event("link back, still in offboard: requesting the safe mode")
            self._outcome_pending = "link_lost"
            self._stream_kind, self.streaming = "level", True
            self._enter(Phase.FAILSAFE)
            self._request_mode(
                self.profile.safe_mode(self.cfg.failsafe.safe_mode),  # type: ignore[arg-type]
                "safe",
            )
            return
        if now - self._link_lost_at > self.cfg.failsafe.link_give_up_s:
            self._finish(
                "link_lost",
                f"{self._failsafe_reason}; not back within "
                f"{self.cfg.failsafe.link_give_up_s:g} s: the autopilot's own failsafe "
                "is in charge",
                confirmed=False,
            )

    def _on_interrupt(self) -> None:
        ph = self.phase
        assert self.profile is not None or ph == Phase.SETUP
        if self.interrupts >= 2:
            self.interrupts = 0
            self.streaming = False
            if self.profile is not None and ph in (*FLYING, Phase.LAND, Phase.FAILSAFE):
                hold = self.profile.safe_mode("hold")
                self.link.set_mode(hold)
                self._finish(
                    "interrupted",
                    f"second Ctrl-C: {hold} requested, exiting without confirmation",
                    safe=hold,
                    confirmed=False,
                )
            else:
                self._finish("interrupted", "second Ctrl-C")
            return
        if getattr(self, "_interrupt_handled", False):
            return
        self._interrupt_handled = True
        if ph in FLYING:
            self._event("Ctrl-C: landing (Ctrl-C again: hold and exit)")
            self._begin_land("interrupted", "Ctrl-C")
        elif ph in (Phase.LAND, Phase.FAILSAFE):
            pass  # already on the way to a safe mode
        elif ph != Phase.DISARM:
            self._ground_abort("interrupted", f"Ctrl-C during {ph.name.lower()}: nothing flown")

    # -- the supervisor's hooks -----------------------------------------------------------------
    def _mission_complete(self) -> None:
        self._event("mission complete")
        self._begin_land("completed", "mission complete")

    def _disarm(self) -> None:
        self.link.arm(False)

    def _attitude_rx_wall(self) -> float:
        return self._last_att_wall

    def _mode_name(self) -> str:
        hb = self.link.heartbeat
        return self.profile.mode_name(hb.custom_mode) if (hb and self.profile) else ""

    def _armed(self) -> bool:
        hb = self.link.heartbeat
        return bool(hb.armed) if hb else False

    def _status_row(self) -> dict[str, Any]:
        hb = self.link.heartbeat
        return {
            "custom_mode": hb.custom_mode if hb else None,
            "armed": hb.armed if hb else None,
            "landed_state": self.landed_state,
            "rx_bytes": self.link.stats.rx_bytes,
        }

    def _setpoints_total(self) -> int:
        return self.setpoints_sent

    def _link_stats(self) -> dict[str, Any]:
        return {
            "duplicate_acks": self.link.stats.duplicate_acks,
            "undecodable": dict(self.link.stats.undecodable),
        }

    def _truth_stats(self) -> dict[str, Any]:
        return {"truth_samples": self.truth_samples, "truth_mission_samples": self._truth_n}

    def _truth_rmse_m(self) -> list[float] | None:
        return np.sqrt(self._truth_sq_err / self._truth_n).tolist() if self._truth_n else None

    def _truth_cells(self, row: dict[str, Any], t: float, ref: Reference | None) -> None:
        g, g_ned = self.truth, self._truth_ned
        # A sample more than 1.5 ticks from this tick's time would score a different state.
        if g is not None and g_ned is not None and abs(g.t_s - t) <= 1.5 / self.cfg.rate_hz:
            row["truth_pos_n_m"], row["truth_pos_e_m"], row["truth_pos_d_m"] = (
                float(x) for x in g_ned
            )
            row["truth_vel_n_m_s"], row["truth_vel_e_m_s"], row["truth_vel_d_m_s"] = (
                float(x) for x in g.vel_ned
            )
            if ref is not None:
                row["truth_err_m"] = float(np.linalg.norm(g_ned - ref.pos_ned))
