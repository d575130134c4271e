"""Real PX4 firmware on the bridge's physics (`sim-bridge px4-sim`, lockstep): a clean PX4
start on airframe 10016, a hover in 15 kt Dryden turbulence flown to completion by hmmpc.

Skipped unless ``HMMPC_PX4_BUILD`` names a PX4 build (see conftest). About 80 s of wall
time at real time. One PX4 at a time on the machine (fixed ports).
"""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from hmmpc_offboard.evaluation.hil_flight import HilOptions, fly_hil

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.slow
def test_hmmpc_flies_a_hover_on_real_px4_in_the_bridges_wind(px4_build, tmp_path, flew_the_hover):
    a = HilOptions(
        px4=str(px4_build),
        vehicle=str(ROOT / "configs/vehicles/x500.toml"),
        wind=str(ROOT / "configs/wind/light_dryden.toml"),
        config=None,
        hmmpc_controller=None,
        speed=1.0,
        settle_s=5.0,
        start_at_s=30.0,
    )
    rec = fly_hil(a, ROOT / "configs/missions/hover.toml", "hmmpc", "hover-hil", 1, tmp_path)
    flew_the_hover(rec, "px4_noteworthy")
    b = rec["bridge"]
    assert b["lockstep_timeouts"] == 0 and b["bad_packets"] == 0, b
    assert b["controls_received"] > 0.99 * b["steps"], b  # one answer per step, lockstep
    t = rec["truth"]
    assert t["truth_rows"] > 1000 and t["truth_rmse_m"] < 2.0, t
    assert all(math.isfinite(t[f"ekf_pos_err_{ax}_std_m"]) for ax in "ned"), t
