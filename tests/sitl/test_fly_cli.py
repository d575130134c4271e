"""`hmmpc fly` / `hmmpc plot` as a user runs them, over loopback UDP against `sim-bridge run`
in a separate process (`hmmpc demo`: test_demo.py)."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import pytest

from hmmpc_offboard.cli import main
from hmmpc_offboard.runtime.demo import _free_udp_port, bridge_command
from hmmpc_offboard.runtime.flightlog import read_log

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.slow
def test_fly_cli_hover_completes_writes_log_and_plots(tmp_path, capsys):
    bp, cp = _free_udp_port(), _free_udp_port()
    cmd, env = bridge_command(bp, cp, vehicle=ROOT / "configs/vehicles/paper_quad.toml",
                              wind=None, speed=4.0, seed=1)  # fmt: skip
    mission = tmp_path / "m.toml"
    mission.write_text('kind = "hover"\nduration_s = 3.0\npos_ned = [0.0, 0.0, -2.0]\n')
    log = tmp_path / "fly.csv"
    proc = None
    try:
        # the bridge may start first here: PX4 keeps sending to 14540-style remotes, so a
        # late udpin client still learns the peer from the next packet
        proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        rc = main([
            "fly", "--connect", f"udpin://127.0.0.1:{cp}", "--controller", "px4",
            "--mission", str(mission), "--log", str(log), "--time-scale", "4", "--plots",
        ])  # fmt: skip
    finally:
        if proc is not None:
            proc.terminate()
            proc.wait(10)
    out = capsys.readouterr().out
    assert rc == 0, out
    assert "outcome: completed" in out and "confirmed by heartbeat" in out
    cols = read_log(log)
    assert len(cols["t_s"]) > 1000
    meta = json.loads((tmp_path / "fly.csv.meta.json").read_text())
    assert meta["result"]["outcome"] == "completed"
    assert (tmp_path / "fly_track3d.png").stat().st_size > 1000
    assert main(["plot", str(log), "--out", str(tmp_path / "p")]) == 0


def test_fly_cli_bad_connection_string_exits_2_with_the_forms(capsys):
    assert main(["fly", "--connect", "bluetooth://x"]) == 2
    err = capsys.readouterr().err
    assert "udpin://0.0.0.0:14540" in err and "/dev/ttyACM0,57600" in err


def test_fly_cli_mavsdk_backend_refuses_signing_with_a_clear_message(capsys):
    # MAVSDK has no MAVLink signing: refused before anything is opened (the flight itself
    # is tests/sitl/test_fly_mavsdk.py).
    argv = ["fly", "--connect", "udpin://127.0.0.1:1", "--backend", "mavsdk",
            "--signing-key", "0" * 64]  # fmt: skip
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "MAVSDK has no MAVLink signing" in err and "--backend pymavlink" in err
