"""Body rates the vehicle does not follow (`response.RotationWatch`, `[runner.failsafe]`
``unresponsive_rate_rad_s`` / ``unresponsive_s``): judged only on body-rate setpoints; any
other setpoint ends the stretch being timed."""

from __future__ import annotations

from hmmpc_offboard.mavlink.profiles import MASK_RATES_THRUST
from hmmpc_offboard.runtime.config import RunnerConfig
from hmmpc_offboard.runtime.response import RotationWatch
from hmmpc_offboard.runtime.watchers.base import TickView, Verdict

__all__ = ["RotationWatcher"]


class RotationWatcher:
    def __init__(self, watch: RotationWatch) -> None:
        self.watch = watch

    @classmethod
    def from_config(cls, cfg: RunnerConfig) -> RotationWatcher:
        fs = cfg.failsafe
        return cls(RotationWatch(fs.unresponsive_rate_rad_s, fs.unresponsive_s))

    def check(self, view: TickView) -> Verdict | None:
        tgt = view.target
        if tgt.type_mask != MASK_RATES_THRUST:
            self.watch.reset()
            return None
        cmd = (tgt.body_roll_rate, tgt.body_pitch_rate, tgt.body_yaw_rate)
        why = self.watch.update(view.state.t_s, cmd, view.state.omega_frd)
        return None if why is None else Verdict(why)
