"""`RelayCore`: both directions of the link, with no sockets and no clock.

Rewrites and the message-id filter, the two `LinkModel` s, the delay lines, the injections
and the counters; `PacketEvent` is what its observer sees per datagram in.
"""

from __future__ import annotations

import heapq
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from hmmpc_common.errors import ConfigError
from sim_bridge.relay.case import (
    _FOREVER_S,
    DIRECTIONS,
    DOWN,
    UP,
    Injection,
    RelayConfig,
    Rewrite,
    Window,
)
from sim_bridge.relay.config import _directions, _faults
from sim_bridge.relay.counters import DirectionCounters
from sim_bridge.relay.frames import frame_header, split_frames
from sim_bridge.relay.injections import _Injector
from sim_bridge.relay.link_model import _MODEL_DROPS, LinkModel
from sim_bridge.relay.rewrites import _SysidChanger, _TimeShifter


@dataclass(frozen=True)
class PacketEvent:
    """What happened to one datagram at its arrival (model time ``t``, wall ``wall_s``):
    ``fate`` is ``pass`` or ``drop:<reason>``; ``deliveries`` the model times of its copies
    (a copy may still be cut on delivery). ``data`` is the datagram after rewrites and the
    message-id filter."""

    t: float
    wall_s: float
    direction: str
    data: bytes
    fate: str
    deliveries: tuple[float, ...]
    injected: bool = False
    source: tuple[str, int] | None = None


class RelayCore:
    """Both directions of the link: rewrites, the message-id filter, the fault model, the
    delay lines and the injections. No sockets, no clock: `ingress` at model time ``t``,
    `step(t)` returns what is due to leave (direction, datagram). ``observer`` sees a
    `PacketEvent` per datagram in (called synchronously: keep it cheap)."""

    def __init__(
        self,
        config: RelayConfig | None = None,
        rng: np.random.Generator | None = None,
        observer: Callable[[PacketEvent], None] | None = None,
        wall: Callable[[], float] = time.time,
    ) -> None:
        self.config = config = config or RelayConfig()
        self.rng = rng if rng is not None else np.random.default_rng(config.seed)
        self.observer = observer
        self.wall = wall
        self.counters = {d: DirectionCounters() for d in DIRECTIONS}
        self.models = {
            d: LinkModel(config.faults(d), self.rng, config.windows.get(d, ()), self.counters[d])
            for d in DIRECTIONS
        }
        # Delay lines: (delivery t, arrival order, datagram, arrival t).
        self._lines: dict[str, list[tuple[float, int, bytes, float]]] = {UP: [], DOWN: []}
        self._seq = 0
        self._injectors: list[_Injector] = []
        self._time_shifters: list[_TimeShifter] = []
        self._sysid: list[_SysidChanger] = []
        for inj in config.injections:
            self.add_injection(inj)
        for rw in config.rewrites:
            self.add_rewrite(rw)

    # -- scripting at run time ------------------------------------------------------------------
    def add_window(
        self, direction: str, start_s: float, end_s: float = _FOREVER_S, **overrides: Any
    ) -> None:
        """Faults ``overrides`` (any `Faults` key) over the direction's base faults from
        ``start_s`` to ``end_s``; ``direction`` may be ``both``."""
        if not 0 <= start_s < end_s:
            raise ConfigError(
                f"window start_s = {start_s!r}, end_s = {end_s!r}: need 0 <= start < end"
            )
        for d in _directions(direction, "direction"):
            m = self.models[d]
            m.windows.append(Window(start_s, end_s, _faults(overrides, m.base, "window.")))

    def add_cut(self, direction: str, start_s: float, end_s: float) -> None:
        self.add_window(direction, start_s, end_s, cut=True)

    def add_injection(self, spec: Injection) -> None:
        self._injectors.append(_Injector(spec, self.rng))

    def add_rewrite(self, rw: Rewrite) -> None:
        if rw.kind == "sysid":
            self._sysid.append(_SysidChanger(rw))
        else:
            self._time_shifters.append(_TimeShifter(rw))

    # -- traffic ----------------------------------------------------------------------------------
    def _transform(self, t: float, direction: str, data: bytes) -> tuple[bytes | None, str]:
        """Rewrites, then the message-id filter. (None, reason) when nothing is left."""
        drop_ids = self.models[direction].faults_at(t).drop_msgids
        if not (drop_ids or self._sysid or (direction == DOWN and self._time_shifters)):
            return data, ""
        c = self.counters[direction]
        parts: list[bytes] = []
        rewritten_away = filtered = 0
        for is_frame, chunk in split_frames(data):
            if not is_frame:
                parts.append(chunk)
                continue
            frame: bytes | None = chunk
            for sc in self._sysid:
                if frame is not None:
                    frame = sc.down(t, frame) if direction == DOWN else sc.up(t, frame)
            if direction == DOWN:
                for ts in self._time_shifters:
                    if frame is not None:
                        frame = ts.apply(t, frame)
            if frame is None:
                rewritten_away += 1
                continue
            if frame is not chunk:
                c.frames_rewritten += 1
            if drop_ids and frame_header(frame)[0] in drop_ids:
                filtered += 1
                continue
            parts.append(frame)
        c.frames_filtered += filtered
        if not parts:
            if rewritten_away:
                c.dropped_rewrite += 1
                return None, "rewrite"
            c.dropped_filter += 1
            return None, "filter"
        return b"".join(parts), ""

    def ingress(
        self,
        t: float,
        direction: str,
        data: bytes,
        *,
        source: tuple[str, int] | None = None,
        injected: bool = False,
        through_faults: bool = True,
    ) -> tuple[float, ...]:
        """A datagram arriving at model time ``t``: the model times its copies leave."""
        c = self.counters[direction]
        c.packets_in += 1
        c.bytes_in += len(data)
        if injected:
            c.injected += 1
        out, why = self._transform(t, direction, data)
        deliveries: tuple[float, ...] = ()
        if out is not None:
            if through_faults:
                before = [getattr(c, f"dropped_{r}") for r in _MODEL_DROPS]
                deliveries = tuple(self.models[direction].admit(t, len(out)))
                if not deliveries:
                    after = [getattr(c, f"dropped_{r}") for r in _MODEL_DROPS]
                    why = next(r for r, a, b in zip(_MODEL_DROPS, after, before, strict=True)
                               if a > b)  # fmt: skip
            else:
                deliveries = (t,)
            for at in deliveries:
                self._seq += 1
                heapq.heappush(self._lines[direction], (at, self._seq, out, t))
        if self.observer is not None:
            fate = "pass" if deliveries else f"drop:{why}"
            self.observer(
                PacketEvent(
                    t, self.wall(), direction, out or data, fate, deliveries, injected, source
                )
            )
        return deliveries

    def _inject_due(self, t: float) -> None:
        for inj in self._injectors:
            s = inj.spec
            while inj.next_t <= t and inj.next_t < s.end_s:
                at = inj.next_t
                data = inj.build(at)
                for d in _directions(s.direction, "injection.direction"):
                    self.ingress(at, d, data, injected=True, through_faults=s.through_faults)
                inj.sent += 1
                period = 1.0 / s.rate_hz
                # Keep the phase but never burst after a long pause of the caller.
                inj.next_t = at + period if at + period > t - period else t + period

    def step(self, t: float) -> list[tuple[str, bytes, float]]:
        """Inject what is due, then release every copy due at or before ``t`` (a copy due
        inside a cut is dropped), in delivery order per direction: (direction, datagram,
        its arrival time)."""
        self._inject_due(t)
        out: list[tuple[str, bytes, float]] = []
        for d in DIRECTIONS:
            line = self._lines[d]
            c = self.counters[d]
            m = self.models[d]
            while line and line[0][0] <= t:
                at, _, data, arrived = heapq.heappop(line)
                if m.faults_at(at).cut:
                    c.dropped_cut += 1
                    continue
                out.append((d, data, arrived))
        return out

    def record_sent(self, direction: str, data: bytes, arrived_t: float, left_t: float) -> None:
        c = self.counters[direction]
        c.passed += 1
        c.bytes_out += len(data)
        delay = max(0.0, left_t - arrived_t)
        c.delay_sum_s += delay
        c.delay_max_s = max(c.delay_max_s, delay)
        if delay > 0:
            c.delayed_bytes += len(data)

    def next_time(self) -> float | None:
        """The earliest model time at which `step` has something to do (None: nothing)."""
        times = [line[0][0] for line in self._lines.values() if line]
        times += [i.next_t for i in self._injectors if i.next_t < i.spec.end_s]
        return min(times) if times else None

    def pending(self) -> int:
        return sum(len(line) for line in self._lines.values())
