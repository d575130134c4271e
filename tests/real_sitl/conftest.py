"""Tests against a real PX4 SITL build (outside the repository; docs in REAL-SITL notes).

They run only when ``HMMPC_PX4_BUILD`` names a PX4 build directory with ``bin/px4`` (e.g.
``.../PX4-Autopilot/build/px4_sitl_default``); otherwise they are skipped with that reason.
PX4 SITL binds fixed UDP ports: one PX4 at a time on the machine.
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


def _build_from_env(var: str, binary: str, what: str) -> Path:
    """The build ``var`` names, or a skip that says why (CI cannot build real autopilots)."""
    env = os.environ.get(var)
    if not env:
        pytest.skip(f"{var} is not set ({what})")
    build = Path(env)
    if not (build / binary).is_file():
        pytest.skip(f"{var} = {env}: no {binary} there")
    return build


@pytest.fixture(scope="session")
def px4_build() -> Path:
    return _build_from_env("HMMPC_PX4_BUILD", "bin/px4", "a PX4 SITL build dir with bin/px4")


@pytest.fixture(scope="session")
def ardupilot_build() -> Path:
    return _build_from_env(
        "HMMPC_ARDUPILOT_BUILD",
        "build/sitl/bin/arducopter",
        "an ArduPilot tree with a SITL copter build",
    )


@pytest.fixture
def flew_the_hover():
    """The checks every real-SITL hover meets: completed, ~30 s of MISSION ticks, finite
    metrics, and near the hover point (``notes``: the record's key for the SITL's output)."""

    def check(rec: dict, notes: str) -> None:
        assert rec["outcome"] == "completed", (rec.get("reason"), rec.get(notes))
        m = rec["metrics"]
        assert m["samples"] > 1000, m  # 30 s of MISSION ticks at 100 Hz: ~3000
        keys = ("rmse_m", "omega_x_rms_rad_s", "roll_std_rad", "omega_x_peak_hz", "max_tilt_rad")
        assert all(math.isfinite(m[k]) for k in keys), m
        assert m["rmse_m"] < 2.0, m  # flew the hover, not somewhere else

    return check
