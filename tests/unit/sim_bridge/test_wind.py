"""Physics and behaviour of sim_bridge.wind: Dryden parameters, spectra, exact discretisation,
long-sample statistics, determinism, gusts, shear and config validation."""

from __future__ import annotations

import itertools
import math
import re
from pathlib import Path

import numpy as np
import pytest
from scipy import integrate, signal
from scipy.linalg import solve_discrete_lyapunov

from hmmpc_common.errors import ConfigError
from sim_bridge.wind import (
    H20_M,
    DrydenDiscretisation,
    DrydenWind,
    OneMinusCosineGust,
    SteadyWind,
    WindModel,
    WindSum,
    build_wind,
    dryden_params,
    load_wind,
)

REPO = Path(__file__).resolve().parents[3]
W20_LIGHT = 7.71666  # 15 kt
POS10 = np.array([0.0, 0.0, -10.0])
ZERO3 = np.zeros(3)

# docs/paper-notes.md#dryden-turbulence check value: h = 10 m, W20 = 15 kt, V = 5 m/s.
CHECK = {
    "L_u_m": 67.3660,
    "L_v_m": 33.6830,
    "L_w_m": 5.0000,
    "sigma_u_m_s": 1.45739,
    "sigma_v_m_s": 1.45739,
    "sigma_w_m_s": 0.77167,
}
CHECK_PSD_1 = {"u": 9.98105e-2, "v": 1.49169e-1, "w": 1.97125e-1}


def _axis_psd(params, axis):
    return {"u": params.psd_u, "v": params.psd_v, "w": params.psd_w}[axis]


def _axis_sigma(params, axis):
    return {"u": params.sigma_u_m_s, "v": params.sigma_v_m_s, "w": params.sigma_w_m_s}[axis]


# --------------------------------------------------------------------------------------
# parameters and analytic spectra
# --------------------------------------------------------------------------------------


def test_parameters_match_check_value():
    p = dryden_params(W20_LIGHT, 10.0, 5.0)
    for name, want in CHECK.items():
        assert getattr(p, name) == pytest.approx(want, rel=1e-4), name
    for axis, want in CHECK_PSD_1.items():
        assert float(_axis_psd(p, axis)(1.0)) == pytest.approx(want, rel=1e-4), axis


def test_model_stats_and_psd_methods_match_check_value():
    model = DrydenWind(W20_LIGHT, altitude_m=10.0, airspeed_m_s=5.0, dt_s=0.01)
    s = model.stats()
    assert s["altitude_m"] == 10.0 and s["airspeed_m_s"] == 5.0 and s["dt_s"] == 0.01
    assert s["u"]["L_m"] == pytest.approx(CHECK["L_u_m"], rel=1e-4)
    assert s["v"]["L_m"] == pytest.approx(CHECK["L_v_m"], rel=1e-4)
    assert s["w"]["L_m"] == pytest.approx(CHECK["L_w_m"], rel=1e-4)
    assert s["u"]["sigma_m_s"] == pytest.approx(CHECK["sigma_u_m_s"], rel=1e-4)
    assert s["v"]["sigma_m_s"] == pytest.approx(CHECK["sigma_v_m_s"], rel=1e-4)
    assert s["w"]["sigma_m_s"] == pytest.approx(CHECK["sigma_w_m_s"], rel=1e-4)
    assert float(model.psd_u(1.0)) == pytest.approx(CHECK_PSD_1["u"], rel=1e-4)
    assert float(model.psd_v(1.0)) == pytest.approx(CHECK_PSD_1["v"], rel=1e-4)
    assert float(model.psd_w(1.0)) == pytest.approx(CHECK_PSD_1["w"], rel=1e-4)


def test_altitude_clipped_near_ground():
    # L_w = h / 2 would vanish at the ground; h is clipped at 10 ft.
    p0 = dryden_params(W20_LIGHT, 0.0, 5.0)
    p3 = dryden_params(W20_LIGHT, 3.048, 5.0)
    assert p0 == p3
    assert p0.L_w_m == pytest.approx(1.524)


@pytest.mark.parametrize("h, v", [(10.0, 5.0), (3.048, 1.0), (50.0, 20.0)])
@pytest.mark.parametrize("axis", ["u", "v", "w"])
def test_psd_integrates_to_variance(h, v, axis):
    p = dryden_params(W20_LIGHT, h, v)
    total, _ = integrate.quad(lambda w: float(_axis_psd(p, axis)(w)), 0.0, np.inf, limit=500)
    assert total == pytest.approx(_axis_sigma(p, axis) ** 2, rel=1e-7)


# --------------------------------------------------------------------------------------
# exact discretisation
# --------------------------------------------------------------------------------------


@pytest.mark.parametrize("dt", [1e-3, 1e-2])
@pytest.mark.parametrize("v", [1.0, 5.0, 25.0])
def test_discrete_stationary_covariance_is_sigma_squared(dt, v):
    model = DrydenWind(W20_LIGHT, dt_s=dt)
    disc = model.discretisation_for(10.0, v)
    p = disc.params
    for axis, s in zip("uvw", DrydenDiscretisation.AXIS_STATES, strict=True):
        ad, qd = disc.ad[s, s], disc.qd[s, s]
        cov = solve_discrete_lyapunov(ad, qd)
        c = disc.c_axes["uvw".index(axis), s]
        assert abs(c @ cov @ c / _axis_sigma(p, axis) ** 2 - 1.0) < 1e-9, axis
        # The state basis is normalised: stationary state covariance I.
        np.testing.assert_allclose(cov, np.eye(cov.shape[0]), atol=1e-9)
    # ld is a square root of the Van Loan covariance, and the blocks do not couple.
    np.testing.assert_allclose(disc.ld @ disc.ld.T, disc.qd, rtol=0, atol=1e-15)
    assert np.count_nonzero(disc.ad[0, 1:]) == 0 and np.count_nonzero(disc.ad[1:3, 3:]) == 0


@pytest.mark.parametrize("dt", [1e-3, 1e-2])
@pytest.mark.parametrize("axis", ["u", "v", "w"])
def test_discrete_autocovariance_equals_continuous(dt, axis):
    # Exact discretisation: the sampled process has the continuous autocovariance
    # R(tau) = int_0^inf Phi(omega) cos(omega tau) d omega at every lag, for any dt.
    model = DrydenWind(W20_LIGHT, altitude_m=10.0, airspeed_m_s=5.0, dt_s=dt)
    disc = model.discretisation
    i = "uvw".index(axis)
    s = DrydenDiscretisation.AXIS_STATES[i]
    c, ad = disc.c_axes[i, s], disc.ad[s, s]
    psd = _axis_psd(disc.params, axis)
    for lag_s in (0.5, 2.0, 10.0):
        k = round(lag_s / dt)
        r_disc = c @ np.linalg.matrix_power(ad, k) @ c  # state covariance is I
        r_cont, _ = integrate.quad(lambda w: float(psd(w)), 0.0, np.inf, weight="cos", wvar=lag_s)
        assert r_disc == pytest.approx(r_cont, rel=1e-6, abs=1e-10), (axis, lag_s)


def test_generate_matches_hot_path_bit_for_bit():
    # 5000 steps cross the noise-buffer refill; the batch and per-call paths must agree.
    n = 5000
    a = DrydenWind(W20_LIGHT, altitude_m=10.0, airspeed_m_s=5.0, dt_s=0.01)
    b = DrydenWind(W20_LIGHT, altitude_m=10.0, airspeed_m_s=5.0, dt_s=0.01)
    a.reset(np.random.default_rng(7))
    b.reset(np.random.default_rng(7))
    batch = a.generate(n)
    calls = np.array([b.wind_ned(k * 0.01, POS10, ZERO3) for k in range(n)])
    assert np.array_equal(batch, calls)


def test_output_held_between_samples_and_independent_of_call_rate():
    dt = 0.01
    fast = DrydenWind(W20_LIGHT, altitude_m=10.0, airspeed_m_s=5.0, dt_s=dt)
    slow = DrydenWind(W20_LIGHT, altitude_m=10.0, airspeed_m_s=5.0, dt_s=dt)
    fast.reset(np.random.default_rng(3))
    slow.reset(np.random.default_rng(3))
    t0 = 2.5  # the grid is anchored at the first call
    at_1khz = {}
    for k in range(2000):
        t = t0 + k * 1e-3
        at_1khz[k] = fast.wind_ned(t, POS10, ZERO3)
    for k in range(0, 2000, 4):  # 250 Hz
        assert np.array_equal(slow.wind_ned(t0 + k * 1e-3, POS10, ZERO3), at_1khz[k])
    # Held: within one internal sample the value does not change.
    for k in range(0, 2000, 10):
        for j in range(1, 10):
            assert at_1khz[k + j] is at_1khz[k]
    assert not np.array_equal(at_1khz[0], at_1khz[10])
    assert not at_1khz[0].flags.writeable


def test_reset_required():
    model = DrydenWind(W20_LIGHT, altitude_m=10.0, airspeed_m_s=5.0)
    with pytest.raises(RuntimeError, match="reset"):
        model.wind_ned(0.0, POS10, ZERO3)


# --------------------------------------------------------------------------------------
# long seeded sample: variance and Welch PSD
# --------------------------------------------------------------------------------------


def _long_sample_stats(dt, h, v, duration_s, nperseg, chunk, seed):
    """Per-axis variance and Welch PSD (per rad/s) of a long sample from the model's own
    discretisation and compiled kernel (DrydenWind.generate), generated chunk by chunk."""
    model = DrydenWind(W20_LIGHT, altitude_m=h, airspeed_m_s=v, dt_s=dt, direction_from_deg=180.0)
    # From the south: u = north, v = east, w = down, so NED columns are the (u, v, w) axes.
    np.testing.assert_allclose(model.discretisation.c_ned, model.discretisation.c_axes, atol=1e-15)
    model.reset(np.random.default_rng(seed))
    n_total = round(duration_s / dt)
    sumsq = np.zeros(3)
    psd_sum = None
    n_chunks = n_total // chunk
    for _ in range(n_chunks):
        y = model.generate(chunk)
        sumsq += np.einsum("ij,ij->j", y, y)
        f, s = signal.welch(y, fs=1.0 / dt, nperseg=nperseg, detrend=False, axis=0)
        psd_sum = s if psd_sum is None else psd_sum + s
    var = sumsq / (n_chunks * chunk)  # the mean is known to be zero
    phi = psd_sum / n_chunks / (2.0 * math.pi)  # one-sided per Hz -> per rad/s
    return model.params, var, f, phi


def _band_errors(params, f, phi, f_lo=0.01, f_hi=5.0, bands=14):
    """Worst relative error of band-averaged Welch vs analytic PSD, per axis."""
    edges = np.geomspace(f_lo, f_hi, bands + 1)
    worst = {}
    for i, axis in enumerate("uvw"):
        errs = []
        for lo, hi in itertools.pairwise(edges):
            m = (f >= lo) & (f < hi)
            assert m.sum() >= 2, (lo, hi)
            est = phi[m, i].mean()
            ana = _axis_psd(params, axis)(2.0 * math.pi * f[m]).mean()
            errs.append(est / ana - 1.0)
        worst[axis] = max(errs, key=abs)
    return worst


# dt = 10 ms: the check-value operating point (h 10 m, V 5 m/s). tau_u = L_u / V = 13.5 s,
# so the relative standard error of the u variance is sqrt(2 tau_u / T): 1.6 % at 1e5 s
# (3.7 % at 2e4 s would leave the 5 % bound at 1.4 sigma).
# dt = 1 ms: 2e4 s is all the 20 s budget allows; V = 25 m/s (tau_u = 2.7 s, 1.6 %).
LONG_CASES = [
    pytest.param(0.01, 10.0, 5.0, 100_000.0, 100_000, 1_000_000, id="dt10ms-V5"),
    pytest.param(0.001, 10.0, 25.0, 20_000.0, 500_000, 2_000_000, id="dt1ms-V25"),
]


@pytest.mark.slow
@pytest.mark.parametrize("dt, h, v, duration_s, nperseg, chunk", LONG_CASES)
def test_long_sample_variance_and_psd(dt, h, v, duration_s, nperseg, chunk):
    params, var, f, phi = _long_sample_stats(dt, h, v, duration_s, nperseg, chunk, seed=2024)
    for i, axis in enumerate("uvw"):
        sigma2 = _axis_sigma(params, axis) ** 2
        assert abs(var[i] / sigma2 - 1.0) < 0.05, (axis, var[i], sigma2)
    worst = _band_errors(params, f, phi)
    for axis, err in worst.items():
        assert abs(err) < 0.25, (axis, err)


# --------------------------------------------------------------------------------------
# determinism and layering
# --------------------------------------------------------------------------------------


def _sample(model: WindModel, seed: int, n: int = 400, dt: float = 0.01) -> np.ndarray:
    model.reset(np.random.default_rng(seed))
    return np.array([model.wind_ned(k * dt, POS10, ZERO3) for k in range(n)])


def test_same_seed_same_wind_different_seed_different():
    def make():
        return load_wind(REPO / "configs" / "wind" / "light_dryden.toml")

    a, b, c = _sample(make(), 11), _sample(make(), 11), _sample(make(), 12)
    assert np.array_equal(a, b)
    assert not np.allclose(a, c)
    # A fresh reset of the same object with the same seed repeats the wind too.
    m = make()
    assert np.array_equal(_sample(m, 11), _sample(m, 11))


def test_adding_a_gust_layer_does_not_change_dryden_samples():
    dryden = {"w20_m_s": W20_LIGHT, "altitude_m": 10.0, "airspeed_m_s": 5.0}
    gust = {"t_start_s": 1.5, "peak_m_s": 2.7989, "direction_ned": [1.0, 0.0, 0.0]}
    plain = build_wind({"dryden": dryden})
    gusty = build_wind({"dryden": dryden, "gusts": [{**gust, "rise_time_s": 1.4}]})
    plain.reset(np.random.default_rng(5))
    gusty.reset(np.random.default_rng(5))
    g = gusty.layers["gust[0]"]
    for k in range(600):
        t = k * 0.01
        a = plain.wind_ned(t, POS10, ZERO3)
        b = gusty.wind_ned(t, POS10, ZERO3)
        # The Dryden layer's own (held) output is identical bit for bit.
        d_plain = plain.layers["dryden"].wind_ned(t, POS10, ZERO3)
        d_gusty = gusty.layers["dryden"].wind_ned(t, POS10, ZERO3)
        assert np.array_equal(d_plain, d_gusty)
        np.testing.assert_allclose(b - a, g.wind_ned(t, POS10, ZERO3), atol=1e-12)
        if t <= 1.5:
            assert np.array_equal(a, b)
    # Reordering / prepending layers does not change a named layer's stream either.
    seq_a = WindSum([DrydenWind(W20_LIGHT, altitude_m=10.0, airspeed_m_s=5.0)])
    seq_b = WindSum(
        [
            OneMinusCosineGust(0.0, 1.0, [0, 0, 1], 1.0),
            DrydenWind(W20_LIGHT, altitude_m=10.0, airspeed_m_s=5.0),
        ]
    )
    sa, sb = _sample(seq_a, 9), _sample(seq_b, 9)
    np.testing.assert_array_equal(sa[300:], sb[300:])  # after the gust has ended


def test_layers_get_independent_streams():
    two = WindSum(
        {
            "a": DrydenWind(W20_LIGHT, altitude_m=10.0, airspeed_m_s=5.0),
            "b": DrydenWind(W20_LIGHT, altitude_m=10.0, airspeed_m_s=5.0),
        }
    )
    two.reset(np.random.default_rng(1))
    ya = two.layers["a"].generate(200_000)
    yb = two.layers["b"].generate(200_000)
    corr = np.corrcoef(ya[:, 2], yb[:, 2])[0, 1]  # w: ~1 s correlation time, 2000 s sample
    assert abs(corr) < 0.15


# --------------------------------------------------------------------------------------
# follow-the-vehicle modes
# --------------------------------------------------------------------------------------


def test_altitude_follow_buckets_and_cache():
    model = DrydenWind(W20_LIGHT, airspeed_m_s=5.0, dt_s=0.01)
    with pytest.raises(RuntimeError):
        model.stats()
    model.reset(np.random.default_rng(0))
    model.wind_ned(0.0, np.array([0.0, 0.0, -10.1]), ZERO3)
    first = model.discretisation
    assert model.stats()["altitude_m"] == 10.0
    model.wind_ned(0.01, np.array([0.0, 0.0, -10.2]), ZERO3)  # same 0.5 m bucket
    assert model.discretisation is first
    model.wind_ned(0.02, np.array([0.0, 0.0, -20.0]), ZERO3)
    assert model.stats()["altitude_m"] == 20.0
    assert model.stats()["w"]["L_m"] == pytest.approx(10.0)
    model.wind_ned(0.03, np.array([0.0, 0.0, -9.9]), ZERO3)  # back: cached object reused
    assert model.discretisation is first
    model.wind_ned(0.04, np.array([0.0, 0.0, 0.0]), ZERO3)  # on the ground: clipped
    assert model.stats()["altitude_m"] == pytest.approx(3.048)


def test_relative_airspeed_mode():
    mean = SteadyWind(6.0, 270.0)  # blowing towards +east at 6 m/s
    model = DrydenWind(W20_LIGHT, altitude_m=10.0, dt_s=0.01, mean_wind=mean)
    assert model.direction_from_deg == 270.0
    model.reset(np.random.default_rng(0))
    model.wind_ned(0.0, POS10, ZERO3)  # hovering: V = |0 - U_mean| = 6 m/s
    assert model.stats()["airspeed_m_s"] == pytest.approx(6.0, rel=0.026)
    model.wind_ned(0.01, POS10, np.array([0.0, 6.0, 0.0]))  # drifting with the wind: floor
    assert model.stats()["airspeed_m_s"] == pytest.approx(1.0, rel=0.026)
    model.wind_ned(0.02, POS10, np.array([0.0, -9.0, 0.0]))  # flying into it: 15 m/s
    assert model.stats()["airspeed_m_s"] == pytest.approx(15.0, rel=0.026)
    # u axis along the mean wind (towards east), w down.
    disc = model.discretisation
    np.testing.assert_allclose(disc.c_ned[:, 0] / disc.c_axes[0, 0], [0.0, 1.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(disc.c_ned[2], disc.c_axes[2], atol=1e-15)


def test_every_bucket_preserves_the_stationary_state():
    # The state basis has stationary covariance I at every (h, V): ad ad^T + qd = I. So a
    # state carried across a bucket switch is already stationary for the new bucket and the
    # output variance stays sigma^2 exactly (no transient), and |c_axes row| = sigma.
    model = DrydenWind(W20_LIGHT, dt_s=0.01)
    for h in (3.048, 10.0, 80.0):
        for v in (1.0, 5.0, 30.0):
            disc = model.discretisation_for(h, v)
            np.testing.assert_allclose(disc.ad @ disc.ad.T + disc.qd, np.eye(5), atol=1e-12)
            p = disc.params
            sig = [p.sigma_u_m_s, p.sigma_v_m_s, p.sigma_w_m_s]
            np.testing.assert_allclose(np.linalg.norm(disc.c_axes, axis=1), sig, rtol=1e-12)


# --------------------------------------------------------------------------------------
# discrete gust and steady wind
# --------------------------------------------------------------------------------------


def test_one_minus_cosine_gust_full_shape():
    g = OneMinusCosineGust(1.5, 2.7989, [1.0, 0.0, 0.0], 1.4)
    assert g.t_peak_s == 1.5 + 1.4
    assert np.array_equal(g.wind_ned(g.t_peak_s, POS10, ZERO3), [2.7989, 0.0, 0.0])
    for t in (0.0, 1.0, 1.5):
        assert np.array_equal(g.wind_ned(t, POS10, ZERO3), ZERO3)
    for t in (1.5 + 2.8, 10.0):
        assert np.array_equal(g.wind_ned(t, POS10, ZERO3), ZERO3)
    # Half-way up: v_m / 2; symmetric about the peak; the peak is the maximum.
    assert g.magnitude(1.5 + 0.7) == pytest.approx(2.7989 / 2, rel=1e-12)
    assert g.magnitude(2.9 - 0.3) == pytest.approx(g.magnitude(2.9 + 0.3), rel=1e-12)
    ts = np.linspace(0.0, 6.0, 6001)
    mags = [g.magnitude(t) for t in ts]
    assert max(mags) <= 2.7989
    assert ts[int(np.argmax(mags))] == pytest.approx(2.9, abs=1e-9)


def test_one_minus_cosine_gust_rise_hold_and_direction():
    g = OneMinusCosineGust(0.0, 3.0, [0.0, 3.0, -4.0], 2.0, shape="rise_hold")
    np.testing.assert_allclose(g.unit_ned, [0.0, 0.6, -0.8])
    np.testing.assert_allclose(g.wind_ned(2.0, POS10, ZERO3), [0.0, 1.8, -2.4])
    np.testing.assert_allclose(g.wind_ned(100.0, POS10, ZERO3), [0.0, 1.8, -2.4])
    assert np.linalg.norm(g.wind_ned(1.0, POS10, ZERO3)) == pytest.approx(1.5)
    with pytest.raises(ValueError):
        OneMinusCosineGust(0.0, 1.0, [0.0, 0.0, 0.0], 1.0)


def test_steady_wind_direction_and_shear():
    flat = SteadyWind(3.0, 270.0)  # from the west -> towards +east
    np.testing.assert_allclose(flat.wind_ned(0.0, POS10, ZERO3), [0.0, 3.0, 0.0], atol=1e-15)
    np.testing.assert_allclose(SteadyWind(2.0, 0.0).mean_ned(5.0), [-2.0, 0.0, 0.0], atol=1e-15)
    sheared = SteadyWind(W20_LIGHT, 270.0, shear=True, z0_m=0.15)
    at_20ft = sheared.wind_ned(0.0, np.array([0.0, 0.0, -H20_M]), ZERO3)
    assert H20_M == 6.096
    assert np.linalg.norm(at_20ft) == pytest.approx(W20_LIGHT, rel=1e-12)
    # Log law: u(h) = W20 ln(h / z0) / ln(6.096 / z0).
    want = W20_LIGHT * math.log(10.0 / 0.15) / math.log(6.096 / 0.15)
    assert sheared.speed_at(10.0) == pytest.approx(want, rel=1e-12)
    # Floored near the ground: positive, finite, constant below the floor.
    assert sheared.speed_at(0.0) == sheared.speed_at(-5.0) == sheared.speed_at(1.0) > 0.0


# --------------------------------------------------------------------------------------
# config
# --------------------------------------------------------------------------------------

BRIEF_TABLE = {
    "steady": {"w20_m_s": 3.0, "direction_from_deg": 270.0, "shear": True},
    "dryden": {"w20_m_s": 7.71666, "altitude_m": 10.0, "airspeed_m_s": 5.0, "dt_s": 0.01},
    "gusts": [
        {"t_start_s": 1.5, "peak_m_s": 2.7989, "direction_ned": [1.0, 0.0, 0.0], "rise_time_s": 1.4}
    ],
}


def test_build_wind_from_table():
    wind = build_wind(BRIEF_TABLE)
    assert isinstance(wind, WindModel)
    assert list(wind.layers) == ["steady", "dryden", "gust[0]"]
    dryden = wind.layers["dryden"]
    assert dryden.mean_wind is wind.layers["steady"]
    assert dryden.direction_from_deg == 270.0
    wind.reset(np.random.default_rng(0))
    assert wind.wind_ned(0.0, POS10, ZERO3).shape == (3,)


def test_config_files_load():
    calm = load_wind(REPO / "configs" / "wind" / "calm.toml")
    calm.reset(np.random.default_rng(0))
    assert np.array_equal(calm.wind_ned(3.0, POS10, ZERO3), ZERO3)
    light = load_wind(REPO / "configs" / "wind" / "light_dryden.toml")
    d = light.layers["dryden"]
    assert d.w20_m_s == W20_LIGHT and d.altitude_m is None
    light.reset(np.random.default_rng(0))
    light.wind_ned(0.0, POS10, ZERO3)
    assert d.stats()["w"]["sigma_m_s"] == pytest.approx(CHECK["sigma_w_m_s"], rel=1e-4)


@pytest.mark.parametrize(
    "table, key",
    [
        ({"dryden": {"w20_m_s": 5.0, "altitude": 10.0}}, "unknown key 'dryden.altitude'"),
        ({"breeze": {}}, "unknown key 'breeze'"),
        ({"dryden": {"w20_m_s": -1.0}}, "w20_m_s"),
        ({"steady": {"w20_m_s": -1.0, "direction_from_deg": 0.0}}, "steady.w20_m_s"),
        ({"dryden": {"w20_m_s": 5.0, "dt_s": 0.0}}, "dryden.dt_s"),
        ({"dryden": {"w20_m_s": 5.0, "altitude_m": -2.0}}, "dryden.altitude_m"),
        ({"gusts": [{**BRIEF_TABLE["gusts"][0], "rise_time_s": 0.0}]}, "gusts[0].rise_time_s"),
        ({"gusts": [{**BRIEF_TABLE["gusts"][0], "direction_ned": [1.0, 0.0]}]}, "direction_ned"),
        ({"steady": {"w20_m_s": 1.0, "direction_from_deg": 0.0, "z0_m": 2.0}}, "shear_floor_m"),
    ],
)
def test_config_validation_names_the_key(table, key):
    with pytest.raises(ConfigError, match=re.escape(key)):
        build_wind(table)


def test_load_wind_error_names_file(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[dryden]\nw20_m_s = 5.0\ndt_s = 0.0\n")
    with pytest.raises(ConfigError, match=r"bad\.toml.*dryden\.dt_s"):
        load_wind(bad)


def test_wind_sum_reuses_its_sum_only_while_every_layer_holds():
    # Dryden held between its 10 ms samples, gusts inside / outside their windows: the
    # returned sum equals adding the layers afresh bit for bit, and it is the same
    # (read-only) object exactly while no layer changed.
    wind = build_wind(
        {
            "dryden": {"w20_m_s": 3.0, "altitude_m": 10.0, "airspeed_m_s": 2.0, "dt_s": 0.01},
            "gusts": [
                {"t_start_s": 0.1, "peak_m_s": 2.0, "direction_ned": [1, 0, 0], "rise_time_s": 0.1}
            ],
        }
    )
    wind.reset(np.random.default_rng(3))
    layers = list(wind.layers.values())
    pos, vel = np.array([0.0, 0.0, -10.0]), np.zeros(3)
    prev = None
    prev_parts = None
    for k in range(150):
        t = k * 0.004
        out = wind.wind_ned(t, pos, vel)
        parts = [layer.wind_ned(t, pos, vel) for layer in layers]  # held: same objects
        expect = parts[0] + parts[1]
        assert out.tobytes() == expect.tobytes(), t
        assert not out.flags.writeable
        if prev_parts is not None and all(a is b for a, b in zip(parts, prev_parts, strict=True)):
            assert out is prev
        prev, prev_parts = out, parts
