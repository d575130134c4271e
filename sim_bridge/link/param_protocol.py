"""The PARAM protocol on the bridge side: PARAM_REQUEST_LIST / _READ and PARAM_SET.

Owns `ParamProtocol`, the endpoint's collaborator that serves the autopilot's `ParamStore`
(`Autopilot.params`): PARAM_VALUE per parameter, by name or index, with the personality's
int encoding (`ParamStore.encode`). Both autopilots answer PARAM_SET with PARAM_VALUE (the
current value, to every link), no ACK; an unknown name is counted and not answered, a
non-finite value is dropped as invalid.
"""

from __future__ import annotations

import logging
import math
from typing import Any

from sim_bridge.link.ids import PARAM_REQUEST_LIST, PARAM_REQUEST_READ, PARAM_SET
from sim_bridge.link.linkstate import EndpointHost, Handler, LinkState

__all__ = ["ParamProtocol"]

log = logging.getLogger("sim_bridge")


def _param_id(msg: Any) -> str:
    pid = msg.param_id
    if isinstance(pid, bytes):
        pid = pid.decode("ascii", "replace")
    return pid.rstrip("\x00")


class ParamProtocol:
    """PARAM_* handlers of one endpoint (`handlers`: message id -> handler)."""

    def __init__(self, endpoint: EndpointHost) -> None:
        self.ep = endpoint

    def handlers(self) -> dict[int, Handler]:
        return {
            PARAM_REQUEST_LIST: self._on_request_list,
            PARAM_REQUEST_READ: self._on_request_read,
            PARAM_SET: self._on_set,
        }

    def _value(self, name: str) -> Any:
        store = self.ep.ap.params
        return self.ep.ml.MAVLink_param_value_message(
            name.encode(),
            store.encode(name),
            store.wire_type(name),
            len(store),
            store.names.index(name),
        )

    def _on_request_list(self, st: LinkState, msg: Any, frame: bytes) -> None:
        for name in self.ep.ap.params.names:
            self.ep.send(st, self._value(name))

    def _on_request_read(self, st: LinkState, msg: Any, frame: bytes) -> None:
        store = self.ep.ap.params
        if msg.param_index >= 0:
            if msg.param_index >= len(store):
                self.ep.stats["unknown_param"] += 1
                return
            name = store.names[msg.param_index]
        else:
            name = _param_id(msg)
            if name not in store:
                self.ep.stats["unknown_param"] += 1
                return
        self.ep.send(st, self._value(name))

    def _on_set(self, st: LinkState, msg: Any, frame: bytes) -> None:
        ep = self.ep
        store = ep.ap.params
        name = _param_id(msg)
        if name not in store:
            ep.stats["unknown_param"] += 1
            return
        value = store.decode(name, msg.param_value, msg.param_type)
        if not math.isfinite(value):
            ep.drops["invalid_field"] += 1
            ep.invalid_reasons["PARAM_SET: non-finite"] += 1
            return
        if store.set(name, value):
            log.info("param %s = %g", name, value)
        else:
            ep.stats["param_set_rejected"] += 1
        # Both autopilots answer PARAM_SET with PARAM_VALUE (the current value), no ACK.
        ep.broadcast(self._value(name))
