"""End to end over a serial line: the bundled bridge on one pty, the client on another.

Two pseudo-terminals joined by a relay thread (what ``socat pty pty`` does) stand in for a
USB/telemetry-radio serial link: the bridge (its own process, ``--connect serial://...``)
opens one slave in raw mode, the client the other. First a plain pymavlink script (a
client we did not write) sees the autopilot's heartbeat and telemetry, then ``hmmpc fly
--connect /dev/pts/N,921600`` (pymavlink's serial link, pyserial underneath) flies a hover
and lands. Bytes the relay cannot deliver (the reader is not there yet) are dropped, as on
a real line with nobody listening.
"""

from __future__ import annotations

import errno
import os
import select
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil

from hmmpc_offboard.cli import main
from hmmpc_offboard.runtime.flightlog import read_log

pty = pytest.importorskip("pty")  # POSIX only
import tty  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
VEHICLE = ROOT / "configs/vehicles/paper_quad.toml"
# Real time: the relay thread and the runner share this process's GIL, and at 2x a busy
# machine (benchmarks/loaded_suite.sh) starved them into a lost link (1.25 s of wall time
# without a heartbeat, 1 run in 5). At 1x the runner's 2.5 s link timeout is 2.5 s of wall.
SPEED = 1.0
BAUD = 921600


class PtyPair:
    """Two ptys whose masters are relayed both ways; ``paths`` are the two slave devices."""

    def __init__(self) -> None:
        self.m_a, self.s_a = pty.openpty()
        self.m_b, self.s_b = pty.openpty()
        for fd in (self.s_a, self.s_b):
            tty.setraw(fd)  # no echo / line editing before a side opens its end
        for fd in (self.m_a, self.m_b):
            os.set_blocking(fd, False)
        self.paths = (os.ttyname(self.s_a), os.ttyname(self.s_b))
        self.relayed = {self.m_a: 0, self.m_b: 0}
        self.dropped = 0
        self._stop = False
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        peer = {self.m_a: self.m_b, self.m_b: self.m_a}
        while not self._stop:
            r, _, _ = select.select(list(peer), [], [], 0.05)
            for fd in r:
                try:
                    data = os.read(fd, 65536)
                except OSError:
                    continue
                try:
                    n = os.write(peer[fd], data)
                    self.relayed[fd] += n
                    self.dropped += len(data) - n
                except OSError as exc:
                    if exc.errno != errno.EAGAIN:
                        raise
                    self.dropped += len(data)

    def close(self) -> None:
        self._stop = True
        self.thread.join(1.0)
        for fd in (self.m_a, self.s_a, self.m_b, self.s_b):
            os.close(fd)


@pytest.fixture
def serial_bridge(tmp_path):
    pair = PtyPair()
    cmd = [
        sys.executable, "-m", "sim_bridge.cli", "run", "--vehicle", str(VEHICLE),
        "--personality", "px4", "--speed", f"{SPEED:g}", "--seed", "2",
        "--onboard-port", "0", "--no-gcs", "--connect", f"serial://{pair.paths[0]}:{BAUD}",
    ]  # fmt: skip
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    log = (tmp_path / "bridge.log").open("w")
    proc = subprocess.Popen(cmd, env=env, stdout=log, stderr=subprocess.STDOUT)
    try:
        yield pair
    finally:
        proc.terminate()
        proc.wait(10)
        log.close()
        pair.close()
        text = (tmp_path / "bridge.log").read_text()
        assert "Traceback" not in text, text


def test_plain_pymavlink_sees_the_autopilot_over_the_serial_line(serial_bridge):
    m = mavutil.mavlink_connection(serial_bridge.paths[1], baud=BAUD, source_system=255)
    try:
        hb = m.wait_heartbeat(timeout=20)
        assert hb is not None, "no heartbeat over the serial line"
        assert (hb.get_srcSystem(), hb.get_srcComponent()) == (1, 1)
        assert hb.autopilot == mavutil.mavlink.MAV_AUTOPILOT_PX4
        # Default onboard streams reach us too, and they parse (CRC, MAVLink 2).
        att = m.recv_match(type="ATTITUDE", blocking=True, timeout=10)
        assert att is not None
    finally:
        m.close()


@pytest.mark.slow
def test_hmmpc_fly_over_serial_hovers_lands_and_exits_0(serial_bridge, tmp_path, capsys):
    mission = tmp_path / "hover.toml"
    mission.write_text('kind = "hover"\nduration_s = 3.0\npos_ned = [0.0, 0.0, -2.0]\n')
    ctrl = tmp_path / "ctrl.toml"
    ctrl.write_text('[runner]\ncontroller = "hmmpc"\nsettle_s = 1.0\ntakeoff_speed_m_s = 1.5\n')
    log = tmp_path / "fly.csv"
    t0 = time.monotonic()
    rc = main([
        "fly", "--connect", f"{serial_bridge.paths[1]},{BAUD}", "--vehicle", str(VEHICLE),
        "--controller", str(ctrl), "--mission", str(mission), "--log", str(log),
        "--time-scale", f"{SPEED:g}",
    ])  # fmt: skip
    out = capsys.readouterr().out
    print(out, f"wall {time.monotonic() - t0:.1f} s")
    assert rc == 0, out
    assert "outcome: completed" in out and "AUTO.LAND" in out
    # Both directions carried the flight: setpoints went up the line (every one of them a
    # SET_ATTITUDE_TARGET of >= 30 bytes on the wire), telemetry came down.
    sent = int(read_log(log)["setpoints_sent"][-1])
    up, down = serial_bridge.relayed[serial_bridge.m_b], serial_bridge.relayed[serial_bridge.m_a]
    print(f"setpoints {sent}, up {up} B, down {down} B, dropped {serial_bridge.dropped} B")
    assert sent > 800
    assert up > 30 * sent
    assert down > 5 * up
