"""The hover-thrust estimator's rate limit and band, and the thrust bound in newtons
(issue 23, rule 4: a 57600-baud radio ran the estimate from 0.574 to 0.787 in 2 s)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hmmpc_offboard.mavlink.encode import encode_setpoint
from hmmpc_offboard.mavlink.thrust import HoverThrustEstimator, HoverThrustMap
from hmmpc_offboard.types import RateSetpoint

G = 9.80665
H_TRUE = 0.574  # MPC_THR_HOVER of the flight in the issue, and the vehicle's real hover


def _delayed_climb(
    est: HoverThrustEstimator,
    *,
    delay_s: float = 0.36,
    seconds: float = 2.0,
    twr: float = 2.0,
    noise_m_s2: float = 0.5,
    seed: int = 1,
) -> dict[str, float]:
    """A take-off climb to 3 m through a queued link: each setpoint reaches the vehicle
    ``delay_s`` after it is sent and each sample (position, IMU) reaches the controller
    ``delay_s`` after it is taken. The estimator gets the commands at their send time and
    the IMU at its sample time, and feeds the map, as the runner does."""
    rng = np.random.default_rng(seed)
    m, dt = 1.5, 0.002
    w = m * G
    t_max = twr * w
    tm = HoverThrustMap(w, H_TRUE, max_thrust_n=t_max)
    n_delay = round(delay_s / dt)
    cmds: list[float] = []  # one per step: the command sent then (held between ticks)
    hist: list[tuple[float, float, float, float]] = []  # (t, z, vz, f_up measured)
    z = vz = 0.0
    u_app, u_sent = H_TRUE, H_TRUE
    h_max, u_max, newtons_max = est.h, 0.0, 0.0
    for k in range(int(seconds / dt) + 1):
        t = k * dt
        u_arrived = cmds[k - n_delay] if k >= n_delay else H_TRUE
        u_app += (u_arrived - u_app) * (1.0 - math.exp(-dt / 0.05))
        f_up = w * u_app / H_TRUE / m
        vz += (f_up - G) * dt
        z += vz * dt
        hist.append((t, z, vz, f_up + rng.normal(0.0, noise_m_s2)))
        if k % 5 == 0:  # 100 Hz ticks
            j = max(0, k - n_delay)  # the newest sample the controller has
            for jj in range(max(0, j - 4), j + 1):
                if jj % 10 == 0:  # HIGHRES_IMU at 50 Hz
                    if est.update(hist[jj][3], hist[jj][0], airborne=True):
                        tm.set_hover_norm(est.h)
            _, zs, vs, _ = hist[j]
            s = min(t / 3.0, 1.0)  # quintic 0 -> 3 m in 3 s
            z_ref = 3.0 * (10 * s**3 - 15 * s**4 + 6 * s**5)
            v_ref = (30 * s**2 - 60 * s**3 + 30 * s**4) if t < 3.0 else 0.0
            a_ref = (60 * s - 180 * s**2 + 120 * s**3) / 3.0 if t < 3.0 else 0.0
            thrust_n = m * (G + a_ref + 10.0 * (z_ref - zs) + 6.0 * (v_ref - vs))
            thrust_n = min(max(thrust_n, 0.0), t_max)  # the controller's own clip
            u_sent = tm.to_norm(thrust_n)
            est.command(u_sent, t)
            u_max = max(u_max, u_sent)
            newtons_max = max(newtons_max, u_sent * w / tm.hover_norm)  # through the map
            h_max = max(h_max, est.h)
        cmds.append(u_sent)
    return {"h": est.h, "h_max": h_max, "u_max": u_max, "newtons_max": newtons_max, "t_max": t_max}


def test_the_issue_scenario_reproduces_with_an_unbounded_estimator():
    # The estimator as it was in effect: no rate limit, a band too wide to matter.
    old = HoverThrustEstimator(H_TRUE, band=10.0, limits=(0.05, 0.95), max_rate_per_s=math.inf)
    r = _delayed_climb(old)
    assert r["h_max"] > 0.7  # the issue saw 0.787 in 2 s
    assert r["u_max"] == 1.0  # and full thrust sent


def test_delayed_feedback_no_longer_runs_the_estimate_away():
    est = HoverThrustEstimator(H_TRUE)  # the defaults the runner builds
    r = _delayed_climb(est)
    assert r["h_max"] <= H_TRUE + 0.05 * 2.0 + 1e-9  # 0.05 / s for 2 s at most
    assert r["h_max"] < 0.7
    assert est.rate_limited > 0
    # ... and the thrust bound held in newtons whatever the estimate was
    assert r["newtons_max"] <= r["t_max"] * (1 + 1e-9)


def test_pairing_with_the_measured_delay_removes_the_bias():
    est = HoverThrustEstimator(H_TRUE, command_delay_s=0.36)
    r = _delayed_climb(est)
    assert abs(r["h"] - H_TRUE) < 0.02
    assert r["h_max"] < H_TRUE + 0.02
    # set_command_delay is the same as the constructor argument
    est2 = HoverThrustEstimator(H_TRUE)
    est2.set_command_delay(0.36)
    assert _delayed_climb(est2)["h"] == pytest.approx(r["h"])
    with pytest.raises(ValueError):
        est2.set_command_delay(-0.1)


def _feed_constant(est: HoverThrustEstimator, u: float, f_up: float, seconds: float) -> None:
    for k in range(int(seconds * 50) + 1):
        t = k / 50.0
        est.command(u, t)
        est.update(f_up, t, airborne=True)


def test_rate_limit_per_second_of_measurement_time():
    # The IMU says hover needs 0.8 (f = g u / 0.8 at u = 0.5); the estimate may only walk.
    est = HoverThrustEstimator(0.5, max_rate_per_s=0.05, band=(0.5, 2.0), limits=(0.1, 0.9))
    _feed_constant(est, 0.5, G * 0.5 / 0.8, 1.0)
    assert 0.5 < est.h <= 0.5 + 0.05 * 1.0 + 0.05 * 0.1 + 1e-9  # 1 s (+ the first step)
    assert est.rate_limited > 0
    _feed_constant(est, 0.5, G * 0.5 / 0.8, 20.0)  # given time it gets there
    assert est.h == pytest.approx(0.8, abs=0.02)


def test_band_around_the_seed_within_absolute_limits():
    est = HoverThrustEstimator(0.5)
    assert (est.h_min, est.h_max) == pytest.approx((0.35, 0.7))
    _feed_constant(est, 0.5, G * 0.5 / 0.95, 30.0)  # wants 0.95
    assert est.h == pytest.approx(0.7)
    assert est.bounded > 0
    high = HoverThrustEstimator(0.8)  # 0.8 * 1.4 = 1.12: the absolute limit 0.9 holds
    assert high.h_max == pytest.approx(0.9)
    low = HoverThrustEstimator(0.12)  # 0.12 * 0.7 = 0.084 < 0.1
    assert low.h_min == pytest.approx(0.1)
    odd = HoverThrustEstimator(0.93)  # a seed beyond the limits stays reachable
    assert odd.h_max == pytest.approx(0.93) and odd.h == 0.93
    legacy = HoverThrustEstimator(0.5, band=0.4)  # a single number: +- that fraction
    assert legacy.band == pytest.approx((0.6, 1.4))
    with pytest.raises(ValueError):
        HoverThrustEstimator(0.5, band=(1.1, 1.4))
    with pytest.raises(ValueError):
        HoverThrustEstimator(0.5, limits=(0.0, 0.9))
    with pytest.raises(ValueError):
        HoverThrustEstimator(0.5, max_rate_per_s=0.0)


def test_command_history_survives_a_time_base_reset():
    est = HoverThrustEstimator(0.5, command_delay_s=0.1)
    for k in range(100):
        est.command(0.5, 10.0 + k * 0.01)
    assert est.update(G, 10.5, airborne=True)
    for k in range(20):  # the autopilot rebooted: its clock starts again
        est.command(0.5, k * 0.01)
    assert not est.update(G, 0.05, airborne=True)  # nothing commanded 0.1 s before 0.05
    assert est.update(G, 0.15, airborne=True)


def test_thrust_map_clips_in_newtons_through_the_current_hover_point():
    w, t_max = 10.0, 20.0
    tm = HoverThrustMap(w, 0.3, max_thrust_n=t_max)
    assert tm.to_norm(1e6) == pytest.approx(0.6)  # 20 N through u = 0.3 * T / 10
    assert tm.max_norm == pytest.approx(0.6)
    tm.set_hover_norm(0.4)
    assert tm.to_norm(1e6) == pytest.approx(0.8)
    assert tm.to_newtons(tm.to_norm(1e6)) == pytest.approx(t_max)
    tm.set_hover_norm(0.7)  # 1.4 > 1: the normalised bound
    assert tm.to_norm(1e6) == 1.0
    capped = HoverThrustMap(w, 0.5, norm_max=0.85, max_thrust_n=t_max)
    assert capped.to_norm(1e6) == 0.85 and capped.max_norm == 0.85
    assert capped.to_norm(math.nan) == 0.5
    assert HoverThrustMap(w, 0.5).max_norm == 1.0  # without max_thrust_n: as before
    with pytest.raises(ValueError):
        HoverThrustMap(w, 0.5, max_thrust_n=-1.0)
    with pytest.raises(ValueError):
        HoverThrustMap(w, 0.5, norm_min=0.9, norm_max=0.8)


def test_encode_setpoint_keeps_both_bounds():
    tm = HoverThrustMap(10.0, 0.45, max_thrust_n=18.0)
    tgt = encode_setpoint(RateSetpoint(np.zeros(3), 500.0), tm)
    assert tgt.thrust == pytest.approx(0.45 * 1.8)
    assert encode_setpoint(RateSetpoint(np.zeros(3), 5.0), tm, thrust_override=1.7).thrust == 1.0
    assert encode_setpoint(RateSetpoint(np.zeros(3), 5.0), tm, thrust_override=-0.2).thrust == 0.0
    nan = encode_setpoint(RateSetpoint(np.zeros(3), 5.0), tm, thrust_override=math.nan)
    assert not nan.finite()  # the runner's non-finite guard still sees it
