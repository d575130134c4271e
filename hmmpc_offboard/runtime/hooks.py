"""What a flight backend plugs into the supervisor: one protocol object.

Owns `BackendHooks`, the link-facing half of a flight. `supervisor.FlightSupervisor` holds
the backend-independent half (the tick, the watchers, references, schedule, result, log
rows) and reaches the autopilot only through ``self.hooks``; each backend (the pymavlink
`runner.Runner`, the MAVSDK `mavsdk_flight.MavsdkFlight`) supplies an object with these
methods, reading its own view of the autopilot (HEARTBEAT for pymavlink, MAVSDK telemetry).
Sending the tick's setpoint is not a hook: the supervisor's tick returns it and the
backend sends it (synchronously on pymavlink, awaited on MAVSDK).
"""

from __future__ import annotations

from typing import Any, Protocol

from hmmpc_offboard.runtime.sequence import Observation
from hmmpc_offboard.types import Reference

__all__ = ["BackendHooks", "NoTruth"]


class BackendHooks(Protocol):
    def observe(self) -> Observation:
        """What the sequence needs to know now (`sequence.Observation`)."""
        ...

    def send_mode(self, mode: str, tracked: bool) -> None:
        """Request ``mode``; ``tracked``: its result is the next observations' ``mode_ack``."""
        ...

    def send_arm(self, arm: bool) -> None:
        """Send ARM (its result: ``arm_ack``) or DISARM."""
        ...

    def disarm(self) -> None:
        """Send a disarm command without waiting for it."""
        ...

    def cancel_commands(self) -> None:
        """Forget the commands waiting for an ACK, retries included (link outage)."""
        ...

    def mark_texts(self) -> None:
        """From now on the observations' ``texts`` collect the autopilot's texts."""
        ...

    def finish_reason(self, reason: str) -> str:
        """The reason a `sequence.Finish` reports, with what the backend knows added."""
        ...

    def landed_state(self) -> int:
        """MAV_LANDED_STATE as the autopilot last reported it (0: unknown)."""
        ...

    def attitude_rx_wall(self) -> float:
        """Wall time the newest attitude sample arrived (-inf before the first)."""
        ...

    def mode_name(self) -> str:
        """The autopilot's current mode name ("" while unknown)."""
        ...

    def armed(self) -> bool:
        """The autopilot reports armed (False while unknown)."""
        ...

    def status_row(self) -> dict[str, Any]:
        """The log row's autopilot cells: custom_mode, armed, landed_state (and link cells)."""
        ...

    def setpoints_total(self) -> int:
        """Setpoints sent so far."""
        ...

    def send_stats(self) -> dict[str, Any]:
        """Result stats beside ``setpoints_sent``."""
        ...

    def link_stats(self) -> dict[str, Any]:
        """Result stats about the link, beside ``fallback_used``."""
        ...

    def truth_stats(self) -> dict[str, Any]:
        """Result stats about ground truth, last ({} without ground truth)."""
        ...

    def truth_rmse_m(self) -> list[float] | None:
        """The true trajectory's RMSE vs the reference (N, E, D), or None."""
        ...

    def truth_cells(self, row: dict[str, Any], t: float, ref: Reference | None) -> None:
        """Add ground-truth cells to a log row (where the backend has ground truth)."""
        ...


class NoTruth:
    """The ground-truth hooks of a backend that has none."""

    def send_stats(self) -> dict[str, Any]:
        return {}

    def truth_stats(self) -> dict[str, Any]:
        return {}

    def truth_rmse_m(self) -> list[float] | None:
        return None

    def truth_cells(self, row: dict[str, Any], t: float, ref: Reference | None) -> None:
        return
