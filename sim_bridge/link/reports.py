"""The autopilot's reports on the wire: STATUSTEXT and, for PX4, libevents.

Owns `Reports`, the endpoint's collaborator that drains the autopilot's events
(`Autopilot.drain_events`) onto the links, each as its personality does it
(`sim_bridge.personality`): PX4 sends EVENT (with CURRENT_EVENT_SEQUENCE after each
heartbeat), sends STATUSTEXT only to links where a GCS or an onboard controller heartbeats,
and numbers every STATUSTEXT; ArduPilot sends STATUSTEXT to every link and numbers only the
chunked ones. Chunking itself: `sim_bridge.px4events.statustext_chunks`.

Times are simulated seconds since bridge boot.
"""

from __future__ import annotations

import logging

from sim_bridge.autopilot.constants import SEV_WARNING
from sim_bridge.link.linkstate import EndpointHost, LinkState
from sim_bridge.px4events import (
    CurrentEventSequenceMessage,
    EventMessage,
    px4_event_id,
    statustext_chunks,
)

__all__ = ["Reports"]

log = logging.getLogger("sim_bridge")

# PX4's mavlink module sends STATUSTEXT on a link only while a GCS or an onboard controller
# heartbeats on it (is_gcs_connected / is_onboard_controller_connected); this bounds "while".
_PEER_HEARTBEAT_TIMEOUT_S = 5.0
# events::initial_event_sequence: PX4 starts high so the 16-bit sequence wraps early.
_PX4_FIRST_EVENT_SEQUENCE = 65535 - 10


class Reports:
    """STATUSTEXT / EVENT of one endpoint (its links, its autopilot, its personality)."""

    def __init__(self, endpoint: EndpointHost) -> None:
        self.ep = endpoint
        self.personality = endpoint.personality
        self.event_seq = _PX4_FIRST_EVENT_SEQUENCE - 1  # last sequence sent

    def flush(self) -> None:
        """Send every event the autopilot has raised since the last flush (and log it)."""
        ep, p = self.ep, self.personality
        now = ep.source.now_s()
        for ev in ep.ap.drain_events():
            level = logging.WARNING if ev.severity <= SEV_WARNING else logging.INFO
            log.log(level, "[t=%.2f] %s", ev.t_s, ev.text)
            if p.events and ev.event is not None:
                self.event_seq = (self.event_seq + 1) & 0xFFFF
                ep.broadcast(
                    EventMessage(
                        0,
                        0,
                        px4_event_id(ev.event),
                        round(ev.t_s * 1000),
                        self.event_seq,
                        ev.log_levels,
                    )
                )
            if not ev.statustext:
                continue
            for st in ep.links:
                if not st.link.connected:
                    continue
                if (
                    p.statustext_needs_peer
                    and now - st.peer_heartbeat_t > _PEER_HEARTBEAT_TIMEOUT_S
                ):
                    continue
                self._send_statustext(st, ev.severity, ev.text)

    def after_heartbeat(self, st: LinkState) -> None:
        """What follows a HEARTBEAT on ``st``: PX4's CURRENT_EVENT_SEQUENCE."""
        if self.personality.events:
            self.ep.send(st, CurrentEventSequenceMessage(self.event_seq))

    def _send_statustext(self, st: LinkState, severity: int, text: str) -> None:
        # PX4 numbers every message (first id 0); ArduPilot marks only chunked ones (id 0 =
        # a single, complete message) and skips 0 when numbering.
        if self.personality.statustext_ids_always:
            cid, st.statustext_id = st.statustext_id, (st.statustext_id + 1) & 0xFFFF
        elif len(text.encode("utf-8", "replace")) <= 50:
            cid = 0
        else:
            st.statustext_id = st.statustext_id % 0xFFFF + 1
            cid = st.statustext_id
        for cid_, seq, raw in statustext_chunks(text, cid):
            self.ep.send(st, self.ep.ml.MAVLink_statustext_message(severity, raw, cid_, seq))
