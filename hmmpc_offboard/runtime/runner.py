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
from hmmpc_offboard.mavlink.encode import AttitudeTarget
from hmmpc_offboard.mavlink.link import ClientLink
from hmmpc_offboard.mavlink.profiles import (
    GUID_OPTIONS_SET_ATTITUDE_TARGET_THRUST,
    AutopilotProfile,
    make_profile,
)
from hmmpc_offboard.mavlink.sources import ClockWatch
from hmmpc_offboard.mavlink.thrust import HoverThrustEstimator
from hmmpc_offboard.model import NominalModel
from hmmpc_offboard.runtime.clock import TickGrid
from hmmpc_offboard.runtime.config import RunnerConfig
from hmmpc_offboard.runtime.hovercheck import check_vehicle_hover
from hmmpc_offboard.runtime.linkprobe import (
    MSG_ATTITUDE_QUATERNION,
    MSG_HIGHRES_IMU,
    MSG_LOCAL_POSITION_NED,
    LinkProbe,
)
from hmmpc_offboard.runtime.missions import Mission
from hmmpc_offboard.runtime.runner_hooks import PymavlinkHooks
from hmmpc_offboard.runtime.sequence import OUTAGE_FRACTION
from hmmpc_offboard.runtime.supervisor import (
    FLYING,
    LOG_COLUMNS,
    FlightSupervisor,
    Phase,
    RunResult,
)
from hmmpc_offboard.runtime.truth import TruthTrack

# LOG_COLUMNS, Phase and RunResult live in `supervisor` (shared with the MAVSDK backend);
# this module keeps exporting them: it is where callers have always imported them from.
__all__ = ["LOG_COLUMNS", "Phase", "RunResult", "Runner"]

MSG_EXTENDED_SYS_STATE, MSG_SYS_STATUS = 245, 1
MSG_HIL_STATE_QUATERNION, MSG_HOME_POSITION = 115, 242
# Setpoint ticks that may pass unsent while we stream (telemetry arrives but its time does
# not advance on the grid): then the stream has stopped without a reason, which the
# autopilot reads as our loss. Capped in seconds for slow tick rates.
STALL_TICKS, STALL_MAX_S = 25, 0.5
# Our own loop stopped this long (watchdog s): the autopilot may have failed over meanwhile.
STALL_OUTAGE_S = 1.0
# No control tick for this long (watchdog s) while flying: telemetry has stopped; a level
# hover-thrust setpoint fills the gap until the stale rule (telemetry_timeout_s) acts.
CONTROL_GAP_S = 0.2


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
        self._new_attitude = False
        self._last_att_wall = -math.inf
        self.landed_state = 0
        self.health: Health | None = None
        self.truth = TruthTrack()  # ground truth: logged and scored, never flown on
        self._last_tick_wall = -math.inf  # any setpoint sent (the untimed level ones too)
        self._last_grid_tick_wall = -math.inf  # a setpoint of the tick grid
        self.setpoints_sent = 0
        self._said: dict[str, float] = {}  # autopilot text -> wall time last logged
        self._last_target: AttitudeTarget | None = None
        self.clock_watch = ClockWatch(time_scale=self.clock.time_scale)
        self._failsafe_text_at = -math.inf  # watchdog time of its last failsafe text
        self._target_given = link.target_requested is not None
        self._last_step_s = math.inf  # watchdog time of the last step (a gap: we stalled)
        self._interval_ok: dict[int, bool] = {}  # SET_MESSAGE_INTERVAL accepted, per id
        self._imu_hz = self.cfg.link.imu_rate_hz
        self.probe = LinkProbe(self)  # the link's verdict before arming, its watch in flight
        self.hooks = PymavlinkHooks(self)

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
        self._build_controllers()
        for note in getattr(self.ctrl, "design_notes", ()):
            self._event(f"controller design: {note}")
            if self.progress is not None:
                self.progress({"note": f"controller design: {note}"})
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
        check_vehicle_hover(self, self.profile.hover_param, hover)  # a warning, not a refusal
        if hover is None or not 0.05 <= hover <= 0.95:
            self._event(
                f"{self.profile.hover_param} = {hover!r} unusable: seeding hover thrust 0.5"
            )
            hover = 0.5
        self.thrust_map.set_hover_norm(hover)
        self._event(f"hover thrust {hover:.3f} from {self.profile.hover_param}")
        if self.cfg.hover_estimator:
            self.hte = HoverThrustEstimator(hover, gravity_m_s2=self.model.gravity_m_s2)
        # Attitude outputs carry their feed-forward as this autopilot reads it.
        self.attitude_mask = self.profile.attitude_mask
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
        self._request_streams()
        if self.cfg.ground_truth:
            # At the tick rate: each tick's state then has a truth sample of the same time.
            hz = self.cfg.rate_hz
            p = link.command(511, float(MSG_HIL_STATE_QUATERNION), 1e6 / hz, timeout_s=1.5)
            self._event(
                f"ground truth (HIL_STATE_QUATERNION) at {hz:g} Hz: {p.describe()}"
                + ("" if p.accepted else " (no truth columns)")
            )
            link.command(512, float(MSG_HOME_POSITION), timeout_s=0.5)  # origin of the frame
        self._apply(self.seq.connected(self.profile, self.hooks.observe()))

    def _request_streams(self) -> None:
        for msg_id in self.cfg.link.streams_off:
            p = self.link.command(511, float(msg_id), -1.0, timeout_s=1.5)
            if not p.accepted:
                self._event(f"SET_MESSAGE_INTERVAL {msg_id} off: {p.describe()}")
        for msg_id, hz in (
            (MSG_ATTITUDE_QUATERNION, self.cfg.rate_hz),
            (MSG_LOCAL_POSITION_NED, self.cfg.position_rate_hz),
            (MSG_HIGHRES_IMU, self._imu_hz),
            (MSG_EXTENDED_SYS_STATE, 5.0),
            (MSG_SYS_STATUS, 2.0),
        ):
            interval = 1e6 / hz if hz > 0 else -1.0
            p = self.link.command(511, float(msg_id), interval, timeout_s=1.5)
            self._interval_ok[msg_id] = p.accepted
            if not p.accepted:
                self._event(f"SET_MESSAGE_INTERVAL {msg_id} at {hz:g} Hz: {p.describe()}")

    def _build_controllers(self) -> None:
        """The controller and its fallback, from ``self.cfg`` (at setup, and again when the
        link changes the configuration before anything streams)."""
        self.ctrl = self._factory(self.cfg.controller)
        if self.cfg.fallback != "none" and self.cfg.fallback != self.cfg.controller:
            self.fallback = self._factory(self.cfg.fallback)

    def _rebuild_for_config(self) -> None:
        """After the configuration changed before the stream: everything built from it
        (the estimator keeps its samples, with the new staleness limits)."""
        fs = self.cfg.failsafe
        self.est.config = replace(
            self.est.config,
            attitude_max_age_s=fs.attitude_max_age_s,
            position_max_age_s=fs.position_max_age_s,
        )
        self.grid = TickGrid(self.cfg.rate_hz)
        self.seq.cfg = self.cfg
        self._build_controllers()

    # -- loop -----------------------------------------------------------------------------------
    def step(self, timeout_s: float = 0.0) -> bool:
        """One loop iteration. Returns False once the run has ended."""
        if self.result is not None:
            return False
        self._stall_check()
        received = self.link.poll(timeout_s)
        # Stopped inside the poll's wait (SIGSTOP lands anywhere): judged before the
        # backlog it returned can drive a single tick.
        self._stall_check()
        for d in received:
            self._ingest(d)
        if self._new_attitude:
            self._new_attitude = False
            t = self.est.t_newest_s
            if self.grid.due(t):
                self._tick(t)
        now = self.clock.watchdog_s()
        self.probe.step(now)
        self._manage(now)
        self._stall_watch(now)
        self.probe.watch(now)
        self._untimed_stream(now)
        self.link.service()
        if self.log is not None:
            self.log.tick()
        self._report_progress(now)
        return self.result is None

    def _ingest(self, d: Any) -> None:
        if isinstance(d, TelemetrySample):
            d = self._on_clock(d)
            if d is None:
                return
            if not self.est.update(d):
                return  # implausible: its source goes stale, the stale failsafe acts
            if d.kind in ("attitude", "odometry"):
                self._new_attitude = True
                self._last_att_wall = self.wall()
            elif d.kind == "imu" and self.hte is not None and d.accel_frd is not None:
                # landed_state 0: no EXTENDED_SYS_STATE
                self._feed_hover_estimator(d, self._phase_age_t(d.t_s), self.landed_state)
        elif isinstance(d, GroundTruth):
            scoring = self.phase == Phase.MISSION and self.track.hold_ref is None
            note = self.truth.on_truth(
                d, self.est.t_newest_s, self.track, scoring, self.mission.duration_s
            )
            if note is not None:
                self._event(note)
        elif isinstance(d, HomePosition):
            self.truth.home = d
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
            if "failsafe" in d.text.lower():
                self._failsafe_text_at = self.clock.watchdog_s()
        elif isinstance(d, Heartbeat):
            # The pilot (or a GCS, or the autopilot's failsafe) took over: the sequence
            # stops the stream before the next tick can send another setpoint.
            if self.result is None:
                self._apply(self.seq.on_heartbeat(self.hooks.observe(hb=d)))
        elif isinstance(d, Ack):
            pass  # the link matches ACKs

    def _on_clock(self, d: TelemetrySample) -> TelemetrySample | None:
        """The sample on one continuous autopilot time base (`ClockWatch`), or None when it
        is held back; a reboot or a second clock goes to the sequence."""
        t, ev = self.clock_watch.observe(d.t_s, self.wall())
        if ev is not None:
            if ev.kind == "reboot":
                self._apply(self.seq.on_reboot(self.hooks.observe(), ev.describe()))
            elif ev.kind == "forward_jump":
                self._event(ev.describe())
            # two_clocks: `vehicle_problem` carries it to the sequence
        if t is None:
            return None
        return d if t == d.t_s else replace(d, t_s=t)

    def _phase_age_t(self, t: float) -> float:
        return 0.0 if self._phase_t is None else t - self._phase_t

    # -- the tick: state -> setpoint ------------------------------------------------------------
    def _tick(self, t: float) -> None:
        """One tick (`FlightSupervisor._plan_tick`): the setpoint goes out here."""
        plan = self._plan_tick(t)
        tgt = plan.target
        if tgt is not None:
            self.link.send_attitude_target(tgt, round(t * 1000))
            self.setpoints_sent += 1
            self._last_target = tgt
            self._last_tick_wall = self._last_grid_tick_wall = self.clock.watchdog_s()
            self._tick_sent(t, tgt)
        self._end_tick(t, plan, tgt)

    # -- the sequence: observations in, actions out -------------------------------------------
    def _manage(self, now: float) -> None:
        if self.result is None:
            self._apply(self.seq.step(self.hooks.observe(now)))

    def _stall_check(self) -> None:
        """Before anything queued is read: were we ourselves stopped (SIGSTOP, the OS)? The
        backlog would drive ticks whose setpoints pull PX4 out of the failsafe it chose
        meanwhile (real SIH returns to OFFBOARD when setpoints do)."""
        now = self.clock.watchdog_s()
        gap = now - self._last_step_s
        self._last_step_s = now
        # Under PX4's COM_OF_LOSS_T (1 s) nothing can have failed over: carry on.
        limit = max(STALL_OUTAGE_S, OUTAGE_FRACTION * self.cfg.failsafe.telemetry_timeout_s)
        if gap > limit and self.phase in (*FLYING, Phase.LAND, Phase.FAILSAFE):
            self._apply(self.seq.stalled(self.hooks.observe(now), gap))

    def _stall_watch(self, now: float) -> None:
        """Streaming control but no setpoint for STALL_TICKS ticks while telemetry arrives:
        the tick grid has stopped (an autopilot clock we cannot follow). Never a silent stop:
        a failsafe, and the level stream (untimed) takes over."""
        if not (self.streaming and self._stream_kind == "control" and self.result is None):
            return
        if self.phase not in FLYING or not math.isfinite(self._last_grid_tick_wall):
            return
        if self.clock_watch.deciding:
            return  # a reboot or a second clock is being told apart: its event decides
        limit = min(STALL_TICKS / self.cfg.rate_hz, STALL_MAX_S)
        stalled = now - self._last_grid_tick_wall
        # Telemetry still arriving (well inside the limit): not an outage, which the
        # outage and stale rules handle.
        rx_fresh = self.link.valid_rx_age_s() * self.clock.time_scale < 0.4 * limit
        if stalled > limit and rx_fresh:
            self._failsafe(
                f"no setpoint sent for {stalled:.2f} s while telemetry arrives (autopilot time "
                f"{self.est.t_newest_s:.2f} s no longer advances the tick grid)",
                "level",
            )

    def _untimed_stream(self, now: float) -> None:
        """Keep a setpoint flowing when telemetry (which drives ticks) has stopped: the level
        one, streamed on its own clock; while flying on the controller, a level hover too
        once no tick has come for CONTROL_GAP_S (never a silent gap while the stale rule
        waits for its timeout, never a controller output held blind)."""
        if not (self.streaming and self.result is None):
            return
        if self._stream_kind == "control":
            if self.phase not in FLYING or now - self._last_tick_wall < CONTROL_GAP_S:
                return
        elif self._stream_kind != "level":
            return
        if now - self._last_tick_wall < 2.0 / self.cfg.rate_hz:
            return
        tgt = self._level_target(None)
        t_ms = round(max(self.est.t_newest_s, 0.0) * 1000)
        self.link.send_attitude_target(tgt, t_ms)
        self.setpoints_sent += 1
        self._last_tick_wall = now
