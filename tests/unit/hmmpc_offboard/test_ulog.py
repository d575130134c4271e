"""`hmmpc identify FILE.ulg`: PX4's own log of a real SIH flight (tests/data/README.md) read
as hmmpc flight-log columns, identified like our CSV log, and a clear error when a topic the
mapping needs is not in the file."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from pyulog import ULog

from hmmpc_offboard import ulog_extract
from hmmpc_offboard.cli import main
from hmmpc_offboard.errors import ConfigError
from hmmpc_offboard.identify import MASK_RATES_THRUST, identify
from hmmpc_offboard.ulog import NAV_STATE_OFFBOARD, columns_from_topics, read_ulog

DATA = Path(__file__).resolve().parents[2] / "data" / "px4_sih_hover_limit_cycle.ulg"


@pytest.fixture(scope="module")
def cols() -> dict[str, np.ndarray]:
    return read_ulog(DATA)


def test_the_fixture_is_small():
    assert DATA.stat().st_size <= 400_000


def test_the_columns_are_those_identify_reads_with_sane_values(cols):
    flying = (cols["phase"] == 6) & (cols["sp_type_mask"] == MASK_RATES_THRUST)
    assert flying.sum() >= 1000  # ~22 s of 50 Hz setpoints, all in OFFBOARD rate control
    t = cols["t_s"]
    assert np.all(np.diff(t) > 0)
    assert 0.015 <= np.median(np.diff(t)) <= 0.025  # the logger's ~50 Hz of the setpoint
    for ax in "xyz":
        sp, w = cols[f"sp_rate_{ax}_rad_s"][flying], cols[f"omega_{ax}_rad_s"][flying]
        assert np.all(np.isfinite(sp))
        # NaN only where no measurement was published yet: the extract's first setpoint
        # (the one before its window) may predate the first body-rate sample it kept.
        assert np.all(np.isfinite(w[1:]))
        assert np.nanmax(np.abs(w)) < 2 * np.pi  # a hover: well below PX4's rate limits
        assert np.max(np.abs(sp)) < 2 * np.pi
    # The roll limit cycle is there: measured roll rate tracks the setpoint's size.
    assert 0.05 < np.nanstd(cols["omega_x_rad_s"][flying]) < 1.0
    thrust = cols["sp_thrust"][flying]
    assert np.all((thrust > 0.2) & (thrust < 0.9))  # normalised, upward (PX4 sends -z)
    speed = np.sqrt(sum(cols[f"vel_{a}_m_s"][flying] ** 2 for a in "ned"))
    assert np.nanmax(speed) < 2.0
    assert np.nanmax(np.abs(cols["roll_rad"][flying])) < 0.5


def test_identify_finds_the_real_rate_loop_in_the_ulog(cols):
    ident = identify(cols)
    roll, pitch, yaw = ident.axes
    for axis in (roll, pitch):
        assert axis.trusted, axis
        # What the full ULogs of these flights give (40-60 ms, 25-65 ms) and what the CSV
        # log of the same campaign gave (tests/data/README.md: 40-90 ms, 20-70 ms).
        assert 0.04 <= round(axis.delay_s, 4) <= 0.09, axis
        assert 0.02 <= axis.tau_s <= 0.07, axis
    assert yaw.delay_s >= 0.1, yaw
    assert ident.hover_thrust == pytest.approx(0.49, abs=0.02)


def test_rows_outside_offboard_rate_control_are_not_kept():
    base = {"timestamp": np.array([0, 1_000_000]), "nav_state": np.array([4, NAV_STATE_OFFBOARD])}
    n = 6
    t = np.arange(n) * 400_000  # 0 .. 2 s
    topics = {
        "vehicle_rates_setpoint": {
            "timestamp": t,
            "roll": np.zeros(n),
            "pitch": np.zeros(n),
            "yaw": np.zeros(n),
            "thrust_body[2]": np.full(n, -0.5),
        },
        "vehicle_angular_velocity": {
            "timestamp": t - 1,
            **{f"xyz[{i}]": np.arange(n) * 0.1 for i in range(3)},
        },
        "vehicle_status": base,
        "vehicle_control_mode": {
            "timestamp": np.array([0, 1_500_000]),
            "flag_control_rates_enabled": np.array([1, 1]),
            "flag_control_attitude_enabled": np.array([1, 0]),
        },
        "vehicle_land_detected": {"timestamp": np.array([200_000]), "landed": np.array([0])},
    }
    c = columns_from_topics(topics)
    # t = 0, 0.4, 0.8, 1.2, 1.6, 2.0 s: OFFBOARD from 1.0 s, rate-only from 1.5 s.
    assert c["phase"].tolist() == [0, 0, 0, 6, 6, 6]
    assert c["sp_type_mask"].tolist() == [7, 7, 7, 7, 128, 128]
    assert c["sp_thrust"].tolist() == [0.5] * n
    assert np.allclose(c["omega_x_rad_s"], np.arange(n) * 0.1)  # the sample just before
    assert np.all(np.isnan(c["roll_rad"]))  # no vehicle_attitude: no hover thrust, no error


def test_a_missing_topic_names_the_file_and_the_topic(tmp_path):
    topics = tuple(t for t in ulog_extract.DEFAULT_TOPICS if t != "vehicle_land_detected")
    blob = ulog_extract.extract(DATA, max_bytes=200_000, start_s=0.0, topics=topics)
    path = tmp_path / "no_land_detector.ulg"
    path.write_bytes(blob)
    with pytest.raises(ConfigError, match=r"no_land_detector\.ulg.*'vehicle_land_detected'"):
        read_ulog(path)


def test_the_extract_is_a_readable_window_within_its_size(tmp_path):
    start_s = float(read_ulog(DATA)["t_s"][0]) + 5.0
    blob = ulog_extract.extract(DATA, max_bytes=150_000, start_s=start_s)
    assert len(blob) <= 150_000
    path = tmp_path / "cut.ulg"
    path.write_bytes(blob)
    ulog = ULog(str(path))
    assert not ulog.file_corruption
    c = read_ulog(path)
    # One seed message before the window, then the window: status known from the first row.
    assert c["t_s"][0] < start_s <= c["t_s"][1]
    assert c["phase"][1] == 6 and c["sp_type_mask"][1] == MASK_RATES_THRUST


def test_the_cli_dispatches_a_ulg_file(capsys, tmp_path):
    out = tmp_path / "angle.toml"
    assert main(["identify", str(DATA), "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert f"{DATA}: " in text and "rows of body-rate setpoints, tick 20.0 ms" in text
    lines = {ln.split(":")[0].strip(): ln for ln in text.splitlines() if ": delay" in ln}
    assert set(lines) == {"x", "y", "z"}
    assert "not trusted" not in lines["x"] and "not trusted" not in lines["y"]
    assert "hover thrust 0.4" in text
    assert out.read_text().startswith("[runner.angle]\n")


def test_a_file_that_is_not_a_ulog_is_a_clear_error(capsys, tmp_path):
    bad = tmp_path / "flight.ulg"
    bad.write_text("t_s,phase\n0,6\n")
    assert main(["identify", str(bad)]) == 2
    err = capsys.readouterr().err
    assert "flight.ulg" in err and "not a readable ULog" in err
