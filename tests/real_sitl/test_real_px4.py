"""``hmmpc fly`` on a real PX4 SIH SITL: a clean PX4 start, a hover flown to completion.

Skipped unless ``HMMPC_PX4_BUILD`` names a PX4 build (see conftest). About 70 s of wall time:
PX4 boot ~5 s, take-off ~12 s, the 30 s hover, landing ~15 s.
"""

from __future__ import annotations

import math
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.slow
def test_hmmpc_flies_a_hover_on_px4_sih_to_completion(
    px4_build, real_sitl, tmp_path, flew_the_hover
):
    rec = real_sitl.fly_one(
        px4_build,
        ROOT / "configs/missions/hover.toml",
        "hmmpc",
        "hover-hmmpc",
        tmp_path,
        ROOT / "configs/vehicles/x500.toml",
    )
    assert rec.get("px4_ready_after_s", math.inf) < 60, rec  # PX4 started clean
    flew_the_hover(rec, "px4_noteworthy")
    assert real_sitl.Px4Sih._live is None  # PX4 stopped
