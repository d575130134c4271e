"""The attitude limits (`[runner.limits]`): tilt and body rate beyond their bound.

Tilt is the angle between body down and NED down, from ``q_ned_frd``; body rate the
largest |omega_frd| component, rad/s.
"""

from __future__ import annotations

import math

import numpy as np

from hmmpc_offboard.runtime.config import RunnerConfig
from hmmpc_offboard.runtime.watchers.base import TickView, Verdict

__all__ = ["BodyRateWatch", "TiltWatch"]


class TiltWatch:
    def __init__(self, max_tilt_deg: float) -> None:
        self.max_tilt_deg = float(max_tilt_deg)

    @classmethod
    def from_config(cls, cfg: RunnerConfig) -> TiltWatch:
        return cls(cfg.limits.max_tilt_deg)

    def check(self, view: TickView) -> Verdict | None:
        q = view.state.q_ned_frd
        tilt = math.acos(min(1.0, max(-1.0, 1.0 - 2.0 * (q[1] * q[1] + q[2] * q[2]))))
        if tilt > math.radians(self.max_tilt_deg):
            return Verdict(f"tilt {math.degrees(tilt):.0f} deg beyond {self.max_tilt_deg:g}")
        return None


class BodyRateWatch:
    def __init__(self, max_rate_rad_s: float) -> None:
        self.max_rate_rad_s = float(max_rate_rad_s)

    @classmethod
    def from_config(cls, cfg: RunnerConfig) -> BodyRateWatch:
        return cls(cfg.limits.max_rate_rad_s)

    def check(self, view: TickView) -> Verdict | None:
        rate = float(np.max(np.abs(view.state.omega_frd)))
        if rate > self.max_rate_rad_s:
            return Verdict(f"body rate {rate:.1f} rad/s beyond {self.max_rate_rad_s:g}")
        return None
