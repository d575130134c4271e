"""Whether the vehicle answers the body rates it is sent (pure; no clocks, no I/O).

A failsafe the limits do not catch: a large body-rate command held while the measured rate
stays near zero. The vehicle cannot rotate (on the ground, caught, a motor gone) or the
autopilot's attitude estimate is wrong and the command is chasing it. Seen on real PX4
firmware on the bridge's physics (`sim-bridge px4-sim`, 20 ms extra IMU delay): the default
angle loop oscillated at lift-off, the vehicle fell back, EKF2's pitch stayed at -0.34 rad
while the vehicle sat level, and hmmpc held the 3.84 rad/s pitch-rate limit for 3 s with
one motor saturated before the geofence tripped. Body axes FRD, rad/s, seconds.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

__all__ = ["RotationWatch"]

_AXES = ("roll", "pitch", "yaw")


class RotationWatch:
    """Per axis: a command of at least ``min_rate_rad_s`` (one sign) held for ``hold_s``
    while the measured rate stays below ``answer_frac`` of it -> a reason string."""

    def __init__(self, min_rate_rad_s: float, hold_s: float, answer_frac: float = 0.2) -> None:
        if not (min_rate_rad_s > 0.0 and hold_s > 0.0 and 0.0 < answer_frac < 1.0):
            raise ValueError(
                f"RotationWatch({min_rate_rad_s!r}, {hold_s!r}, {answer_frac!r}): needs "
                "min_rate_rad_s > 0, hold_s > 0, 0 < answer_frac < 1"
            )
        self.min_rate_rad_s = float(min_rate_rad_s)
        self.hold_s = float(hold_s)
        self.answer_frac = float(answer_frac)
        self.reset()

    def reset(self) -> None:
        self._since: list[float | None] = [None, None, None]
        self._sign = [0.0, 0.0, 0.0]

    def update(
        self, t_s: float, cmd_frd: Sequence[float], omega_frd: Sequence[float]
    ) -> str | None:
        """One tick; the reason once an axis has gone unanswered for ``hold_s``, else None.
        Non-finite inputs end the axis' stretch (other checks own them)."""
        for i in range(3):
            c, w = float(cmd_frd[i]), float(omega_frd[i])
            sign = math.copysign(1.0, c)
            unanswered = (
                math.isfinite(c)
                and math.isfinite(w)
                and abs(c) >= self.min_rate_rad_s
                and abs(w) < self.answer_frac * abs(c)
            )
            if not unanswered:
                self._since[i] = None
                continue
            since = self._since[i]
            if since is None or sign != self._sign[i] or t_s < since:
                self._since[i], self._sign[i] = t_s, sign
                continue
            if t_s - since >= self.hold_s:
                return (
                    f"vehicle not rotating: {_AXES[i]} rate {c:+.2f} rad/s commanded for "
                    f"{t_s - since:.1f} s, measured {w:+.3f}"
                )
        return None
