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
from hmmpc_offboard.mavlink.linkhealth import (
    LinkBudget,
    LinkThresholds,
    StreamPlan,
    capacity_from_baud,
    degraded_plan,
    link_verdict,
)
from hmmpc_offboard.mavlink.profiles import (
    GUID_OPTIONS_SET_ATTITUDE_TARGET_THRUST,
    MASK_RATES_THRUST,
    AutopilotProfile,
    make_profile,
)
from hmmpc_offboard.mavlink.sources import ClockWatch
from hmmpc_offboard.mavlink.thrust import HoverThrustEstimator
from hmmpc_offboard.model import NominalModel
from hmmpc_offboard.runtime.config import RunnerConfig
from hmmpc_offboard.runtime.missions import Mission
from hmmpc_offboard.runtime.sequence import (
    OUTAGE_FRACTION,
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
# Setpoint ticks that may pass unsent while we stream (telemetry arrives but its time does
# not advance on the grid): then the stream has stopped without a reason, which the
# autopilot reads as our loss. Capped in seconds for slow tick rates.
STALL_TICKS, STALL_MAX_S = 25, 0.5
# Our own loop stopped this long (watchdog s): the autopilot may have failed over meanwhile.
STALL_OUTAGE_S = 1.0
# No control tick for this long (watchdog s) while flying: telemetry has stopped; a level
# hover-thrust setpoint fills the gap until the stale rule (telemetry_timeout_s) acts.
CONTROL_GAP_S = 0.2
# A failsafe text from the autopilot this recent (watchdog s) names who chose a mode.
FAILSAFE_TEXT_MEMORY_S = 10.0
# Foreign setpoints this recent (wall s x time scale) count as a second controller now.
FOREIGN_CONTROL_RECENT_S = 2.0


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
        self._last_tick_wall = -math.inf  # any setpoint sent (the untimed level ones too)
        self._last_grid_tick_wall = -math.inf  # a setpoint of the tick grid
        self.setpoints_sent = 0
        self._statustext_mark = 0
        self._said: dict[str, float] = {}  # autopilot text -> wall time last logged
        self._last_target: AttitudeTarget | None = None
        self.clock_watch = ClockWatch(time_scale=self.clock.time_scale)
        self._failsafe_text_at = -math.inf  # watchdog time of its last failsafe text
        self._target_given = link.target_requested is not None
        self._next_timesync = -math.inf
        self._link_ready = False
        self._last_step_s = math.inf  # watchdog time of the last step (a gap: we stalled)
        self._interval_ok: dict[int, bool] = {}  # SET_MESSAGE_INTERVAL accepted, per id
        self._probe_end: float | None = None
        self._degraded = False
        self._link_warned = ""
        self._imu_hz = self.cfg.link.imu_rate_hz
        self.link_report: dict[str, Any] = {}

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
        self._apply(self.seq.connected(self.profile, self._observe()))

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

    def _stream_plan(self) -> StreamPlan:
        c = self.cfg
        return StreamPlan(c.rate_hz, c.position_rate_hz, imu_rate_hz=self._imu_hz, output=c.output)

    def _measure_link(self) -> tuple[Any, str]:
        """The verdict on what the link carried over the last probe window, and one line."""
        link, scale = self.link, self.clock.time_scale
        now_s = link.wall() * scale
        plan = self._stream_plan()
        # Only rates the autopilot agreed to are the link's to carry (one that ignores the
        # request, e.g. because it wants signed commands, streams at its own rate).
        ok = self._interval_ok
        requested = {
            name: hz
            for name, msg_id, hz in (
                ("ATTITUDE_QUATERNION", MSG_ATTITUDE_QUATERNION, plan.rate_hz),
                ("LOCAL_POSITION_NED", MSG_LOCAL_POSITION_NED, plan.position_rate_hz),
                ("HIGHRES_IMU", MSG_HIGHRES_IMU, plan.imu_rate_hz),
            )
            if hz > 0 and ok.get(msg_id, False)
        }
        # The streams were asked for before the probe: its window is theirs.
        fr = link.meter.rate_fractions(requested, now_s)
        loss = link.meter.loss_fraction(now_s=now_s)
        ts = link.timesync
        rtt = ts.rtt_p90_s if ts.samples else None
        down = link.meter.bytes_per_s(None, now_s)
        spec = getattr(link.transport, "spec", None)
        fits = None
        if spec is not None and spec.kind == "serial":
            fits = LinkBudget.for_plan(plan, capacity_from_baud(spec.baud)).fits
        lc = self.cfg.link
        th = LinkThresholds(lc.max_rtt_s, lc.max_loss, lc.min_rate_fraction, require_rtt=False)
        can_degrade = plan.output != "attitude" or plan.rate_hz > 25.0
        verdict = link_verdict(
            th, rtt_s=rtt, loss_fraction=loss, rate_fractions=fr, budget_fits=fits,
            can_degrade=can_degrade,
        )  # fmt: skip
        rates = ", ".join(f"{k} {v * requested[k]:.0f}/{requested[k]:g} Hz" for k, v in fr.items())
        rtt_txt = (
            f"round trip median {1e3 * ts.rtt_median_s:.0f} ms, p90 {1e3 * ts.rtt_p90_s:.0f} ms"
            if ts.samples
            else "no TIMESYNC reply (round trip unknown)"
        )
        summary = f"{rtt_txt}; loss {100 * loss:.1f} %; {rates}; {down / 1e3:.1f} kB/s down"
        self.link_report = {
            "rtt_median_s": ts.rtt_median_s if ts.samples else None,
            "rtt_p90_s": rtt,
            "loss": loss,
            "rate_fractions": fr,
            "downlink_bytes_s": down,
            "verdict": verdict.outcome,
            "reason": verdict.reason,
        }
        return verdict, summary

    def _probe_step(self, now: float) -> None:
        """Know the link before arming (`LinkConfig`), without blocking: once the estimate
        is healthy (every stream flows then: ArduCopter sends no position before its EKF
        origin) listen ``probe_s`` with TIMESYNC at 10 Hz, then judge. The sequence waits
        on the ground (`Observation.link_ready`) until it is judged."""
        lc = self.cfg.link
        if self._link_ready or self.result is not None or self.phase != Phase.WAIT_ESTIMATE:
            return
        if lc.probe_s <= 0:
            self._link_ready = True
            return
        if self._probe_end is None:
            if self.est.state() is None:
                return
            self._probe_end = now + lc.probe_s
        if now >= self._next_timesync:
            self._next_timesync = now + 0.1
            self.link.send_timesync()
        if now < self._probe_end:
            return
        verdict, summary = self._measure_link()
        self._event(f"link: {summary}: {verdict.outcome}")
        if self.progress is not None and verdict.outcome != "ok":
            self.progress({"note": f"link: {summary}: {verdict.outcome}"})
        if verdict.outcome == "degrade" and lc.on_poor_link == "degrade" and not self._degraded:
            self._degraded = True
            if self._degrade():
                self._probe_end = now + lc.probe_s  # measure the degraded streams again
                return
        self._judge_link(verdict, summary)

    def _judge_link(self, verdict: Any, summary: str) -> None:
        lc = self.cfg.link
        if verdict.outcome != "ok" and lc.on_poor_link != "warn":
            why = (
                f"link cannot carry the stream: {verdict.reason} ({summary}). For a radio or "
                "a slow link: --controller configs/controllers/hmmpc_radio.toml (attitude "
                "output at a lower rate, [runner.link] on_poor_link = 'degrade')"
                + self.link.signing_hint()
            )
            self._apply(self.seq.finish("refused", why))
            return
        if verdict.outcome != "ok":
            self._event(f"link: {verdict.reason}: flying anyway (on_poor_link = 'warn')")
        self._design_for_link()
        self._link_ready = True

    def _degrade(self) -> bool:
        """Fly the fastest attitude-output plan the measured link carries."""
        link, scale = self.link, self.clock.time_scale
        cap = link.meter.bytes_per_s(None, link.wall() * scale)
        spec = getattr(link.transport, "spec", None)
        if spec is not None and spec.kind == "serial":
            cap = capacity_from_baud(spec.baud)
        dp = degraded_plan(self._stream_plan(), max(cap, 1.0), headroom=0.6)
        if dp is None:
            return False
        p = dp.plan
        self._event(f"link: degraded to {p.describe()} ({dp.reason})")
        fs = self.cfg.failsafe
        period = 1.0 / p.rate_hz
        self.cfg = replace(
            self.cfg,
            rate_hz=p.rate_hz,
            position_rate_hz=p.position_rate_hz,
            output="attitude",
            failsafe=replace(
                fs,
                attitude_max_age_s=max(fs.attitude_max_age_s, 3.0 * period),
                position_max_age_s=max(fs.position_max_age_s, 3.0 / p.position_rate_hz),
            ),
        )
        self._imu_hz = p.imu_rate_hz
        self._rebuild_for_config()
        self._request_streams()
        # The round trips so far were measured through the queue the old streams filled.
        link.timesync.reset()
        link.rtt_recent.clear()
        return True

    def _build_controllers(self) -> None:
        """The controller and its fallback, from ``self.cfg`` (at setup, and again when the
        link changes the configuration before anything streams)."""
        self.ctrl = self._factory(self.cfg.controller)
        if self.cfg.fallback != "none" and self.cfg.fallback != self.cfg.controller:
            self.fallback = self._factory(self.cfg.fallback)

    def _rebuild_for_config(self) -> None:
        """After the configuration changed before the stream: everything built from it
        (the estimator keeps its samples, with the new staleness limits)."""
        from hmmpc_offboard.runtime.clock import TickGrid

        fs = self.cfg.failsafe
        self.est.config = replace(
            self.est.config,
            attitude_max_age_s=fs.attitude_max_age_s,
            position_max_age_s=fs.position_max_age_s,
        )
        self.grid = TickGrid(self.cfg.rate_hz)
        self.seq.cfg = self.cfg
        self._build_controllers()

    def _design_for_link(self) -> None:
        """A slow link gets an angle loop designed for it: the measured round trip is part
        of the delay its design models; the hover-thrust estimator pairs each IMU sample
        with the command that was then in effect."""
        ts = self.link.timesync
        if not (self.cfg.link.delay_into_design and ts.samples):
            return
        rtt = ts.rtt_median_s
        if self.hte is not None and rtt > 0.005:
            self.hte.set_command_delay(rtt)
        if rtt < 0.01:
            return  # loopback / wired: the design's own delay already covers it
        a = self.cfg.angle
        hi = 0.25
        delay = min(a.rate_delay_s + rtt, hi)
        self._event(
            f"angle loop designed for the link: rate_delay_s {a.rate_delay_s:g} + round trip "
            f"{rtt:.3f} = {delay:.3f} s" + (" (capped)" if delay >= hi else "")
        )
        self.cfg = replace(self.cfg, angle=replace(a, rate_delay_s=delay))
        self.seq.cfg = self.cfg
        self._build_controllers()

    def _link_watch(self, now: float) -> None:
        """In flight: TIMESYNC at ``timesync_hz``; warn, then fail safe, as the round trip
        (median of the last replies) or the loss (sequence numbers, 2 s) grows."""
        lc, link = self.cfg.link, self.link
        if lc.timesync_hz <= 0 or self.result is not None:
            return
        if now >= self._next_timesync:
            self._next_timesync = now + 1.0 / lc.timesync_hz
            link.send_timesync()
        if self.phase not in FLYING or not self.streaming:
            return
        rtts = list(link.rtt_recent)
        # Replies only: a lost request is loss (below), and silence is the outage rule's.
        rtt = float(np.median(rtts)) if rtts else 0.0
        loss = link.meter.loss_fraction(now_s=link.wall() * self.clock.time_scale)
        if rtt > lc.failsafe_rtt_s:
            self._failsafe(f"link round trip {rtt:.2f} s beyond {lc.failsafe_rtt_s:g} s", "level")
        elif loss > lc.failsafe_loss:
            self._failsafe(f"link loss {100 * loss:.0f} % beyond {100 * lc.failsafe_loss:.0f} %",
                           "level")  # fmt: skip
        elif rtt > lc.warn_rtt_s or loss > lc.max_loss:
            what = f"round trip {rtt:.2f} s, loss {100 * loss:.0f} %"
            if not self._link_warned:
                self._event(f"link degrading in flight: {what}")
            self._link_warned = what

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
        self._probe_step(now)
        self._manage(now)
        self._stall_watch(now)
        self._link_watch(now)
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
            if "failsafe" in d.text.lower():
                self._failsafe_text_at = self.clock.watchdog_s()
        elif isinstance(d, Heartbeat):
            # The pilot (or a GCS, or the autopilot's failsafe) took over: the sequence
            # stops the stream before the next tick can send another setpoint.
            if self.result is None:
                self._apply(self.seq.on_heartbeat(self._observe(hb=d)))
        elif isinstance(d, Ack):
            pass  # the link matches ACKs

    def _on_clock(self, d: TelemetrySample) -> TelemetrySample | None:
        """The sample on one continuous autopilot time base (`ClockWatch`), or None when it
        is held back; a reboot or a second clock goes to the sequence."""
        t, ev = self.clock_watch.observe(d.t_s, self.wall())
        if ev is not None:
            if ev.kind == "reboot":
                self._apply(self.seq.on_reboot(self._observe(), ev.describe()))
            elif ev.kind == "forward_jump":
                self._event(ev.describe())
            # two_clocks: `vehicle_problem` carries it to the sequence
        if t is None:
            return None
        return d if t == d.t_s else replace(d, t_s=t)

    def _vehicle_problem(self) -> str | None:
        """Why the link does not carry exactly one autopilot flown by us alone."""
        link = self.link
        if link.duplicate_source:
            return link.duplicate_source
        if self.clock_watch.two_clocks:
            ev = next(e for e in self.clock_watch.events if e.kind == "two_clocks")
            return ev.describe()
        now = link.wall()
        recent = FOREIGN_CONTROL_RECENT_S / self.clock.time_scale
        for fc in link.foreign_control.values():
            if now - fc.last_wall <= recent and fc.count >= 3:
                return f"another controller: {fc.describe()}"
        if not self._target_given and self.phase in (
            Phase.WAIT_ESTIMATE,
            Phase.PRESTREAM,
            Phase.SET_MODE,
            Phase.ARM,
        ):
            others = link.other_autopilots(within_s=5.0 / self.clock.time_scale)
            if others:
                mine = link.sources.get((link.target_system or 0, link.target_component))
                names = ", ".join(
                    x.describe() for x in ([mine] if mine is not None else []) + others
                )
                return (
                    f"more than one autopilot on this link ({names}): choose one with "
                    f"--target-system {link.target_system}"
                )
        return None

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
            self._last_tick_wall = self._last_grid_tick_wall = self.clock.watchdog_s()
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
            link_age_s=link.valid_rx_age_s() * self.clock.time_scale,
            last_rx_wall_s=(
                link.last_valid_rx_wall if link.last_valid_rx_wall is not None else -math.inf
            ),
            vehicle_problem=self._vehicle_problem(),
            link_ready=self._link_ready,
            autopilot_failsafe_text=(
                self.clock.watchdog_s() - self._failsafe_text_at < FAILSAFE_TEXT_MEMORY_S
            ),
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

    def _cancel_commands(self) -> None:
        n = self.link.cancel_pending()
        if n:
            self._event(f"{n} pending command(s) cancelled: no retry leaves after the outage")
        self._mode_cmd = self._arm_cmd = None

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
            self._apply(self.seq.stalled(self._observe(now), gap))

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

    def _landed_state(self) -> int:
        return self.landed_state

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

    def _finish_reason(self, reason: str) -> str:
        reason = super()._finish_reason(reason)
        if "link lost" in reason:
            # Our autopilot went silent: name whoever speaks on the link instead (an id
            # changed by a re-flash or a parameter, a second vehicle).
            others = self.link.other_autopilots(within_s=5.0 / self.clock.time_scale)
            if others:
                ids = ", ".join(o.describe() for o in others)
                reason += (
                    f"; heard instead: {ids} (a changed system id? --target-system "
                    f"{others[0].sysid} flies it)"
                )
        return reason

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
            "rtt_s": self.link.rtt_recent[-1] if self.link.rtt_recent else None,
            "telemetry_age_s": self._telemetry_age_s(),
        }

    def _telemetry_age_s(self) -> float | None:
        """How old the newest attitude is, in autopilot time, through the TIMESYNC offset
        (None before an offset): what the link's delay does to the state we fly on."""
        ap_now = self.link.timesync.autopilot_now_ns(self.link.now_ns())
        t = self.est.t_newest_s
        if ap_now is None or not math.isfinite(t):
            return None
        return ap_now * 1e-9 - (t + self.clock_watch.shift_s)

    def _setpoints_total(self) -> int:
        return self.setpoints_sent

    def _link_stats(self) -> dict[str, Any]:
        return {
            "duplicate_acks": self.link.stats.duplicate_acks,
            "duplicate_frames": self.link.stats.duplicate_frames,
            "cancelled_commands": self.link.stats.cancelled_commands,
            "clock_events": [e.describe() for e in self.clock_watch.events],
            "clock_held_back": self.clock_watch.held_back,
            "autopilots_seen": [s.describe() for s in self.link.autopilots_seen()],
            "link_probe": self.link_report,
            "rtt_median_s": self.link.timesync.rtt_median_s if self.link.timesync.samples else None,
            "foreign_control": [f.describe() for f in self.link.foreign_control.values()],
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
