"""The offboard runner: fly a controller over a MAVLink `ClientLink`, safely.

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
from dataclasses import replace
from typing import Any

import numpy as np

from hmmpc_offboard.estimation import TelemetrySample
from hmmpc_offboard.frames import euler_from_quat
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
from hmmpc_offboard.mavlink.link import ClientLink, PendingCommand
from hmmpc_offboard.mavlink.profiles import (
    GUID_OPTIONS_SET_ATTITUDE_TARGET_THRUST,
    MASK_RATES_THRUST,
    AutopilotProfile,
    make_profile,
)
from hmmpc_offboard.mavlink.thrust import HoverThrustEstimator
from hmmpc_offboard.model import NominalModel
from hmmpc_offboard.runtime.config import RunnerConfig
from hmmpc_offboard.runtime.missions import Mission
from hmmpc_offboard.runtime.sequence import (
    CommandView,
    HeartbeatView,
    Observation,
)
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


def _command_view(p: PendingCommand | None) -> CommandView | None:
    return None if p is None else CommandView(p.done, p.accepted, p.describe() if p.done else "")


class Runner(FlightSupervisor):
    """Flies ``mission`` with ``config.controller`` over ``link``, executing the sequence.

    ``link``: an open `ClientLink` (socket or in-memory); ``ardupilot_gps``: ArduCopter flies
    GUIDED (True) or GUIDED_NOGPS; the rest (model, mission, config and the keywords log,
    controller_factory, time_scale, wall, progress, connect_timeout_s) as `FlightSupervisor`.
    """

    def __init__(
        self,
        link: ClientLink,
        model: NominalModel,
        mission: Mission,
        config: RunnerConfig | None = None,
        *,
        ardupilot_gps: bool = True,
        **common: Any,
    ) -> None:
        self.link = link
        super().__init__(model, mission, config, **common)
        self.ardupilot_gps = ardupilot_gps
        self.profile: AutopilotProfile | None = None
        self._speed_up_m_s, self._speed_dn_m_s = 2.5, 1.5
        self._mode_cmd: PendingCommand | None = None  # the sequence's newest mode request
        self._arm_cmd: PendingCommand | None = None  # its newest ARM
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
        self.truth_stamped = 0  # samples without a time of their own, stamped on arrival
        self._last_tick_wall = -math.inf
        self.setpoints_sent = 0
        self._statustext_mark = 0
        self._said: dict[str, float] = {}  # autopilot text -> wall time last logged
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
        self._apply(self.seq.connected(self.profile, self._observe()))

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
            # The pilot (or a GCS, or the autopilot's failsafe) took over: the sequence
            # stops the stream before the next tick can send another setpoint.
            if self.result is None:
                self._apply(self.seq.on_heartbeat(self._observe(hb=d)))
        elif isinstance(d, Ack):
            pass  # the link matches ACKs

    def _on_truth(self, g: GroundTruth) -> None:
        """Keep the newest truth sample and score it: it goes nowhere near the estimator."""
        if not math.isfinite(g.t_s):
            # No time of its own (PX4 SIH): it left with the telemetry of this instant, so
            # it takes the newest telemetry's autopilot time (within one stream period).
            t = self.est.t_newest_s
            if not math.isfinite(t):
                return
            if self.truth_stamped == 0:
                self._event(
                    "ground truth carries no time (time_usec = 0): stamped with the newest "
                    "telemetry time on arrival"
                )
            self.truth_stamped += 1
            g = replace(g, t_s=t)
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
            if ph == Phase.PRESTREAM:
                self._apply(self.seq.on_tick(self._observe()))
        elif self.streaming and self._stream_kind == "control" and state is not None:
            ref, ctrl, out, infos, ctrl_s = self._run_controller(t, state)
            override = self._climb_rate(state, ref) if self.climb_rate_mode else None
            target = encode_setpoint(out, self.thrust_map, thrust_override=override)
            if self.phase in FLYING:
                self._controller_health(ctrl, infos, target)
            if self.phase in FLYING and self.result is None:
                self._flight_checks(state)
            if self.phase in FLYING:
                self._response_check(state, target)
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

    # -- the sequence: observations in, actions out -------------------------------------------
    def _manage(self, now: float) -> None:
        if self.result is None:
            self._apply(self.seq.step(self._observe(now)))

    def _observe(self, now: float | None = None, hb: Heartbeat | None = None) -> Observation:
        """What the sequence needs to know, from the link, the estimator and the log."""
        link = self.link
        hb = hb if hb is not None else link.heartbeat
        t = self.est.t_newest_s
        healthy = self.est.state() is not None
        return Observation(
            now_s=self.clock.watchdog_s() if now is None else now,
            wall_s=link.wall(),
            t_s=t,
            phase_age_t_s=self._phase_age_t(t),
            heartbeat=None
            if hb is None
            else HeartbeatView(
                hb.custom_mode,
                bool(hb.armed),
                hb.system_status,
                link.heartbeat_wall if link.heartbeat_wall is not None else -math.inf,
            ),
            heartbeat_age_s=link.heartbeat_age_s() * self.clock.time_scale,
            prearm_ok=None if self.health is None else self.health.prearm_ok,
            estimate_ok=healthy,
            stale=self._stale_text() if self.streaming and self._telemetry_stale() else None,
            estimate_problem="" if healthy else self._estimate_problem(),
            mode_ack=_command_view(self._mode_cmd),
            arm_ack=_command_view(self._arm_cmd),
            texts=self._autopilot_texts(),
            interrupts=self.interrupts,
        )

    def _estimate_problem(self) -> str:
        return (
            f"{', '.join(self.est.stale_sources()) or 'heartbeat'}"
            + (f" ({self.est.last_rejection})" if self.est.last_rejection else "")
            + self.link.signing_hint()
        )

    def _send_mode(self, mode: str, tracked: bool) -> None:
        pending = self.link.set_mode(mode)
        if tracked:
            self._mode_cmd = pending

    def _send_arm(self, arm: bool) -> None:
        pending = self.link.arm(arm)
        if arm:
            self._arm_cmd = pending

    def _mark_texts(self) -> None:
        self._statustext_mark = len(self.events)

    def _landed_state(self) -> int:
        return self.landed_state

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

    def _autopilot_texts(self) -> str:
        texts = [e for _, e in self.events[self._statustext_mark :] if e.startswith("autopilot:")]
        # A refusal that is really a signing mismatch says so (otherwise it reads "ACK: none").
        return (("; " + " | ".join(texts[-3:])) if texts else "") + self.link.signing_hint()

    # -- the supervisor's hooks -----------------------------------------------------------------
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
        return {
            "truth_samples": self.truth_samples,
            "truth_mission_samples": self._truth_n,
            "truth_stamped_on_arrival": self.truth_stamped,
        }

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
            # The attitude too: how far the estimator's attitude is off shows only here.
            rpy = euler_from_quat(g.q_ned_frd)
            row["truth_roll_rad"], row["truth_pitch_rad"], row["truth_yaw_rad"] = (
                float(x) for x in rpy
            )
            row["truth_omega_x_rad_s"], row["truth_omega_y_rad_s"], row["truth_omega_z_rad_s"] = (
                float(x) for x in g.omega_frd
            )
