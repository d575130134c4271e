"""The simulated MAVLink link: the bundled SITL in-process behind an in-memory byte pipe.

Owns `InProcessSitl`: a `sim_bridge` `SimCore` (plant, wind, sensors, emulated autopilot)
and its MAVLink `Endpoint`, with no sockets and no threads. The client side is a
`MemoryTransport` whose ``wait`` advances the simulation (lockstep), and `wall` is the
simulated time, so a `Runner` driven through it is deterministic and needs no network. The
bytes on the pipe are real MAVLink 2 frames, framed, parsed (and signed, with a key) by both
sides exactly as over UDP.

Step order per inner-loop period, as the bridge's own loop: read links, step the core, send
what is due.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace
from typing import Any

from hmmpc_common.vehicle import VehicleParams
from hmmpc_offboard.mavlink.link import ClientLink, MemoryTransport, memory_pair
from sim_bridge.bridge import BridgeConfig, SimCore
from sim_bridge.link import BridgeTransport as BridgeLink
from sim_bridge.link import Endpoint

__all__ = ["InProcessSitl"]


class _BridgeSide(BridgeLink):
    """The bridge's view of the in-memory pipe: whole frames, datagram-like."""

    name = "memory"
    profile = "onboard"

    def __init__(self, end: MemoryTransport) -> None:
        self.end = end

    def fileno(self) -> int:  # pragma: no cover - never selected on
        return -1

    def recv(self) -> list[tuple[bytes, bool]]:
        q = self.end._rx
        out = []
        while q:
            out.append((q.popleft(), True))
        return [] if self.end.drop_rx else out

    def send(self, data: bytes) -> None:
        self.end.write(data)

    def close(self) -> None:
        self.end.close()


class InProcessSitl:
    """A lockstep SITL on an in-memory link. Make a client with `make_link`.

    Parameters
    ----------
    vehicle : airframe parameters.
    wind : a `WindModel` or None.
    config : personality, seed, rates, signing key (ports are ignored).
    params : autopilot parameter overrides applied after boot (e.g. GUID_OPTIONS).
    """

    def __init__(
        self,
        vehicle: VehicleParams,
        *,
        wind: Any = None,
        config: BridgeConfig | None = None,
        params: dict[str, float] | None = None,
    ) -> None:
        cfg = replace(config or BridgeConfig(), onboard_port=None, gcs_port=None, tcp_port=None)
        self.core = SimCore(vehicle, wind=wind, config=cfg)
        self.compile_report = self.core.warm_up()
        self.core.reset()
        for k, v in (params or {}).items():
            if not self.core.autopilot.params.set(k, v):
                raise ValueError(f"autopilot parameter {k} = {v!r} rejected")
        self.client_end, ap_end = memory_pair()
        self.bridge_side = _BridgeSide(ap_end)
        self.endpoint = Endpoint(
            self.core.autopilot,
            self.core,
            [self.bridge_side],
            signing_key=cfg.signing_key,
            start_epoch_s=1.7e9,
        )
        self.client_end.on_wait = self.advance
        self.endpoint.service(self.core.t_s)
        self.hooks: list[Callable[[InProcessSitl], None]] = []

    @property
    def t_s(self) -> float:
        return self.core.t_s

    def wall(self) -> float:
        """Simulated seconds: the client's wall clock in lockstep."""
        return self.core.t_s

    def advance(self, seconds: float) -> None:
        n = max(1, round(seconds / self.core.dt_s))
        ep, core = self.endpoint, self.core
        for _ in range(n):
            ep.poll(core.t_s)
            core.step()
            ep.service(core.t_s)
            for h in self.hooks:
                h(self)

    def make_link(self, **kwargs: Any) -> ClientLink:
        return ClientLink(
            self.client_end, wall=self.wall, unix_time=lambda: 1.7e9 + self.t_s, **kwargs
        )
