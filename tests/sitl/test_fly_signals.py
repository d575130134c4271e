"""SIGTERM and SIGHUP to a flying `hmmpc fly` (systemd / docker stop, a dropped SSH session)
land it as Ctrl-C does: the landing confirmed, the exit code Ctrl-C's, and the log's
metadata with its events and result. Both processes are subprocesses on 127.0.0.1: the
bundled SITL (`sim-bridge run`) and `hmmpc fly`, as a user runs them.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import threading
from pathlib import Path

import pytest

from hmmpc_offboard.runtime.demo import _free_udp_port, bridge_command

# Real-time flights of `hmmpc fly` and `sim-bridge run` as separate processes over UDP.
# Run by `python -m pytest` and CI.
pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[2]
SPEED = 4.0


def _fly_and_signal(tmp_path: Path, sig: signal.Signals, backend: str = "pymavlink"):
    """Fly a long hover; send ``sig`` once the mission runs. Returns (rc, stdout, meta)."""
    bp, cp = _free_udp_port(), _free_udp_port()
    cmd, env = bridge_command(bp, cp, vehicle=ROOT / "configs/vehicles/paper_quad.toml",
                              wind=None, speed=SPEED, seed=1)  # fmt: skip
    mission = tmp_path / "m.toml"
    mission.write_text('kind = "hover"\nduration_s = 60.0\npos_ned = [0.0, 0.0, -2.0]\n')
    log = tmp_path / "fly.csv"
    fly = [sys.executable, "-m", "hmmpc_offboard.cli", "fly", "--connect",
           f"udpin://127.0.0.1:{cp}", "--controller", "px4", "--mission", str(mission),
           "--log", str(log), "--time-scale", f"{SPEED:g}", "--backend", backend,
           "--connect-timeout-s", "120"]  # fmt: skip
    bridge = proc = None
    lines: list[str] = []
    in_mission = threading.Event()

    def read(stream) -> None:
        for line in stream:
            lines.append(line)
            if "[MISSION" in line:
                in_mission.set()

    try:
        bridge = subprocess.Popen(
            cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
        )
        proc = subprocess.Popen(
            fly, env=env, cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
            text=True,
        )  # fmt: skip
        reader = threading.Thread(target=read, args=(proc.stdout,), daemon=True)
        reader.start()
        assert in_mission.wait(180), "".join(lines)
        proc.send_signal(sig)
        rc = proc.wait(120)
        reader.join(10)
    finally:
        for p in (proc, bridge):
            if p is not None and p.poll() is None:
                p.kill()
                p.wait(10)
    meta = json.loads((tmp_path / "fly.csv.meta.json").read_text())
    return rc, "".join(lines), meta


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGHUP], ids=["SIGTERM", "SIGHUP"])
def test_sigterm_and_sighup_mid_mission_land_confirmed_and_write_the_meta(tmp_path, sig):
    # Before: the process died at once (rc -15 / -1), nothing requested, the vehicle left
    # flying in OFFBOARD; the .meta.json had neither events nor a result.
    rc, out, meta = _fly_and_signal(tmp_path, sig)
    name = sig.name
    assert rc == 1, out  # what Ctrl-C's "interrupted" exits with (cli: 0 only if completed)
    assert f"{name}: landing (again: hold and exit)" in out
    assert f"outcome: interrupted - {name}" in out
    assert "safe mode: AUTO.LAND (confirmed by heartbeat)" in out
    assert meta["result"]["outcome"] == "interrupted" and meta["result"]["confirmed"]
    assert meta["result"]["reason"] == name
    events = [e for _, e in meta["events"]]
    assert f"{name}: handled as Ctrl-C number 1" in events and "phase LAND" in events
    assert not list(tmp_path.glob("*.tmp"))


def test_sigterm_mid_mission_lands_confirmed_with_the_mavsdk_backend(tmp_path):
    pytest.importorskip("mavsdk.asyncio")
    rc, out, meta = _fly_and_signal(tmp_path, signal.SIGTERM, backend="mavsdk")
    assert rc == 1, out
    assert "SIGTERM: landing (again: hold and exit)" in out
    assert "outcome: interrupted - SIGTERM" in out and "confirmed by heartbeat" in out
    assert meta["backend"] == "mavsdk"
    assert meta["result"]["outcome"] == "interrupted" and meta["result"]["confirmed"]
    assert any(e == "SIGTERM: handled as Ctrl-C number 1" for _, e in meta["events"])
