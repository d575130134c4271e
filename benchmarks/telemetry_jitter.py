"""Wall-clock inter-arrival of the bridge's ATTITUDE stream, as a plain listener sees it.

Starts ``sim-bridge run`` (PX4 personality) as a separate process on 127.0.0.1 at each
``--speeds`` factor, listens on a plain UDP socket (never sends, so the bridge keeps its
default destination), parses the frames with pymavlink, and reports for ATTITUDE (nominal
100 Hz simulated, i.e. 10 ms / speed of wall time):

- ``kernel``: gaps between the kernel's receive timestamps (SO_TIMESTAMPNS). This is the
  bridge's own pacing, free of the listener's scheduling;
- ``user``: gaps between the times the Python listener got the datagrams (what a pymavlink
  script sees; includes its own wake-up latency).

Each as median / p99 / max in ms; ``on time``: the share of kernel gaps within 15 % of the
nominal spacing; ``burst``: the share shorter than a quarter of it (messages flushed
back-to-back); the largest gap in ``time_boot_ms``
(simulated); and ``floor``: the p99 / max wake-up lateness of a trivial 4 ms sleep loop run
in another process at the same time -- what the OS (and, in a VM, the host) scheduler alone
costs on this machine right now: no process streams more evenly than it is woken. PX4 SITL
streams ATTITUDE at a steady ~10 ms spacing at 1x.

Measured (2-core VM under other load, 10 s, four runs each): at 1x median 10.00 ms, on time
86-95 %, burst 0-0.3 %, p99 13-31 ms, max 35-102 ms (floor p99 4-49, max 24-97 ms); at 4x
median 2.38-2.50 ms, on time 66-82 %, burst 0 %. The tree before (``--root``): 1x median
8.2-10.0 ms (8 / 12 ms on the step grid), on time 0.4-5 %, burst 0.7-5 %; 4x 2.1-2.2 ms,
on time 4-10 %, burst 3.5-9 %; p99 / max in the same range as after (the floor dominates).

    PYTHONPATH=. python benchmarks/telemetry_jitter.py [--duration-s 10] [--speeds 1,4]
    PYTHONPATH=. python benchmarks/telemetry_jitter.py --root /path/to/other/checkout
"""

from __future__ import annotations

import argparse
import os
import socket
import struct
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

os.environ["MAVLINK20"] = "1"

ROOT = Path(__file__).resolve().parents[1]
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
    env = dict(os.environ, PYTHONPATH=str(root))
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


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration-s", type=float, default=10.0)
    ap.add_argument("--speeds", default="1,4")
    ap.add_argument("--warmup-s", type=float, default=1.0)
    ap.add_argument("--root", type=Path, default=ROOT, help="source tree to run (A/B tests)")
    args = ap.parse_args()
    rows = [
        measure(float(s), args.duration_s, args.warmup_s, args.root) for s in args.speeds.split(",")
    ]
    print(f"{'speed':>5} {'n':>6} {'Hz':>7} | {'kernel gap ms: med':>18} {'p99':>6} {'max':>6} "
          f"| {'user gap ms: med':>16} {'p99':>6} {'max':>6} | {'on time':>7} {'burst':>6} "
          f"| {'sim max ms':>10} "
          f"| {'floor p99':>9} {'max':>6}")  # fmt: skip
    for r in rows:
        k, u = r["kernel"], r["user"]
        print(f"{r['speed']:>5g} {r['n']:>6} {r['rate_hz']:>7.1f} | {k[0]:>18.2f} {k[1]:>6.2f} "
              f"{k[2]:>6.2f} | {u[0]:>16.2f} {u[1]:>6.2f} {u[2]:>6.2f} | "
              f"{100 * r['on_time']:>6.1f}% {100 * r['burst']:>5.1f}% | {r['sim_max_ms']:>10} | "
              f"{r['floor'][0]:>9.2f} {r['floor'][1]:>6.2f}")  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
