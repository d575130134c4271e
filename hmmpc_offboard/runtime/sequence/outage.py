"""The link's health as the flight sequence sees it: outages, stalls, a lost link, a reboot,
and who is on the other end (the package doc says what is decided and why).

An outage (nothing heard for OUTAGE_FRACTION x ``telemetry_timeout_s``) cancels every
pending request, and nothing is requested until a heartbeat from after it shows the mode; a
stall of hmmpc itself (SIGSTOP, a swap storm) counts as one. A lost link (``link_timeout_s``)
stops the stream and waits in LINK_LOST for a heartbeat from after the loss. A reboot waits
in REBOOTED for one from after the reboot. A second vehicle refuses the arm, or fails safe
in flight. `LinkWatch` keeps what these decisions remember (when the link went, the last
frame before it, the stream an outage stopped) and names who chose a mode (`chooser`),
since that depends on whether the link was down.
"""

from __future__ import annotations

import math
from collections.abc import Callable

from hmmpc_offboard.runtime.phases import FLYING, Phase
from hmmpc_offboard.runtime.sequence.chooser import CHOSEN_BY_REBOOT, who_chose
from hmmpc_offboard.runtime.sequence.requests import Arming
from hmmpc_offboard.runtime.sequence.state import FlightState
from hmmpc_offboard.runtime.sequence.vocabulary import CancelCommands, Observation

# Heartbeats silent this many link timeouts while other frames flow: the mode is unknown.
HEARTBEAT_SILENT_LINK_TIMEOUTS = 4.0
# A mode change this soon (watchdog s) after an outage ended is blamed on nobody in
# particular unless the wire says who (the link was down when it happened).
OUTAGE_MEMORY_S = 10.0
# Watchdog s a disarmed heartbeat after an outage waits for the clock to say "reboot".
REBOOT_TELL_S = 1.0
# An outage is declared after this fraction of telemetry_timeout_s without any frame.
OUTAGE_FRACTION = 0.8

Failsafe = Callable[[Observation, str, str], None]
RequestMode = Callable[[str, str, Observation], None]


class LinkWatch:
    """Outages, stalls, a lost link, a reboot and a second vehicle (see the module doc).

    Acts through the shared `FlightState`; the sequence's ``failsafe(obs, reason, stream)``
    and ``request_mode(mode, purpose, obs)`` and the `Arming` (an abort on the ground) are
    the transitions it may start.
    """

    def __init__(
        self, state: FlightState, arming: Arming, failsafe: Failsafe, request_mode: RequestMode
    ) -> None:
        self._s = state
        self._arming = arming
        self._failsafe = failsafe
        self._request_mode = request_mode
        self._outage = False
        self._outage_rx_wall = -math.inf  # the last frame before the current outage
        self._outage_ended_s = -math.inf
        self._fresh_after_wall: float | None = None  # decisions wait for a newer heartbeat
        self._resume_stream: str | None = None  # the stream an outage stopped
        self._link_lost_at = 0.0
        self._lost_rx_wall = -math.inf  # the last frame before the link was lost
        self._lost_back_s: float | None = None  # a disarmed heartbeat after a loss, first
        self._problem_handled = False
        self._reboot_wall = -math.inf

    # -- queries ---------------------------------------------------------------------------------
    def is_lost(self, obs: Observation, ph: Phase) -> bool:
        """The link is lost (``ph``: the phase the step began in)."""
        # Once the autopilot flies the landing itself, a lost link changes nothing we do.
        landing_itself = ph == Phase.LAND and self._s.mode_req is None
        timeout = self._s.cfg.failsafe.link_timeout_s
        return (
            ph not in (Phase.SETUP, Phase.LINK_LOST, Phase.REBOOTED)
            and not landing_itself
            and (
                obs.link_age_s > timeout
                or obs.heartbeat_age_s > HEARTBEAT_SILENT_LINK_TIMEOUTS * timeout
            )
        )

    def may_send_requests(self) -> bool:
        return not self._outage and self._fresh_after_wall is None

    def chooser(self, obs: Observation) -> str:
        """Who chose the mode the heartbeat now shows, from what the wire showed."""
        recent_outage = obs.now_s - self._outage_ended_s < OUTAGE_MEMORY_S
        link_was_down = self._outage or recent_outage or self._s.phase == Phase.LINK_LOST
        return who_chose(obs, link_was_down=link_was_down)

    # -- outages and stalls ----------------------------------------------------------------------
    def watch_outage(self, obs: Observation) -> None:
        """Nothing heard for ``telemetry_timeout_s``: whatever we asked for may arrive late,
        after the autopilot decided for itself. Cancel it; decide again on a heartbeat that
        left after the outage."""
        # A little under the stale timeout, so the outage (not "telemetry stale", whose
        # request would leave into the outage) is what a silent link is called.
        limit = OUTAGE_FRACTION * self._s.cfg.failsafe.telemetry_timeout_s
        if not self._outage and obs.link_age_s > limit:
            self._begin_outage(obs, f"nothing heard for {obs.link_age_s:.2f} s", obs.last_rx_wall_s)
        elif self._outage and obs.link_age_s <= limit:
            self._outage = False
            self._outage_ended_s = obs.now_s
            self._fresh_after_wall = self._outage_rx_wall
            self._s.say("link back after an outage: waiting for a heartbeat from after it")

    def stalled(self, obs: Observation, gap_s: float) -> None:
        """See `FlightSequence.stalled`."""
        if not self._s.done and not self._outage:
            self._begin_outage(obs, f"hmmpc itself was stopped {gap_s:.2f} s", obs.wall_s)
            self._outage = False  # the link is fine: decide on the next new heartbeat
            self._outage_ended_s = obs.now_s
            self._fresh_after_wall = obs.wall_s

    def _begin_outage(self, obs: Observation, what: str, last_rx_wall: float) -> None:
        s = self._s
        if s.phase in (Phase.SETUP, Phase.WAIT_ESTIMATE, Phase.DONE):
            return
        self._outage = True
        self._outage_rx_wall = last_rx_wall
        s.emit(CancelCommands())
        if s.mode_req is not None:
            s.mode_req.forget_attempt()
        s.say(
            f"link outage: {what}; pending requests cancelled, none until a heartbeat "
            "from after the outage"
        )
        if s.phase in FLYING:
            self._failsafe(obs, f"link outage: {what}", "level")
        assert s.profile is not None
        px4 = s.profile.name == "px4"
        if px4 and s.streaming and s.phase in (*FLYING, Phase.LAND, Phase.FAILSAFE):
            # PX4: stop. It leaves its own offboard-loss failsafe (Land, RTL) for OFFBOARD
            # again as soon as setpoints return (seen on real SIH), so a stream that
            # outlives the outage would undo the autopilot's choice. It resumes on a
            # heartbeat from after the outage that still shows offboard. ArduCopter keeps
            # the level stream: it has no mode of its own to undo (it stays in GUIDED and
            # ignores setpoints in any other mode), and without a stream it flies the last
            # target, a body rate as like as not, for GUID_TIMEOUT (3 s).
            self._resume_stream = s.stream_kind
            s.stream(None)

    def awaiting_fresh_heartbeat(self, obs: Observation) -> bool:
        """Decisions wait: an outage, or no heartbeat yet from after the last one."""
        if self._outage:
            return True
        if self._fresh_after_wall is None:
            return False
        hb = obs.heartbeat
        if hb is not None and hb.wall_s > self._fresh_after_wall:
            if not hb.armed and obs.now_s - self._outage_ended_s < REBOOT_TELL_S:
                # Disarmed after an outage in flight: landed by itself, or rebooted; the
                # telemetry right behind this heartbeat tells (`on_reboot`). Wait for it.
                return True
            self._fresh_after_wall = None
            if self._resume_stream is not None and self._s.in_offboard(hb) and hb.armed:
                self._s.stream(self._resume_stream)  # still ours: keep it fed (COM_OF_LOSS_T)
            self._resume_stream = None
            return False
        return True

    # -- a lost link ----------------------------------------------------------------------------
    def on_link_lost(self, obs: Observation) -> None:
        """The link is lost (`is_lost`): stop, and wait for it in LINK_LOST."""
        # Nothing we send is known to arrive and we have no fresh state: stop streaming, so
        # the autopilot's own offboard-loss failsafe (COM_OBL_RC_ACT / GUID_TIMEOUT) applies,
        # and wait for the link to come back to request and confirm the safe mode.
        s = self._s
        age = obs.link_age_s
        what = "nothing heard"
        if obs.link_age_s <= s.cfg.failsafe.link_timeout_s:
            age, what = obs.heartbeat_age_s, "no heartbeat (other frames still arrive)"
        s.say(f"LINK LOST: {what} for {age:.1f} s")
        s.emit(CancelCommands())
        self._lost_rx_wall = max(
            obs.last_rx_wall_s, obs.heartbeat.wall_s if obs.heartbeat else -math.inf
        )
        if s.phase == Phase.DISARM:
            s.finish(
                s.outcome_pending,
                f"{s.reason}; link lost ({what} for {age:.1f} s) before the "
                "disarm was confirmed: the vehicle may still be armed",
                safe="disarm",
                confirmed=False,
            )
            return
        was_flying = s.phase in (*FLYING, Phase.LAND, Phase.FAILSAFE, Phase.ARM)
        s.stream(None)
        if not was_flying:
            s.finish("link_lost", f"link lost ({what} for {age:.1f} s) before take-off")
            return
        lost = f"link lost ({what} for {age:.1f} s)"
        # A failsafe already under way keeps its cause: the loss is what came after it.
        s.reason = f"{s.reason}; {lost}" if s.phase == Phase.FAILSAFE else lost
        s.mode_req = None  # whatever was pending is moot; re-decided when the link returns
        self._link_lost_at = obs.now_s
        s.enter(Phase.LINK_LOST, obs)

    def on_link_lost_phase(self, obs: Observation) -> None:
        """The LINK_LOST phase: a heartbeat from after the loss decides; or give up."""
        s = self._s
        assert s.profile is not None
        hb = obs.heartbeat
        # Only a heartbeat that left after the loss says what the autopilot does now.
        if hb is not None and hb.wall_s > self._lost_rx_wall and obs.link_age_s < 1.5:
            if not hb.armed:
                # Armed when lost, disarmed now: landed by itself, or rebooted; the clock
                # in the telemetry right behind this heartbeat tells (`on_reboot`).
                if self._lost_back_s is None:
                    self._lost_back_s = obs.now_s
                if obs.now_s - self._lost_back_s < REBOOT_TELL_S:
                    return
            if not s.in_offboard(hb):
                name = s.profile.mode_name(hb.custom_mode)
                who = self.chooser(obs)
                # Armed when lost, disarmed now: it landed by itself, or it rebooted (the
                # clock tells, on the telemetry that follows: `on_reboot`).
                state = "armed" if hb.armed else "disarmed (landed by itself, or rebooted)"
                s.say(f"link back: autopilot {state} in {name} (chosen by: {who}): accepted")
                s.finish(
                    "link_lost",
                    f"{s.reason}; link back, {state} in {name}, chosen by the {who}",
                    safe=name,
                    confirmed=True,
                    chosen_by=who,
                )
                return
            s.say("link back, still in offboard: requesting the safe mode")
            s.outcome_pending = "link_lost"
            s.stream("level")
            s.enter(Phase.FAILSAFE, obs)
            self._request_mode(s.safe_mode(), "safe", obs)
            return
        if obs.now_s - self._link_lost_at > s.cfg.failsafe.link_give_up_s:
            s.finish(
                "link_lost",
                f"{s.reason}; not back within {s.cfg.failsafe.link_give_up_s:g} s: the "
                "autopilot's own failsafe is in charge",
                confirmed=False,
            )

    # -- a second vehicle ------------------------------------------------------------------------
    def watch_vehicle(self, obs: Observation) -> None:
        """A vehicle problem (`Observation.vehicle_problem`), acted on once."""
        problem = obs.vehicle_problem
        if problem is None or self._problem_handled:
            return
        self._problem_handled = True
        ph = self._s.phase
        if ph in (Phase.WAIT_ESTIMATE, Phase.PRESTREAM, Phase.SET_MODE, Phase.ARM):
            self._arming.ground_abort("refused", f"not one vehicle: {problem}", obs)
        elif ph in FLYING:
            self._failsafe(obs, f"not one vehicle: {problem}", "level")
        else:
            self._s.say(f"not one vehicle: {problem}")

    # -- a reboot --------------------------------------------------------------------------------
    def on_reboot(self, obs: Observation, why: str) -> None:
        """See `FlightSequence.on_reboot`."""
        s = self._s
        s.say(f"AUTOPILOT REBOOT: {why}")
        s.emit(CancelCommands())
        s.mode_req = None
        s.stream(None)
        arm_sent = self._arming.arm_sent()
        if s.phase in (Phase.WAIT_ESTIMATE, Phase.PRESTREAM, Phase.SET_MODE) and not arm_sent:
            s.finish("rebooted", f"{why}, before take-off: nothing flown")
            return
        s.outcome_pending = "rebooted"
        s.reason = why
        self._reboot_wall = obs.wall_s
        s.enter(Phase.REBOOTED, obs)

    def on_rebooted(self, obs: Observation) -> None:
        """The REBOOTED phase: end on a heartbeat from after the reboot."""
        s = self._s
        assert s.profile is not None
        hb = obs.heartbeat
        if hb is not None and hb.wall_s > self._reboot_wall:
            name = s.profile.mode_name(hb.custom_mode)
            if not hb.armed:
                s.finish(
                    "rebooted",
                    f"{s.reason}; it is back, disarmed, in {name}",
                    safe=name,
                    confirmed=True,
                    chosen_by=CHOSEN_BY_REBOOT,
                )
            elif s.in_offboard(hb):
                # Armed in offboard after all (a clock reset, not a reboot): fail safe.
                self._failsafe(obs, f"{s.reason}; still armed in offboard", "level")
            else:
                s.finish(
                    "rebooted",
                    f"{s.reason}; it is back, armed, in {name}: accepted",
                    safe=name,
                    confirmed=True,
                    chosen_by=self.chooser(obs),
                )
            return
        if obs.now_s - s.phase_since_s > s.cfg.failsafe.link_give_up_s:
            s.finish(
                "rebooted",
                f"{s.reason}; no heartbeat within {s.cfg.failsafe.link_give_up_s:g} s after it",
                confirmed=False,
            )
