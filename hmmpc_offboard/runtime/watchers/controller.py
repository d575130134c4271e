"""The controller's own health (`[runner.failsafe] solver_failures`): a tick is bad when a
solver reports failure, the controller produced a non-finite output or rejected its input
(its counters grew), or the setpoint is not finite. ``solver_failures`` bad ticks in a row
is failing: the supervisor switches to the fallback controller, then fails safe."""

from __future__ import annotations

from typing import Any

from hmmpc_offboard.control.cascade import Cascade
from hmmpc_offboard.mavlink.encode import AttitudeTarget

__all__ = ["ControllerHealth"]


class ControllerHealth:
    def __init__(self, solver_failures: int) -> None:
        self.solver_failures = int(solver_failures)
        self._bad_ticks = 0
        self._nonfinite_seen = 0
        self._rejected_seen = 0

    def failing(self, ctrl: Cascade, infos: dict[str, Any], tgt: AttitudeTarget) -> bool:
        """One tick of ``ctrl``: True once ``solver_failures`` bad ticks ran in a row (the
        count then starts again)."""
        bad = not all(getattr(i, "ok", True) for i in infos.values())
        if ctrl.non_finite_count > self._nonfinite_seen:
            self._nonfinite_seen = ctrl.non_finite_count
            bad = True
        if ctrl.rejected_input_count > self._rejected_seen:
            self._rejected_seen = ctrl.rejected_input_count
            bad = True
        if not tgt.finite():
            bad = True
        self._bad_ticks = self._bad_ticks + 1 if bad else 0
        if self._bad_ticks < self.solver_failures:
            return False
        self._bad_ticks = 0
        return True

    def follow(self, ctrl: Cascade) -> None:
        """From now on judge ``ctrl`` (the fallback): only its new failures count."""
        self._nonfinite_seen = ctrl.non_finite_count
        self._rejected_seen = ctrl.rejected_input_count
