"""The pymavlink backend's hooks: its view of the autopilot, for the supervisor.

Owns `PymavlinkHooks` (a `hooks.BackendHooks`): the observation the sequence decides on
(from the link's HEARTBEAT, its liveness and sources, the estimator and the events), the
mode / arm requests and their ACKs, the autopilot cells of a log row and the link's result
stats, for the `runner.Runner` it serves. Times: wall seconds from the link, watchdog
seconds (wall x time scale) for ages; positions NED.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

from hmmpc_offboard.mavlink.decode import Heartbeat
from hmmpc_offboard.mavlink.link import PendingCommand
from hmmpc_offboard.runtime.phases import Phase
from hmmpc_offboard.runtime.sequence import CommandView, HeartbeatView, Observation
from hmmpc_offboard.types import Reference

if TYPE_CHECKING:
    from hmmpc_offboard.runtime.runner import Runner

__all__ = ["PymavlinkHooks"]

# A failsafe text from the autopilot this recent (watchdog s) names who chose a mode.
FAILSAFE_TEXT_MEMORY_S = 10.0
# Foreign setpoints this recent (wall s x time scale) count as a second controller now.
FOREIGN_CONTROL_RECENT_S = 2.0


def _command_view(p: PendingCommand | None) -> CommandView | None:
    return None if p is None else CommandView(p.done, p.accepted, p.describe() if p.done else "")


class PymavlinkHooks:
    def __init__(self, runner: Runner) -> None:
        self.r = runner
        self.mode_cmd: PendingCommand | None = None  # the sequence's newest mode request
        self.arm_cmd: PendingCommand | None = None  # its newest ARM
        self.text_mark = 0  # events from here on are the texts an ACK's refusal quotes

    def observe(self, now: float | None = None, hb: Heartbeat | None = None) -> Observation:
        """What the sequence needs to know, from the link, the estimator and the log."""
        r = self.r
        link = r.link
        hb = hb if hb is not None else link.heartbeat
        t = r.est.t_newest_s
        healthy = r.est.state() is not None
        return Observation(
            now_s=r.clock.watchdog_s() if now is None else now,
            wall_s=link.wall(),
            t_s=t,
            phase_age_t_s=r._phase_age_t(t),
            heartbeat=None
            if hb is None
            else HeartbeatView(
                hb.custom_mode,
                bool(hb.armed),
                hb.system_status,
                link.heartbeat_wall if link.heartbeat_wall is not None else -math.inf,
            ),
            heartbeat_age_s=link.heartbeat_age_s() * r.clock.time_scale,
            link_age_s=link.valid_rx_age_s() * r.clock.time_scale,
            last_rx_wall_s=(
                link.last_valid_rx_wall if link.last_valid_rx_wall is not None else -math.inf
            ),
            vehicle_problem=self.vehicle_problem(),
            link_ready=r.probe.ready,
            autopilot_failsafe_text=(
                r.clock.watchdog_s() - r._failsafe_text_at < FAILSAFE_TEXT_MEMORY_S
            ),
            prearm_ok=None if r.health is None else r.health.prearm_ok,
            estimate_ok=healthy,
            stale=r.stale_now(),
            estimate_problem="" if healthy else self._estimate_problem(),
            mode_ack=_command_view(self.mode_cmd),
            arm_ack=_command_view(self.arm_cmd),
            texts=self._autopilot_texts(),
            interrupts=r.interrupts,
        )

    def _estimate_problem(self) -> str:
        r = self.r
        return (
            f"{', '.join(r.est.stale_sources()) or 'heartbeat'}"
            + (f" ({r.est.last_rejection})" if r.est.last_rejection else "")
            + r.link.signing_hint()
        )

    def send_mode(self, mode: str, tracked: bool) -> None:
        r = self.r
        pending = r.link.set_mode(mode)
        if tracked:
            self.mode_cmd = pending

    def send_arm(self, arm: bool) -> None:
        r = self.r
        pending = r.link.arm(arm)
        if arm:
            self.arm_cmd = pending

    def mark_texts(self) -> None:
        r = self.r
        self.text_mark = len(r.events)

    def cancel_commands(self) -> None:
        r = self.r
        n = r.link.cancel_pending()
        if n:
            r._event(f"{n} pending command(s) cancelled: no retry leaves after the outage")
        self.mode_cmd = self.arm_cmd = None

    def vehicle_problem(self) -> str | None:
        """Why the link does not carry exactly one autopilot flown by us alone."""
        r = self.r
        link = r.link
        if link.duplicate_source:
            return link.duplicate_source
        if r.clock_watch.two_clocks:
            ev = next(e for e in r.clock_watch.events if e.kind == "two_clocks")
            return ev.describe()
        now = link.wall()
        recent = FOREIGN_CONTROL_RECENT_S / r.clock.time_scale
        for fc in link.foreign_control.values():
            if now - fc.last_wall <= recent and fc.count >= 3:
                return f"another controller: {fc.describe()}"
        if not r._target_given and r.phase in (
            Phase.WAIT_ESTIMATE,
            Phase.PRESTREAM,
            Phase.SET_MODE,
            Phase.ARM,
        ):
            others = link.other_autopilots(within_s=5.0 / r.clock.time_scale)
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

    def landed_state(self) -> int:
        r = self.r
        return r.landed_state

    def finish_reason(self, reason: str) -> str:
        r = self.r
        reason = r.interrupt_named(reason)  # an interrupt's real cause (SIGTERM, ...)
        if "link lost" in reason:
            # Our autopilot went silent: name whoever speaks on the link instead (an id
            # changed by a re-flash or a parameter, a second vehicle).
            others = r.link.other_autopilots(within_s=5.0 / r.clock.time_scale)
            if others:
                ids = ", ".join(o.describe() for o in others)
                reason += (
                    f"; heard instead: {ids} (a changed system id? --target-system "
                    f"{others[0].sysid} flies it)"
                )
        return reason

    def _autopilot_texts(self) -> str:
        r = self.r
        texts = [e for _, e in r.events[self.text_mark :] if e.startswith("autopilot:")]
        # A refusal that is really a signing mismatch says so (otherwise it reads "ACK: none").
        return (("; " + " | ".join(texts[-3:])) if texts else "") + r.link.signing_hint()

    # -- the supervisor's hooks -----------------------------------------------------------------

    def disarm(self) -> None:
        r = self.r
        r.link.arm(False)

    def attitude_rx_wall(self) -> float:
        r = self.r
        return r._last_att_wall

    def mode_name(self) -> str:
        r = self.r
        hb = r.link.heartbeat
        return r.profile.mode_name(hb.custom_mode) if (hb and r.profile) else ""

    def armed(self) -> bool:
        r = self.r
        hb = r.link.heartbeat
        return bool(hb.armed) if hb else False

    def status_row(self) -> dict[str, Any]:
        r = self.r
        hb = r.link.heartbeat
        return {
            "custom_mode": hb.custom_mode if hb else None,
            "armed": hb.armed if hb else None,
            "landed_state": r.landed_state,
            "rx_bytes": r.link.stats.rx_bytes,
            "rtt_s": r.link.rtt_recent[-1] if r.link.rtt_recent else None,
            "telemetry_age_s": self._telemetry_age_s(),
        }

    def _telemetry_age_s(self) -> float | None:
        """How old the newest attitude is, in autopilot time, through the TIMESYNC offset
        (None before an offset): what the link's delay does to the state we fly on."""
        r = self.r
        ap_now = r.link.timesync.autopilot_now_ns(r.link.now_ns())
        t = r.est.t_newest_s
        if ap_now is None or not math.isfinite(t):
            return None
        return ap_now * 1e-9 - (t + r.clock_watch.shift_s)

    def setpoints_total(self) -> int:
        r = self.r
        return r.setpoints_sent

    def link_stats(self) -> dict[str, Any]:
        r = self.r
        return {
            "duplicate_acks": r.link.stats.duplicate_acks,
            "duplicate_frames": r.link.stats.duplicate_frames,
            "cancelled_commands": r.link.stats.cancelled_commands,
            "clock_events": [e.describe() for e in r.clock_watch.events],
            "clock_held_back": r.clock_watch.held_back,
            "autopilots_seen": [s.describe() for s in r.link.autopilots_seen()],
            "link_probe": r.probe.report,
            "rtt_median_s": r.link.timesync.rtt_median_s if r.link.timesync.samples else None,
            "foreign_control": [f.describe() for f in r.link.foreign_control.values()],
            "undecodable": dict(r.link.stats.undecodable),
        }

    def send_stats(self) -> dict[str, Any]:
        return {}

    def truth_stats(self) -> dict[str, Any]:
        return self.r.truth.stats()

    def truth_rmse_m(self) -> list[float] | None:
        return self.r.truth.rmse_m()

    def truth_cells(self, row: dict[str, Any], t: float, ref: Reference | None) -> None:
        self.r.truth.cells(row, t, ref, self.r.cfg.rate_hz)
