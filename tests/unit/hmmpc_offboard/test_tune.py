"""`hmmpc tune` without a SITL: the pure fit / refuse step names the axis and its number
against the threshold, the before / after table, and the sequence (`runtime.tune`) with its
flights replaced by logs of known rate loops: files written and loading, the table printed,
a poor fit refused with exit code 3 and what was written kept. The flights against the
bundled SITL are tests/sitl/test_tune.py."""

from __future__ import annotations

import io
import json
import math
import re
from contextlib import redirect_stderr, redirect_stdout
from pathlib import Path

import numpy as np
import pytest

from hmmpc_common.vehicle import load_vehicle
from hmmpc_offboard.cli import main
from hmmpc_offboard.identify import hover_throttle, identify
from hmmpc_offboard.runtime import tune as tune_mod
from hmmpc_offboard.runtime.config import load_runner_config
from hmmpc_offboard.runtime.record import RunResult
from hmmpc_offboard.tuning import before_after, refusal, table_lines, worse

REPO = Path(__file__).resolve().parents[3]
SIH = REPO / "configs" / "vehicles" / "px4_sih_quadx.toml"


def _lag(u: np.ndarray, dt: float, delay: int, tau: float) -> np.ndarray:
    a = np.exp(-dt / tau)
    w = np.zeros_like(u)
    for k in range(len(u) - 1):
        w[k + 1] = a * w[k] + (1 - a) * (u[k - delay] if k >= delay else 0.0)
    return w


def _ident_log(seed: int = 4, yaw_noise: bool = False) -> dict[str, np.ndarray]:
    """Rate loops of known delay and lag (40 / 60 / 150 ms), measured with noise, hovering
    at thrust 0.47; with ``yaw_noise`` the yaw rate is unrelated to its setpoint (a
    doctored log)."""
    rng = np.random.default_rng(seed)
    n, dt = 3000, 0.01
    cols = {"t_s": np.arange(n) * dt, "phase": np.full(n, 6.0), "sp_type_mask": np.full(n, 128.0)}
    for ax, (d, tau) in zip("xyz", [(4, 0.05), (6, 0.03), (15, 0.2)], strict=True):
        u = np.repeat(rng.uniform(-1, 1, n // 10 + 1), 10)[:n]
        cols[f"sp_rate_{ax}_rad_s"] = u
        cols[f"omega_{ax}_rad_s"] = _lag(u, dt, d, tau) + 0.01 * rng.standard_normal(n)
    if yaw_noise:
        cols["omega_z_rad_s"] = rng.standard_normal(n)
    for a in "ned":
        cols[f"vel_{a}_m_s"] = np.zeros(n)
    cols["roll_rad"] = cols["pitch_rad"] = np.zeros(n)
    cols["sp_thrust"] = 0.47 + 0.01 * rng.standard_normal(n)
    return cols


def _hover_log(noise: float, seed: int = 1) -> dict[str, np.ndarray]:
    """A hover's columns `flight_metrics` scores, with position and rate noise ``noise``."""
    rng = np.random.default_rng(seed)
    n = 2000
    cols = {"t_s": np.arange(n) * 0.01, "phase": np.full(n, 6.0)}
    for a in "ned":
        cols[f"pos_{a}_m"] = noise * rng.standard_normal(n)
        cols[f"ref_{a}_m"] = np.zeros(n)
    for a in "xyz":
        cols[f"omega_{a}_rad_s"] = noise * rng.standard_normal(n)
    cols["roll_rad"] = cols["pitch_rad"] = noise * rng.standard_normal(n)
    cols["q_x"] = cols["q_y"] = np.zeros(n)
    cols["yaw_rad"] = cols["ref_yaw_rad"] = np.zeros(n)
    return cols


def _write_csv(path: Path, cols: dict[str, np.ndarray]) -> None:
    names = list(cols)
    np.savetxt(path, np.column_stack([cols[k] for k in names]), delimiter=",", comments="",
               header=",".join(names))  # fmt: skip


# --- the pure steps -------------------------------------------------------------------------


def test_a_good_fit_is_accepted_and_an_impossible_threshold_refuses_every_axis_by_name():
    ident = identify(_ident_log())
    assert refusal(ident) == []
    bad = refusal(ident, min_r2=0.99999)
    assert [b.split(":")[0] for b in bad] == ["roll (x)", "pitch (y)", "yaw (z)"]
    for line, f in zip(bad, ident.axes, strict=True):
        assert f"R^2 {f.r2:.3f} < 0.99999" in line


def test_a_doctored_log_is_refused_naming_the_axis_and_its_r2():
    ident = identify(_ident_log(yaw_noise=True))
    (only,) = refusal(ident)
    assert re.fullmatch(rf"yaw \(z\): R\^2 {ident.axes[2].r2:.3f} < 0\.8", only), only
    # The threshold can only be stricter than the one `hmmpc identify` writes files at.
    assert refusal(ident, min_r2=0.1) == [only]


def test_no_steady_hover_is_a_reason_to_refuse():
    cols = _ident_log()
    cols["sp_thrust"] = np.full(len(cols["t_s"]), np.nan)
    (only,) = refusal(identify(cols))
    assert only.startswith("hover thrust: 0 steady hover rows") and "at least 50" in only


def test_before_after_rows_and_table():
    rows = before_after({"rmse_m": 0.2, "omega_x_rms_rad_s": 0.1}, {"rmse_m": 0.1})
    assert [r["metric"] for r in rows][:2] == ["position RMSE", "roll rate RMS"]
    assert rows[0]["change_pct"] == pytest.approx(-50.0)
    assert math.isnan(rows[1]["change_pct"])  # no tuned value
    lines = table_lines(rows)
    assert "untuned" in lines[0] and "tuned" in lines[0]
    assert re.search(r"position RMSE \[m\] +0\.2000 +0\.1000 +-50\.0%", lines[1]), lines[1]


def test_worse_names_the_position_and_rate_rows_that_grew_by_more_than_ten_percent():
    rows = before_after(
        {"rmse_m": 0.10, "omega_x_rms_rad_s": 0.1, "omega_z_rms_rad_s": 0.1, "roll_std_rad": 0.01},
        {"rmse_m": 0.105, "omega_x_rms_rad_s": 0.2, "omega_z_rms_rad_s": 0.05, "roll_std_rad": 1.0},
    )
    assert worse(rows) == ["roll rate RMS +100 %"]  # attitude std is shown, not judged
    assert worse(rows, by=0.01) == ["position RMSE +5 %", "roll rate RMS +100 %"]


# --- the sequence, its flights replaced --------------------------------------------------


class FakeFlights:
    """Stands in for `app.fly`: writes a log per flight (the identification from
    ``ident``, the hovers calmer once tuned) and answers ``outcomes`` in turn."""

    def __init__(self, ident: dict[str, np.ndarray], outcomes: tuple[str, ...] = ()) -> None:
        self.ident, self.outcomes, self.flown = ident, list(outcomes), []

    def __call__(self, opts):
        self.flown.append(opts)
        name = Path(opts.log).name
        cols = self.ident if name == "identification.csv" else _hover_log(
            0.05 if "untuned" in name else 0.02
        )  # fmt: skip
        _write_csv(Path(opts.log), cols)
        outcome = self.outcomes.pop(0) if self.outcomes else "completed"
        stats = {"ticks": 1, "missed_ticks": 0, "latency_median_s": 0.0, "latency_p99_s": 0.0,
                 "hover_thrust": 0.47, "fallback_used": False}  # fmt: skip
        return RunResult(outcome, "stub", "DONE", stats=stats), opts.log


def _cli(tmp_path, monkeypatch, flights: FakeFlights, *extra: str) -> tuple[int, str, str]:
    monkeypatch.setattr(tune_mod, "fly", lambda opts, stream=None: flights(opts))
    argv = ["tune", "--connect", "udpin://127.0.0.1:1", "--vehicle", str(SIH),
            "--out", str(tmp_path / "out"), *extra]  # fmt: skip
    so, se = io.StringIO(), io.StringIO()
    with redirect_stdout(so), redirect_stderr(se):
        rc = main(argv)
    return rc, so.getvalue(), se.getvalue()


def test_tune_writes_loading_files_flies_both_hovers_and_prints_the_table(tmp_path, monkeypatch):
    flights = FakeFlights(_ident_log())
    rc, out, err = _cli(tmp_path, monkeypatch, flights, "--time-scale", "4")
    assert rc == 0, err
    d = tmp_path / "out"
    vehicle = load_vehicle(d / "vehicle.toml")
    assert hover_throttle(vehicle) == pytest.approx(0.47, abs=2e-3)
    ctrl = load_runner_config(d / "controller.toml")
    assert ctrl.angle.rate_delay_s == pytest.approx(0.06)
    # Three flights through the one flight path, the connection options passed on.
    assert [Path(f.log).name for f in flights.flown] == [
        "identification.csv", "hover_untuned.csv", "hover_tuned.csv"
    ]  # fmt: skip
    assert all(f.time_scale == 4.0 and f.connect == "udpin://127.0.0.1:1" for f in flights.flown)
    assert Path(flights.flown[1].vehicle) == SIH
    assert Path(flights.flown[2].vehicle) == d / "vehicle.toml"
    assert flights.flown[2].controller == str(d / "controller.toml")
    assert "before / after" in out and re.search(r"position RMSE \[m\] +0\.08\d\d +0\.03", out)
    assert "the tuned hover is no worse" in out
    report = json.loads((d / "tune.json").read_text())
    assert report["status"] == "done"
    assert report["table"][0]["key"] == "rmse_m"
    assert report["table"][0]["tuned"] < report["table"][0]["untuned"]
    assert set(report["logs"]) == {"identification", "untuned_hover", "tuned_hover"}


def test_a_poor_fit_is_refused_with_exit_3_keeping_the_log(tmp_path, monkeypatch):
    flights = FakeFlights(_ident_log(yaw_noise=True))
    rc, _, err = _cli(tmp_path, monkeypatch, flights)
    assert rc == 3
    assert re.search(r"stopped at fit: .*too poor.*yaw \(z\): R\^2 0\.\d{3} < 0\.8", err), err
    d = tmp_path / "out"
    assert (d / "identification.csv").exists()
    assert not (d / "vehicle.toml").exists() and not (d / "controller.toml").exists()
    assert len(flights.flown) == 1  # no hover flown
    report = json.loads((d / "tune.json").read_text())
    assert report["status"] == "stopped" and report["step"] == "fit"
    assert report["exit_code"] == 3 and report["identification"]["axes"][2]["axis"] == "z"


def test_an_impossible_threshold_refuses_a_good_fit(tmp_path, monkeypatch):
    rc, _, err = _cli(tmp_path, monkeypatch, FakeFlights(_ident_log()), "--min-r2", "1")
    assert rc == 3 and "roll (x): R^2" in err and "< 1" in err


def test_a_failed_flight_stops_with_exit_1_naming_the_step(tmp_path, monkeypatch):
    flights = FakeFlights(_ident_log(), outcomes=("completed", "link_lost"))
    rc, _, err = _cli(tmp_path, monkeypatch, flights)
    assert rc == 1
    assert "stopped at untuned hover: untuned hover flight did not complete: link_lost" in err
    d = tmp_path / "out"
    assert (d / "vehicle.toml").exists() and (d / "hover_untuned.csv").exists()
    assert not (d / "hover_tuned.csv").exists()
    assert json.loads((d / "tune.json").read_text())["step"] == "untuned hover"


def test_bad_inputs_are_refused_before_any_flight(tmp_path, monkeypatch):
    flights = FakeFlights(_ident_log())
    rc, _, err = _cli(tmp_path, monkeypatch, flights, "--mission", str(tmp_path / "none.toml"))
    assert rc == 2 and "none.toml" in err
    attitude = tmp_path / "att.toml"
    attitude.write_text('[runner]\ncontroller = "hinf"\noutput = "attitude"\n')
    rc, _, err = _cli(tmp_path, monkeypatch, flights, "--controller", str(attitude))
    assert rc == 2 and "output = 'attitude'" in err and "body-rate setpoints" in err
    assert flights.flown == []


def test_tune_takes_bare_config_names_as_fly_does():
    from hmmpc_offboard.cli import _build_parser

    a = _build_parser().parse_args(
        ["tune", "--connect", "udpin://127.0.0.1:14540", "--vehicle", "x500", "--out", "d",
         "--mission", "rate_steps", "--hover-mission", "hover"]
    )  # fmt: skip
    for p in (a.vehicle, a.mission, a.hover_mission):
        assert Path(p).is_file(), p
