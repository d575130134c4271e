"""Wall-clock inter-arrival of the bundled SITL's ATTITUDE stream, as a plain listener sees it.

Owns `measure`: ``sim-bridge run`` (PX4 personality) started as a separate process on
127.0.0.1 at a ``speed`` factor, a plain UDP socket listening (never sending, so the bridge
keeps its default destination), and for ATTITUDE (nominal 100 Hz simulated, i.e. 10 ms /
speed of wall time) the gaps between the kernel's receive timestamps (SO_TIMESTAMPNS: the
bridge's own pacing) and between the times this process got the datagrams, the share of
gaps on time (within 15 % of nominal) and in bursts (under a quarter of it), the largest
gap in simulated time, and the wake-up lateness floor of a trivial 4 ms sleep loop run in
another process at the same time. ``benchmarks/telemetry_jitter.py`` prints it; the bridge
real-time test asserts on it. Times ms unless named otherwise.
"""

from __future__ import annotations

import os
import socket
import struct
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

__all__ = ["measure"]

ROOT = Path(__file__).resolve().parents[2]
ATTITUDE = 30
_SO_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35)


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


_FLOOR_PROBE = """
import sys, time
dur, lat = float(sys.argv[1]), []
t0 = time.monotonic(); k = 0
while time.monotonic() - t0 < dur:
    k += 1; target = t0 + k * 0.004
    d = target - time.monotonic()
    if d > 0: time.sleep(d)
    lat.append(time.monotonic() - target)
lat.sort()
print(lat[int(0.99 * (len(lat) - 1))] * 1e3, lat[-1] * 1e3)
"""


def measure(speed: float, duration_s: float, warmup_s: float = 1.0, root: Path = ROOT) -> dict:
    """Run one bridge at ``speed`` and collect ATTITUDE arrival times for ``duration_s``
    (after ``warmup_s``); ``root`` is the source tree whose ``sim_bridge`` runs."""
    from pymavlink.dialects.v20 import common

    bp, cp = _free_udp_port(), _free_udp_port()
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.setsockopt(socket.SOL_SOCKET, _SO_TIMESTAMPNS, 1)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 21)
    sock.bind(("127.0.0.1", cp))
    sock.settimeout(0.5)
    cmd = [
        sys.executable, "-m", "sim_bridge.cli", "run", "--speed", f"{speed:g}",
        "--onboard-port", str(bp), "--onboard-remote", f"127.0.0.1:{cp}", "--no-gcs",
    ]  # fmt: skip
    env = dict(os.environ, PYTHONPATH=str(root), MAVLINK20="1")
    proc = subprocess.Popen(cmd, env=env, cwd=root, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)  # fmt: skip
    probe = subprocess.Popen([sys.executable, "-c", _FLOOR_PROBE, str(warmup_s + duration_s)],
                             stdout=subprocess.PIPE, text=True)  # fmt: skip
    mav = common.MAVLink(None)
    kern: list[float] = []
    user: list[float] = []
    boot_ms: list[int] = []
    t_first = None
    try:
        deadline = time.monotonic() + 30.0
        while time.monotonic() < deadline:
            try:
                data, anc, _, _ = sock.recvmsg(2048, socket.CMSG_SPACE(16))
            except TimeoutError:
                continue
            now = time.time()
            ts = now
            for level, typ, cdata in anc:
                if level == socket.SOL_SOCKET and typ == _SO_TIMESTAMPNS:
                    sec, nsec = struct.unpack("qq", cdata[:16])
                    ts = sec + nsec * 1e-9
            if t_first is None:
                t_first = now
                deadline = now - time.time() + time.monotonic() + warmup_s + duration_s
            for msg in mav.parse_buffer(data) or []:
                if msg.get_msgId() == ATTITUDE and now - t_first >= warmup_s:
                    kern.append(ts)
                    user.append(now)
                    boot_ms.append(msg.time_boot_ms)
    finally:
        proc.terminate()
        proc.wait(10)
        sock.close()
        out, _ = probe.communicate(timeout=60)
    floor = tuple(float(x) for x in out.split())
    if len(kern) < 10:
        raise RuntimeError(f"speed {speed}: only {len(kern)} ATTITUDE messages received")
    k = np.diff(np.array(kern)) * 1e3
    u = np.diff(np.array(user)) * 1e3
    b = np.diff(np.array(boot_ms))
    return {
        "speed": speed,
        "n": len(kern),
        "rate_hz": len(kern) / (kern[-1] - kern[0]),
        "kernel": (float(np.median(k)), float(np.percentile(k, 99)), float(k.max())),
        "user": (float(np.median(u)), float(np.percentile(u, 99)), float(u.max())),
        "sim_max_ms": int(b.max()),
        "burst": float(np.mean(k < 0.25 * 10.0 / speed)),
        "on_time": float(np.mean(np.abs(k - 10.0 / speed) <= 0.15 * 10.0 / speed)),
        "floor": floor,
    }
