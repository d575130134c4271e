"""Identification excitation: doublet / chirp schedule, application, validation."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from hmmpc_common.configschema import from_table
from hmmpc_offboard.errors import ConfigError
from hmmpc_offboard.excitation import Excitation, ExcitationSpec
from hmmpc_offboard.runtime.missions import load_mission
from hmmpc_offboard.types import RateSetpoint

ROOT = Path(__file__).resolve().parents[3]


def _spec(**kw: object) -> ExcitationSpec:
    return from_table(ExcitationSpec, kw)


def test_doublet_schedule_and_replacement() -> None:
    exc = Excitation(_spec(axes=["roll", "yaw"], amplitude_rad_s=[1.0, 0.5], hold_s=0.2,
                           start_s=2.0, spacing_s=1.0, repeats=2))  # fmt: skip
    starts = [p.t0_s for p in exc.pulses]
    assert starts == pytest.approx([2.0, 3.4, 4.8, 6.2])
    assert [p.axis for p in exc.pulses] == [0, 0, 2, 2]
    assert exc.end_s == pytest.approx(6.6)
    base = RateSetpoint(np.array([0.3, -0.2, 0.1]), 9.0)
    out, ax = exc.apply(base, 2.1)
    assert ax == 0 and out.omega_frd.tolist() == [1.0, -0.2, 0.1] and out.thrust_n == 9.0
    out, ax = exc.apply(base, 2.3)
    assert ax == 0 and out.omega_frd[0] == -1.0
    out, ax = exc.apply(base, 4.9)
    assert ax == 2 and out.omega_frd.tolist() == [0.3, -0.2, 0.5]
    out, ax = exc.apply(base, 2.5)  # between pulses: the controller's setpoint untouched
    assert ax == -1 and out is base


def test_chirp_is_added_and_sweeps_up() -> None:
    exc = Excitation(_spec(kind="chirp", axes=["pitch"], amplitude_rad_s=[0.5], f0_hz=1.0,
                           f1_hz=4.0, chirp_s=4.0, start_s=0.0, repeats=1))  # fmt: skip
    base = RateSetpoint(np.array([0.0, 0.2, 0.0]), 5.0)
    t = np.arange(0.0, 4.0, 0.001)
    v = np.array([exc.apply(base, float(x))[0].omega_frd[1] - 0.2 for x in t])
    assert np.max(np.abs(v)) == pytest.approx(0.5, abs=1e-3)
    crossings = np.where(np.diff(np.sign(v)) != 0)[0]
    early = np.sum(crossings < 1000)  # first second: ~1 Hz, ~2 zero crossings
    late = np.sum(crossings >= 3000)  # last second: ~3-4 Hz
    assert early <= 3 and late >= 6


@pytest.mark.parametrize(
    ("kw", "needle"),
    [
        ({"hold_s": 0.5, "amplitude_rad_s": [2.0, 1.0, 1.0]}, "at most 0.6 rad"),
        ({"amplitude_rad_s": [1.0, 1.0]}, "one value per entry"),
        ({"axes": ["roll", "spin"]}, r"axes\[1\] = .spin."),
        ({"kind": "chirp", "f0_hz": 5.0, "f1_hz": 2.0}, "f1_hz"),
        ({"amplitude_rad_s": [9.0, 1.0, 1.0]}, "amplitude_rad_s"),
    ],
)
def test_bad_specs_name_the_key(kw: dict[str, object], needle: str) -> None:
    with pytest.raises(ConfigError, match=needle):
        _spec(**kw)


def test_mission_file_excitation_must_fit_its_duration(tmp_path: Path) -> None:
    m = load_mission(ROOT / "configs/missions/rate_steps.toml")
    assert m.excitation is not None and m.excitation.end_s <= m.duration_s
    bad = tmp_path / "short.toml"
    bad.write_text('kind = "hover"\nduration_s = 5.0\n[excitation]\nstart_s = 4.0\n')
    with pytest.raises(ConfigError, match="after its duration_s"):
        load_mission(bad)
