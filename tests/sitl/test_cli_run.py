"""`sim-bridge run` as a user starts it: a subprocess on loopback, Ctrl-C stops it cleanly."""

from __future__ import annotations

import signal
import socket
import subprocess
import sys

from sitl_helpers import free_port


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


def test_cli_run_rejects_bad_personality():
    proc = subprocess.run(
        [sys.executable, "-m", "sim_bridge.cli", "run", "--personality", "inav"],
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert proc.returncode == 2 and "invalid choice" in proc.stderr
