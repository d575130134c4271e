"""`DirectionCounters`: what one direction of the relay did (its stats)."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass


@dataclass
class DirectionCounters:
    """What one direction did. Bytes are datagram bytes; a duplicate counts as passed."""

    packets_in: int = 0
    bytes_in: int = 0
    injected: int = 0
    passed: int = 0
    bytes_out: int = 0
    duplicated: int = 0
    dropped_loss: int = 0
    dropped_burst: int = 0
    dropped_cut: int = 0
    dropped_queue: int = 0
    dropped_filter: int = 0
    dropped_rewrite: int = 0
    dropped_no_peer: int = 0
    frames_filtered: int = 0
    frames_rewritten: int = 0
    reordered: int = 0
    delayed_bytes: int = 0
    delay_sum_s: float = 0.0
    delay_max_s: float = 0.0
    queue_max_bytes: float = 0.0
    send_errors: int = 0

    @property
    def dropped(self) -> int:
        return (
            self.dropped_loss
            + self.dropped_burst
            + self.dropped_cut
            + self.dropped_queue
            + self.dropped_filter
            + self.dropped_rewrite
            + self.dropped_no_peer
        )

    def as_dict(self) -> dict[str, float | int]:
        d: dict[str, float | int] = dataclasses.asdict(self)
        d["dropped"] = self.dropped
        d["delay_mean_s"] = self.delay_sum_s / self.passed if self.passed else 0.0
        return d
