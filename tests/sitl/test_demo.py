"""`hmmpc demo` as a user runs it: lockstep by default (the bundled SITL in-process on the
in-memory MAVLink link, simulated time: the same numbers on any machine, however loaded),
``--realtime`` over loopback UDP against `sim-bridge run` in a separate process."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from hmmpc_offboard.cli import main
from hmmpc_offboard.runtime.flightlog import read_log

ROOT = Path(__file__).resolve().parents[2]
# What a lockstep flight may print or log differently from run to run: the wall clock (the
# numba cache's load time, the flight's wall time), the output paths, and the controller's
# own CPU time per solve (measured with perf_counter, logged, never flown on).
WALL_LINES = ("loaded from the numba cache", "compiling the plant", "  log: ", "  plots: ",
              "  flown ")  # fmt: skip
CPU_TIME_COLUMNS = {"solve_position_s", "solve_attitude_s", "ctrl_s"}


def _demo(out: Path, *args: str, timeout_s: float = 240.0) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "hmmpc_offboard.cli", "demo", "--out", str(out), *args],
        capture_output=True, text=True, timeout=timeout_s, cwd=ROOT,
        env={"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin"},
    )  # fmt: skip


@pytest.mark.slow
def test_demo_is_lockstep_by_default_and_prints_the_same_numbers_twice(tmp_path):
    runs = [_demo(tmp_path / f"run{i}", "--duration-s", "5") for i in (1, 2)]
    for r in runs:
        assert r.returncode == 0, r.stdout + r.stderr
        assert r.stdout.startswith("hmmpc demo: lockstep"), r.stdout
        assert "outcome: completed" in r.stdout
        assert "true position RMSE" in r.stdout and "over MAVLink / in-process" in r.stdout
    for i in (1, 2):
        assert (tmp_path / f"run{i}/flight.csv").exists()
        assert (tmp_path / f"run{i}/flight_position.png").stat().st_size > 1000
    # Every printed number but the wall clock's: progress, summary, RMSE lines, ratio.
    first, second = (
        [ln for ln in r.stdout.splitlines() if not any(w in ln for w in WALL_LINES)] for r in runs
    )
    assert first == second
    # The logs too, row for row (the controller's CPU time per solve aside).
    a, b = read_log(tmp_path / "run1/flight.csv"), read_log(tmp_path / "run2/flight.csv")
    assert a.keys() == b.keys() and len(a["t_s"]) > 1000
    for col in a.keys() - CPU_TIME_COLUMNS:
        assert np.array_equal(np.asarray(a[col]), np.asarray(b[col]), equal_nan=True), col


@pytest.mark.slow
def test_demo_realtime_flies_the_bridge_subprocess_over_udp(tmp_path):
    # At 1x the runner's 2.5 s link timeout is 2.5 s of wall: a loaded machine
    # (benchmarks/loaded_suite.sh) cannot starve the bridge that long, as it can at 4x
    # (0.6 s). Wall-clock pacing is what --realtime is for, so it cannot be lockstep here.
    r = _demo(tmp_path, "--realtime", "--speed", "1", "--duration-s", "5", timeout_s=300.0)
    assert r.returncode == 0, r.stdout + r.stderr
    assert r.stdout.startswith("hmmpc demo: real time (--realtime, 1x wall clock over UDP)")
    assert "outcome: completed" in r.stdout and "over MAVLink / in-process" in r.stdout
    assert "flown at 1x real time" in r.stdout
    assert (tmp_path / "flight.csv").exists() and (tmp_path / "bridge.log").exists()


def test_demo_speed_without_realtime_is_refused_naming_the_flag(tmp_path, capsys):
    assert main(["demo", "--speed", "2", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "--realtime" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "flight.csv").exists()
