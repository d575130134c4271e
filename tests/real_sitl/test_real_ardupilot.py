"""``hmmpc fly`` on a real ArduCopter SITL: a clean start, a hover flown to completion.

Skipped unless ``HMMPC_ARDUPILOT_BUILD`` names an ArduPilot tree with
``build/sitl/bin/arducopter`` (``./waf configure --board sitl && ./waf copter``). About
2 min of wall time: ArduCopter's GPS + EKF ~40 s after boot, take-off ~12 s, the 30 s hover,
landing ~15 s. ArduCopter SITL listens on fixed TCP ports: one at a time on the machine.
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def ardupilot_build() -> Path:
    env = os.environ.get("HMMPC_ARDUPILOT_BUILD")
    if not env:
        pytest.skip("HMMPC_ARDUPILOT_BUILD is not set (an ArduPilot tree with a SITL copter build)")
    tree = Path(env)
    if not (tree / "build/sitl/bin/arducopter").is_file():
        pytest.skip(f"HMMPC_ARDUPILOT_BUILD = {env}: no build/sitl/bin/arducopter there")
    return tree


@pytest.mark.slow
def test_hmmpc_flies_a_hover_on_arducopter_sitl_to_completion(ardupilot_build, tmp_path):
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
    assert rec["outcome"] == "completed", (rec.get("reason"), rec.get("ap_noteworthy"))
    m = rec["metrics"]
    assert m["samples"] > 1000, m  # 30 s of MISSION ticks at 100 Hz: ~3000
    keys = ("rmse_m", "omega_x_rms_rad_s", "roll_std_rad", "omega_x_peak_hz", "max_tilt_rad")
    assert all(math.isfinite(m[k]) for k in keys), m
    assert m["rmse_m"] < 2.0, m  # flew the hover, not somewhere else
    assert real_ardupilot.ArduCopterSitl._live is None  # ArduCopter stopped
