"""Requests to the autopilot and their retries: the mode request, and arming / disarming.

A mode change or an arm is confirmed from the autopilot's HEARTBEAT, never from its ACK
alone (PX4 v1.17 ACKs DO_SET_MODE twice and accepts OFFBOARD it cannot fly yet); a refused
or unconfirmed step is retried ``mode_attempts`` / ``arm_attempts`` times, RETRY_INTERVAL_S
apart (`retry_step`). `ModeRequest` is one pending mode change; `Arming` owns the ARM and
DISARM phases: the pre-arm wait and its probe ARM, the arm retries, and the abort on the
ground that disarms (and confirms it) once an arm command may have gone out.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

from hmmpc_offboard.mavlink.profiles import AutopilotProfile
from hmmpc_offboard.runtime.phases import Phase
from hmmpc_offboard.runtime.sequence.chooser import CHOSEN_BY_US
from hmmpc_offboard.runtime.sequence.state import FlightState
from hmmpc_offboard.runtime.sequence.vocabulary import (
    Arm,
    CommandView,
    HeartbeatView,
    MarkTexts,
    Observation,
)

PROBE_ARM_S = 5.0
RETRY_INTERVAL_S = 1.0


def note_ack(ack: CommandView | None, acks: list[str]) -> None:
    """Keep each new ACK text once (the reasons a refusal reports)."""
    if ack is not None and ack.done and (not acks or acks[-1] != ack.text):
        acks.append(ack.text)


def retry_step(
    ack: CommandView | None,
    sent_at: float,
    now_s: float,
    attempts: int,
    max_attempts: int,
    confirm_s: float,
) -> str | None:
    """An unconfirmed request: "send" it again now, "give_up", or None (wait). A refusal
    or ``confirm_s`` without confirmation is due a retry, RETRY_INTERVAL_S after the last
    send; after ``max_attempts`` a refusal still waits RETRY_INTERVAL_S (the heartbeat may
    yet show it), a silence gives up at once."""
    rejected = ack is not None and ack.done and not ack.accepted
    if rejected or now_s - sent_at >= confirm_s:
        if attempts < max_attempts:
            if now_s - sent_at >= RETRY_INTERVAL_S:
                return "send"
        elif now_s - sent_at >= (RETRY_INTERVAL_S if rejected else 0.0):
            return "give_up"
    return None


@dataclass
class ModeRequest:
    """One mode change we asked for, until a heartbeat shows it."""

    mode: str
    purpose: str  # offboard | land | safe
    attempts: int = 0
    sent_at: float = -math.inf
    acks: list[str] = field(default_factory=list)

    def sent(self, now_s: float) -> None:
        self.attempts += 1
        self.sent_at = now_s

    def forget_attempt(self) -> None:
        """The last attempt was cancelled (an outage): it does not count, it may never have
        arrived."""
        if self.attempts > 0:
            self.attempts -= 1
            self.sent_at = -math.inf

    def confirmed_by(self, hb: HeartbeatView | None, profile: AutopilotProfile) -> bool:
        # A request never sent (deferred by an outage) confirms nothing: the mode is then
        # someone else's choice (a rebooted PX4 comes up in AUTO.LOITER, our "hold").
        return (
            self.attempts > 0
            and hb is not None
            and hb.custom_mode == profile.custom_mode(self.mode)
        )

    def failure(self, texts: str) -> str:
        """Why it failed, for the report."""
        return (
            f"{self.mode} not confirmed after {self.attempts} attempts (ACK: "
            f"{', '.join(self.acks) or 'none'}){texts}"
        )


class Arming:
    """The ARM and DISARM phases (see the module doc), with their own attempts and ACKs.

    ``request_mode(mode, purpose, obs)`` is the sequence's: an autopilot that will not
    disarm is sent to its land mode.
    """

    def __init__(
        self, state: FlightState, request_mode: Callable[[str, str, Observation], None]
    ) -> None:
        self._s = state
        self._request_mode = request_mode
        self.attempts = 0
        self._sent_at = -math.inf
        self._probed = False
        self._acks: list[str] = []
        self._disarm_attempts = 0
        self._disarm_sent_at = -math.inf
        self._disarm_first_wall = math.inf

    def arm_sent(self) -> bool:
        """An ARM (a probe too) has gone out: the vehicle may be armed."""
        return self.attempts > 0 or self._probed

    def begin(self, obs: Observation) -> None:
        """The mode is offboard: enter ARM and arm once the pre-arm checks allow."""
        self._s.enter(Phase.ARM, obs)
        self._s.emit(MarkTexts())
        if obs.prearm_ok is not False:
            self._send_arm(obs)
        else:
            self._s.say("waiting for the pre-arm checks (SYS_STATUS)")

    def _send_arm(self, obs: Observation) -> None:
        self.attempts += 1
        self._sent_at = obs.now_s
        self._s.emit(Arm(True))
        self._s.say(f"arm, attempt {self.attempts}")

    def step(self, obs: Observation) -> bool:
        """The ARM phase, in offboard: True once a heartbeat shows the vehicle armed."""
        hb = obs.heartbeat
        assert hb is not None
        if hb.armed:
            self._s.say("armed (heartbeat)")
            return True
        if self.attempts == 0:
            self._wait_prearm(obs)
            return False
        note_ack(obs.arm_ack, self._acks)
        fs = self._s.cfg.failsafe
        due = retry_step(
            obs.arm_ack, self._sent_at, obs.now_s, self.attempts, fs.arm_attempts, fs.mode_confirm_s
        )
        if due == "send":
            self._send_arm(obs)
        elif due == "give_up":
            self.ground_abort(
                "refused",
                f"arming refused after {self.attempts} attempts (ACK: "
                f"{', '.join(self._acks) or 'none'}){obs.texts}",
                obs,
            )
        return False

    def _wait_prearm(self, obs: Observation) -> None:
        s = self._s
        wait_s = obs.now_s - s.phase_since_s
        if obs.prearm_ok is not False:
            self._send_arm(obs)
        elif wait_s > s.cfg.failsafe.prearm_timeout_s:
            acks = f" (probe ARM: {', '.join(self._acks)})" if self._acks else ""
            assert s.profile is not None
            self.ground_abort(
                "refused",
                "the autopilot's pre-arm checks did not pass within "
                f"{s.cfg.failsafe.prearm_timeout_s:g} s in "
                f"{s.profile.offboard_mode}{acks}{obs.texts}",
                obs,
            )
        elif wait_s > PROBE_ARM_S and not self._probed:
            # One early ARM makes the autopilot say why it is not ready (STATUSTEXT); if it
            # arms after all, fine: the heartbeat decides.
            s.say("pre-arm still failing: one probe ARM to learn why")
            self._probed = True
            s.emit(Arm(True))
        elif self._probed and obs.arm_ack is not None and obs.arm_ack.done:
            if obs.arm_ack.text not in self._acks:
                self._acks.append(obs.arm_ack.text)

    def ground_abort(self, outcome: str, reason: str, obs: Observation) -> None:
        """End a run that stops before take-off. Once an arm command has gone out the vehicle
        may be armed (a late ACK, a slow heartbeat): then it is disarmed, and the disarm
        confirmed from the heartbeat, before the run reports; an autopilot that will not
        disarm is sent to its land mode. Nothing is streamed meanwhile: a level setpoint
        carries hover thrust, which on the ground is a take-off."""
        s = self._s
        s.stream(None)
        hb = obs.heartbeat
        if not (self.arm_sent() or (hb is not None and hb.armed)):
            s.finish(outcome, reason)
            return
        s.outcome_pending, s.reason = outcome, reason
        self._disarm_attempts = 0
        self._disarm_sent_at = -math.inf
        self._disarm_first_wall = math.inf
        s.say(f"abort after an arm command ({reason}): disarming")
        s.enter(Phase.DISARM, obs)

    def on_disarm(self, obs: Observation) -> None:
        """The DISARM phase: disarm until a heartbeat from after the first DISARM shows it."""
        s = self._s
        assert s.profile is not None
        hb = obs.heartbeat
        # Only a heartbeat that left after our first DISARM counts: an older one showing
        # "disarmed" may predate an ARM that is about to take effect.
        fresh = hb is not None and self._disarm_attempts > 0 and hb.wall_s > self._disarm_first_wall
        if fresh and not hb.armed:  # type: ignore[union-attr]
            s.finish(
                s.outcome_pending,
                f"{s.reason}; disarmed (confirmed by heartbeat)",
                safe="disarm",
                confirmed=True,
                chosen_by=CHOSEN_BY_US,
            )
            return
        if obs.now_s - self._disarm_sent_at < RETRY_INTERVAL_S:
            return
        if self._disarm_attempts < s.cfg.failsafe.arm_attempts:
            if self._disarm_attempts == 0:
                self._disarm_first_wall = obs.wall_s
            self._disarm_attempts += 1
            self._disarm_sent_at = obs.now_s
            s.emit(Arm(False))
            s.say(f"disarm, attempt {self._disarm_attempts}")
            return
        # It will not disarm: its own land mode brings it down and disarms it.
        s.reason += f"; disarm refused {self._disarm_attempts} times"
        s.enter(Phase.FAILSAFE, obs)
        self._request_mode(s.profile.land_mode, "safe", obs)
