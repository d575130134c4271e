"""``hmmpc fly`` on a real PX4 SIH SITL: a clean PX4 start, a hover flown to completion.

Skipped unless ``HMMPC_PX4_BUILD`` names a PX4 build (see conftest). About 70 s of wall time:
PX4 boot ~5 s, take-off ~12 s, the 30 s hover, landing ~15 s.
"""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from hmmpc_offboard.realsitl.doublets import doublet_responses, step_features
from hmmpc_offboard.realsitl.px4 import Px4Sih, fly_px4_sih
from hmmpc_offboard.runtime.flightlog import read_log

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.slow
def test_hmmpc_flies_a_hover_on_px4_sih_to_completion(px4_build, tmp_path, flew_the_hover):
    rec = fly_px4_sih(
        px4_build,
        ROOT / "configs/missions/hover.toml",
        "hmmpc",
        "hover-hmmpc",
        tmp_path,
        ROOT / "configs/vehicles/x500.toml",
    )
    assert rec.get("px4_ready_after_s", math.inf) < 60, rec  # PX4 started clean
    flew_the_hover(rec, "px4_noteworthy")
    assert Px4Sih._live is None  # PX4 stopped


@pytest.mark.slow
def test_real_px4_sih_rate_doublets_still_match_the_committed_recording(px4_build, tmp_path):
    """The recording CI checks the bridge against (`tests/data/px4_sih_rate_doublets.csv`)
    must still be what real PX4 SIH does: fly the same doublets now and compare the mean
    step responses per axis with the bounds the bridge is held to."""
    rec = fly_px4_sih(
        px4_build,
        ROOT / "configs/missions/rate_steps.toml",
        "hmmpc",
        "rate-steps",
        tmp_path,
        ROOT / "configs/vehicles/px4_sih_quadx.toml",
    )
    assert rec["outcome"] == "completed", (rec.get("reason"), rec.get("px4_noteworthy"))
    now = doublet_responses(read_log(rec["csv"]))
    ref = doublet_responses(read_log(ROOT / "tests/data/px4_sih_rate_doublets.csv"))
    for axis in (0, 1):
        a, b = step_features(now[axis]), step_features(ref[axis])
        assert abs(a["delay50_s"] - b["delay50_s"]) <= 0.02, (axis, a, b)
        assert abs(a["rise_s"] - b["rise_s"]) <= 0.04, (axis, a, b)
        assert abs(a["level"] - b["level"]) <= 0.08, (axis, a, b)
