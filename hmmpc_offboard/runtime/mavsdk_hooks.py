"""The MAVSDK backend's hooks: its view of the autopilot, for the supervisor.

Owns `MavsdkHooks` (a `hooks.BackendHooks`) for a `mavsdk_flight.MavsdkFlight`: the
observation the sequence decides on, from MAVSDK's telemetry (it gives no raw heartbeat:
mode and armed state from its telemetry, the boot state from its health, liveness from its
connection state), the mode / arm requests as MAVSDK commands, the autopilot cells of a log
row and the result stats. No ground truth (`hooks.NoTruth`). Times: wall seconds, watchdog
seconds (wall x time scale) for ages.
"""

from __future__ import annotations

import asyncio
from typing import TYPE_CHECKING, Any

from hmmpc_offboard.mavlink.mavsdk_link import px4_custom_mode
from hmmpc_offboard.runtime.hooks import NoTruth
from hmmpc_offboard.runtime.sequence import CommandView, HeartbeatView, Observation

if TYPE_CHECKING:
    from hmmpc_offboard.runtime.mavsdk_flight import MavsdkFlight

__all__ = ["MAVSDK_HEARTBEAT_TIMEOUT_S", "MavsdkHooks"]

# MAVSDK declares a system lost after this long without a heartbeat (its default); the
# sequence's link age counts from the last heartbeat, so it starts there.
MAVSDK_HEARTBEAT_TIMEOUT_S = 3.0


def _command_view(task: asyncio.Task[None] | None) -> CommandView | None:
    if task is None:
        return None
    if not task.done():
        return CommandView(False, False, "")
    exc = None if task.cancelled() else task.exception()
    return CommandView(True, exc is None, "ACCEPTED" if exc is None else str(exc))


class MavsdkHooks(NoTruth):
    def __init__(self, flight: MavsdkFlight) -> None:
        self.f = flight

    def observe(self) -> Observation:
        """What the sequence needs, from MAVSDK's telemetry. MAVSDK gives no raw heartbeat:
        mode and armed state come from its telemetry (both from HEARTBEAT), the boot state
        from its health (the set-up waited for is_armable), and the link's age from its
        connection state plus its heartbeat timeout."""
        f = self.f
        tel = f.tel
        now_w = f.wall()
        cm = px4_custom_mode(tel.flight_mode)
        hb = None
        if tel.armed is not None:
            hb = HeartbeatView(
                -1 if cm is None else cm,
                bool(tel.armed),
                3 if f._ready_seen else 0,
                tel.status_wall,
            )
        lost_age = 0.0
        if tel.connected is False:
            lost_age = MAVSDK_HEARTBEAT_TIMEOUT_S + max(0.0, now_w - tel.connected_wall)
        h = tel.health
        healthy = f.est.state() is not None
        return Observation(
            now_s=f.clock.watchdog_s(),
            wall_s=now_w,
            t_s=f.est.t_newest_s,
            phase_age_t_s=f._phase_age_t(),
            heartbeat=hb,
            heartbeat_age_s=lost_age * f.clock.time_scale,
            # MAVSDK shows no frames, only its connection state (heartbeats within 3 s):
            # that is this backend's liveness, outages included.
            link_age_s=lost_age * f.clock.time_scale,
            last_rx_wall_s=tel.status_wall if tel.connected is not False else tel.connected_wall,
            prearm_ok=None if h is None else bool(h.is_armable),
            estimate_ok=healthy,
            stale=f.stale_now(),
            estimate_problem=""
            if healthy
            else f"{', '.join(f.est.stale_sources()) or 'attitude'}"
            + (f" ({f.est.last_rejection})" if f.est.last_rejection else ""),
            mode_ack=_command_view(f._mode_task),
            arm_ack=_command_view(f._arm_task),
            texts=f._texts(),
            interrupts=f.interrupts,
        )

    def send_mode(self, mode: str, tracked: bool) -> None:
        f = self.f
        task = f._command(f._set_mode(mode))
        if tracked:
            f._mode_task = task

    def send_arm(self, arm: bool) -> None:
        f = self.f
        if arm:
            f._arm_sent = True
            f._arm_task = f._command(f.link.arm())
        else:
            f._command(f.link.disarm())

    def mark_texts(self) -> None:
        f = self.f
        f._text_mark = f.tel.texts_total

    def landed_state(self) -> int:
        f = self.f
        return f.tel.landed_state

    def finish_reason(self, reason: str) -> str:
        f = self.f
        reason = f.interrupt_named(reason)  # an interrupt's real cause (SIGTERM, ...)
        if f._guard_fired is not None and f._guard_result is not None:
            return f"{reason}; {f._guard_result}"
        return reason

    def disarm(self) -> None:
        f = self.f
        f._command(f.link.disarm())

    def attitude_rx_wall(self) -> float:
        f = self.f
        return f.tel.att_rx_wall

    def mode_name(self) -> str:
        f = self.f
        return f.tel.flight_mode

    def armed(self) -> bool:
        f = self.f
        return bool(f.tel.armed)

    def status_row(self) -> dict[str, Any]:
        f = self.f
        # No rx_bytes: MAVSDK does not expose it.
        return {
            "custom_mode": px4_custom_mode(f.tel.flight_mode),
            "armed": f.tel.armed,
            "landed_state": f.tel.landed_state,
        }

    def setpoints_total(self) -> int:
        f = self.f
        return f.link.setpoints_sent

    def send_stats(self) -> dict[str, Any]:
        f = self.f
        return {"send_errors": f.link.send_errors}

    def link_stats(self) -> dict[str, Any]:
        f = self.f
        return {"telemetry_counts": dict(f.tel.counts)}
