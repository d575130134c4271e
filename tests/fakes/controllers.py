"""Misbehaving stand-ins for a `Cascade`: they fly the real controller, then fail on cue.

``fail_after_s`` counts autopilot seconds from the first ``update``. `FailingController`
reports solver failures (or, with ``nan``, counts non-finite outputs); `NanController`
returns a non-finite thrust. Both keep the counters the supervisor's health check reads.
"""

from __future__ import annotations

import math
from dataclasses import replace

from hmmpc_offboard.types import SolveInfo


class _TimedFault:
    def __init__(self, inner, fail_after_s: float) -> None:
        self.inner, self.fail_after_s = inner, fail_after_s
        self.t0 = None
        self.non_finite_count = 0
        self.rejected_input_count = 0
        self.failing = False

    def reset(self):
        self.inner.reset()
        self.t0 = None

    def set_grounded(self, grounded: bool) -> None:
        self.inner.set_grounded(grounded)

    def update(self, state, ref, t):
        self.t0 = t if self.t0 is None else self.t0
        out = self.inner.update(state, ref, t)
        self.failing = t - self.t0 > self.fail_after_s
        return self._fault(out) if self.failing else out

    def _fault(self, out):
        return out


class FailingController(_TimedFault):
    """Its solver reports failure (``nan``: its output counts as non-finite instead)."""

    def __init__(self, inner, fail_after_s: float, nan: bool = False) -> None:
        super().__init__(inner, fail_after_s)
        self.nan = nan

    def _fault(self, out):
        if self.nan:
            self.non_finite_count += 1
        return out

    def solve_infos(self):
        ok = not self.failing or self.nan
        return {"attitude": SolveInfo(status="solved" if ok else "max_iter_reached", ok=ok)}


class NanController(_TimedFault):
    """Its thrust turns NaN (the solver says all is well)."""

    def _fault(self, out):
        self.non_finite_count += 1
        return replace(out, thrust_n=math.nan)

    def solve_infos(self):
        return {"attitude": SolveInfo(status="solved", ok=True)}
