"""``hmmpc fly`` on a real ArduCopter SITL: a clean start, a hover flown to completion.

Skipped unless ``HMMPC_ARDUPILOT_BUILD`` names an ArduPilot tree with
``build/sitl/bin/arducopter`` (``./waf configure --board sitl && ./waf copter``). About
2 min of wall time: ArduCopter's GPS + EKF ~40 s after boot, take-off ~12 s, the 30 s hover,
landing ~15 s. ArduCopter SITL listens on fixed TCP ports: one at a time on the machine.
"""

from __future__ import annotations

import math
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.slow
def test_hmmpc_flies_a_hover_on_arducopter_sitl_to_completion(
    ardupilot_build, tmp_path, flew_the_hover
):
    import real_ardupilot  # benchmarks/ is on sys.path (tests/conftest.py)

    rec = real_ardupilot.fly_one(
        ardupilot_build,
        ROOT / "configs/missions/hover.toml",
        "hmmpc",
        "hover-hmmpc",
        tmp_path,
        ROOT / "configs/vehicles/x500.toml",
    )
    assert rec.get("ap_params_after_s", math.inf) < 60, rec  # started clean, GUID_OPTIONS set
    flew_the_hover(rec, "ap_noteworthy")
    assert real_ardupilot.ArduCopterSitl._live is None  # ArduCopter stopped
