"""What a flight sequence is doing now, shared by its parts, and the actions it has queued.

`FlightState` holds the phase, the setpoint stream, the pending mode request, the outcome
so far and the queue of actions, with the few operations that change them and say so to
the backend (enter a phase, start / stop the stream, finish). `FlightSequence` and its
collaborators (`requests.Arming`, `outage.LinkWatch`) all act through one instance, so an
action queued by any of them leaves in the order it was decided.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from hmmpc_offboard.mavlink.profiles import AutopilotProfile
from hmmpc_offboard.runtime.config import RunnerConfig
from hmmpc_offboard.runtime.phases import Phase
from hmmpc_offboard.runtime.sequence.vocabulary import (
    Action,
    Enter,
    Finish,
    HeartbeatView,
    Observation,
    Say,
    Stream,
)

if TYPE_CHECKING:
    from hmmpc_offboard.runtime.sequence.requests import ModeRequest


class FlightState:
    """The flight's shared state (see the module doc). ``cfg`` may be replaced between
    steps (the runner re-reads its configuration once the link is measured)."""

    def __init__(self, config: RunnerConfig) -> None:
        self.cfg = config
        self.profile: AutopilotProfile | None = None
        self.phase = Phase.SETUP
        self.phase_since_s = 0.0
        self.streaming = False
        self.stream_kind = "idle"
        self.done = False
        self.mode_req: ModeRequest | None = None
        self.outcome_pending = ""
        self.reason = ""
        self._out: list[Action] = []

    # -- output ----------------------------------------------------------------------------------
    def emit(self, action: Action) -> None:
        self._out.append(action)

    def say(self, text: str) -> None:
        self._out.append(Say(text))

    def enter(self, ph: Phase, obs: Observation) -> None:
        self.phase = ph
        self.phase_since_s = obs.now_s
        self._out.append(Enter(ph))

    def stream(self, kind: str | None, *, reset_ticks: bool = False) -> None:
        self.streaming = kind is not None
        if kind is not None:
            self.stream_kind = kind
        self._out.append(Stream(kind, reset_ticks))

    def finish(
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

    def flush(self) -> list[Action]:
        out, self._out = self._out, []
        return out

    # -- the autopilot's modes -------------------------------------------------------------------
    def in_offboard(self, hb: HeartbeatView) -> bool:
        assert self.profile is not None
        return hb.custom_mode == self.profile.custom_mode(self.profile.offboard_mode)

    def safe_mode(self) -> str:
        assert self.profile is not None
        return self.profile.safe_mode(self.cfg.failsafe.safe_mode)  # type: ignore[arg-type]
