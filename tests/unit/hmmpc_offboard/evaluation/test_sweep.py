"""Sweep parameters, grid and Latin-hypercube designs, and what a point changes in a run."""

import math

import pytest

from hmmpc_offboard.errors import ConfigError
from hmmpc_offboard.evaluation.scenario_config import load_scenario
from hmmpc_offboard.evaluation.sweep import PARAMS, apply_point, grid, latin_hypercube


def test_grid_is_every_combination_first_parameter_slowest():
    pts = grid({"wind_w20_m_s": [0.0, 2.0], "mass_scale": [1.0, 1.1, 1.2]})
    assert len(pts) == 6
    assert pts[0] == {"wind_w20_m_s": 0.0, "mass_scale": 1.0}
    assert pts[2] == {"wind_w20_m_s": 0.0, "mass_scale": 1.2}
    assert pts[3]["wind_w20_m_s"] == 2.0


def test_latin_hypercube_is_seeded_and_stratified():
    a = latin_hypercube({"wind_w20_m_s": (0.0, 10.0), "gust_scale": (0.5, 4.0)}, 20, seed=3)
    b = latin_hypercube({"wind_w20_m_s": (0.0, 10.0), "gust_scale": (0.5, 4.0)}, 20, seed=3)
    c = latin_hypercube({"wind_w20_m_s": (0.0, 10.0), "gust_scale": (0.5, 4.0)}, 20, seed=4)
    assert a == b and a != c
    w = sorted(p["wind_w20_m_s"] for p in a)
    # One sample in each of the 20 strata of width 0.5 m/s.
    assert [math.floor(x / 0.5) for x in w] == list(range(20))


def test_latin_hypercube_log_scale_stays_in_range():
    pts = latin_hypercube({"actuator_delay_s": (0.001, 0.1)}, 50, seed=0, log=["actuator_delay_s"])
    xs = [p["actuator_delay_s"] for p in pts]
    assert min(xs) >= 0.001 and max(xs) <= 0.1
    assert sum(x < 0.01 for x in xs) == pytest.approx(25, abs=1)  # half the decades


def test_apply_point_changes_what_it_names_and_nothing_else():
    cfg = load_scenario("paper")
    s = apply_point(
        cfg,
        {
            "wind_w20_m_s": 5.0,
            "gust_scale": 2.0,
            "pulse_scale": 3.0,
            "mass_scale": 1.2,
            "actuator_delay_s": 0.02,
            "rate_max_rad_s": 2.2,
            "helix_freq_hz": 0.05,
        },
    )
    assert s.cfg.wind.dryden.w20_m_s == 5.0
    assert s.cfg.wind.dryden.altitude_m == cfg.wind.dryden.altitude_m
    assert [g.peak_m_s for g in s.cfg.wind.gusts] == [2 * g.peak_m_s for g in cfg.wind.gusts]
    p0, p1 = cfg.disturbance.pulses[0], s.cfg.disturbance.pulses[0]
    assert p1.tau_frd_nm == pytest.approx(tuple(3 * x for x in p0.tau_frd_nm))
    assert s.cfg.helix.freq_hz == 0.05 and s.cfg.helix.radius_m == cfg.helix.radius_m
    assert (s.mass_scale, s.inertia_scale) == (1.2, 1.0)
    assert s.actuator_delay_s == 0.02 and s.sensor_delay_s == 0.0
    assert s.rate_max_rad_s == pytest.approx((2.2, 2.2, 2.0))
    assert apply_point(cfg, {"angle_horizon": 49.6}).angle_horizon == 50
    assert apply_point(cfg, {"accel_limit_frac": 0.8}).accel_limit_frac == 0.8
    assert apply_point(cfg, {}).cfg == cfg


@pytest.mark.parametrize(
    ("point", "text"),
    [
        ({"wind_speed": 1.0}, "unknown; allowed: wind_w20_m_s"),
        ({"wind_w20_m_s": -1.0}, r"wind_w20_m_s = -1.0: out of range, allowed \[0, 30\] m/s"),
        ({"mass_scale": float("nan")}, "mass_scale = nan: expected a number"),
        ({"rate_max_rad_s": True}, "rate_max_rad_s = True"),
    ],
)
def test_bad_points_name_the_parameter_and_range(point, text):
    with pytest.raises(ConfigError, match=text):
        apply_point(load_scenario("paper"), point)


def test_every_parameter_has_a_unit_and_a_sane_range():
    for p in PARAMS.values():
        assert p.lo < p.hi and p.unit and p.doc


def test_severity_orders_model_errors_both_ways_and_rate_limits_downwards():
    mass, rate = PARAMS["mass_scale"], PARAMS["rate_max_rad_s"]
    assert sorted([1.3, 0.8, 1.0, 2.0], key=mass.severity_key) == [1.0, 0.8, 1.3, 2.0]
    assert sorted([1.6, 3.84, 2.5], key=rate.severity_key) == [3.84, 2.5, 1.6]
    assert sorted([4.0, 0.0, 2.0], key=PARAMS["wind_w20_m_s"].severity_key) == [0.0, 2.0, 4.0]
