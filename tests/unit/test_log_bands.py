"""`hmmpc_offboard.realsitl.bands` (`benchmarks/log_bands.py`) on synthetic flight logs: a
sine's power lands in its band, and a velocity that is its position's rate shows nothing in
their difference, while an independent position noise does."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from hmmpc_offboard.realsitl import bands as lb
from hmmpc_offboard.runtime.flightlog import FlightLog
from hmmpc_offboard.runtime.supervisor import LOG_COLUMNS


def _log(path: Path, fs: float, n: int, omega_y, pos_n, vel_n, jitter_s: float = 0.0) -> Path:
    rng = np.random.default_rng(1)
    with FlightLog(path, LOG_COLUMNS) as log:
        for i in range(n):
            t = 50.0 + i / fs + (rng.uniform(-jitter_s, jitter_s) if jitter_s else 0.0)
            log.append({"t_s": t, "phase": 6, "omega_y_rad_s": omega_y(t),
                        "pos_n_m": pos_n(t), "vel_n_m_s": vel_n(t)})  # fmt: skip
    return path


def test_a_sine_lands_in_its_band_with_half_its_amplitude_squared(tmp_path: Path) -> None:
    a, f = 0.02, 0.45
    path = _log(tmp_path / "s.csv", 100.0, 6000, lambda t: a * math.sin(2 * math.pi * f * t),
                lambda t: 0.0, lambda t: 0.0, jitter_s=0.002)  # fmt: skip
    rows = lb.mission_rows(path)
    bands, var = lb.band_powers(rows["t_s"], rows["omega_y_rad_s"])
    k = lb.BANDS_HZ.index(0.3)  # the 0.3-0.6 Hz band
    assert bands[k] == pytest.approx(a * a / 2, rel=0.05)
    assert sum(bands) - bands[k] < 0.05 * bands[k]
    assert var == pytest.approx(a * a / 2, rel=0.05)


def test_consistency_sees_position_noise_the_velocity_does_not_carry(tmp_path: Path) -> None:
    w = 2 * math.pi * 0.2
    motion = (lambda t: 0.3 * math.sin(w * t), lambda t: 0.3 * w * math.cos(w * t))
    clean = _log(tmp_path / "c.csv", 50.0, 3000, lambda t: 0.0, *motion)
    noise = lambda t: 0.01 * math.sin(2 * math.pi * 1.5 * t)  # noqa: E731
    noisy = _log(tmp_path / "n.csv", 50.0, 3000, lambda t: 0.0,
                 lambda t: motion[0](t) + noise(t), motion[1])  # fmt: skip
    for path, expect_noise in ((clean, False), (noisy, True)):
        r = lb.mission_rows(path)
        out = lb.consistency_bands(r["t_s"], r["pos_n_m"], r["vel_n_m_s"])
        k = lb.BANDS_HZ.index(1.0)  # 1-2 Hz
        diff = out["vel - d(pos)/dt"][k]
        rate = (0.01 * 2 * math.pi * 1.5) ** 2 / 2
        if expect_noise:
            assert diff == pytest.approx(rate, rel=0.1)
        else:
            assert diff < 0.01 * rate
        assert out["vel"][k] < 0.01 * rate  # the velocity has no 1.5 Hz in either


def test_the_report_prints_a_table(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = _log(tmp_path / "s.csv", 100.0, 3000, lambda t: 0.01 * math.sin(t), lambda t: 0.0,
                lambda t: 0.0)  # fmt: skip
    assert lb.report([path], ("omega_y_rad_s",)) == 0
    assert "omega_y_rad_s" in capsys.readouterr().out
    assert lb.report([path], consistency="n") == 0
    assert "vel - d(pos)/dt" in capsys.readouterr().out
