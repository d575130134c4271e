"""When an in-process flight counts as lost: `LostCriteria` and the scan `simulate` runs.

A vehicle is lost at the first control tick whose true state is non-finite, touches the
ground in flight (after having been ``airborne_m`` up, or from an airborne start, while the
reference is more than ``ground_ref_m`` up: a landing is not a crash), is tilted beyond
``max_tilt_rad``, or is more than ``max_error_m`` from the reference position. The scan is
vectorised over blocks of recorded ticks (`LostWatch.scan`), so a flight pays for it once
every few ticks, not per tick. NED (ground plane z = 0), SI units.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["LostCriteria", "LostWatch"]


@dataclass(frozen=True)
class LostCriteria:
    """The bounds beyond which a flight is lost (see the module docstring)."""

    max_tilt_rad: float = 0.5 * math.pi
    max_error_m: float = 10.0
    airborne_m: float = 0.3
    ground_ref_m: float = 0.5
    ground_contact_m: float = 0.02  # within this of z = 0 counts as touching

    def __post_init__(self) -> None:
        if not (0.0 < self.max_tilt_rad <= math.pi):
            raise ValueError(f"max_tilt_rad = {self.max_tilt_rad!r}: allowed (0, pi]")
        if not (self.max_error_m > 0.0):
            raise ValueError(f"max_error_m = {self.max_error_m!r}: must be positive")


class LostWatch:
    """Scans the recorded ticks of one flight for the first lost one.

    ``x`` (n, N_STATE) the true state per tick (position in columns 0-2, quaternion 6-9),
    ``ref_pos`` (n, 3) the reference position per tick (views into the recording);
    ``airborne``: whether the flight starts in the air."""

    def __init__(
        self, crit: LostCriteria, x: np.ndarray, ref_pos: np.ndarray, airborne: bool
    ) -> None:
        self.crit, self.x, self.ref_pos = crit, x, ref_pos
        self.airborne = airborne
        self.done = 0  # ticks scanned
        self.lost_tick: int | None = None
        self.reason = ""
        self._cos_tilt = math.cos(crit.max_tilt_rad)

    def scan(self, upto: int) -> bool:
        """Scan ticks [done, upto); True if one of them is lost (then `lost_tick`,
        `reason` say which and why)."""
        k0, c = self.done, self.crit
        if upto <= k0 or self.lost_tick is not None:
            return self.lost_tick is not None
        x, ref = self.x[k0:upto], self.ref_pos[k0:upto]
        pos, q = x[:, 0:3], x[:, 6:10]
        with np.errstate(invalid="ignore"):
            bad = ~np.all(np.isfinite(x), axis=1)
            z = pos[:, 2]
            up = np.minimum.accumulate(np.where(np.isfinite(z), z, 0.0)) < -c.airborne_m
            airborne = up | self.airborne
            ground = airborne & (z > -c.ground_contact_m) & (ref[:, 2] < -c.ground_ref_m)
            tilt = 1.0 - 2.0 * (q[:, 1] ** 2 + q[:, 2] ** 2) < self._cos_tilt
            far = np.linalg.norm(pos - ref, axis=1) > c.max_error_m
        self.airborne = bool(airborne[-1])
        self.done = upto
        for flags, why in (
            (bad, "non-finite state"),
            (ground, "ground contact in flight"),
            (tilt, f"tilt beyond {math.degrees(c.max_tilt_rad):.0f} deg"),
            (far, f"more than {c.max_error_m:g} m from the reference"),
        ):
            hit = np.flatnonzero(flags)
            if len(hit) and (self.lost_tick is None or k0 + hit[0] < self.lost_tick):
                self.lost_tick, self.reason = k0 + int(hit[0]), why
        return self.lost_tick is not None
