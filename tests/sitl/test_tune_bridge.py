"""`hmmpc tune` end to end against `sim-bridge run` in a separate process, over loopback UDP:
the identification flight, the fit, the two files written (and loading), the untuned and
tuned hovers and the before / after table. The missions are shortened (2 m, a few doublets,
5 s hovers) and the bridge runs at 2x real time, which a loaded machine still keeps up with
(at 4x the link check refuses the flight there: streams below 60 % of their rate). The
refusals and the failures of each step are tests/unit/hmmpc_offboard/test_tune.py."""

from __future__ import annotations

import io
import json
import subprocess
from pathlib import Path

import pytest

from hmmpc_common.vehicle import load_vehicle
from hmmpc_offboard.cli import main
from hmmpc_offboard.runtime.config import load_runner_config
from hmmpc_offboard.runtime.demo import _free_udp_port, _wait_for_bridge, bridge_command

ROOT = Path(__file__).resolve().parents[2]
VEHICLE = ROOT / "configs" / "vehicles" / "paper_quad.toml"
SPEED = 2.0

# configs/missions/rate_steps.toml, shortened: two doublets per axis, 2 m up.
IDENT = """kind = "hover"
duration_s = 16.0
pos_ned = [0.0, 0.0, -2.0]

[excitation]
kind = "doublet"
axes = ["roll", "pitch", "yaw"]
amplitude_rad_s = [1.0, 1.0, 0.8]
hold_s = 0.3
start_s = 2.0
spacing_s = 1.5
repeats = 2
"""
HOVER = 'kind = "hover"\nduration_s = 5.0\npos_ned = [0.0, 0.0, -2.0]\n'


@pytest.mark.slow
def test_tune_against_the_bundled_sitl_writes_loading_files_and_prints_the_table(tmp_path, capsys):
    (tmp_path / "ident.toml").write_text(IDENT)
    (tmp_path / "hover.toml").write_text(HOVER)
    out = tmp_path / "tuned"
    bp, cp = _free_udp_port(), _free_udp_port()
    cmd, env = bridge_command(bp, cp, vehicle=VEHICLE, wind=None, speed=SPEED, seed=1)
    proc, bridge_log = None, tmp_path / "bridge.log"
    try:
        # PX4 keeps sending to its remote: a udpin client that opens late still learns it.
        with bridge_log.open("w") as f:
            proc = subprocess.Popen(cmd, env=env, stdout=f, stderr=subprocess.STDOUT)
        # Ready (its kernels loaded) before the first flight's link check measures the
        # streams: while it compiles they run slow and the check refuses the flight.
        _wait_for_bridge(proc, bridge_log, io.StringIO())
        rc = main([
            "tune", "--connect", f"udpin://127.0.0.1:{cp}", "--vehicle", str(VEHICLE),
            "--out", str(out), "--time-scale", f"{SPEED:g}",
            "--mission", str(tmp_path / "ident.toml"),
            "--hover-mission", str(tmp_path / "hover.toml"),
        ])  # fmt: skip
    finally:
        if proc is not None:
            proc.terminate()
            proc.wait(10)
    text = capsys.readouterr()
    ident_meta = json.loads((out / "identification.csv.meta.json").read_text())
    assert ident_meta["result"]["outcome"] == "completed", text.out + text.err
    if rc == 3:
        # The bundled SITL's yaw rate loop fits poorly (gain 2.5-6, its lag found or not from
        # run to run over UDP): a refusal must then name yaw alone, roll and pitch fitting.
        report = json.loads((out / "tune.json").read_text())
        assert (report["status"], report["step"]) == ("stopped", "fit"), report
        assert "yaw (z)" in report["reason"], report["reason"]
        assert "roll (x)" not in report["reason"] and "pitch (y)" not in report["reason"]
        assert not (out / "vehicle.toml").exists() and not (out / "controller.toml").exists()
        return
    assert rc == 0, text.out + text.err
    load_vehicle(out / "vehicle.toml")
    load_runner_config(out / "controller.toml")
    for name in ("identification", "hover_untuned", "hover_tuned"):
        assert (out / f"{name}.csv").stat().st_size > 10_000
        assert json.loads((out / f"{name}.csv.meta.json").read_text())["result"]["outcome"] == (
            "completed"
        )
    assert "before / after" in text.out
    for label in ("position RMSE [m]", "roll rate RMS", "pitch rate RMS", "yaw rate RMS",
                  "roll std", "pitch std"):  # fmt: skip
        assert label in text.out
    report = json.loads((out / "tune.json").read_text())
    assert report["status"] == "done"
    assert all(r["untuned"] is not None and r["tuned"] is not None for r in report["table"])
