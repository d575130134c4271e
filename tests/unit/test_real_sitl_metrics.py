"""`hmmpc_offboard.realsitl.metrics.flight_metrics` on synthetic flight logs (no autopilot).

A 2.7 Hz body-rate oscillation (the limit cycle seen on PX4 SIH) must be found at 2.7 Hz
with nearly all its power above 2 Hz; a known constant position error must give its RMSE;
rows outside MISSION must not count.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from hmmpc_offboard.realsitl import metrics as rsm
from hmmpc_offboard.runtime.flightlog import FlightLog
from hmmpc_offboard.runtime.supervisor import LOG_COLUMNS


def _write_log(path: Path, rows: list[dict]) -> Path:
    with FlightLog(path, LOG_COLUMNS) as log:
        for r in rows:
            log.append(r)
    return path


def _rows(
    n: int,
    fs: float,
    *,
    phase: int = 6,
    t0: float = 100.0,
    omega_x=None,
    err_ned=(0.0, 0.0, 0.0),
    jitter_s: float = 0.0,
    seed: int = 0,
) -> list[dict]:
    rng = np.random.default_rng(seed)
    rows = []
    for i in range(n):
        t = t0 + i / fs + (rng.uniform(-jitter_s, jitter_s) if jitter_s else 0.0)
        ref = np.array([1.0, -2.0, -5.0])
        pos = ref + np.asarray(err_ned, float)
        wx = float(omega_x(t)) if omega_x is not None else 0.0
        roll = 0.01 * math.sin(2 * math.pi * 2.7 * t)
        rows.append(
            {
                "t_s": t,
                "phase": phase,
                "pos_n_m": pos[0], "pos_e_m": pos[1], "pos_d_m": pos[2],
                "ref_n_m": ref[0], "ref_e_m": ref[1], "ref_d_m": ref[2],
                "q_w": math.cos(roll / 2), "q_x": math.sin(roll / 2), "q_y": 0.0, "q_z": 0.0,
                "omega_x_rad_s": wx, "omega_y_rad_s": 0.0, "omega_z_rad_s": 0.0,
                "roll_rad": roll, "pitch_rad": 0.0, "yaw_rad": 0.1, "ref_yaw_rad": 0.0,
            }
        )  # fmt: skip
    return rows


def test_a_2p7_hz_rate_oscillation_peaks_at_2p7_hz_with_its_power_above_2_hz(tmp_path):
    amp = 0.5 * math.sqrt(2)  # RMS 0.5 rad/s, the limit cycle's size
    rows = _rows(3000, 100.0, omega_x=lambda t: 0.2 + amp * math.sin(2 * math.pi * 2.7 * t))
    m = rsm.flight_metrics(_write_log(tmp_path / "sine.csv", rows))
    assert m["samples"] == 3000
    assert m["omega_x_peak_hz"] == pytest.approx(2.7, abs=0.05)
    assert m["omega_x_frac_above_2hz"] > 0.9
    assert m["omega_x_rms_rad_s"] == pytest.approx(0.5, rel=0.01)  # the 0.2 mean removed
    assert m["roll_std_rad"] == pytest.approx(0.01 / math.sqrt(2), rel=0.02)
    assert m["max_tilt_rad"] == pytest.approx(0.01, rel=0.01)
    assert m["yaw_err_rms_rad"] == pytest.approx(0.1, rel=1e-3)
    assert m["rate_hz"] == pytest.approx(100.0, rel=1e-3)


def test_the_peak_survives_jittered_sample_times(tmp_path):
    # Rows come per telemetry sample: their spacing jitters; the resampling absorbs it.
    rows = _rows(7500, 250.0, jitter_s=1e-3, omega_x=lambda t: math.sin(2 * math.pi * 2.7 * t))
    m = rsm.flight_metrics(_write_log(tmp_path / "jitter.csv", rows))
    assert m["omega_x_peak_hz"] == pytest.approx(2.7, abs=0.05)
    assert m["omega_x_frac_above_2hz"] > 0.9


def test_a_slow_oscillation_has_little_power_above_2_hz(tmp_path):
    rows = _rows(3000, 100.0, omega_x=lambda t: math.sin(2 * math.pi * 0.5 * t))
    m = rsm.flight_metrics(_write_log(tmp_path / "slow.csv", rows))
    assert m["omega_x_peak_hz"] == pytest.approx(0.5, abs=0.05)
    assert m["omega_x_frac_above_2hz"] < 0.05


def test_a_known_position_error_gives_its_rmse_and_other_phases_do_not_count(tmp_path):
    err = (0.3, -0.4, 1.2)
    rows = _rows(500, 50.0, phase=5, err_ned=(5.0, 5.0, 5.0))  # take-off: must not count
    rows += _rows(1500, 50.0, t0=110.0, err_ned=err)
    rows += _rows(200, 50.0, phase=7, t0=140.0, err_ned=(9.0, 9.0, 9.0))  # landing
    m = rsm.flight_metrics(_write_log(tmp_path / "err.csv", rows))
    assert m["samples"] == 1500
    assert m["rmse_n_m"] == pytest.approx(0.3, rel=1e-5)
    assert m["rmse_e_m"] == pytest.approx(0.4, rel=1e-5)
    assert m["rmse_d_m"] == pytest.approx(1.2, rel=1e-5)
    assert m["rmse_m"] == pytest.approx(1.3, rel=1e-5)
    assert m["duration_s"] == pytest.approx(1499 / 50.0, rel=1e-6)
    # Zero body rates have no spectrum: NaN, not a made-up peak.
    assert math.isnan(m["omega_x_peak_hz"]) and math.isnan(m["omega_y_frac_above_2hz"])


def test_a_log_without_mission_rows_gives_zero_samples_and_nans(tmp_path):
    m = rsm.flight_metrics(_write_log(tmp_path / "none.csv", _rows(100, 50.0, phase=5)))
    assert m["samples"] == 0
    assert math.isnan(m["rmse_m"]) and math.isnan(m["omega_x_peak_hz"])


def test_yaw_step_overshoot_and_settling() -> None:
    """A 170 deg step at t = 1 s across the +-pi seam: the yaw goes 10 deg past the target
    at t = 3 s and is back within 5 deg of it from t = 4 s."""
    t = np.arange(0.0, 6.0, 0.01)
    start, target = math.radians(100.0), math.radians(270.0)
    ref = np.where(t < 1.0, start, target)
    # Rises to 10 deg past, then decays linearly back to the target by t = 5.
    past = np.interp(t, [1.0, 2.0, 3.0, 5.0], [-170.0, 0.0, 10.0, 0.0])
    yaw = np.where(t < 1.0, start, target + np.radians(past))
    wrap = lambda a: np.angle(np.exp(1j * a))  # noqa: E731 -- logs hold yaw in [-pi, pi)
    over, settle = rsm.yaw_step_metrics(t, wrap(yaw), wrap(ref))
    assert math.degrees(over) == pytest.approx(10.0, abs=0.1)
    assert settle == pytest.approx(3.0, abs=0.02)
    over, settle = rsm.yaw_step_metrics(t, wrap(yaw), np.full_like(t, start))
    assert math.isnan(over) and math.isnan(settle)
