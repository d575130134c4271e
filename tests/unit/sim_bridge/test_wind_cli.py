"""The ``sim-bridge wind`` subcommand: CSV output, --stats JSON, --config layering, and
exit code 2 with a one-line message on bad input."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from sim_bridge.cli import main
from sim_bridge.wind import DrydenWind, WindSum

REPO = Path(__file__).resolve().parents[3]
BASE = ["wind", "--altitude-m", "10", "--w20-m-s", "7.71666", "--airspeed-m-s", "5"]
HEADER = "t_s,wn_m_s,we_m_s,wd_m_s"


def _read(path: Path) -> np.ndarray:
    assert path.read_text().splitlines()[0] == HEADER
    return np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)


def test_writes_csv_with_header_and_rows(tmp_path):
    out = tmp_path / "wind.csv"
    argv = [*BASE, "--dt-s", "0.01", "--duration-s", "2", "--seed", "3", "--out", str(out)]
    assert main(argv) == 0
    data = _read(out)
    assert data.shape == (201, 4)  # t = 0, 0.01, ..., 2.0
    np.testing.assert_allclose(data[:, 0], np.arange(201) * 0.01, atol=1e-12)
    # The samples are the model's, seeded the documented way (layer "dryden" of a WindSum).
    model = DrydenWind(7.71666, altitude_m=10.0, airspeed_m_s=5.0, dt_s=0.01)
    WindSum({"dryden": model}).reset(np.random.default_rng(3))
    np.testing.assert_allclose(data[:, 1:], model.generate(201), rtol=1e-8, atol=1e-8)
    # Same seed: same file; different seed: different wind.
    again = tmp_path / "again.csv"
    assert main([*argv[:-1], str(again)]) == 0
    assert again.read_bytes() == out.read_bytes()
    other = tmp_path / "other.csv"
    assert main([*BASE, "--duration-s", "2", "--seed", "4", "--out", str(other)]) == 0
    assert not np.allclose(_read(other)[:, 1:], data[:, 1:])


def test_stats_json_has_check_values(capsys):
    assert main([*BASE, "--stats"]) == 0
    stats = json.loads(capsys.readouterr().out)
    assert stats["altitude_m"] == 10.0 and stats["airspeed_m_s"] == 5.0
    assert stats["u"]["L_m"] == pytest.approx(67.3660, rel=1e-4)
    assert stats["v"]["L_m"] == pytest.approx(33.6830, rel=1e-4)
    assert stats["w"]["L_m"] == pytest.approx(5.0000, rel=1e-4)
    assert stats["u"]["sigma_m_s"] == pytest.approx(1.45739, rel=1e-4)
    assert stats["v"]["sigma_m_s"] == pytest.approx(1.45739, rel=1e-4)
    assert stats["w"]["sigma_m_s"] == pytest.approx(0.77167, rel=1e-4)


def test_config_adds_layers_without_changing_dryden(tmp_path):
    cfg = tmp_path / "gust.toml"
    cfg.write_text(
        "[[gusts]]\nt_start_s = 0.5\npeak_m_s = 2.0\ndirection_ned = [0.0, 1.0, 0.0]\n"
        "rise_time_s = 0.5\n"
    )
    plain, gusty = tmp_path / "plain.csv", tmp_path / "gusty.csv"
    common = [*BASE, "--duration-s", "2", "--seed", "1"]
    assert main([*common, "--out", str(plain)]) == 0
    assert main([*common, "--config", str(cfg), "--out", str(gusty)]) == 0
    diff = _read(gusty)[:, 1:] - _read(plain)[:, 1:]
    t = np.arange(201) * 0.01
    gust = np.where((t > 0.5) & (t < 1.5), 1.0 - np.cos(np.pi * (t - 0.5) / 0.5), 0.0)
    np.testing.assert_allclose(diff[:, 0], 0.0, atol=1e-7)
    np.testing.assert_allclose(diff[:, 1], gust, atol=1e-7)
    assert diff[100, 1] == pytest.approx(2.0, abs=1e-7)  # peak at t0 + rise


@pytest.mark.parametrize(
    "extra, needle",
    [
        (["--altitude-m", "-1", "--stats"], "--altitude-m"),
        (["--altitude-m", "400", "--stats"], "--altitude-m"),
        (["--dt-s", "0", "--stats"], "--dt-s"),
        (["--dt-s", "-0.01", "--stats"], "--dt-s"),
        (["--w20-m-s", "abc", "--stats"], "not a number"),
        (["--airspeed-m-s", "nan", "--stats"], "--airspeed-m-s"),
        (["--seed", "1.5", "--stats"], "--seed"),
        ([], "--out"),
        (["--out", "{tmp}/no/such/dir/w.csv"], "cannot write"),
        (["--config", "{tmp}/missing.toml", "--stats"], "file not found"),
    ],
)
def test_bad_arguments_exit_2_with_one_line(tmp_path, capsys, extra, needle):
    argv = [*BASE, *(a.replace("{tmp}", str(tmp_path)) for a in extra)]
    assert main(argv) == 2
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1, captured.err
    assert lines[0].startswith("sim-bridge") and needle in lines[0]
    assert "Traceback" not in captured.err
    assert captured.out == ""


def test_missing_subcommand_exits_2(capsys):
    assert main([]) == 2
    assert "sim-bridge: error:" in capsys.readouterr().err


def test_module_entry_point_subprocess(tmp_path):
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    out = tmp_path / "w.csv"
    argv = [*BASE, "--duration-s", "1", "--stats", "--out", str(out)]
    ok = subprocess.run(
        [sys.executable, "-m", "sim_bridge.cli", *argv],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert ok.returncode == 0, ok.stderr
    assert json.loads(ok.stdout)["w"]["sigma_m_s"] == pytest.approx(0.77167, rel=1e-4)
    assert _read(out).shape == (101, 4)
    bad = subprocess.run(
        [sys.executable, "-m", "sim_bridge.cli", *BASE, "--dt-s", "0", "--stats"],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert bad.returncode == 2
    assert "Traceback" not in bad.stderr and len(bad.stderr.strip().splitlines()) == 1
