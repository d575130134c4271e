"""COMMAND_LONG book-keeping for the pymavlink link (pure; times are arguments).

Owns what `ClientLink` remembers about the commands it sent, none of it touching a socket:

- `PendingCommand`: one COMMAND_LONG in flight and how it ended (acked with a result,
  timed out, cancelled);
- `CommandBook`: one pending command per command id (a new one replaces the old: ACKs are
  matched on the command id alone), ACKs matched to it, MAV_RESULT_IN_PROGRESS extending
  the wait instead of resending, duplicate ACKs (PX4 v1.17 ACKs DO_SET_MODE twice) counted
  and dropped, the retries due (``confirmation`` is the attempt number) and timeouts, and
  cancelling everything still waiting when the link has been lost.

Encoding and sending stay in `ClientLink`, which knows the target's ids; times are the
link's wall clock in seconds.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

from hmmpc_offboard.mavlink.decode import Ack

__all__ = [
    "MAV_RESULT_ACCEPTED",
    "MAV_RESULT_IN_PROGRESS",
    "RESULT_NAMES",
    "CommandBook",
    "PendingCommand",
]

MAV_RESULT_ACCEPTED, MAV_RESULT_IN_PROGRESS = 0, 5
RESULT_NAMES = {
    0: "ACCEPTED",
    1: "TEMPORARILY_REJECTED",
    2: "DENIED",
    3: "UNSUPPORTED",
    4: "FAILED",
    5: "IN_PROGRESS",
    6: "CANCELLED",
}


@dataclass
class PendingCommand:
    """A COMMAND_LONG in flight. ``state``: pending, acked, timeout, cancelled."""

    command: int
    params: tuple[float, ...]
    retries: int
    timeout_s: float
    sent_at: float
    attempt: int = 0
    state: str = "pending"
    result: int | None = None

    @property
    def accepted(self) -> bool:
        return self.state == "acked" and self.result == MAV_RESULT_ACCEPTED

    @property
    def done(self) -> bool:
        return self.state != "pending"

    def describe(self) -> str:
        if self.state == "acked":
            return RESULT_NAMES.get(self.result or 0, str(self.result))
        if self.state == "cancelled":
            return "cancelled (link outage)"
        return "no ACK" if self.state == "timeout" else "pending"


class _CommandStats(Protocol):
    # The link's counters this book adds to (`link.LinkStats`).
    duplicate_acks: int
    cancelled_commands: int


class CommandBook:
    """The commands a link has sent, by command id, and what became of them."""

    def __init__(self, stats: _CommandStats) -> None:
        self.stats = stats
        self.pending: dict[int, PendingCommand] = {}
        self.recent_acked: dict[int, float] = {}  # command id -> wall time of its ACK

    def start(
        self, command: int, params: tuple[float, ...], retries: int, timeout_s: float
    ) -> PendingCommand:
        """A new command to send now (replacing any pending one with the same id)."""
        p = PendingCommand(command, params, retries, timeout_s, 0.0)
        self.pending[command] = p
        return p

    def on_ack(self, ack: Ack, now: float) -> None:
        """A COMMAND_ACK addressed to us, received at wall time ``now``."""
        p = self.pending.get(ack.command)
        if p is None or p.done:
            self.stats.duplicate_acks += 1
            return
        if ack.result == MAV_RESULT_IN_PROGRESS:
            p.sent_at = now  # still working: keep waiting, do not resend
            return
        p.state, p.result = "acked", ack.result
        self.recent_acked[ack.command] = now

    def due(self, now: float) -> list[PendingCommand]:
        """The commands to resend now (their ``attempt`` already counted), oldest first;
        those out of retries are marked timed out."""
        out = []
        for p in self.pending.values():
            if p.done or now - p.sent_at < p.timeout_s:
                continue
            if p.attempt >= p.retries:
                p.state = "timeout"
                continue
            p.attempt += 1
            out.append(p)
        return out

    def cancel(self) -> int:
        """Cancel every command still waiting for its ACK; returns how many."""
        n = 0
        for p in self.pending.values():
            if not p.done:
                p.state = "cancelled"
                n += 1
        self.stats.cancelled_commands += n
        return n
