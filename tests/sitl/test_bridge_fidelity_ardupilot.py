"""The bundled bridge against a recording of real ArduCopter 4.7 SITL: the same rate doublets,
and the hover's metrics.

`tests/data/ardupilot_sitl_rate_doublets.csv` holds the doublets of one `rate_steps` flight of
`hmmpc fly` on real ArduCopter SITL (`configs/vehicles/ardupilot_sitl_quad.toml`,
`tests/data/hmmpc_ardupilot_recorded.toml`; see tests/data/README.md). Here the bridge, with
the ArduCopter SITL profile and the same vehicle and controller files, flies the same mission
in-process and the mean step responses must agree per axis: delay to 50 %, 10-90 % rise and
plateau on roll and pitch, and on yaw the part ArduCopter's attitude target makes: the yaw
rate keeps rising after the setpoint reverses (body rates are integrated into an attitude
target that the angle loop follows), to a peak about 0.16 s later. The personality before
ArduCopter's loops were modelled (rates straight into a PX4-style PID, hover torque scale)
rose too slowly on roll / pitch (0.11 s) and turned yaw back at once.
"""

from __future__ import annotations

import json
import statistics
from pathlib import Path

import numpy as np
import pytest

from hmmpc_offboard.evaluation.bridge_vs_real import fly_bridge
from hmmpc_offboard.realsitl.doublets import doublet_responses, step_features
from hmmpc_offboard.runtime.flightlog import read_log

ROOT = Path(__file__).resolve().parents[2]
REAL = ROOT / "tests" / "data" / "ardupilot_sitl_rate_doublets.csv"
METRICS = ROOT / "tests" / "data" / "ardupilot_sitl_flight_metrics.json"
VEHICLE = ROOT / "configs/vehicles/ardupilot_sitl_quad.toml"
CONTROLLER = ROOT / "tests/data/hmmpc_ardupilot_recorded.toml"  # what the recordings flew
PROFILE = ROOT / "configs/bridge/ardupilot_sitl.toml"


@pytest.fixture(scope="module")
def responses(tmp_path_factory: pytest.TempPathFactory) -> tuple[dict, dict]:
    """The real recording's mean doublet responses, and the bridge's (one flight: three
    doublets per axis, as the recording; ArduCopter SITL's sensors are near-ideal, so one
    flight's mean is as clean as the real one)."""
    csv = tmp_path_factory.mktemp("fidelity_ap") / "rate_steps.csv"
    res = fly_bridge(
        VEHICLE, ROOT / "configs/missions/rate_steps.toml", CONTROLLER, PROFILE, 1, csv
    )
    assert res["outcome"] == "completed", res
    return doublet_responses(read_log(REAL)), doublet_responses(read_log(csv))


@pytest.mark.slow
@pytest.mark.parametrize("axis", [0, 1])
def test_roll_pitch_steps_match_real_arducopter(responses: tuple[dict, dict], axis: int) -> None:
    real, bridge = responses
    assert int(real[axis]["n"]) == 3 and int(bridge[axis]["n"]) == 3
    r, b = step_features(real[axis]), step_features(bridge[axis])
    assert 0.04 < r["delay50_s"] < 0.08 and 0.04 < r["rise_s"] < 0.08, r  # the recording
    # Two steps of the 4 ms grid (and float rounding); the peak to 0.05 (6.7 ms of motor lag,
    # which SITL does not have, rises in 0.072-0.076 s and peaks at 1.09-1.12).
    assert abs(b["delay50_s"] - r["delay50_s"]) <= 0.009, (r, b)
    assert abs(b["rise_s"] - r["rise_s"]) <= 0.009, (r, b)
    assert abs(b["level"] - r["level"]) <= 0.03, (r, b)
    assert abs(b["peak"] - r["peak"]) <= 0.05, (r, b)


def _yaw_peak(r: dict) -> tuple[float, float]:
    """(time, value) of the yaw rate's maximum within the doublet (0-0.6 s)."""
    t, om = r[2]["t"], r[2]["omega"]
    inside = (t > 0.0) & (t < 0.6)
    k = int(np.argmax(om[inside]))
    return float(t[inside][k]), float(om[inside][k])


@pytest.mark.slow
def test_yaw_keeps_turning_after_reversal_as_real_arducopter(
    responses: tuple[dict, dict],
) -> None:
    """The doublet reverses at 0.3 s; real ArduCopter's yaw rate peaks at 0.46 s (0.73 rad/s
    for a 0.8 rad/s step). The bridge must peak after the reversal too, as late and as high."""
    real, bridge = responses
    tr, vr = _yaw_peak(real)
    tb, vb = _yaw_peak(bridge)
    assert tr > 0.4 and 0.6 < vr < 0.8, (tr, vr)  # the recording
    assert abs(tb - tr) <= 0.04, (tr, tb)
    assert abs(vb - vr) <= 0.1, (vr, vb)
    # Before the doublet the yaw rate is still (the bridge hovers as quietly as the real one).
    t, om = bridge[2]["t"], bridge[2]["omega"]
    assert float(np.max(np.abs(om[t < 0.0]))) < 0.05


HOVER_METRICS = ("rmse_m", "omega_x_rms_rad_s", "omega_y_rms_rad_s", "omega_z_rms_rad_s")


@pytest.fixture(scope="module")
def hovers(tmp_path_factory: pytest.TempPathFactory) -> tuple[list[dict], list[dict]]:
    """The 5 real ArduCopter SITL hovers' metrics (`tests/data/ardupilot_sitl_flight_metrics
    .json`) and two of the bridge's (seeds 1, 2), same vehicle and controller files.
    `benchmarks/bridge_vs_real.py --seeds 5` is the full comparison."""
    from hmmpc_offboard.realsitl.metrics import flight_metrics

    data = json.loads(METRICS.read_text())
    real = [m for name, m in data["flights"].items() if name.startswith("hover-")]
    assert len(real) == 5
    tmp = tmp_path_factory.mktemp("ap_hover")
    bridge = []
    for seed in (1, 2):
        csv = tmp / f"hover_{seed}.csv"
        res = fly_bridge(VEHICLE, ROOT / "configs/missions/hover.toml", CONTROLLER, PROFILE,
                         seed, csv)  # fmt: skip
        assert res["outcome"] == "completed", res
        bridge.append(flight_metrics(csv))
    return real, bridge


def _ratio(hovers: tuple[list[dict], list[dict]], key: str) -> float:
    real, bridge = hovers
    return statistics.median(m[key] for m in bridge) / statistics.median(m[key] for m in real)


@pytest.mark.slow
@pytest.mark.parametrize("key", HOVER_METRICS)
def test_hover_predicts_real_arducopter_within_35_percent(hovers, key: str) -> None:
    """Issue 12's acceptance for ArduCopter, in CI: the bridge's hover RMSE and roll / pitch /
    yaw rate RMS within 35 % of the real medians. The RMSE is mostly the 1-2 cm offset both hold
    against EKF3's velocity bias (`vel_bias_heading_m_s`; 1 mm without it); the rates are
    what the position loop makes of EKF3's position error (3x the real with the one-stage
    smoothing of that error: `pos_error_smooth_order`); the yaw rate is what the vehicle turns
    following EKF3's yaw error (2.8x the real with the error's size from XKQ against SIM, which
    the real gyro contradicts: `att_error_rad`)."""
    assert abs(_ratio(hovers, key) - 1.0) <= 0.35, key
