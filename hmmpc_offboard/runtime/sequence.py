"""The flight sequence: one pure, time-injected state machine (observations in, actions out).

Owns every phase transition of a flight and every decision about the autopilot's modes::

    WAIT_ESTIMATE -> PRESTREAM -> SET_MODE -> ARM -> TAKEOFF -> MISSION -> LAND -> DONE
    (any phase)   -> FAILSAFE | LINK_LOST | DISARM -> DONE

A backend builds an `Observation` from what it has heard (heartbeat, health, ACKs of the
commands it sent for the sequence, the estimator's freshness, Ctrl-C count) and executes the
`Action`s the sequence returns, in order: request a mode, arm or disarm, start / change /
stop the setpoint stream, hold, begin the take-off, start the mission, finish. The
sequence never touches a link, a clock or the controller: time comes in the observation
(``now_s``: watchdog seconds, scaled wall time; ``t_s``: autopilot time), so a test can
drive it step by step, and every backend runs the same decisions.

What it decides, and why (the facts are in ``docs/protocol.md``):

- a mode change or an arm is confirmed from the autopilot's HEARTBEAT, never from its ACK
  alone (PX4 v1.17 ACKs DO_SET_MODE twice and accepts OFFBOARD it cannot fly yet); refused
  steps are retried ``mode_attempts`` / ``arm_attempts`` times, RETRY_INTERVAL_S apart;
- a mode the sequence did not request (the pilot, a GCS, the autopilot's own failsafe) ends
  the flight at once: the stream stops and the sequence never fights it;
- an abort on the ground after an arm command disarms and confirms it by a heartbeat that
  left after the first DISARM (an older "disarmed" may predate a late ARM);
- the link is alive while any frame of the autopilot decodes (heartbeats alone miss two in
  a row every ~25 s at 20 % loss); an **outage** (nothing heard for
  ``telemetry_timeout_s``) cancels every pending request and its link-layer retries, and
  after it nothing is requested until a heartbeat from after the outage shows the mode: a
  retry landing late would fight the mode the autopilot's own failsafe chose meanwhile;
- a lost link (nothing heard for ``link_timeout_s``) stops the stream (the autopilot's own
  offboard-loss failsafe acts) and, if the link returns still in offboard, requests the
  safe mode;
- every end names who chose the final mode (``Finish.chosen_by``): hmmpc (a request of
  ours, confirmed), the autopilot's failsafe (a CRITICAL / EMERGENCY heartbeat or a failsafe
  text on the wire), the pilot or a GCS (a mode change on a healthy link without either),
  or "unknown" when it changed while the link was down and the wire said nothing more;
- a reboot of the autopilot (its clock went back) ends the flight under that name, once a
  heartbeat from after it shows what the autopilot is now; a second vehicle with our
  autopilot's ids, or another controller commanding it, refuses the arm and is a failsafe
  in flight (``Observation.vehicle_problem``).

Units SI; ``*_s`` durations in the time base named in the field's doc.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import ClassVar

from hmmpc_offboard.mavlink.profiles import AutopilotProfile
from hmmpc_offboard.runtime.config import RunnerConfig
from hmmpc_offboard.runtime.phases import FLYING, Phase

__all__ = [
    "Action",
    "Arm",
    "BeginTakeoff",
    "CancelCommands",
    "CommandView",
    "DisarmIfGrounded",
    "Enter",
    "Finish",
    "FlightSequence",
    "HeartbeatView",
    "Hold",
    "MarkTexts",
    "Observation",
    "Say",
    "SetMode",
    "StartMission",
    "Stream",
    "schedule_step",
]

PROBE_ARM_S = 5.0
BOOT_WAIT_S = 30.0
RETRY_INTERVAL_S = 1.0
# Heartbeats silent this many link timeouts while other frames flow: the mode is unknown.
HEARTBEAT_SILENT_LINK_TIMEOUTS = 4.0
# A mode change this soon (watchdog s) after an outage ended is blamed on nobody in
# particular unless the wire says who (the link was down when it happened).
OUTAGE_MEMORY_S = 10.0
MAV_STATE_CRITICAL = 5  # and EMERGENCY 6: the autopilot's failsafe is acting
# Watchdog s a disarmed heartbeat after an outage waits for the clock to say "reboot".
REBOOT_TELL_S = 1.0
# An outage is declared after this fraction of telemetry_timeout_s without any frame.
OUTAGE_FRACTION = 0.8

CHOSEN_BY_US = "hmmpc"
CHOSEN_BY_FAILSAFE = "autopilot failsafe"
CHOSEN_BY_PILOT = "pilot or GCS"
CHOSEN_BY_UNKNOWN = "unknown (changed while the link was down)"
CHOSEN_BY_REBOOT = "autopilot reboot"


# -- observations ----------------------------------------------------------------------------
@dataclass(frozen=True)
class HeartbeatView:
    """The autopilot's newest HEARTBEAT, as far as the sequence cares."""

    custom_mode: int
    armed: bool
    system_status: int
    wall_s: float  # wall time it arrived (compared with `Observation.wall_s`)


@dataclass(frozen=True)
class CommandView:
    """The newest command of one kind the backend sent for the sequence."""

    done: bool
    accepted: bool
    text: str  # the ACK, described ("ACCEPTED", "DENIED", "no ACK within 1.5 s", ...)


@dataclass(frozen=True)
class Observation:
    """What the backend knows at one instant.

    ``now_s`` is watchdog time (wall x time scale), ``heartbeat_age_s`` too; ``t_s`` and
    ``phase_age_t_s`` are autopilot time (the newest telemetry's; NaN before any).
    """

    now_s: float
    wall_s: float = 0.0
    t_s: float = math.nan
    phase_age_t_s: float = 0.0
    heartbeat: HeartbeatView | None = None
    heartbeat_age_s: float = 0.0
    # Any decoded frame of the autopilot: how long ago (watchdog s) and when (wall s).
    link_age_s: float = 0.0
    last_rx_wall_s: float = -math.inf
    # A second vehicle with our autopilot's ids, two clocks, another controller commanding
    # it: why one autopilot is not what we are talking to (None: nothing seen).
    vehicle_problem: str | None = None
    autopilot_failsafe_text: bool = False  # a failsafe text from it in the last seconds
    link_ready: bool = True  # the backend measured the link and it may carry the flight
    prearm_ok: bool | None = None
    estimate_ok: bool = False
    stale: str | None = None  # why telemetry is stale (None: fresh)
    estimate_problem: str = ""  # why there is no healthy estimate
    mode_ack: CommandView | None = None
    arm_ack: CommandView | None = None
    texts: str = ""  # the autopilot's texts since the last `MarkTexts`, plus link hints
    interrupts: int = 0


# -- actions ---------------------------------------------------------------------------------
@dataclass(frozen=True)
class Say:
    text: str


@dataclass(frozen=True)
class Enter:
    phase: Phase


@dataclass(frozen=True)
class SetMode:
    """Send the mode change; its ACK comes back as `Observation.mode_ack` unless
    ``tracked`` is False (a last request on the way out)."""

    mode: str
    tracked: bool = True


@dataclass(frozen=True)
class Arm:
    """Send ARM (True) or DISARM (False); an ARM's ACK comes back as ``arm_ack``."""

    arm: bool


@dataclass(frozen=True)
class Stream:
    """Stream setpoints of ``kind`` (idle | control | level); None stops the stream.
    ``reset_ticks``: the tick statistics start here."""

    kind: str | None
    reset_ticks: bool = False


@dataclass(frozen=True)
class CancelCommands:
    """Forget every command still waiting for an ACK (the link layer's retries too)."""


@dataclass(frozen=True)
class MarkTexts:
    """From here on, `Observation.texts` collects the autopilot's texts."""


@dataclass(frozen=True)
class Hold:
    """The reference becomes a hover where the vehicle is now."""


@dataclass(frozen=True)
class BeginTakeoff:
    """Plan the take-off from where the vehicle is and fly it with the controller."""


@dataclass(frozen=True)
class StartMission:
    """The mission's clock starts at autopilot time ``t_s``."""

    t_s: float


@dataclass(frozen=True)
class DisarmIfGrounded:
    """Landing: disarm if the autopilot has said "on the ground" long enough."""


@dataclass(frozen=True)
class Finish:
    outcome: str
    reason: str
    safe: str | None = None
    confirmed: bool = False
    chosen_by: str = ""  # who chose the final mode (CHOSEN_BY_*); "" where none was


Action = (
    Say
    | Enter
    | SetMode
    | Arm
    | Stream
    | CancelCommands
    | MarkTexts
    | Hold
    | BeginTakeoff
    | StartMission
    | DisarmIfGrounded
    | Finish
)


def schedule_step(
    phase: Phase,
    phase_age_t_s: float,
    takeoff_s: float | None,
    mission_age_t_s: float | None,
    mission_s: float,
) -> str | None:
    """Which autopilot-time transition is due: "mission" (take-off flown and settled),
    "complete" (mission flown) or None. ``takeoff_s`` includes the settle time."""
    if phase == Phase.TAKEOFF and takeoff_s is not None and phase_age_t_s >= takeoff_s:
        return "mission"
    if phase == Phase.MISSION and mission_age_t_s is not None and mission_age_t_s >= mission_s:
        return "complete"
    return None


@dataclass
class _ModeRequest:
    mode: str
    purpose: str  # offboard | land | safe
    attempts: int = 0
    sent_at: float = -math.inf
    acks: list[str] = field(default_factory=list)


class FlightSequence:
    """The flight's phases and mode decisions (see the module doc).

    Built once per flight from the runner configuration; `connected` gives it the autopilot
    profile (its mode vocabulary). Each entry point takes an `Observation` and returns the
    actions to execute, in order.
    """

    def __init__(self, config: RunnerConfig) -> None:
        self.cfg = config
        self.profile: AutopilotProfile | None = None
        self.phase = Phase.SETUP
        self.phase_since_s = 0.0
        self.streaming = False
        self.stream_kind = "idle"
        self.done = False
        self.mode_req: _ModeRequest | None = None
        self.arm_attempts = 0
        self._arm_sent_at = -math.inf
        self._arm_probed = False
        self._arm_acks: list[str] = []
        self._disarm_attempts = 0
        self._disarm_sent_at = -math.inf
        self._disarm_first_wall = math.inf
        self.outcome_pending = ""
        self.reason = ""
        self._link_lost_at = 0.0
        self._lost_rx_wall = -math.inf  # the last frame before the link was lost
        self._interrupt_handled = False
        self._outage = False
        self._outage_rx_wall = -math.inf  # the last frame before the current outage
        self._outage_ended_s = -math.inf
        self._fresh_after_wall: float | None = None  # decisions wait for a newer heartbeat
        self._resume_stream: str | None = None  # the stream an outage stopped
        self._lost_back_s: float | None = None  # a disarmed heartbeat after a loss, first
        self._problem_handled = False
        self._reboot_wall = -math.inf
        self._out: list[Action] = []

    # -- entry points ----------------------------------------------------------------------------
    def connected(self, profile: AutopilotProfile, obs: Observation) -> list[Action]:
        """Setup is done: wait for a healthy estimate."""
        self.profile = profile
        self._enter(Phase.WAIT_ESTIMATE, obs)
        return self._flush()

    def step(self, obs: Observation) -> list[Action]:
        """The watchdog-time part of the sequence: run often (every loop iteration)."""
        if not self.done:
            self._step(obs)
        return self._flush()

    def on_tick(self, obs: Observation) -> list[Action]:
        """The autopilot-time part: run on each setpoint tick, after its setpoint."""
        if self.done:
            return self._flush()
        ph = self.phase
        if ph == Phase.PRESTREAM and obs.phase_age_t_s >= self.cfg.prestream_s:
            assert self.profile is not None
            self._request_mode(self.profile.offboard_mode, "offboard", obs)
            self._enter(Phase.SET_MODE, obs)
        return self._flush()

    def on_schedule(self, due: str | None, obs: Observation) -> list[Action]:
        """A `schedule_step` transition is due."""
        if self.done or due is None:
            return self._flush()
        if due == "mission":
            self._out.append(StartMission(obs.t_s))
            self._enter(Phase.MISSION, obs)
        elif due == "complete":
            self.mission_complete(obs)
        return self._flush()

    def on_heartbeat(self, obs: Observation) -> list[Action]:
        """A heartbeat arrived: a mode we did not ask for stops the stream before the next
        tick can send another setpoint."""
        p, hb = self.profile, obs.heartbeat
        if (
            p is not None
            and hb is not None
            and not self.done
            and self.phase in (Phase.ARM, *FLYING)
        ):
            if hb.custom_mode != p.custom_mode(p.offboard_mode):
                self._pilot(obs, f"during {self.phase.name.lower()}")
        return self._flush()

    def failsafe(self, obs: Observation, reason: str, stream: str) -> list[Action]:
        """A flight limit or the controller's health failed: stream ``stream`` (level |
        control) and request the configured safe mode."""
        if self.phase != Phase.FAILSAFE and not self.done:
            self._failsafe(obs, reason, stream)
        return self._flush()

    def mission_complete(self, obs: Observation) -> list[Action]:
        self._say("mission complete")
        self._begin_land("completed", "mission complete", obs)
        return self._flush()

    def finish(
        self, outcome: str, reason: str, *, safe: str | None = None, confirmed: bool = False
    ) -> list[Action]:
        """End the flight from outside the sequence (set-up refusals)."""
        self._finish(outcome, reason, safe=safe, confirmed=confirmed)
        return self._flush()

    # -- the watchdog step: one handler per phase -------------------------------------------
    def _step(self, obs: Observation) -> None:
        ph = self.phase
        if obs.interrupts:
            self._on_interrupt(obs)
            if self.done:
                return
        # Once the autopilot flies the landing itself, a lost link changes nothing we do.
        landing_itself = ph == Phase.LAND and self.mode_req is None
        timeout = self.cfg.failsafe.link_timeout_s
        if (
            ph not in (Phase.SETUP, Phase.LINK_LOST, Phase.REBOOTED)
            and not landing_itself
            and (
                obs.link_age_s > timeout
                or obs.heartbeat_age_s > HEARTBEAT_SILENT_LINK_TIMEOUTS * timeout
            )
        ):
            self._on_link_lost(obs)
            return
        self._watch_outage(obs)
        if obs.vehicle_problem is not None and not self._problem_handled:
            self._on_vehicle_problem(obs, obs.vehicle_problem)
            if self.done:
                return
        if ph in (Phase.PRESTREAM, Phase.SET_MODE, Phase.ARM, *FLYING, Phase.LAND):
            if self.streaming and obs.stale is not None:
                if ph in FLYING or ph == Phase.LAND:
                    self._failsafe(obs, f"telemetry stale: {obs.stale}", "level")
                else:
                    self._ground_abort(
                        "aborted", f"telemetry stale before take-off: {obs.stale}", obs
                    )
                return
        handler = self._HANDLERS.get(self.phase)
        if handler is None:
            return
        if self.phase in _NO_HEARTBEAT_NEEDED:
            handler(self, obs)
        elif obs.heartbeat is not None and not self._awaiting_fresh_heartbeat(obs):
            handler(self, obs)

    # -- the link's health: outages, who is on the other end ----------------------------------
    def _watch_outage(self, obs: Observation) -> None:
        """Nothing heard for ``telemetry_timeout_s``: whatever we asked for may arrive late,
        after the autopilot decided for itself. Cancel it; decide again on a heartbeat that
        left after the outage."""
        # A little under the stale timeout, so the outage (not "telemetry stale", whose
        # request would leave into the outage) is what a silent link is called.
        limit = OUTAGE_FRACTION * self.cfg.failsafe.telemetry_timeout_s
        if not self._outage and obs.link_age_s > limit:
            self._begin_outage(obs, f"nothing heard for {obs.link_age_s:.2f} s", obs.last_rx_wall_s)
        elif self._outage and obs.link_age_s <= limit:
            self._outage = False
            self._outage_ended_s = obs.now_s
            self._fresh_after_wall = self._outage_rx_wall
            self._say("link back after an outage: waiting for a heartbeat from after it")

    def stalled(self, obs: Observation, gap_s: float) -> list[Action]:
        """We (not the link) were stopped ``gap_s`` watchdog seconds (SIGSTOP, a swap
        storm): the autopilot went on without our setpoints and may have failed safe. An
        outage as far as the decisions go: nothing is sent until a heartbeat that arrives
        from now on shows the mode (what arrived meanwhile is as old as the stall)."""
        if not self.done and not self._outage:
            self._begin_outage(obs, f"hmmpc itself was stopped {gap_s:.2f} s", obs.wall_s)
            self._outage = False  # the link is fine: decide on the next new heartbeat
            self._outage_ended_s = obs.now_s
            self._fresh_after_wall = obs.wall_s
        return self._flush()

    def _begin_outage(self, obs: Observation, what: str, last_rx_wall: float) -> None:
        if self.phase in (Phase.SETUP, Phase.WAIT_ESTIMATE, Phase.DONE):
            return
        self._outage = True
        self._outage_rx_wall = last_rx_wall
        self._out.append(CancelCommands())
        r = self.mode_req
        if r is not None and r.attempts > 0:
            # The cancelled attempt does not count: it may never have arrived.
            r.attempts -= 1
            r.sent_at = -math.inf
        self._say(
            f"link outage: {what}; pending requests cancelled, none until a heartbeat "
            "from after the outage"
        )
        if self.phase in FLYING:
            self._failsafe(obs, f"link outage: {what}", "level")
        assert self.profile is not None
        px4 = self.profile.name == "px4"
        if px4 and self.streaming and self.phase in (*FLYING, Phase.LAND, Phase.FAILSAFE):
            # PX4: stop. It leaves its own offboard-loss failsafe (Land, RTL) for OFFBOARD
            # again as soon as setpoints return (seen on real SIH), so a stream that
            # outlives the outage would undo the autopilot's choice. It resumes on a
            # heartbeat from after the outage that still shows offboard. ArduCopter keeps
            # the level stream: it has no mode of its own to undo (it stays in GUIDED and
            # ignores setpoints in any other mode), and without a stream it flies the last
            # target, a body rate as like as not, for GUID_TIMEOUT (3 s).
            self._resume_stream = self.stream_kind
            self._stream(None)

    def _awaiting_fresh_heartbeat(self, obs: Observation) -> bool:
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
            if self._resume_stream is not None and self._in_offboard(hb) and hb.armed:
                self._stream(self._resume_stream)  # still ours: keep it fed (COM_OF_LOSS_T)
            self._resume_stream = None
            return False
        return True

    def _may_send_requests(self) -> bool:
        return not self._outage and self._fresh_after_wall is None

    def _chooser(self, obs: Observation) -> str:
        """Who chose the mode the heartbeat now shows, from what the wire showed."""
        hb = obs.heartbeat
        if (hb is not None and hb.system_status >= MAV_STATE_CRITICAL) or (
            obs.autopilot_failsafe_text
        ):
            return CHOSEN_BY_FAILSAFE
        recent_outage = obs.now_s - self._outage_ended_s < OUTAGE_MEMORY_S
        if self._outage or recent_outage or self.phase == Phase.LINK_LOST:
            return CHOSEN_BY_UNKNOWN
        return CHOSEN_BY_PILOT

    def _on_vehicle_problem(self, obs: Observation, problem: str) -> None:
        self._problem_handled = True
        ph = self.phase
        if ph in (Phase.WAIT_ESTIMATE, Phase.PRESTREAM, Phase.SET_MODE, Phase.ARM):
            self._ground_abort("refused", f"not one vehicle: {problem}", obs)
        elif ph in FLYING:
            self._failsafe(obs, f"not one vehicle: {problem}", "level")
        else:
            self._say(f"not one vehicle: {problem}")

    def on_reboot(self, obs: Observation, why: str) -> list[Action]:
        """The autopilot's clock went back: it rebooted. Whatever it was doing, it forgot:
        stop streaming, cancel every request, and end once a heartbeat from after the reboot
        shows what it is now."""
        if self.done:
            return self._flush()
        self._say(f"AUTOPILOT REBOOT: {why}")
        self._out.append(CancelCommands())
        self.mode_req = None
        self._stream(None)
        arm_sent = self.arm_attempts > 0 or self._arm_probed
        if self.phase in (Phase.WAIT_ESTIMATE, Phase.PRESTREAM, Phase.SET_MODE) and not arm_sent:
            self._finish("rebooted", f"{why}, before take-off: nothing flown")
            return self._flush()
        self.outcome_pending = "rebooted"
        self.reason = why
        self._reboot_wall = obs.wall_s
        self._enter(Phase.REBOOTED, obs)
        return self._flush()

    def _on_rebooted(self, obs: Observation) -> None:
        assert self.profile is not None
        hb = obs.heartbeat
        if hb is not None and hb.wall_s > self._reboot_wall:
            name = self.profile.mode_name(hb.custom_mode)
            if not hb.armed:
                self._finish(
                    "rebooted",
                    f"{self.reason}; it is back, disarmed, in {name}",
                    safe=name,
                    confirmed=True,
                    chosen_by=CHOSEN_BY_REBOOT,
                )
            elif self._in_offboard(hb):
                # Armed in offboard after all (a clock reset, not a reboot): fail safe.
                self._failsafe(obs, f"{self.reason}; still armed in offboard", "level")
            else:
                self._finish(
                    "rebooted",
                    f"{self.reason}; it is back, armed, in {name}: accepted",
                    safe=name,
                    confirmed=True,
                    chosen_by=self._chooser(obs),
                )
            return
        if obs.now_s - self.phase_since_s > self.cfg.failsafe.link_give_up_s:
            self._finish(
                "rebooted",
                f"{self.reason}; no heartbeat within {self.cfg.failsafe.link_give_up_s:g} s "
                "after it",
                confirmed=False,
            )

    def _on_wait_estimate(self, obs: Observation) -> None:
        hb = obs.heartbeat
        if obs.estimate_ok and hb is not None:
            if hb.armed:
                self._finish(
                    "aborted", "the vehicle is already armed: start on the ground, disarmed"
                )
                return
            if not self._booted(obs) and obs.now_s - self.phase_since_s < BOOT_WAIT_S:
                return
            start = self.cfg.start_at_autopilot_s
            if start > 0 and not obs.t_s >= start:  # NaN (no autopilot time yet) waits too
                return
            if not obs.link_ready:  # still measuring it (or refused: the backend ends)
                return
            # Tick statistics count the stream: the setup's blocking reads (params,
            # intervals) leave a backlog that is not a missed setpoint.
            self._stream("idle", reset_ticks=True)
            self._enter(Phase.PRESTREAM, obs)
        elif obs.now_s - self.phase_since_s > self.estimate_wait_s():
            self._finish(
                "aborted",
                f"no healthy estimate within {self.estimate_wait_s():g} s: stale "
                f"{obs.estimate_problem}",
            )

    def _on_set_mode(self, obs: Observation) -> None:
        self._manage_mode_request(obs, on_confirm=self._begin_arm)

    def _on_arm(self, obs: Observation) -> None:
        hb = obs.heartbeat
        assert hb is not None
        if not self._in_offboard(hb):
            self._pilot(obs, "while arming")
            return
        if hb.armed:
            self._say("armed (heartbeat)")
            self._begin_takeoff()
            return
        if self.arm_attempts == 0:
            self._wait_prearm(obs)
            return
        self._note_ack(obs.arm_ack, self._arm_acks)
        if self._retry_due(obs.arm_ack, self._arm_sent_at, obs.now_s):
            if self.arm_attempts < self.cfg.failsafe.arm_attempts:
                if obs.now_s - self._arm_sent_at >= RETRY_INTERVAL_S:
                    self._send_arm(obs)
            elif self._give_up_due(obs.arm_ack, self._arm_sent_at, obs.now_s):
                self._ground_abort(
                    "refused",
                    f"arming refused after {self.arm_attempts} attempts (ACK: "
                    f"{', '.join(self._arm_acks) or 'none'}){obs.texts}",
                    obs,
                )

    def _wait_prearm(self, obs: Observation) -> None:
        wait_s = obs.now_s - self.phase_since_s
        if obs.prearm_ok is not False:
            self._send_arm(obs)
        elif wait_s > self.cfg.failsafe.prearm_timeout_s:
            acks = f" (probe ARM: {', '.join(self._arm_acks)})" if self._arm_acks else ""
            assert self.profile is not None
            self._ground_abort(
                "refused",
                "the autopilot's pre-arm checks did not pass within "
                f"{self.cfg.failsafe.prearm_timeout_s:g} s in "
                f"{self.profile.offboard_mode}{acks}{obs.texts}",
                obs,
            )
        elif wait_s > PROBE_ARM_S and not self._arm_probed:
            # One early ARM makes the autopilot say why it is not ready (STATUSTEXT); if it
            # arms after all, fine: the heartbeat decides.
            self._say("pre-arm still failing: one probe ARM to learn why")
            self._arm_probed = True
            self._out.append(Arm(True))
        elif self._arm_probed and obs.arm_ack is not None and obs.arm_ack.done:
            if obs.arm_ack.text not in self._arm_acks:
                self._arm_acks.append(obs.arm_ack.text)

    def _on_flying(self, obs: Observation) -> None:
        hb = obs.heartbeat
        assert hb is not None
        if not self._in_offboard(hb):
            self._pilot(obs, f"during {self.phase.name.lower()}")
        elif not hb.armed:  # TAKEOFF starts only after a heartbeat showed armed
            self._stream(None)
            self._finish("aborted", "the autopilot disarmed the vehicle in flight", confirmed=False)

    def _on_land(self, obs: Observation) -> None:
        hb = obs.heartbeat
        assert hb is not None and self.profile is not None
        p = self.profile
        if self.mode_req is not None:
            if hb.custom_mode not in (p.custom_mode(p.land_mode), p.custom_mode(p.offboard_mode)):
                self._pilot(obs, "while landing")
                return
            self._manage_mode_request(obs, on_confirm=self._land_confirmed)
            return
        if not hb.armed:
            self._say("disarmed: landed")
            self._finish(self.outcome_pending, self.reason, safe=p.land_mode, confirmed=True)
            return
        self._out.append(DisarmIfGrounded())
        if obs.now_s - self.phase_since_s > self.cfg.land_timeout_s:
            self._finish(
                self.outcome_pending,
                f"{self.reason}; still armed {self.cfg.land_timeout_s:g} s after {p.land_mode}",
                safe=p.land_mode,
                confirmed=True,
            )

    def _on_failsafe(self, obs: Observation) -> None:
        hb = obs.heartbeat
        assert hb is not None and self.profile is not None and self.mode_req is not None
        if not self._mode_confirmed(hb) and not self._in_offboard(hb):
            # Someone else (pilot, GCS, the autopilot's own failsafe) chose a mode: never
            # fight it. It is the safe mode now.
            name = self.profile.mode_name(hb.custom_mode)
            who = self._chooser(obs)
            self._stream(None)
            self._say(f"autopilot now in {name} (not requested by us; chosen by: {who}): accepted")
            self._finish(
                self.outcome_pending or "failsafe",
                f"{self.reason}; {name} chosen by the {who}",
                safe=name,
                confirmed=True,
                chosen_by=who,
            )
            return

        def confirmed(o: Observation) -> None:
            assert self.profile is not None and o.heartbeat is not None
            self._stream(None)
            self._finish(
                self.outcome_pending or "failsafe",
                self.reason,
                safe=self.profile.mode_name(o.heartbeat.custom_mode),
                confirmed=True,
                chosen_by=CHOSEN_BY_US,
            )

        self._manage_mode_request(obs, on_confirm=confirmed)

    def _on_disarm(self, obs: Observation) -> None:
        assert self.profile is not None
        hb = obs.heartbeat
        # Only a heartbeat that left after our first DISARM counts: an older one showing
        # "disarmed" may predate an ARM that is about to take effect.
        fresh = hb is not None and self._disarm_attempts > 0 and hb.wall_s > self._disarm_first_wall
        if fresh and not hb.armed:  # type: ignore[union-attr]
            self._finish(
                self.outcome_pending,
                f"{self.reason}; disarmed (confirmed by heartbeat)",
                safe="disarm",
                confirmed=True,
                chosen_by=CHOSEN_BY_US,
            )
            return
        if obs.now_s - self._disarm_sent_at < RETRY_INTERVAL_S:
            return
        if self._disarm_attempts < self.cfg.failsafe.arm_attempts:
            if self._disarm_attempts == 0:
                self._disarm_first_wall = obs.wall_s
            self._disarm_attempts += 1
            self._disarm_sent_at = obs.now_s
            self._out.append(Arm(False))
            self._say(f"disarm, attempt {self._disarm_attempts}")
            return
        # It will not disarm: its own land mode brings it down and disarms it.
        self.reason += f"; disarm refused {self._disarm_attempts} times"
        self._enter(Phase.FAILSAFE, obs)
        self._request_mode(self.profile.land_mode, "safe", obs)

    def _on_link_lost_phase(self, obs: Observation) -> None:
        assert self.profile is not None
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
            if not self._in_offboard(hb):
                name = self.profile.mode_name(hb.custom_mode)
                who = self._chooser(obs)
                # Armed when lost, disarmed now: it landed by itself, or it rebooted (the
                # clock tells, on the telemetry that follows: `on_reboot`).
                state = "armed" if hb.armed else "disarmed (landed by itself, or rebooted)"
                self._say(f"link back: autopilot {state} in {name} (chosen by: {who}): accepted")
                self._finish(
                    "link_lost",
                    f"{self.reason}; link back, {state} in {name}, chosen by the {who}",
                    safe=name,
                    confirmed=True,
                    chosen_by=who,
                )
                return
            self._say("link back, still in offboard: requesting the safe mode")
            self.outcome_pending = "link_lost"
            self._stream("level")
            self._enter(Phase.FAILSAFE, obs)
            self._request_mode(self._safe_mode(), "safe", obs)
            return
        if obs.now_s - self._link_lost_at > self.cfg.failsafe.link_give_up_s:
            self._finish(
                "link_lost",
                f"{self.reason}; not back within {self.cfg.failsafe.link_give_up_s:g} s: the "
                "autopilot's own failsafe is in charge",
                confirmed=False,
            )

    _HANDLERS: ClassVar[dict[Phase, Callable[[FlightSequence, Observation], None]]] = {
        Phase.WAIT_ESTIMATE: _on_wait_estimate,
        Phase.SET_MODE: _on_set_mode,
        Phase.ARM: _on_arm,
        Phase.TAKEOFF: _on_flying,
        Phase.MISSION: _on_flying,
        Phase.LAND: _on_land,
        Phase.FAILSAFE: _on_failsafe,
        Phase.DISARM: _on_disarm,
        Phase.LINK_LOST: _on_link_lost_phase,
        Phase.REBOOTED: _on_rebooted,
    }

    # -- queries ---------------------------------------------------------------------------------
    def estimate_wait_s(self) -> float:
        """How long WAIT_ESTIMATE waits. ArduCopter sends no LOCAL_POSITION_NED before its EKF
        origin is set (GPS lock, part of what its ~40 s pre-arm waits for): as long as the
        pre-arm timeout there; PX4 has a local position within ~1 s."""
        if self.profile is not None and self.profile.name == "ardupilot":
            return max(30.0, self.cfg.failsafe.prearm_timeout_s)
        return 30.0

    def _booted(self, obs: Observation) -> bool:
        """The autopilot finished booting: a STANDBY heartbeat or passing pre-arm checks.
        PX4 left in OFFBOARD without setpoints reports neither until setpoints flow, so that
        case goes ahead; after BOOT_WAIT_S the sequence goes ahead anyway (arming decides)."""
        hb = obs.heartbeat
        assert hb is not None
        if self._in_offboard(hb):
            return True
        return hb.system_status >= 3 or bool(obs.prearm_ok)

    def _in_offboard(self, hb: HeartbeatView) -> bool:
        assert self.profile is not None
        return hb.custom_mode == self.profile.custom_mode(self.profile.offboard_mode)

    def _mode_confirmed(self, hb: HeartbeatView | None) -> bool:
        r = self.mode_req
        assert r is not None and self.profile is not None
        # A request never sent (deferred by an outage) confirms nothing: the mode is then
        # someone else's choice (a rebooted PX4 comes up in AUTO.LOITER, our "hold").
        return (
            r.attempts > 0 and hb is not None and hb.custom_mode == self.profile.custom_mode(r.mode)
        )

    def _safe_mode(self) -> str:
        assert self.profile is not None
        return self.profile.safe_mode(self.cfg.failsafe.safe_mode)  # type: ignore[arg-type]

    # -- mode requests ---------------------------------------------------------------------------
    def _request_mode(self, mode: str, purpose: str, obs: Observation) -> None:
        self.mode_req = _ModeRequest(mode, purpose)
        self._out.append(MarkTexts())
        if self._may_send_requests():
            self._send_mode(obs.now_s)
        else:
            self._say(f"request {mode} ({purpose}) deferred: no heartbeat from after the outage")

    def _send_mode(self, now_s: float) -> None:
        r = self.mode_req
        assert r is not None
        r.attempts += 1
        r.sent_at = now_s
        self._out.append(SetMode(r.mode))
        self._say(f"request {r.mode} ({r.purpose}), attempt {r.attempts}")

    def _manage_mode_request(
        self, obs: Observation, on_confirm: Callable[[Observation], None]
    ) -> None:
        r = self.mode_req
        assert r is not None
        if self._mode_confirmed(obs.heartbeat):
            self._say(f"{r.mode} confirmed by heartbeat")
            self.mode_req = None
            on_confirm(obs)
            return
        self._note_ack(obs.mode_ack, r.acks)
        if self._retry_due(obs.mode_ack, r.sent_at, obs.now_s):
            if r.attempts < self.cfg.failsafe.mode_attempts:
                if obs.now_s - r.sent_at >= RETRY_INTERVAL_S:
                    self._send_mode(obs.now_s)
            elif self._give_up_due(obs.mode_ack, r.sent_at, obs.now_s):
                self._mode_failed(r, obs)

    @staticmethod
    def _note_ack(ack: CommandView | None, acks: list[str]) -> None:
        if ack is not None and ack.done and (not acks or acks[-1] != ack.text):
            acks.append(ack.text)

    def _retry_due(self, ack: CommandView | None, sent_at: float, now_s: float) -> bool:
        rejected = ack is not None and ack.done and not ack.accepted
        return rejected or now_s - sent_at >= self.cfg.failsafe.mode_confirm_s

    @staticmethod
    def _give_up_due(ack: CommandView | None, sent_at: float, now_s: float) -> bool:
        rejected = ack is not None and ack.done and not ack.accepted
        return now_s - sent_at >= (RETRY_INTERVAL_S if rejected else 0.0)

    def _mode_failed(self, r: _ModeRequest, obs: Observation) -> None:
        why = (
            f"{r.mode} not confirmed after {r.attempts} attempts (ACK: "
            f"{', '.join(r.acks) or 'none'}){obs.texts}"
        )
        if r.purpose == "offboard":
            self._stream(None)
            self._finish("refused", f"autopilot refused {r.mode}: {why}")
        elif r.purpose == "land":
            self._say(why)
            self._failsafe(obs, f"land mode refused: {why}", "control")
        else:
            self._stream(None)
            self._finish(
                self.outcome_pending or "failsafe",
                f"{self.reason}; safe mode {why}",
                safe=r.mode,
                confirmed=False,
            )

    # -- arming, take-off, landing ---------------------------------------------------------------
    def _begin_arm(self, obs: Observation) -> None:
        self._enter(Phase.ARM, obs)
        self._out.append(MarkTexts())
        if obs.prearm_ok is not False:
            self._send_arm(obs)
        else:
            self._say("waiting for the pre-arm checks (SYS_STATUS)")

    def _send_arm(self, obs: Observation) -> None:
        self.arm_attempts += 1
        self._arm_sent_at = obs.now_s
        self._out.append(Arm(True))
        self._say(f"arm, attempt {self.arm_attempts}")

    def _begin_takeoff(self) -> None:
        self.stream_kind = "control"
        self.phase = Phase.TAKEOFF  # `BeginTakeoff` enters it (the supervisor plans it)
        self._out.append(BeginTakeoff())

    def _begin_land(self, outcome: str, why: str, obs: Observation) -> None:
        self._out.append(Hold())
        self.outcome_pending = outcome
        self.reason = why
        self._enter(Phase.LAND, obs)
        assert self.profile is not None
        self._request_mode(self.profile.land_mode, "land", obs)

    def _land_confirmed(self, obs: Observation) -> None:
        # The autopilot flies the landing: stop streaming (PX4 ignores setpoints outside
        # OFFBOARD; ArduCopter ignores them outside GUIDED).
        self._stream(None)
        self.phase_since_s = obs.now_s

    # -- aborts, failsafes, hand-overs -----------------------------------------------------------
    def _ground_abort(self, outcome: str, reason: str, obs: Observation) -> None:
        """End a run that stops before take-off. Once an arm command has gone out the vehicle
        may be armed (a late ACK, a slow heartbeat): then it is disarmed, and the disarm
        confirmed from the heartbeat, before the run reports; an autopilot that will not
        disarm is sent to its land mode. Nothing is streamed meanwhile: a level setpoint
        carries hover thrust, which on the ground is a take-off."""
        self._stream(None)
        hb = obs.heartbeat
        arm_sent = self.arm_attempts > 0 or self._arm_probed
        if not (arm_sent or (hb is not None and hb.armed)):
            self._finish(outcome, reason)
            return
        self.outcome_pending, self.reason = outcome, reason
        self._disarm_attempts = 0
        self._disarm_sent_at = -math.inf
        self._disarm_first_wall = math.inf
        self._say(f"abort after an arm command ({reason}): disarming")
        self._enter(Phase.DISARM, obs)

    def _failsafe(self, obs: Observation, reason: str, stream: str) -> None:
        if self.phase == Phase.FAILSAFE or self.done:
            return
        self._say(f"FAILSAFE: {reason}")
        self.reason = reason
        if self.outcome_pending not in ("link_lost", "interrupted"):
            self.outcome_pending = "failsafe"
        self._stream(stream)
        self._enter(Phase.FAILSAFE, obs)
        self._request_mode(self._safe_mode(), "safe", obs)

    def _pilot(self, obs: Observation, when: str) -> None:
        assert self.profile is not None and obs.heartbeat is not None
        # Stop at once: a setpoint after the pilot took over could fight the pilot.
        self._stream(None)
        name = self.profile.mode_name(obs.heartbeat.custom_mode)
        who = self._chooser(obs)
        self._say(f"mode changed to {name} {when} (chosen by: {who}): stopped streaming")
        self._finish(
            "autopilot_failsafe" if who == CHOSEN_BY_FAILSAFE else "pilot",
            f"mode changed to {name} {when}, chosen by the {who}: control handed over",
            safe=name,
            confirmed=True,
            chosen_by=who,
        )

    def _on_link_lost(self, obs: Observation) -> None:
        # Nothing we send is known to arrive and we have no fresh state: stop streaming, so
        # the autopilot's own offboard-loss failsafe (COM_OBL_RC_ACT / GUID_TIMEOUT) applies,
        # and wait for the link to come back to request and confirm the safe mode.
        age = obs.link_age_s
        what = "nothing heard"
        if obs.link_age_s <= self.cfg.failsafe.link_timeout_s:
            age, what = obs.heartbeat_age_s, "no heartbeat (other frames still arrive)"
        self._say(f"LINK LOST: {what} for {age:.1f} s")
        self._out.append(CancelCommands())
        self._lost_rx_wall = max(
            obs.last_rx_wall_s, obs.heartbeat.wall_s if obs.heartbeat else -math.inf
        )
        if self.phase == Phase.DISARM:
            self._finish(
                self.outcome_pending,
                f"{self.reason}; link lost ({what} for {age:.1f} s) before the "
                "disarm was confirmed: the vehicle may still be armed",
                safe="disarm",
                confirmed=False,
            )
            return
        was_flying = self.phase in (*FLYING, Phase.LAND, Phase.FAILSAFE, Phase.ARM)
        self._stream(None)
        if not was_flying:
            self._finish("link_lost", f"link lost ({what} for {age:.1f} s) before take-off")
            return
        lost = f"link lost ({what} for {age:.1f} s)"
        # A failsafe already under way keeps its cause: the loss is what came after it.
        self.reason = f"{self.reason}; {lost}" if self.phase == Phase.FAILSAFE else lost
        self.mode_req = None  # whatever was pending is moot; re-decided when the link returns
        self._link_lost_at = obs.now_s
        self._enter(Phase.LINK_LOST, obs)

    def _on_interrupt(self, obs: Observation) -> None:
        ph = self.phase
        if obs.interrupts >= 2:
            self._stream(None)
            if self.profile is not None and ph in (*FLYING, Phase.LAND, Phase.FAILSAFE):
                hold = self.profile.safe_mode("hold")
                self._out.append(SetMode(hold, tracked=False))
                self._finish(
                    "interrupted",
                    f"second Ctrl-C: {hold} requested, exiting without confirmation",
                    safe=hold,
                    confirmed=False,
                )
            else:
                self._finish("interrupted", "second Ctrl-C")
            return
        if self._interrupt_handled:
            return
        self._interrupt_handled = True
        if ph in FLYING:
            self._say("Ctrl-C: landing (Ctrl-C again: hold and exit)")
            self._begin_land("interrupted", "Ctrl-C", obs)
        elif ph in (Phase.LAND, Phase.FAILSAFE):
            pass  # already on the way to a safe mode
        elif ph != Phase.DISARM:
            self._ground_abort(
                "interrupted", f"Ctrl-C during {ph.name.lower()}: nothing flown", obs
            )

    # -- output ----------------------------------------------------------------------------------
    def _say(self, text: str) -> None:
        self._out.append(Say(text))

    def _enter(self, ph: Phase, obs: Observation) -> None:
        self.phase = ph
        self.phase_since_s = obs.now_s
        self._out.append(Enter(ph))

    def _stream(self, kind: str | None, *, reset_ticks: bool = False) -> None:
        self.streaming = kind is not None
        if kind is not None:
            self.stream_kind = kind
        self._out.append(Stream(kind, reset_ticks))

    def _finish(
        self,
        outcome: str,
        reason: str,
        *,
        safe: str | None = None,
        confirmed: bool = False,
        chosen_by: str = "",
    ) -> None:
        if self.done:
            return
        self.done = True
        self.phase = Phase.DONE
        self._out.append(Finish(outcome, reason, safe, confirmed, chosen_by))

    def _flush(self) -> list[Action]:
        out, self._out = self._out, []
        return out


_NO_HEARTBEAT_NEEDED = (Phase.WAIT_ESTIMATE, Phase.DISARM, Phase.LINK_LOST, Phase.REBOOTED)
