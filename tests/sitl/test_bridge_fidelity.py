"""The bundled bridge against a recording of real PX4 SIH: the same rate doublets.

`tests/data/px4_sih_rate_doublets.csv` holds the doublets of one `rate_steps` flight on real
PX4 v1.17 SIH (see tests/data/README.md). Here the bridge, with the PX4 SIH profile and
vehicle file, flies the same mission in-process and the mean step responses must agree:
delay to 50 %, 10-90 % rise, peak and plateau level, per axis. Without PX4's allocator scaling, yaw
torque filter and D-term filter (the bridge before this profile) the roll peak and the yaw
response fall outside these bounds.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from hmmpc_offboard.evaluation.bridge_vs_real import fly_bridge
from hmmpc_offboard.realsitl.doublets import doublet_responses, step_features
from hmmpc_offboard.runtime.flightlog import read_log

ROOT = Path(__file__).resolve().parents[2]
REAL = ROOT / "tests" / "data" / "px4_sih_rate_doublets.csv"


@pytest.fixture(scope="module")
def responses(tmp_path_factory: pytest.TempPathFactory) -> tuple[dict, dict]:
    """The real recording's mean doublet responses, and the bridge's over two seeds (six
    doublets per axis: one flight's three are as noisy as SIH's gyro makes them)."""
    flights = []
    for seed in (1, 2):
        csv = tmp_path_factory.mktemp("fidelity") / f"rate_steps_{seed}.csv"
        res = fly_bridge(
            ROOT / "configs/vehicles/px4_sih_quadx.toml",
            ROOT / "configs/missions/rate_steps.toml",
            None,
            ROOT / "configs/bridge/px4_sih.toml",
            seed,
            csv,
        )
        assert res["outcome"] == "completed", res
        flights.append(doublet_responses(read_log(csv)))
    pooled = {
        k: {
            "t": flights[0][k]["t"],
            "sp": (flights[0][k]["sp"] + flights[1][k]["sp"]) / 2,
            "omega": (flights[0][k]["omega"] + flights[1][k]["omega"]) / 2,
            "n": flights[0][k]["n"] + flights[1][k]["n"],
        }
        for k in flights[0]
    }
    return doublet_responses(read_log(REAL)), pooled


@pytest.mark.slow
@pytest.mark.parametrize("axis", [0, 1])
def test_roll_pitch_steps_match_real_px4(responses: tuple[dict, dict], axis: int) -> None:
    real, bridge = responses
    assert int(real[axis]["n"]) == 3 and int(bridge[axis]["n"]) == 6
    r, b = step_features(real[axis]), step_features(bridge[axis])
    assert abs(b["delay50_s"] - r["delay50_s"]) <= 0.02, (r, b)
    assert abs(b["rise_s"] - r["rise_s"]) <= 0.04, (r, b)
    assert abs(b["peak"] - r["peak"]) <= 0.15, (r, b)
    assert abs(b["level"] - r["level"]) <= 0.08, (r, b)


@pytest.mark.slow
def test_yaw_step_matches_real_px4(responses: tuple[dict, dict]) -> None:
    """Yaw is slow (PX4's 2 Hz yaw torque filter): compare when the response reaches 0.2
    rad/s (a quarter of the step). Real SIH: 0.22 s; the bridge: 0.16-0.18 s, an
    unexplained residual of ~50 ms (docs/real-sitl.md); without the yaw torque filter the
    bridge gets there at 0.10 s."""
    real, bridge = responses

    def reach(r: dict) -> float:
        t, om = r[2]["t"], r[2]["omega"]
        return float(t[(t > 0.0) & (om >= 0.2)][0])

    tr, tb = reach(real), reach(bridge)
    assert 0.15 < tr < 0.3
    assert abs(tb - tr) <= 0.075, (tr, tb)


HOVER_METRICS = ("rmse_m", "omega_x_rms_rad_s", "omega_y_rms_rad_s", "omega_z_rms_rad_s")


@pytest.fixture(scope="module")
def hover_csvs(tmp_path_factory: pytest.TempPathFactory):
    """controller file -> the logs of the bridge's hovers with it (PX4 SIH profile and vehicle
    file, seeds 1, 2): each controller's flown once per test run, when a test first asks."""
    flown: dict[str | None, list[Path]] = {}

    def hovers(controller: str | None) -> list[Path]:
        if controller not in flown:
            tmp = tmp_path_factory.mktemp("px4_hover")
            csvs = []
            for seed in (1, 2):
                csv = tmp / f"hover_{seed}.csv"
                res = fly_bridge(ROOT / "configs/vehicles/px4_sih_quadx.toml",
                                 ROOT / "configs/missions/hover.toml",
                                 None if controller is None else ROOT / controller,
                                 ROOT / "configs/bridge/px4_sih.toml", seed, csv)  # fmt: skip
                assert res["outcome"] == "completed", res
                csvs.append(csv)
            flown[controller] = csvs
        return flown[controller]

    return hovers


@pytest.mark.slow
@pytest.mark.parametrize(
    ("metrics", "controller"),
    [
        ("px4_sih_flight_metrics.json", None),
        ("px4_sih_flight_metrics_hmmpc_px4.json", "configs/controllers/hmmpc_px4.toml"),
    ],
)
def test_hover_predicts_real_px4_within_35_percent(
    hover_csvs, metrics: str, controller: str | None
) -> None:
    """Issue 12's acceptance, in CI: the bridge's hover (PX4 SIH profile and vehicle file)
    against the medians of 5 real SIH hovers (`tests/data/`), with the default controller
    and with `hmmpc_px4.toml`. The second follows the position's derivative below 0.8 Hz:
    it is what showed the profile's position error too fast there (1.6x SIH's pitch rate
    before `pos_error_smooth_s`). Two seeds here (lockstep: deterministic);
    `benchmarks/bridge_vs_real.py --seeds 5` is the full comparison."""
    import json
    import statistics

    from hmmpc_offboard.realsitl.metrics import flight_metrics

    data = json.loads((ROOT / "tests/data" / metrics).read_text())
    real = [m for name, m in data["flights"].items() if name.startswith("hover-")]
    assert len(real) == 5
    bridge = [flight_metrics(csv) for csv in hover_csvs(controller)]
    for key in HOVER_METRICS:
        r = statistics.median(m[key] for m in real)
        b = statistics.median(m[key] for m in bridge)
        assert abs(b / r - 1.0) <= 0.35, (key, r, b)
