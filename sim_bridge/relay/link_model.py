"""`LinkModel`: one direction's fault model, pure (model time in, delivery times out).

In `admit`'s order: a cut, the Gilbert-Elliott burst channel, independent loss,
duplication, then per copy the serial-radio throttle (byte rate into a finite queue), the
fixed delay with jitter, reordering (a copy held back) and the FIFO constraint. Every
random draw comes from the one generator it is given, in that order.
"""

from __future__ import annotations

import math
from collections.abc import Iterable

import numpy as np

from sim_bridge.relay.case import Faults, Window
from sim_bridge.relay.counters import DirectionCounters


class LinkModel:
    """One direction's fault model: `admit` a datagram at model time ``t``, get the model
    times at which its copies arrive (empty: dropped, the reason counted). Pure: no
    sockets, no clock; every random draw from ``rng``."""

    def __init__(
        self,
        faults: Faults,
        rng: np.random.Generator,
        windows: Iterable[Window] = (),
        counters: DirectionCounters | None = None,
    ) -> None:
        self.base = faults
        self.windows: list[Window] = list(windows)
        self.rng = rng
        self.c = counters if counters is not None else DirectionCounters()
        self._bad = False  # Gilbert-Elliott state
        self._free_at = -math.inf  # when the throttle has sent its queue
        self._last_delivery = -math.inf  # fifo
        self._last_admitted_delivery = -math.inf  # reorder counting

    def faults_at(self, t: float) -> Faults:
        for w in reversed(self.windows):  # the latest window wins
            if w.covers(t):
                return w.faults
        return self.base

    def backlog_bytes(self, t: float) -> float:
        """Bytes in the throttle's queue at ``t`` (the one being sent included)."""
        rate = self.faults_at(t).throttle_bytes_s
        if rate <= 0 or self._free_at <= t:
            return 0.0
        return (self._free_at - t) * rate

    def admit(self, t: float, size: int) -> list[float]:
        f = self.faults_at(t)
        c = self.c
        if f.cut:
            c.dropped_cut += 1
            return []
        rng = self.rng
        # Burst loss: the channel's state moves once per datagram, then decides.
        if f.burst_enter > 0 or self._bad:
            if self._bad:
                self._bad = rng.random() >= f.burst_exit
            else:
                self._bad = rng.random() < f.burst_enter
            if self._bad and rng.random() < f.burst_loss:
                c.dropped_burst += 1
                return []
        if f.loss > 0 and rng.random() < f.loss:
            c.dropped_loss += 1
            return []
        copies = 2 if f.duplicate > 0 and rng.random() < f.duplicate else 1
        out: list[float] = []
        for k in range(copies):
            done = t
            rate = f.throttle_bytes_s
            if rate > 0:
                backlog = max(0.0, self._free_at - t) * rate
                if backlog + size > f.queue_bytes:
                    c.dropped_queue += 1
                    continue
                start = max(t, self._free_at)
                done = start + size / rate
                self._free_at = done
                c.queue_max_bytes = max(c.queue_max_bytes, backlog + size)
            d = f.delay_ms
            if f.jitter_ms > 0:
                if f.jitter_dist == "uniform":
                    d += rng.uniform(-f.jitter_ms, f.jitter_ms)
                else:
                    d += rng.normal(0.0, f.jitter_ms)
            if f.reorder > 0 and rng.random() < f.reorder:
                d += f.reorder_ms
            if k == 1:
                d += f.duplicate_gap_ms
            at = done + max(0.0, d) * 1e-3
            if f.fifo:
                at = max(at, self._last_delivery)
            self._last_delivery = max(self._last_delivery, at)
            if at < self._last_admitted_delivery - 1e-9:  # a tie is not a reordering
                c.reordered += 1
            self._last_admitted_delivery = max(self._last_admitted_delivery, at)
            out.append(at)
        if len(out) == 2:
            c.duplicated += 1
        return out


# The reasons `LinkModel.admit` counts (exactly one for a datagram that leaves no copy).
_MODEL_DROPS = ("cut", "burst", "loss", "queue")
