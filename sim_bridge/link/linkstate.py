"""What the endpoint's collaborators share with it: one link's state and the host they act on.

`LinkState` is one link of the `Endpoint` (transport, packer / signer, framer, stream
intervals, STATUSTEXT numbering, the last peer heartbeat); `EndpointHost` is what a
collaborator (`sim_bridge.link.param_protocol`, `.mission`, `.reports`) reads and calls on
the endpoint, so that they import this module and not the endpoint itself.

Times are simulated seconds since bridge boot; intervals in s.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

from sim_bridge.autopilot import Autopilot
from sim_bridge.link.framing import Framer
from sim_bridge.link.outbound import TelemetrySource
from sim_bridge.link.transports import BridgeTransport
from sim_bridge.personality.base import Personality

__all__ = ["EndpointHost", "Handler", "LinkState"]


@dataclass
class LinkState:
    """One link of the endpoint: its transport, MAVLink packer / signer, framer, streams."""

    link: BridgeTransport
    mav: Any
    framer: Framer
    intervals: dict[int, float] = field(default_factory=dict)  # msg id -> interval s
    next_due: dict[int, float] = field(default_factory=dict)
    next_heartbeat: float = 0.0
    index: int = 0
    statustext_id: int = 0
    peer_heartbeat_t: float = -math.inf  # last GCS / onboard-controller HEARTBEAT (sim s)


# An inbound message handler: (link, decoded message, raw frame).
Handler = Callable[[LinkState, Any, bytes], None]


class EndpointHost(Protocol):
    """The endpoint as its collaborators see it (`sim_bridge.link.endpoint.Endpoint`)."""

    ap: Autopilot
    source: TelemetrySource
    personality: type[Personality]
    ml: Any  # the personality's pymavlink dialect module
    links: list[LinkState]
    drops: Counter[str]
    invalid_reasons: Counter[str]
    stats: Counter[str]

    def send(self, st: LinkState, msg: Any) -> None: ...

    def broadcast(self, msg: Any) -> None: ...
