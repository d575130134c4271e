"""`hmmpc identify`: the fit recovers a known delay and lag, and says when not to trust it;
the vehicle and controller files it writes load back with what it identified."""

from __future__ import annotations

import io
import re
from contextlib import redirect_stderr, redirect_stdout
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from hmmpc_common.errors import ConfigError
from hmmpc_common.vehicle import load_vehicle
from hmmpc_offboard.cli import main
from hmmpc_offboard.identify import (
    angle_tuning_toml,
    fit_rate_response,
    hover_throttle,
    identified_controller_toml,
    identified_vehicle,
    identified_vehicle_toml,
    identify,
)
from hmmpc_offboard.runtime.config import RunnerConfig, load_runner_config


def late_lag(u, dt, delay_ticks, tau, gain=1.0):
    a = np.exp(-dt / tau)
    w = np.zeros_like(u)
    for k in range(len(u) - 1):
        src = u[k - delay_ticks] if k >= delay_ticks else 0.0
        w[k + 1] = a * w[k] + (1 - a) * gain * src
    return w


def test_a_known_delay_and_lag_are_recovered():
    rng = np.random.default_rng(3)
    dt = 0.01
    u = np.repeat(rng.uniform(-1, 1, 300), 7)  # steps held 70 ms
    w = late_lag(u, dt, 5, 0.04, 0.9) + 0.002 * rng.standard_normal(len(u))
    f = fit_rate_response(u, w, dt)
    assert f.delay_s == pytest.approx(0.05)
    assert f.tau_s == pytest.approx(0.04, rel=0.1)
    assert f.gain == pytest.approx(0.9, rel=0.05)
    assert f.r2 > 0.99 and f.trusted


def test_a_log_identifies_three_axes_and_writes_loadable_angle_lines(tmp_path):
    rng = np.random.default_rng(4)
    n, dt = 3000, 0.01
    cols = {"t_s": np.arange(n) * dt, "phase": np.full(n, 6.0), "sp_type_mask": np.full(n, 128.0)}
    for ax, (d, tau) in zip("xyz", [(4, 0.05), (6, 0.03), (15, 0.2)], strict=True):
        u = np.repeat(rng.uniform(-1, 1, n // 10 + 1), 10)[:n]
        cols[f"sp_rate_{ax}_rad_s"] = u
        cols[f"omega_{ax}_rad_s"] = late_lag(u, dt, d, tau)
    for a in "ned":
        cols[f"vel_{a}_m_s"] = np.zeros(n)
    cols["roll_rad"] = cols["pitch_rad"] = np.zeros(n)
    cols["sp_thrust"] = np.full(n, 0.47)
    ident = identify(cols)
    assert [round(f.delay_s, 3) for f in ident.axes] == [0.04, 0.06, 0.15]
    assert ident.hover_thrust == pytest.approx(0.47)
    text = angle_tuning_toml(ident, (0.025, 0.025, 0.04))
    path = tmp_path / "c.toml"
    path.write_text(text)
    from hmmpc_offboard.runtime.config import load_runner_config

    angle = load_runner_config(path).angle
    best = max(ident.axes[:2], key=lambda f: f.r2)  # the better roll / pitch fit's delay
    assert best.axis == "x" and angle.rate_delay_s == pytest.approx(best.delay_s)
    # Each lag is fitted at the design's one delay (40 ms): roll's is its own; pitch, 20 ms
    # later in truth, takes a longer lag for it; yaw (150 ms late) cannot be described at
    # 40 ms (R^2 < 0.8) and keeps its default, saying why.
    assert [f.delay_s for f in ident.design] == pytest.approx([0.04] * 3)
    assert angle.rate_tau_s[0] == pytest.approx(0.05, rel=0.05)
    assert angle.rate_tau_s[1] == pytest.approx(ident.design[1].tau_s, abs=1e-4)
    assert angle.rate_tau_s[1] > 0.03 + 0.015
    assert angle.rate_tau_s[2] == 0.04 and "z: at the design's delay" in text


def test_the_design_lag_is_the_fit_at_the_design_delay():
    """A fixed-delay fit recovers the lag at the true delay, and at a shorter one the lag
    that best takes up the missing delay (same one-step least squares)."""
    rng = np.random.default_rng(8)
    dt = 0.01
    u = np.repeat(rng.uniform(-1, 1, 400), 8)
    w = late_lag(u, dt, 6, 0.03, 1.0)
    at_true = fit_rate_response(u, w, dt, delay_s=0.06)
    assert at_true.delay_s == pytest.approx(0.06) and at_true.tau_s == pytest.approx(0.03, rel=0.05)
    early = fit_rate_response(u, w, dt, delay_s=0.04)
    assert early.delay_s == pytest.approx(0.04) and early.tau_s > at_true.tau_s
    assert early.r2 < at_true.r2


def test_noise_alone_is_not_trusted_and_keeps_the_default():
    rng = np.random.default_rng(5)
    u, w = rng.standard_normal(2000), rng.standard_normal(2000)
    f = fit_rate_response(u, w, 0.01)
    assert not f.trusted


def test_a_log_without_rate_setpoints_is_a_clear_error():
    cols = {"t_s": np.arange(10.0), "phase": np.full(10, 6.0), "sp_type_mask": np.full(10, 7.0)}
    with pytest.raises(ValueError, match="body-rate setpoints"):
        identify(cols)


# --- the files `hmmpc fly` takes: vehicle (hover thrust folded in) and controller ----------

REPO = Path(__file__).resolve().parents[3]
SIH = REPO / "configs" / "vehicles" / "px4_sih_quadx.toml"


def _log(seed: int = 4, hover: float = 0.47, yaw_noise: bool = False) -> dict[str, np.ndarray]:
    """A log of known rate loops (delays 40 / 60 / 150 ms) hovering at ``hover``; with
    ``yaw_noise`` the yaw rate is unrelated to its setpoint (a fit that cannot be trusted)."""
    rng = np.random.default_rng(seed)
    n, dt = 3000, 0.01
    cols = {"t_s": np.arange(n) * dt, "phase": np.full(n, 6.0), "sp_type_mask": np.full(n, 128.0)}
    for ax, (d, tau) in zip("xyz", [(4, 0.05), (6, 0.03), (15, 0.2)], strict=True):
        u = np.repeat(rng.uniform(-1, 1, n // 10 + 1), 10)[:n]
        cols[f"sp_rate_{ax}_rad_s"] = u
        cols[f"omega_{ax}_rad_s"] = late_lag(u, dt, d, tau)
    if yaw_noise:
        cols["omega_z_rad_s"] = rng.standard_normal(n)
    for a in "ned":
        cols[f"vel_{a}_m_s"] = np.zeros(n)
    cols["roll_rad"] = cols["pitch_rad"] = np.zeros(n)
    cols["sp_thrust"] = hover + 0.01 * rng.standard_normal(n)
    return cols


def _write_csv(path: Path, cols: dict[str, np.ndarray]) -> Path:
    names = list(cols)
    np.savetxt(path, np.column_stack([cols[k] for k in names]), delimiter=",", comments="",
               header=",".join(names))  # fmt: skip
    return path


def test_the_vehicle_file_loads_back_predicting_the_identified_hover_throttle(tmp_path):
    base = load_vehicle(SIH)
    ident = identify(_log(hover=0.47))
    text, params = identified_vehicle_toml(base, ident, base_name="b.toml", log_name="f.csv")
    path = tmp_path / "v.toml"
    path.write_text(text)
    back = load_vehicle(path)
    assert back == params
    assert hover_throttle(back) == pytest.approx(ident.hover_thrust, abs=1e-6)
    assert hover_throttle(base) == pytest.approx(0.4903, abs=1e-4)  # differs: something moved
    # Only the full-command rotor speed moves: w_max^2 scales as 0.4903 / 0.47.
    assert replace(back, rotor_speed_max_rad_s=base.rotor_speed_max_rad_s) == base
    assert back.rotor_speed_max_rad_s == pytest.approx(1000.0 * np.sqrt(0.49033 / 0.47), rel=1e-4)
    assert back.hover_rotor_speed_rad_s == pytest.approx(base.hover_rotor_speed_rad_s)
    header = text.split("[vehicle]")[0]
    assert all(line.startswith("#") for line in header.splitlines())
    assert "f.csv" in header and "b.toml" in header and "rotor_speed_max_rad_s" in header
    for f in ident.axes:
        assert f"R^2 {f.r2:.3f}" in header


def test_an_untrusted_fit_is_refused_naming_the_axis_and_r2_unless_forced(tmp_path):
    ident = identify(_log(yaw_noise=True))
    yaw = ident.axes[2]
    assert ident.axes[0].trusted and ident.axes[1].trusted and not yaw.trusted
    base = load_vehicle(SIH)
    want = rf"yaw \(z\): R\^2 {yaw.r2:.3f} < 0.8.*--force"
    with pytest.raises(ValueError, match=want):
        identified_vehicle_toml(base, ident, base_name="b", log_name="f")
    with pytest.raises(ValueError, match=want):
        identified_controller_toml(RunnerConfig(), ident, base_name="c", log_name="f")
    text, params = identified_vehicle_toml(base, ident, base_name="b", log_name="f", force=True)
    assert "NOT TRUSTED" in text and "--force" in text
    assert hover_throttle(params) == pytest.approx(ident.hover_thrust, abs=1e-6)
    # The CLI: exit 2, one line naming the axis and R^2, and no file written.
    log = _write_csv(tmp_path / "f.csv", _log(yaw_noise=True))
    out = tmp_path / "v.toml"
    argv = ["identify", str(log), "--vehicle", str(SIH), "--vehicle-out", str(out)]
    err = io.StringIO()
    with redirect_stdout(io.StringIO()), redirect_stderr(err):
        assert main(argv) == 2
    assert re.search(want, err.getvalue()), err.getvalue()
    assert not out.exists()
    with redirect_stdout(io.StringIO()):
        assert main([*argv, "--force"]) == 0
    assert hover_throttle(load_vehicle(out)) == pytest.approx(ident.hover_thrust, abs=1e-6)


@pytest.mark.parametrize("what", ["missing", "bad key"])
def test_a_bad_base_vehicle_is_a_clear_error_before_the_fit(tmp_path, what):
    log = _write_csv(tmp_path / "f.csv", _log())
    base = tmp_path / "base.toml"
    if what == "bad key":
        base.write_text(SIH.read_text().replace("mass_kg = 1.0", "mass_kgs = 1.0"))
    out = tmp_path / "v.toml"
    argv = ["identify", str(log), "--vehicle", str(base), "--vehicle-out", str(out)]
    so, err = io.StringIO(), io.StringIO()
    with redirect_stdout(so), redirect_stderr(err):
        assert main(argv) == 2
    msg = err.getvalue()
    assert msg.count("\n") == 1 and "base.toml" in msg, msg
    assert ("file not found" if what == "missing" else "'vehicle.mass_kgs'") in msg
    assert so.getvalue() == "" and not out.exists()  # refused before fitting or writing


def test_vehicle_out_without_a_base_vehicle_is_a_clear_error(tmp_path):
    log = _write_csv(tmp_path / "f.csv", _log())
    err = io.StringIO()
    with redirect_stdout(io.StringIO()), redirect_stderr(err):
        assert main(["identify", str(log), "--vehicle-out", str(tmp_path / "v.toml")]) == 2
    assert "--vehicle-out needs --vehicle" in err.getvalue()


def test_a_hover_thrust_the_base_vehicle_cannot_take_is_refused():
    base = load_vehicle(SIH)
    with pytest.raises(ValueError, match=r"0\.97.*outside \[0\.05, 0\.95\]"):
        identified_vehicle(base, 0.97)
    # A rotor floor above the full-command speed the hover thrust asks for (0.9 -> 738 rad/s).
    floor = replace(base, rotor_speed_min_rad_s=800.0)
    with pytest.raises(ConfigError, match=r"rotor_speed_max_rad_s = 738\.\d rad/s.*below"):
        identified_vehicle(floor, 0.9)
    ident = identify({**_log(), "sp_thrust": np.full(3000, np.nan)})
    assert ident.hover_thrust is None
    with pytest.raises(ValueError, match="no steady hover"):
        identified_vehicle_toml(base, ident, base_name="b", log_name="f")


def test_the_controller_file_is_the_base_with_the_identified_angle_loop(tmp_path):
    base = load_runner_config(REPO / "configs" / "controllers" / "hmmpc_calm.toml")
    assert base != RunnerConfig()  # a base whose other keys differ from the defaults
    ident = identify(_log())
    text, cfg = identified_controller_toml(base, ident, base_name="calm", log_name="f.csv")
    path = tmp_path / "c.toml"
    path.write_text(text)
    back = load_runner_config(path)
    assert back == cfg
    best = max(ident.axes[:2], key=lambda f: f.r2)  # the better roll / pitch fit's delay
    assert back.angle.rate_delay_s == pytest.approx(best.delay_s)
    # The lags at that delay (roll's own; pitch's takes up its 20 ms more; yaw kept).
    assert back.angle.rate_tau_s[0] == pytest.approx(0.05, rel=0.05)
    assert back.angle.rate_tau_s[1] == pytest.approx(ident.design[1].tau_s, abs=1e-4)
    assert back.angle.rate_tau_s[2] == base.angle.rate_tau_s[2]
    assert replace(back, angle=base.angle) == base  # nothing else changed
    # Forced with an untrusted yaw: yaw keeps the base's lag.
    noisy = identify(_log(yaw_noise=True))
    _, forced = identified_controller_toml(base, noisy, base_name="c", log_name="f", force=True)
    assert forced.angle.rate_tau_s[2] == base.angle.rate_tau_s[2]
    assert forced.angle.rate_tau_s[0] == pytest.approx(0.05, rel=0.05)


def test_a_log_without_the_rate_columns_is_a_clear_error():
    cols = {k: v for k, v in _log().items() if k != "sp_type_mask"}
    with pytest.raises(ValueError, match="no column sp_type_mask"):
        identify(cols)


def test_an_axis_far_from_unity_gain_keeps_its_default_lag():
    """Real PX4 SIH at +40 % inertia: yaw answers at gain 0.29 with a fitted lag of 49 ms;
    a unity-gain 49 ms lag would tell the angle design the yaw loop is three times faster
    than the default's 150 ms."""
    from hmmpc_offboard.identify import AxisFit, Identification

    axes = (
        AxisFit("x", 0.072, 0.0158, 0.87, 0.88, 5000),
        AxisFit("y", 0.048, 0.0405, 0.94, 0.96, 5000),
        AxisFit("z", 0.192, 0.0492, 0.29, 0.86, 5000),
    )
    text = angle_tuning_toml(Identification(0.008, axes, 0.69, 5000), (0.045, 0.045, 0.15))
    assert "rate_tau_s = [0.0158, 0.0405, 0.15]" in text
    assert "z: gain 0.29 outside" in text
    # One delay for all axes: pitch's (R^2 0.96), not roll's larger one (0.88).
    assert "rate_delay_s = 0.048" in text
