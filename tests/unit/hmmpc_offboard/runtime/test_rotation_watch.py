"""`runtime.response.RotationWatch`: body-rate commands the vehicle does not follow.

The case it was built for (real PX4 firmware on the bridge's physics, 20 ms extra IMU delay,
`docs/px4-hil.md`): after a fall back to the ground EKF2 reported -0.34 rad of pitch while
the vehicle sat level, and the angle loop held the 3.84 rad/s pitch-rate limit, measured
rate ~0.003 rad/s, for 3 s until the geofence tripped.
"""

from __future__ import annotations

import math

import pytest

from hmmpc_offboard.errors import ConfigError
from hmmpc_offboard.runtime.config import load_runner_config
from hmmpc_offboard.runtime.response import RotationWatch

DT = 0.01


def _run(watch: RotationWatch, cmd, omega, seconds: float, t0: float = 0.0):
    """Feed constant (or callable-of-t) command and rate; returns (t, reason) of the first
    report or None."""
    for k in range(round(seconds / DT)):
        t = t0 + k * DT
        c = cmd(t) if callable(cmd) else cmd
        w = omega(t) if callable(omega) else omega
        why = watch.update(t, c, w)
        if why is not None:
            return t, why
    return None


def test_a_held_pitch_rate_the_vehicle_does_not_follow_is_reported_after_hold_s() -> None:
    watch = RotationWatch(1.5, 1.0)
    got = _run(watch, (0.3, 3.84, -0.02), (0.001, 0.003, -0.001), 3.0)
    assert got is not None
    t, why = got
    assert 1.0 <= t < 1.0 + 2 * DT
    assert "pitch" in why and "+3.84" in why


def test_a_vehicle_that_rotates_is_never_reported() -> None:
    # Saturated but answered (a fifth of the command or more): an aggressive manoeuvre.
    watch = RotationWatch(1.5, 1.0)
    assert _run(watch, (3.84, 0.0, 0.0), (0.9, 0.0, 0.0), 5.0) is None


def test_small_commands_and_doublets_are_not_reports() -> None:
    watch = RotationWatch(1.5, 1.0)
    assert _run(watch, (1.2, -1.0, 0.5), (0.0, 0.0, 0.0), 5.0) is None  # below the threshold
    # A +-2 rad/s doublet every 0.6 s on an unanswering axis: each sign is a new stretch.
    doublet = lambda t: (2.0 if (t % 1.2) < 0.6 else -2.0, 0.0, 0.0)  # noqa: E731
    assert _run(watch, doublet, (0.0, 0.0, 0.0), 5.0) is None


def test_an_answer_or_a_non_finite_sample_ends_the_stretch() -> None:
    watch = RotationWatch(1.5, 1.0)
    omega = lambda t: (1.0 if 0.8 <= t < 0.85 else 0.0, 0.0, 0.0)  # noqa: E731
    got = _run(watch, (2.0, 0.0, 0.0), omega, 3.0)
    assert got is not None and got[0] >= 1.85 - DT  # restarted at 0.85 s
    watch.reset()
    omega_nan = lambda t: (math.nan if 0.5 <= t < 0.51 else 0.0, 0.0, 0.0)  # noqa: E731
    got = _run(watch, (2.0, 0.0, 0.0), omega_nan, 3.0)
    assert got is not None and got[0] >= 1.51 - DT


def test_bad_arguments_are_refused() -> None:
    with pytest.raises(ValueError, match="min_rate_rad_s > 0"):
        RotationWatch(0.0, 1.0)
    with pytest.raises(ValueError, match="answer_frac"):
        RotationWatch(1.5, 1.0, answer_frac=1.0)


def test_the_config_keys_are_range_checked(tmp_path) -> None:
    f = tmp_path / "c.toml"
    f.write_text("[runner.failsafe]\nunresponsive_s = 0.0\n")
    with pytest.raises(ConfigError, match="unresponsive_s"):
        load_runner_config(f)
    f.write_text("[runner.failsafe]\nunresponsive_rate_rad_s = 2.5\nunresponsive_s = 0.5\n")
    fs = load_runner_config(f).failsafe
    assert (fs.unresponsive_rate_rad_s, fs.unresponsive_s) == (2.5, 0.5)
