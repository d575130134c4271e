"""`hmmpc identify` on a recording of real PX4 SIH (tests/data/README.md): it finds the
rate loop's delay and lag that the angle loop's defaults are designed for, and the hover
thrust that configs/vehicles/px4_sih_quadx.toml predicts."""

from __future__ import annotations

import csv
import io
from contextlib import redirect_stdout
from pathlib import Path

import numpy as np
import pytest

from hmmpc_common.vehicle import load_vehicle
from hmmpc_offboard.cli import main
from hmmpc_offboard.evaluation.scenarios import hover_gust_run
from hmmpc_offboard.identify import hover_throttle, identify
from hmmpc_offboard.runtime.config import AngleTuning, load_runner_config
from hmmpc_offboard.runtime.flightlog import read_log
from hmmpc_offboard.ulog import read_ulog

DATA = Path(__file__).resolve().parents[2] / "data" / "px4_sih_hover_limit_cycle.csv"


def _columns(path: Path) -> dict[str, np.ndarray]:
    with path.open() as f:
        rows = list(csv.DictReader(f))
    return {k: np.array([float(r[k]) for r in rows]) for k in rows[0]}


def test_the_real_px4_rate_loop_is_late_and_the_defaults_are_designed_for_it():
    ident = identify(_columns(DATA))
    roll, pitch, yaw = ident.axes
    for axis in (roll, pitch):
        assert axis.trusted, axis
        assert 0.04 <= axis.delay_s <= 0.09, axis  # 40-90 ms before it answers
        assert 0.02 <= axis.tau_s <= 0.07, axis
    assert yaw.delay_s >= 0.1, yaw
    assert ident.hover_thrust == pytest.approx(0.49, abs=0.02)
    # The MAVLink default design sits inside what was measured (its tested envelope is
    # wider: tests/unit/hmmpc_offboard/control/test_angle_delay.py).
    d = AngleTuning()
    assert 0.04 <= d.rate_delay_s <= 0.08 and 0.02 <= d.rate_tau_s[0] <= 0.07


SIH = Path(__file__).resolve().parents[3] / "configs" / "vehicles" / "px4_sih_quadx.toml"


@pytest.mark.parametrize("suffix", [".csv", ".ulg"])
def test_real_px4_logs_write_a_vehicle_that_hovers_where_px4_sih_did(tmp_path, suffix):
    log = DATA.with_suffix(suffix)
    vehicle, ctrl = tmp_path / "v.toml", tmp_path / "c.toml"
    argv = ["identify", str(log), "--vehicle", str(SIH), "--vehicle-out", str(vehicle)]
    with redirect_stdout(io.StringIO()):
        assert main([*argv, "--controller-out", str(ctrl)]) == 0
    read = read_ulog if suffix == ".ulg" else read_log
    ident = identify(read(log))
    written = load_vehicle(vehicle)
    assert hover_throttle(written) == pytest.approx(ident.hover_thrust, abs=1e-6)
    # The SIH vehicle file predicts what the real SIH hovered at (0.4903 vs 0.491 / 0.494).
    assert hover_throttle(load_vehicle(SIH)) == pytest.approx(ident.hover_thrust, abs=0.006)
    angle = load_runner_config(ctrl).angle
    assert 0.04 <= angle.rate_delay_s <= 0.09
    assert angle.rate_tau_s[0] == pytest.approx(ident.design[0].tau_s, abs=1e-4)
    assert ident.design[0].delay_s == pytest.approx(angle.rate_delay_s)
    # The written vehicle flies: 3 s of in-process hover in the scenario's wind and gust.
    _, summary = hover_gust_run(vehicle_path=vehicle, controller="hmmpc", duration_s=3.0)
    assert summary["max_deviation_m"] < 0.3, summary
