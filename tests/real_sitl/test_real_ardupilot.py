"""``hmmpc fly`` on a real ArduCopter SITL: a clean start, a hover flown to completion.

Skipped unless ``HMMPC_ARDUPILOT_BUILD`` names an ArduPilot tree with
``build/sitl/bin/arducopter`` (``./waf configure --board sitl && ./waf copter``). About
2 min of wall time: ArduCopter's GPS + EKF ~40 s after boot, take-off ~12 s, the 30 s hover,
landing ~15 s. ArduCopter SITL listens on fixed TCP ports: one at a time on the machine.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from hmmpc_offboard.realsitl.ardupilot import ArduCopterSitl, fly_ardupilot
from hmmpc_offboard.realsitl.doublets import doublet_responses, step_features
from hmmpc_offboard.runtime.flightlog import read_log

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.slow
def test_hmmpc_flies_a_hover_on_arducopter_sitl_to_completion(
    ardupilot_build, tmp_path, flew_the_hover
):
    rec = fly_ardupilot(
        ardupilot_build,
        ROOT / "configs/missions/hover.toml",
        "hmmpc",
        "hover-hmmpc",
        tmp_path,
        ROOT / "configs/vehicles/x500.toml",
    )
    assert rec.get("ap_params_after_s", math.inf) < 60, rec  # started clean, GUID_OPTIONS set
    flew_the_hover(rec, "ap_noteworthy")
    assert ArduCopterSitl._live is None  # ArduCopter stopped


@pytest.mark.slow
def test_rate_doublets_on_arducopter_sitl_match_the_recording(ardupilot_build, tmp_path):
    """Rate doublets (`configs/missions/rate_steps.toml`) on a clean real ArduCopter SITL give
    the step responses `tests/data/ardupilot_sitl_rate_doublets.csv` holds (the recording the
    bridge is checked against in `tests/sitl/test_bridge_fidelity_ardupilot.py`): roll / pitch
    delay to 50 % and 10-90 % rise within 10 ms, yaw's peak after the reversal within 20 ms
    and 0.05 rad/s. Fails when an ArduCopter update changes its rate input, which makes the
    recording (and the bridge's model of it) stale. About 2 min of wall time."""
    rec = fly_ardupilot(
        ardupilot_build,
        ROOT / "configs/missions/rate_steps.toml",
        "hmmpc",
        "rate_steps-hmmpc",
        tmp_path,
        ROOT / "configs/vehicles/ardupilot_sitl_quad.toml",
        hmmpc_controller=ROOT / "tests/data/hmmpc_ardupilot_recorded.toml",  # the recording's
    )
    assert rec["outcome"] == "completed", (rec.get("reason"), rec.get("ap_noteworthy"))
    now = doublet_responses(read_log(rec["csv"]))
    then = doublet_responses(read_log(ROOT / "tests/data/ardupilot_sitl_rate_doublets.csv"))
    for axis in (0, 1):
        a, b = step_features(now[axis]), step_features(then[axis])
        assert abs(a["delay50_s"] - b["delay50_s"]) <= 0.01, (axis, a, b)
        assert abs(a["rise_s"] - b["rise_s"]) <= 0.01, (axis, a, b)

    def yaw_peak(r: dict) -> tuple[float, float]:
        t, om = r[2]["t"], r[2]["omega"]
        inside = (t > 0.0) & (t < 0.6)
        k = int(np.argmax(om[inside]))
        return float(t[inside][k]), float(om[inside][k])

    (ta, va), (tb, vb) = yaw_peak(now), yaw_peak(then)
    assert ta > 0.3 and abs(ta - tb) <= 0.02 and abs(va - vb) <= 0.05, (ta, va, tb, vb)
    assert ArduCopterSitl._live is None  # ArduCopter stopped
