"""Highest ``--speed`` at which the bridge holds its nominal telemetry rates.

For each speed, starts ``sim-bridge run`` as a subprocess (PX4 personality, x500, calm, no
GCS link, loopback ports), streams SET_ATTITUDE_TARGET at 100 Hz of *simulated* time
(100 x speed per wall second, the stricter reading), and counts what arrives for a few
wall seconds. Rates are measured in simulated time (ATTITUDE.time_boot_ms spans the window),
so "holds" means: every stream within 5 % of its nominal rate AND the simulation kept up
with the requested speed (achieved speed >= 95 %). Frames are counted from their headers
(no pymavlink parsing) so the client is not the bottleneck.

Usage: PYTHONPATH=. python benchmarks/bridge_speed.py [--speeds 5,10,20,30] [--seconds 4]
"""

from __future__ import annotations

import argparse
import os
import socket
import struct
import subprocess
import sys
import time

os.environ["MAVLINK20"] = "1"
from pymavlink.dialects.v20 import common as ml

NOMINAL = {  # msg id: (name, Hz)
    30: ("ATTITUDE", 100.0),
    31: ("ATTITUDE_QUATERNION", 50.0),
    105: ("HIGHRES_IMU", 50.0),
    32: ("LOCAL_POSITION_NED", 30.0),
    331: ("ODOMETRY", 30.0),
    33: ("GLOBAL_POSITION_INT", 50.0),
    141: ("ALTITUDE", 10.0),
    1: ("SYS_STATUS", 5.0),
    245: ("EXTENDED_SYS_STATE", 5.0),
    111: ("TIMESYNC", 10.0),
    83: ("ATTITUDE_TARGET", 10.0),
    0: ("HEARTBEAT", 1.0),
}


def _free_port() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


def measure(speed: float, seconds: float) -> dict[str, float]:
    client = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    client.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
    client.bind(("127.0.0.1", 0))
    cport = client.getsockname()[1]
    bport = _free_port()
    cmd = [
        sys.executable,
        "-m",
        "sim_bridge.cli",
        "run",
        "--speed",
        str(speed),
        "--onboard-port",
        str(bport),
        "--onboard-remote",
        f"127.0.0.1:{cport}",
        "--no-gcs",
    ]
    proc = subprocess.Popen(cmd, stderr=subprocess.DEVNULL, stdout=subprocess.DEVNULL)
    try:
        client.settimeout(20.0)
        client.recv(65535)  # first packet: the bridge is up
        client.setblocking(False)
        # Let start-up transients (numba dispatch, first sends) pass before measuring.
        t_warm = time.monotonic() + 1.5
        while time.monotonic() < t_warm:
            try:
                client.recv(65535)
            except BlockingIOError:
                time.sleep(0.001)
        mav = ml.MAVLink(None, srcSystem=255, srcComponent=190)
        sp = ml.MAVLink_set_attitude_target_message(0, 1, 1, 128, [1, 0, 0, 0], 0, 0, 0, 0.0)
        frame = sp.pack(mav)
        period = 1.0 / (100.0 * speed)
        counts: dict[int, int] = {}
        t_att: list[int] = []
        sent = 0
        t0 = time.monotonic()
        next_sp = t0
        while (now := time.monotonic()) - t0 < seconds:
            while next_sp <= now:
                client.sendto(frame, ("127.0.0.1", bport))
                sent += 1
                next_sp += period
            while True:
                try:
                    data = client.recv(65535)
                except BlockingIOError:
                    break
                if len(data) < 12 or data[0] != 0xFD:
                    continue
                mid = data[7] | (data[8] << 8) | (data[9] << 16)
                counts[mid] = counts.get(mid, 0) + 1
                if mid == 30:
                    t_att.append(struct.unpack_from("<I", data, 10)[0])
            time.sleep(0.0005)
        wall = time.monotonic() - t0
    finally:
        proc.terminate()
        proc.wait(10)
        client.close()
    sim = (t_att[-1] - t_att[0]) / 1000.0 if len(t_att) > 1 else 0.0
    out = {"speed": speed, "achieved": sim / wall, "sim_s": sim, "sp_hz_sim": sent / wall / speed}
    for mid, (name, _hz) in NOMINAL.items():
        out[name] = counts.get(mid, 0) / sim if sim > 0 else 0.0
    return out


def holds(row: dict[str, float]) -> bool:
    if row["achieved"] < 0.95 * row["speed"]:
        return False
    for name, hz in NOMINAL.values():
        if name == "HEARTBEAT":
            continue  # too few in a few seconds of wall time to measure to 5 %
        if abs(row[name] - hz) > 0.05 * hz:
            return False
    return True


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--speeds", default="1,10,20,30,40")
    ap.add_argument("--seconds", type=float, default=4.0)
    args = ap.parse_args()
    speeds = [float(s) for s in args.speeds.split(",")]
    cols = ["ATTITUDE", "ATTITUDE_QUATERNION", "HIGHRES_IMU", "LOCAL_POSITION_NED", "ODOMETRY"]
    print(
        f"{'speed':>6} {'achieved':>8} {'sp Hz':>6} "
        + " ".join(f"{c[:12]:>12}" for c in cols)
        + f" {'holds':>6}"
    )
    best = 0.0
    for s in speeds:
        row = measure(s, args.seconds)
        ok = holds(row)
        if ok:
            best = max(best, s)
        print(
            f"{s:6g} {row['achieved']:8.2f} {row['sp_hz_sim']:6.0f} "
            + " ".join(f"{row[c]:12.1f}" for c in cols)
            + f" {'yes' if ok else 'NO':>6}"
        )
    print(f"\nhighest speed holding nominal rates with 100 Hz (sim) setpoints: {best:g}x")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
