"""The mission protocol as the bridge serves it: an empty mission, uploads refused.

Owns `MissionStub`, the endpoint's collaborator for MISSION_REQUEST_LIST (count 0),
MISSION_CLEAR_ALL (ACK accepted) and MISSION_COUNT (ACK unsupported: upload is not emulated, and
an explicit refusal keeps a GCS from waiting for item requests that never come).
"""

from __future__ import annotations

from typing import Any

from sim_bridge.link.ids import MISSION_CLEAR_ALL, MISSION_COUNT, MISSION_REQUEST_LIST
from sim_bridge.link.linkstate import EndpointHost, Handler, LinkState

__all__ = ["MissionStub"]

_MAV_MISSION_ACCEPTED = 0
_MAV_MISSION_UNSUPPORTED = 3


class MissionStub:
    """MISSION_* handlers of one endpoint (`handlers`: message id -> handler)."""

    def __init__(self, endpoint: EndpointHost) -> None:
        self.ep = endpoint

    def handlers(self) -> dict[int, Handler]:
        return {
            MISSION_REQUEST_LIST: self._on_request_list,
            MISSION_CLEAR_ALL: self._on_clear_all,
            MISSION_COUNT: self._on_count,
        }

    def _on_request_list(self, st: LinkState, msg: Any, frame: bytes) -> None:
        self.ep.send(
            st,
            self.ep.ml.MAVLink_mission_count_message(
                msg.get_srcSystem(), msg.get_srcComponent(), 0, getattr(msg, "mission_type", 0)
            ),
        )

    def _on_clear_all(self, st: LinkState, msg: Any, frame: bytes) -> None:
        self._ack(st, msg, _MAV_MISSION_ACCEPTED)

    def _on_count(self, st: LinkState, msg: Any, frame: bytes) -> None:
        # Mission upload is not emulated: refuse it explicitly so the GCS does not hang.
        self._ack(st, msg, _MAV_MISSION_UNSUPPORTED)

    def _ack(self, st: LinkState, msg: Any, result: int) -> None:
        self.ep.send(
            st,
            self.ep.ml.MAVLink_mission_ack_message(
                msg.get_srcSystem(), msg.get_srcComponent(), result, getattr(msg, "mission_type", 0)
            ),
        )
