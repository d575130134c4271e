"""`sim-bridge run` as a user starts it: a subprocess on loopback, Ctrl-C stops it cleanly."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
from pathlib import Path

import pytest
from sitl_helpers import free_port

from sim_bridge.bridge import READY_LINE


def test_cli_run_speaks_first_and_exits_cleanly_on_ctrl_c():
    client = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    client.bind(("127.0.0.1", 0))
    client.settimeout(30.0)
    port = free_port()
    cmd = [
        sys.executable,
        "-m",
        "sim_bridge.cli",
        "run",
        "--speed",
        "5",
        "--seed",
        "3",
        "--onboard-port",
        str(port),
        "--onboard-remote",
        f"127.0.0.1:{client.getsockname()[1]}",
        "--no-gcs",
    ]
    proc = subprocess.Popen(cmd, stderr=subprocess.PIPE, text=True)
    try:
        data = client.recv(65535)
        assert data[0] == 0xFD and data[5:7] == b"\x01\x01"  # MAVLink 2 from sysid 1 / comp 1
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=15)
    finally:
        if proc.poll() is None:
            proc.kill()
        client.close()
    assert proc.returncode == 0, err
    assert "Ctrl-C" in err and "stopped at t=" in err
    assert "sim-bridge px4" in err
    # It says what start-up cost (compiled now, or loaded from the numba cache) and that it
    # is ready.
    assert "plant" in err and READY_LINE in err


@pytest.mark.slow
def test_ctrl_c_while_the_plant_compiles_exits_cleanly(tmp_path):
    """GIVEN an empty numba cache (the newcomer's first run), WHEN Ctrl-C arrives while the
    bridge compiles its kernels, THEN it finishes compiling (the cache is written, the
    next start loads it) and exits 0 without serving. Before: the KeyboardInterrupt was
    swallowed inside numba's compiler and the process never exited."""
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "numba")}
    cmd = [sys.executable, "-m", "sim_bridge.cli", "run", "--onboard-port", str(free_port()),
           "--onboard-remote", f"127.0.0.1:{free_port()}", "--no-gcs"]  # fmt: skip
    proc = subprocess.Popen(cmd, stderr=subprocess.PIPE, text=True, env=env)
    try:
        assert proc.stderr is not None
        line = proc.stderr.readline()
        assert "preparing the plant" in line, line
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err
    assert "compiling the plant (first run only)" in err, err
    assert "Ctrl-C during start-up: stopped before serving" in err, err
    assert READY_LINE not in err
    assert any((tmp_path / "numba").rglob("*.nbi"))  # the cache was written


def test_cli_run_rejects_bad_personality():
    proc = subprocess.run(
        [sys.executable, "-m", "sim_bridge.cli", "run", "--personality", "inav"],
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert proc.returncode == 2 and "invalid choice" in proc.stderr


def test_cli_run_profile_errors_name_the_problem(tmp_path):
    """--profile: a personality that contradicts the profile, and a bad profile value,
    are refused before anything is served."""
    root = Path(__file__).resolve().parents[2]
    run = [sys.executable, "-m", "sim_bridge.cli", "run", "--no-gcs", "--onboard-port", "0"]
    proc = subprocess.run(
        [*run, "--profile", str(root / "configs/bridge/px4_sih.toml"), "--personality",
         "ardupilot"], capture_output=True, text=True, timeout=60)  # fmt: skip
    assert proc.returncode == 2 and "emulates 'px4'" in proc.stderr, proc.stderr
    bad = tmp_path / "bad.toml"
    bad.write_text("[sensors]\ngyro_noise_rad_s = [0.1, -0.1, 0.1]\n")
    proc = subprocess.run([*run, "--profile", str(bad)], capture_output=True, text=True,
                          timeout=60)  # fmt: skip
    assert proc.returncode == 2 and "sensors.gyro_noise_rad_s[1]" in proc.stderr, proc.stderr
