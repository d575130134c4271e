"""`FlightSequence`: the flight's phases, one pure, time-injected state machine (observations
in, actions out; the package doc says what it decides and why).

This module owns the phase machine itself: the entry points a backend calls, the watchdog
step and its per-phase handlers (waiting for an estimate, the mode change to offboard, the
flight, the landing, the failsafe), the mode requests and their retries, and the hand-overs
(the pilot's mode, Ctrl-C). Its collaborators, built with it and acting through one shared
`FlightState`: `Arming` (the ARM and DISARM phases, aborts on the ground) and `LinkWatch`
(outages, stalls, a lost link, a reboot, a second vehicle, who chose a mode).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from hmmpc_offboard.mavlink.profiles import AutopilotProfile
from hmmpc_offboard.runtime.config import RunnerConfig
from hmmpc_offboard.runtime.phases import FLYING, Phase
from hmmpc_offboard.runtime.sequence.chooser import CHOSEN_BY_FAILSAFE, CHOSEN_BY_US
from hmmpc_offboard.runtime.sequence.outage import LinkWatch
from hmmpc_offboard.runtime.sequence.requests import Arming, ModeRequest, note_ack, retry_step
from hmmpc_offboard.runtime.sequence.state import FlightState
from hmmpc_offboard.runtime.sequence.vocabulary import (
    Action,
    BeginTakeoff,
    DisarmIfGrounded,
    Hold,
    MarkTexts,
    Observation,
    SetMode,
    StartMission,
)

BOOT_WAIT_S = 30.0
_NO_HEARTBEAT_NEEDED = (Phase.WAIT_ESTIMATE, Phase.DISARM, Phase.LINK_LOST, Phase.REBOOTED)


class _In:
    """A `FlightSequence` attribute that lives in one of its parts (read and written
    there, as ``attr`` or under the attribute's own name), so ``seq.phase``,
    ``seq.cfg = ...`` and the like keep working."""

    def __init__(self, part: str, attr: str = "") -> None:
        self.part = part
        self.attr = attr

    def __set_name__(self, owner: type, name: str) -> None:
        self.attr = self.attr or name

    def __get__(self, obj: Any, objtype: type | None = None) -> Any:
        if obj is None:  # on the class: the descriptor itself
            return self
        return getattr(getattr(obj, self.part), self.attr)

    def __set__(self, obj: Any, value: Any) -> None:
        setattr(getattr(obj, self.part), self.attr, value)


class FlightSequence:
    """The flight's phases and mode decisions (see the package doc).

    Built once per flight from the runner configuration; `connected` gives it the autopilot
    profile (its mode vocabulary). Each entry point takes an `Observation` and returns the
    actions to execute, in order.
    """

    # The shared state's fields, under the names a backend and the tests know.
    cfg = _In("_state")
    profile = _In("_state")
    phase = _In("_state")
    phase_since_s = _In("_state")
    streaming = _In("_state")
    stream_kind = _In("_state")
    done = _In("_state")
    mode_req = _In("_state")
    outcome_pending = _In("_state")
    reason = _In("_state")
    arm_attempts = _In("_arming", "attempts")

    def __init__(self, config: RunnerConfig) -> None:
        self._state = FlightState(config)
        self._arming = Arming(self._state, self._request_mode)
        self._link = LinkWatch(self._state, self._arming, self._failsafe, self._request_mode)
        self._interrupt_handled = False
        self._handlers: dict[Phase, Callable[[Observation], None]] = {
            Phase.WAIT_ESTIMATE: self._on_wait_estimate,
            Phase.SET_MODE: self._on_set_mode,
            Phase.ARM: self._on_arm,
            Phase.TAKEOFF: self._on_flying,
            Phase.MISSION: self._on_flying,
            Phase.LAND: self._on_land,
            Phase.FAILSAFE: self._on_failsafe,
            Phase.DISARM: self._arming.on_disarm,
            Phase.LINK_LOST: self._link.on_link_lost_phase,
            Phase.REBOOTED: self._link.on_rebooted,
        }

    # -- entry points ----------------------------------------------------------------------------
    def connected(self, profile: AutopilotProfile, obs: Observation) -> list[Action]:
        """Setup is done: wait for a healthy estimate."""
        self._state.profile = profile
        self._state.enter(Phase.WAIT_ESTIMATE, obs)
        return self._state.flush()

    def step(self, obs: Observation) -> list[Action]:
        """The watchdog-time part of the sequence: run often (every loop iteration)."""
        if not self._state.done:
            self._step(obs)
        return self._state.flush()

    def on_tick(self, obs: Observation) -> list[Action]:
        """The autopilot-time part: run on each setpoint tick, after its setpoint."""
        s = self._state
        if s.done:
            return s.flush()
        if s.phase == Phase.PRESTREAM and obs.phase_age_t_s >= s.cfg.prestream_s:
            assert s.profile is not None
            self._request_mode(s.profile.offboard_mode, "offboard", obs)
            s.enter(Phase.SET_MODE, obs)
        return s.flush()

    def on_schedule(self, due: str | None, obs: Observation) -> list[Action]:
        """A `schedule_step` transition is due."""
        if self._state.done or due is None:
            return self._state.flush()
        if due == "mission":
            self._state.emit(StartMission(obs.t_s))
            self._state.enter(Phase.MISSION, obs)
        elif due == "complete":
            self.mission_complete(obs)
        return self._state.flush()

    def on_heartbeat(self, obs: Observation) -> list[Action]:
        """A heartbeat arrived: a mode we did not ask for stops the stream before the next
        tick can send another setpoint."""
        s = self._state
        p, hb = s.profile, obs.heartbeat
        if p is not None and hb is not None and not s.done and s.phase in (Phase.ARM, *FLYING):
            if hb.custom_mode != p.custom_mode(p.offboard_mode):
                self._pilot(obs, f"during {s.phase.name.lower()}")
        return s.flush()

    def failsafe(self, obs: Observation, reason: str, stream: str) -> list[Action]:
        """A flight limit or the controller's health failed: stream ``stream`` (level |
        control) and request the configured safe mode."""
        if self._state.phase != Phase.FAILSAFE and not self._state.done:
            self._failsafe(obs, reason, stream)
        return self._state.flush()

    def mission_complete(self, obs: Observation) -> list[Action]:
        self._state.say("mission complete")
        self._begin_land("completed", "mission complete", obs)
        return self._state.flush()

    def finish(
        self, outcome: str, reason: str, *, safe: str | None = None, confirmed: bool = False
    ) -> list[Action]:
        """End the flight from outside the sequence (set-up refusals)."""
        self._state.finish(outcome, reason, safe=safe, confirmed=confirmed)
        return self._state.flush()

    def stalled(self, obs: Observation, gap_s: float) -> list[Action]:
        """We (not the link) were stopped ``gap_s`` watchdog seconds (SIGSTOP, a swap
        storm): the autopilot went on without our setpoints and may have failed safe. An
        outage as far as the decisions go: nothing is sent until a heartbeat that arrives
        from now on shows the mode (what arrived meanwhile is as old as the stall)."""
        self._link.stalled(obs, gap_s)
        return self._state.flush()

    def on_reboot(self, obs: Observation, why: str) -> list[Action]:
        """The autopilot's clock went back: it rebooted. Whatever it was doing, it forgot:
        stop streaming, cancel every request, and end once a heartbeat from after the reboot
        shows what it is now."""
        if not self._state.done:
            self._link.on_reboot(obs, why)
        return self._state.flush()

    def estimate_wait_s(self) -> float:
        """How long WAIT_ESTIMATE waits. ArduCopter sends no LOCAL_POSITION_NED before its EKF
        origin is set (GPS lock, part of what its ~40 s pre-arm waits for): as long as the
        pre-arm timeout there; PX4 has a local position within ~1 s."""
        if self._state.profile is not None and self._state.profile.name == "ardupilot":
            return max(30.0, self._state.cfg.failsafe.prearm_timeout_s)
        return 30.0

    # -- the watchdog step: one handler per phase -------------------------------------------
    def _step(self, obs: Observation) -> None:
        s = self._state
        ph = s.phase
        if obs.interrupts:
            self._on_interrupt(obs)
            if s.done:
                return
        if self._link.is_lost(obs, ph):
            self._link.on_link_lost(obs)
            return
        self._link.watch_outage(obs)
        self._link.watch_vehicle(obs)
        if s.done:
            return
        if ph in (Phase.PRESTREAM, Phase.SET_MODE, Phase.ARM, *FLYING, Phase.LAND):
            if s.streaming and obs.stale is not None:
                if ph in FLYING or ph == Phase.LAND:
                    self._failsafe(obs, f"telemetry stale: {obs.stale}", "level")
                else:
                    self._arming.ground_abort(
                        "aborted", f"telemetry stale before take-off: {obs.stale}", obs
                    )
                return
        handler = self._handlers.get(s.phase)
        if handler is None:
            return
        if s.phase in _NO_HEARTBEAT_NEEDED:
            handler(obs)
        elif obs.heartbeat is not None and not self._link.awaiting_fresh_heartbeat(obs):
            handler(obs)

    def _on_wait_estimate(self, obs: Observation) -> None:
        s = self._state
        hb = obs.heartbeat
        if obs.estimate_ok and hb is not None:
            if hb.armed:
                s.finish("aborted", "the vehicle is already armed: start on the ground, disarmed")
                return
            if not _booted(obs, s.in_offboard(hb)) and obs.now_s - s.phase_since_s < BOOT_WAIT_S:
                return
            start = s.cfg.start_at_autopilot_s
            if start > 0 and not obs.t_s >= start:  # NaN (no autopilot time yet) waits too
                return
            if not obs.link_ready:  # still measuring it (or refused: the backend ends)
                return
            # Tick statistics count the stream: the setup's blocking reads (params,
            # intervals) leave a backlog that is not a missed setpoint.
            s.stream("idle", reset_ticks=True)
            s.enter(Phase.PRESTREAM, obs)
        elif obs.now_s - s.phase_since_s > self.estimate_wait_s():
            s.finish(
                "aborted",
                f"no healthy estimate within {self.estimate_wait_s():g} s: stale "
                f"{obs.estimate_problem}",
            )

    def _on_set_mode(self, obs: Observation) -> None:
        self._manage_mode_request(obs, on_confirm=self._arming.begin)

    def _on_arm(self, obs: Observation) -> None:
        s = self._state
        hb = obs.heartbeat
        assert hb is not None
        if not s.in_offboard(hb):
            self._pilot(obs, "while arming")
        elif self._arming.step(obs):
            s.stream_kind = "control"
            s.phase = Phase.TAKEOFF  # `BeginTakeoff` enters it (the supervisor plans it)
            s.emit(BeginTakeoff())

    def _on_flying(self, obs: Observation) -> None:
        s = self._state
        hb = obs.heartbeat
        assert hb is not None
        if not s.in_offboard(hb):
            self._pilot(obs, f"during {s.phase.name.lower()}")
        elif not hb.armed:  # TAKEOFF starts only after a heartbeat showed armed
            s.stream(None)
            s.finish("aborted", "the autopilot disarmed the vehicle in flight", confirmed=False)

    def _on_land(self, obs: Observation) -> None:
        s = self._state
        hb = obs.heartbeat
        assert hb is not None and s.profile is not None
        p = s.profile
        if s.mode_req is not None:
            if hb.custom_mode not in (p.custom_mode(p.land_mode), p.custom_mode(p.offboard_mode)):
                self._pilot(obs, "while landing")
                return
            self._manage_mode_request(obs, on_confirm=self._land_confirmed)
            return
        if not hb.armed:
            s.say("disarmed: landed")
            s.finish(s.outcome_pending, s.reason, safe=p.land_mode, confirmed=True)
            return
        s.emit(DisarmIfGrounded())
        if obs.now_s - s.phase_since_s > s.cfg.land_timeout_s:
            s.finish(
                s.outcome_pending,
                f"{s.reason}; still armed {s.cfg.land_timeout_s:g} s after {p.land_mode}",
                safe=p.land_mode,
                confirmed=True,
            )

    def _on_failsafe(self, obs: Observation) -> None:
        s = self._state
        hb = obs.heartbeat
        assert hb is not None and s.profile is not None and s.mode_req is not None
        if not s.mode_req.confirmed_by(hb, s.profile) and not s.in_offboard(hb):
            # Someone else (pilot, GCS, the autopilot's own failsafe) chose a mode: never
            # fight it. It is the safe mode now.
            name = s.profile.mode_name(hb.custom_mode)
            who = self._link.chooser(obs)
            s.stream(None)
            s.say(f"autopilot now in {name} (not requested by us; chosen by: {who}): accepted")
            s.finish(
                s.outcome_pending or "failsafe",
                f"{s.reason}; {name} chosen by the {who}",
                safe=name,
                confirmed=True,
                chosen_by=who,
            )
            return

        def confirmed(o: Observation) -> None:
            assert s.profile is not None and o.heartbeat is not None
            s.stream(None)
            s.finish(
                s.outcome_pending or "failsafe",
                s.reason,
                safe=s.profile.mode_name(o.heartbeat.custom_mode),
                confirmed=True,
                chosen_by=CHOSEN_BY_US,
            )

        self._manage_mode_request(obs, on_confirm=confirmed)

    # -- mode requests ---------------------------------------------------------------------------
    def _request_mode(self, mode: str, purpose: str, obs: Observation) -> None:
        s = self._state
        s.mode_req = ModeRequest(mode, purpose)
        s.emit(MarkTexts())
        if self._link.may_send_requests():
            self._send_mode(obs.now_s)
        else:
            s.say(f"request {mode} ({purpose}) deferred: no heartbeat from after the outage")

    def _send_mode(self, now_s: float) -> None:
        r = self._state.mode_req
        assert r is not None
        r.sent(now_s)
        self._state.emit(SetMode(r.mode))
        self._state.say(f"request {r.mode} ({r.purpose}), attempt {r.attempts}")

    def _manage_mode_request(
        self, obs: Observation, on_confirm: Callable[[Observation], None]
    ) -> None:
        s = self._state
        r = s.mode_req
        assert r is not None and s.profile is not None
        if r.confirmed_by(obs.heartbeat, s.profile):
            s.say(f"{r.mode} confirmed by heartbeat")
            s.mode_req = None
            on_confirm(obs)
            return
        note_ack(obs.mode_ack, r.acks)
        fs = s.cfg.failsafe
        due = retry_step(
            obs.mode_ack, r.sent_at, obs.now_s, r.attempts, fs.mode_attempts, fs.mode_confirm_s
        )
        if due == "send":
            self._send_mode(obs.now_s)
        elif due == "give_up":
            self._mode_failed(r, obs)

    def _mode_failed(self, r: ModeRequest, obs: Observation) -> None:
        s = self._state
        why = r.failure(obs.texts)
        if r.purpose == "offboard":
            s.stream(None)
            s.finish("refused", f"autopilot refused {r.mode}: {why}")
        elif r.purpose == "land":
            s.say(why)
            self._failsafe(obs, f"land mode refused: {why}", "control")
        else:
            s.stream(None)
            s.finish(
                s.outcome_pending or "failsafe",
                f"{s.reason}; safe mode {why}",
                safe=r.mode,
                confirmed=False,
            )

    # -- landing, failsafes, hand-overs ----------------------------------------------------------
    def _begin_land(self, outcome: str, why: str, obs: Observation) -> None:
        s = self._state
        s.emit(Hold())
        s.outcome_pending = outcome
        s.reason = why
        s.enter(Phase.LAND, obs)
        assert s.profile is not None
        self._request_mode(s.profile.land_mode, "land", obs)

    def _land_confirmed(self, obs: Observation) -> None:
        # The autopilot flies the landing: stop streaming (PX4 ignores setpoints outside
        # OFFBOARD; ArduCopter ignores them outside GUIDED).
        self._state.stream(None)
        self._state.phase_since_s = obs.now_s

    def _failsafe(self, obs: Observation, reason: str, stream: str) -> None:
        s = self._state
        if s.phase == Phase.FAILSAFE or s.done:
            return
        s.say(f"FAILSAFE: {reason}")
        s.reason = reason
        if s.outcome_pending not in ("link_lost", "interrupted"):
            s.outcome_pending = "failsafe"
        s.stream(stream)
        s.enter(Phase.FAILSAFE, obs)
        self._request_mode(s.safe_mode(), "safe", obs)

    def _pilot(self, obs: Observation, when: str) -> None:
        s = self._state
        assert s.profile is not None and obs.heartbeat is not None
        # Stop at once: a setpoint after the pilot took over could fight the pilot.
        s.stream(None)
        name = s.profile.mode_name(obs.heartbeat.custom_mode)
        who = self._link.chooser(obs)
        s.say(f"mode changed to {name} {when} (chosen by: {who}): stopped streaming")
        s.finish(
            "autopilot_failsafe" if who == CHOSEN_BY_FAILSAFE else "pilot",
            f"mode changed to {name} {when}, chosen by the {who}: control handed over",
            safe=name,
            confirmed=True,
            chosen_by=who,
        )

    def _on_interrupt(self, obs: Observation) -> None:
        s = self._state
        ph = s.phase
        if obs.interrupts >= 2:
            s.stream(None)
            if s.profile is not None and ph in (*FLYING, Phase.LAND, Phase.FAILSAFE):
                hold = s.profile.safe_mode("hold")
                s.emit(SetMode(hold, tracked=False))
                s.finish(
                    "interrupted",
                    f"second Ctrl-C: {hold} requested, exiting without confirmation",
                    safe=hold,
                    confirmed=False,
                )
            else:
                s.finish("interrupted", "second Ctrl-C")
            return
        if self._interrupt_handled:
            return
        self._interrupt_handled = True
        if ph in FLYING:
            s.say("Ctrl-C: landing (Ctrl-C again: hold and exit)")
            self._begin_land("interrupted", "Ctrl-C", obs)
        elif ph in (Phase.LAND, Phase.FAILSAFE):
            pass  # already on the way to a safe mode
        elif ph != Phase.DISARM:
            self._arming.ground_abort(
                "interrupted", f"Ctrl-C during {ph.name.lower()}: nothing flown", obs
            )


def _booted(obs: Observation, in_offboard: bool) -> bool:
    """The autopilot finished booting: a STANDBY heartbeat or passing pre-arm checks.
    PX4 left in OFFBOARD without setpoints reports neither until setpoints flow, so that
    case goes ahead; after BOOT_WAIT_S the sequence goes ahead anyway (arming decides)."""
    if in_offboard:
        return True
    assert obs.heartbeat is not None
    return obs.heartbeat.system_status >= 3 or bool(obs.prearm_ok)
