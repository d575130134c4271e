"""`hmmpc identify`: the fit recovers a known delay and lag, and says when not to trust it."""

from __future__ import annotations

import numpy as np
import pytest

from hmmpc_offboard.identify import angle_tuning_toml, fit_rate_response, identify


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
    assert angle.rate_delay_s == pytest.approx(0.06)  # the larger of roll / pitch
    assert angle.rate_tau_s == pytest.approx((0.05, 0.03, 0.2), rel=0.05)


def test_noise_alone_is_not_trusted_and_keeps_the_default():
    rng = np.random.default_rng(5)
    u, w = rng.standard_normal(2000), rng.standard_normal(2000)
    f = fit_rate_response(u, w, 0.01)
    assert not f.trusted


def test_a_log_without_rate_setpoints_is_a_clear_error():
    cols = {"t_s": np.arange(10.0), "phase": np.full(10, 6.0), "sp_type_mask": np.full(10, 7.0)}
    with pytest.raises(ValueError, match="body-rate setpoints"):
        identify(cols)
