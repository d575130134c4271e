"""Comparison metrics against synthetic signals whose answers are known analytically."""

import math

import numpy as np
import pytest

from hmmpc_offboard.evaluation.metrics import (
    Event,
    MetricsConfig,
    attitude_errors,
    control_effort,
    event_windows,
    merge_events,
    quiet_mask,
    rmse,
    run_metrics,
    running_rmse,
    saturation,
    settle_time,
    solve_time_stats,
)
from hmmpc_offboard.evaluation.simulate import SimResult
from hmmpc_offboard.frames import quat_from_euler

DT = 0.004


def _result(t, euler, euler_sp=None, pos_err=None, tau=None, rotor=None, hover=496.0):
    """A SimResult with the given attitude (N, 3 Euler) and setpoint (default level, yaw 0)."""
    n = len(t)
    q = np.array([quat_from_euler(*e) for e in euler])
    sp = np.zeros((n, 3)) if euler_sp is None else euler_sp
    q_sp = np.array([quat_from_euler(*e) for e in sp])
    ref = np.zeros((n, 3))
    pos = ref + (np.zeros((n, 3)) if pos_err is None else pos_err)
    return SimResult(
        t_s=t,
        pos_ned=pos,
        vel_ned=np.zeros((n, 3)),
        q_ned_frd=q,
        omega_frd=np.zeros((n, 3)),
        rotor_speed_rad_s=np.full((n, 4), hover) if rotor is None else rotor,
        ref_pos_ned=ref,
        ref_yaw_rad=np.zeros(n),
        thrust_cmd_n=np.zeros(n),
        tau_cmd_nm=np.zeros((n, 3)) if tau is None else tau,
        wind_ned=np.zeros((n, 3)),
        q_sp_ned_frd=q_sp,
        omega_sp_frd=np.zeros((n, 3)),
    )


def test_settle_time_of_exponential_decay_is_tau_ln_ratio():
    t = np.arange(0.0, 20.0, DT)
    t0, tau, amp, thr = 2.0, 0.7, 0.3, 0.004
    e = np.where(t >= t0, amp * np.exp(-(t - t0) / tau), 0.0)
    got = settle_time(t, e, t0, 20.0, thr)
    assert got == pytest.approx(tau * math.log(amp / thr), abs=DT)


def test_settle_time_zero_when_never_out_and_nan_when_never_back():
    t = np.arange(0.0, 10.0, DT)
    assert settle_time(t, 0.001 * np.ones_like(t), 1.0, 10.0, 0.005) == 0.0
    ramp = 0.01 * t  # leaves the band at t = 0.5 s and never returns
    assert math.isnan(settle_time(t, ramp, 1.0, 10.0, 0.005))
    # Back in the band 0.2 s before the window ends: shorter than the 0.5 s dwell -> NaN.
    late = np.where(t < 9.8, 1.0, 0.0)
    assert math.isnan(settle_time(t, late, 1.0, 10.0, 0.005, min_dwell_s=0.5))
    assert settle_time(t, late, 1.0, 10.0, 0.005) == pytest.approx(8.8, abs=DT)


def test_run_metrics_settle_uses_two_percent_of_window_peak(paper_params):
    # Roll decays from 0.5 rad after an event at 12 s: 2 % of the peak (0.01) beats the
    # 0.005 rad floor, so the settle time is tau ln 50; pitch stays at zero -> settles at 0.
    t = np.arange(0.0, 30.0, DT)
    t_ev, tau, amp = 12.0, 0.8, 0.5
    roll = np.where(t >= t_ev, amp * np.exp(-(t - t_ev) / tau), 0.0)
    euler = np.column_stack([roll, np.zeros_like(t), np.zeros_like(t)])
    m = run_metrics(_result(t, euler), paper_params, [Event(t_ev, "pulse")], MetricsConfig())
    ev = m["attitude"]["roll"]["events"][0]
    assert ev["threshold_rad"] == pytest.approx(0.02 * amp, rel=1e-6)
    assert ev["settle_s"] == pytest.approx(tau * math.log(50.0), abs=DT)
    assert m["attitude"]["roll"]["max_abs_rad"] == pytest.approx(amp, rel=1e-9)
    assert m["attitude"]["roll"]["max_abs_err_rad"] == pytest.approx(amp, rel=1e-9)
    assert m["attitude"]["pitch"]["events"][0]["settle_s"] == 0.0
    assert m["attitude"]["roll"]["settle_worst_s"] == ev["settle_s"]


def test_quiet_rms_raises_the_threshold_for_a_noisy_axis(paper_params):
    # Constant 0.004 rad pitch error everywhere: quiet RMS 0.004, threshold 3 x 0.004.
    t = np.arange(0.0, 40.0, DT)
    euler = np.column_stack([np.zeros_like(t), np.full_like(t, 0.004), np.zeros_like(t)])
    m = run_metrics(_result(t, euler), paper_params, [Event(20.0, "gust")])
    p = m["attitude"]["pitch"]
    assert p["quiet_rms_err_rad"] == pytest.approx(0.004, rel=1e-9)
    assert p["events"][0]["threshold_rad"] == pytest.approx(0.012, rel=1e-9)
    assert p["events"][0]["settle_s"] == 0.0


def test_peak_keeps_sign_and_yaw_error_wraps(paper_params):
    t = np.arange(0.0, 1.0, DT)
    roll = -0.038 * np.sin(np.pi * t)  # peak -0.038 at t = 0.5
    yaw = np.full_like(t, math.pi - 0.01)
    yaw_sp = np.full_like(t, -math.pi + 0.01)  # 0.02 rad apart across the +-pi cut
    euler = np.column_stack([roll, np.zeros_like(t), yaw])
    sp = np.column_stack([np.zeros_like(t), np.zeros_like(t), yaw_sp])
    _, _, err = attitude_errors(_result(t, euler).q_ned_frd, _result(t, sp).q_ned_frd)
    assert np.allclose(err[:, 2], -0.02, atol=1e-9)
    m = run_metrics(_result(t, euler, sp), paper_params, [])
    assert m["attitude"]["roll"]["peak_rad"] == pytest.approx(-0.038, abs=1e-6)
    assert m["attitude"]["roll"]["max_abs_rad"] == pytest.approx(0.038, abs=1e-6)
    assert m["attitude"]["yaw"]["max_abs_err_rad"] == pytest.approx(0.02, abs=1e-9)


def test_running_rmse_of_a_sine():
    # sqrt((1/t) int_0^t sin^2(w s) ds) = sqrt(1/2 - sin(2 w t) / (4 w t))
    dt = 1e-4
    t = np.arange(0.0, 10.0, dt)
    w = 2 * np.pi * 0.5
    e = np.column_stack([np.sin(w * t), 2 * np.sin(w * t), np.zeros_like(t)])
    rr = running_rmse(t, e)
    tk = t + dt
    exact = np.sqrt(0.5 - np.sin(2 * w * tk) / (4 * w * tk))
    late = t > 0.5
    assert np.allclose(rr[late, 0], exact[late], atol=2e-3)
    assert np.allclose(rr[late, 1], 2 * exact[late], atol=4e-3)
    # Whole run over 5 full periods and the late RMSE from t = 2 s (4 periods): 1 / sqrt(2).
    assert rr[-1, 0] == pytest.approx(1 / math.sqrt(2), abs=1e-6)
    assert rmse(t, e)[0] == pytest.approx(rr[-1, 0], rel=1e-12)
    assert rmse(t, e, 2.0)[1] == pytest.approx(2 / math.sqrt(2), abs=1e-6)
    assert np.isnan(rmse(t, e, 20.0)).all()


def test_run_metrics_position_rmse_whole_and_late(paper_params):
    t = np.arange(0.0, 20.0, DT)
    err = np.zeros((len(t), 3))
    err[t < 10.0, 0] = 0.3  # only in the excluded start
    err[:, 2] = 0.1
    m = run_metrics(_result(t, np.zeros((len(t), 3)), pos_err=err), paper_params, [])
    p = m["position"]
    assert p["rmse_m"][0] == pytest.approx(0.3 / math.sqrt(2), rel=1e-9)
    assert p["rmse_late_m"][0] == 0.0
    assert p["rmse_m"][2] == pytest.approx(0.1, rel=1e-9)
    assert p["rmse_3d_late_m"] == pytest.approx(0.1, rel=1e-9)


def test_control_effort_and_saturation():
    t = np.arange(0.0, 2.0, DT)  # 500 ticks
    tau = np.tile([0.1, -0.2, 0.0], (len(t), 1))
    rotor = np.full((len(t), 4), 500.0)
    rotor[:100, 0] = 700.0  # within 1 % of 702 -> at max for 100 ticks
    rotor[400:450, 2] = 3.0  # within 7.02 rad/s of 0 -> at min for 50 ticks
    eff = control_effort(t, tau, rotor, 500.0)
    assert eff["torque_sq_int_nm2_s"] == pytest.approx([0.01 * 2.0, 0.04 * 2.0, 0.0])
    assert eff["torque_sq_int_total_nm2_s"] == pytest.approx(0.1)
    dev2 = (100 * 200.0**2 + 50 * 497.0**2) / (4 * len(t))
    assert eff["rotor_dev_rms_rad_s"] == pytest.approx(math.sqrt(dev2))
    sat = saturation(rotor, 0.0, 702.0, 0.01)
    assert sat == pytest.approx({"any": 150 / 500, "at_max": 100 / 500, "at_min": 50 / 500})


def test_solve_time_stats():
    ts = {"rate": np.arange(1, 101) * 1e-6, "empty": np.zeros(0)}
    ok = {"rate": np.array([True] * 90 + [False] * 10)}
    s = solve_time_stats(ts, ok)
    assert set(s) == {"rate"}
    assert s["rate"]["median_s"] == pytest.approx(50.5e-6)
    assert s["rate"]["p99_s"] == pytest.approx(99.01e-6)
    assert s["rate"]["max_s"] == pytest.approx(100e-6)
    assert s["rate"]["ok_fraction"] == pytest.approx(0.9)


def test_events_merge_windows_and_quiet_mask():
    evs = merge_events(
        [Event(30.0, "pulse"), Event(1.2, "gust"), Event(30.2, "gust"), Event(51.0, "pulse")],
        0.5,
    )
    assert evs == [Event(1.2, "gust"), Event(30.0, "pulse+gust"), Event(51.0, "pulse")]
    assert event_windows(evs, 100.0) == [(1.2, 30.0), (30.0, 51.0), (51.0, 100.0)]
    t = np.arange(0.0, 60.0, 0.5)
    q = quiet_mask(t, evs, MetricsConfig(quiet_from_s=10.0, quiet_after_s=5.0))
    assert not q[t < 10.0].any()
    assert not q[(t >= 30.0) & (t < 35.0)].any() and not q[(t >= 51.0) & (t < 56.0)].any()
    assert q[(t >= 35.0) & (t < 51.0)].all() and q[(t >= 10.0) & (t < 30.0)].all()
