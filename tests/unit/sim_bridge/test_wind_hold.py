"""`hold_until_s` (`WindModel`): a layer that promises to hold really returns the same array,
and `WindSum`, which skips the held layers, sums bit for bit like calling every layer."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sim_bridge.wind import DrydenWind, OneMinusCosineGust, SteadyWind, WindSum


def _layers() -> dict[str, object]:
    mean = SteadyWind(5.0, 30.0)
    return {
        "steady": mean,
        "sheared": SteadyWind(5.0, 30.0, shear=True),
        "dryden_fixed": DrydenWind(5.0, altitude_m=10.0, airspeed_m_s=3.0, dt_s=0.01),
        "dryden_follow": DrydenWind(5.0, dt_s=0.01, mean_wind=mean),
        "gust": OneMinusCosineGust(0.3, 3.0, (1.0, 0.0, 0.0), 0.1),
        "gust_hold": OneMinusCosineGust(0.5, 2.0, (0.0, 1.0, 0.0), 0.05, shape="rise_hold"),
    }


def _states(k: int) -> tuple[np.ndarray, np.ndarray]:
    # A vehicle that moves, so the follow-mode Dryden changes operating point.
    pos = np.array([0.1 * k, 0.0, -2.0 - 0.05 * k])
    vel = np.array([0.5 + 0.01 * k, 0.2, -0.3])
    return pos, vel


@pytest.mark.parametrize("name", list(_layers()))
def test_a_layer_returns_the_same_array_while_it_holds(name: str) -> None:
    layer = _layers()[name]
    layer.reset(np.random.default_rng(3))  # type: ignore[attr-defined]
    held = 0
    prev, until = None, -math.inf
    for k in range(400):
        t = k * 0.004
        pos, vel = _states(k)
        w = layer.wind_ned(t, pos, vel)  # type: ignore[attr-defined]
        assert not w.flags.writeable
        if t < until:
            assert w is prev
            held += 1
        prev, until = w, layer.hold_until_s  # type: ignore[attr-defined]
    if name != "sheared":  # the sheared mean follows the altitude: never promises
        assert held > 100


def test_the_sum_equals_calling_every_layer() -> None:
    skipping, fresh = WindSum(_layers()), _layers()
    skipping.reset(np.random.default_rng(7))
    # The same per-layer streams as WindSum.reset derives (name-keyed children).
    WindSum(fresh).reset(np.random.default_rng(7))
    for k in range(1000):
        t = k * 0.004
        pos, vel = _states(k)
        got = skipping.wind_ned(t, pos, vel)
        parts = [layer.wind_ned(t, pos, vel) for layer in fresh.values()]  # type: ignore[attr-defined]
        want = parts[0]
        for p in parts[1:]:
            want = want + p
        assert np.array_equal(got, want), k


def test_a_layer_without_the_attribute_is_always_called() -> None:
    class Ramp:
        def reset(self, rng: np.random.Generator) -> None:
            pass

        def wind_ned(self, t_s: float, pos_ned: np.ndarray, vel_ned: np.ndarray) -> np.ndarray:
            out = np.array([t_s, 0.0, 0.0])
            out.flags.writeable = False
            return out

    s = WindSum({"ramp": Ramp(), "gust": OneMinusCosineGust(5.0, 1.0, (1, 0, 0), 1.0)})
    s.reset(np.random.default_rng(0))
    for k in range(10):
        assert s.wind_ned(0.1 * k, np.zeros(3), np.zeros(3))[0] == 0.1 * k
