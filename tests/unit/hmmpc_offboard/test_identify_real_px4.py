"""`hmmpc identify` on a recording of real PX4 SIH (tests/data/README.md): it finds the
rate loop's delay and lag that the angle loop's defaults are designed for."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest

from hmmpc_offboard.identify import identify
from hmmpc_offboard.runtime.config import AngleTuning

DATA = Path(__file__).resolve().parents[2] / "data" / "px4_sih_hover_limit_cycle.csv"


def _columns(path: Path) -> dict[str, np.ndarray]:
    with path.open() as f:
        rows = list(csv.DictReader(f))
    return {k: np.array([float(r[k]) for r in rows]) for k in rows[0]}


def test_the_real_px4_rate_loop_is_late_and_the_defaults_are_designed_for_it():
    ident = identify(_columns(DATA))
    roll, pitch, yaw = ident.axes
    for axis in (roll, pitch):
        assert axis.trusted, axis
        assert 0.04 <= axis.delay_s <= 0.09, axis  # 40-90 ms before it answers
        assert 0.02 <= axis.tau_s <= 0.07, axis
    assert yaw.delay_s >= 0.1, yaw
    assert ident.hover_thrust == pytest.approx(0.49, abs=0.02)
    # The MAVLink default design sits inside what was measured (its tested envelope is
    # wider: tests/unit/hmmpc_offboard/control/test_angle_delay.py).
    d = AngleTuning()
    assert 0.04 <= d.rate_delay_s <= 0.08 and 0.02 <= d.rate_tau_s[0] <= 0.07
