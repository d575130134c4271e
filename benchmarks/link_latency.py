"""Telemetry-in -> setpoint-out latency of the offboard runner over loopback UDP.

Starts the bundled SITL (``sim-bridge run``, PX4 personality, real time) as a separate
process on 127.0.0.1, flies a hover with H-MMPC through `hmmpc_offboard.runtime` at 100 Hz
and at 250 Hz, and prints per rate: ticks, missed ticks (a tick whose telemetry came in the
same read as the next one's), and the latency from the read that delivered a tick's
telemetry to the SET_ATTITUDE_TARGET leaving (decode, estimation, controller, encode,
send), median and p99. Target: p99 <= 2 ms, no missed ticks at 100 Hz.

Measured (2-core VM, hmmpc, 15 s hover, 2026-12-15, eight 100 Hz runs on a quiet VM):
100 Hz median 0.29-0.37 ms, p99 0.62-0.91 ms, missed 0 of ~3348 ticks in seven runs and 2
in the one run right after two demo flights; 250 Hz (four runs) median 0.21-0.26 ms, p99
0.57-0.65 ms, missed 5-12 of ~8360. Earlier, with the VM under other load: 100 Hz median
0.35-0.47 ms, p99 1.2-1.6 ms, missed 1-13; 250 Hz p99 0.7-1.1 ms, missed 51-98. Before
the bridge paced each message to its own due time and stopped flushing catch-up bursts
(same VM, same load): 100 Hz missed 38-151, 250 Hz 188-557. What is left comes from the
VM's scheduling (benchmarks/telemetry_jitter.py measures its floor: under load a bare 4 ms
sleep loop is woken 10-50 ms late at p99): a client stalled that long reads two ticks'
telemetry in one go and counts the older as missed rather than bursting.

    PYTHONPATH=. python benchmarks/link_latency.py [--hover-s 15] [--rates 100,250]
"""

from __future__ import annotations

import argparse
import io
import subprocess
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from hmmpc_offboard.runtime.app import FlyOptions, _fly  # noqa: E402
from hmmpc_offboard.runtime.config import RunnerConfig  # noqa: E402
from hmmpc_offboard.runtime.demo import _free_udp_port, bridge_command  # noqa: E402
from hmmpc_offboard.runtime.missions import Mission  # noqa: E402
from hmmpc_offboard.trajectory import Hover  # noqa: E402


def run(rate_hz: float, hover_s: float, controller: str) -> dict:
    vehicle = ROOT / "configs/vehicles/paper_quad.toml"
    bp, cp = _free_udp_port(), _free_udp_port()
    cmd, env = bridge_command(bp, cp, vehicle=vehicle, wind=None, speed=1.0, seed=1)
    procs: list[subprocess.Popen] = []
    cfg = RunnerConfig(controller=controller, rate_hz=rate_hz, settle_s=1.0)
    opts = FlyOptions(connect=f"udpin:127.0.0.1:{cp}", vehicle=vehicle, controller=cfg,
                      quiet=True)  # fmt: skip
    mission = Mission("hover", Hover((0.0, 0.0, -3.0)), hover_s)
    lat: list[float] = []

    def start() -> None:
        procs.append(subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL,
                                      stderr=subprocess.DEVNULL))  # fmt: skip

    try:
        res = _fly(opts, mission, io.StringIO(), on_open=start, latencies_out=lat)
    finally:
        for p in procs:
            p.terminate()
            p.wait(10)
    a = np.array(lat) * 1e3
    return {
        "rate_hz": rate_hz,
        "outcome": res.outcome,
        "ticks": res.stats["ticks"],
        "missed": res.stats["missed_ticks"],
        "setpoints": res.stats["setpoints_sent"],
        "median_ms": float(np.median(a)),
        "p99_ms": float(np.percentile(a, 99)),
        "max_ms": float(a.max()),
        "reason": "" if res.ok else res.reason,
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--hover-s", type=float, default=15.0)
    ap.add_argument("--rates", default="100,250")
    ap.add_argument("--controller", default="hmmpc")
    args = ap.parse_args()
    rows = [run(float(r), args.hover_s, args.controller) for r in args.rates.split(",")]
    print(f"{'rate':>6} {'outcome':>10} {'ticks':>6} {'missed':>6} {'median':>9} {'p99':>9} "
          f"{'max':>9}")  # fmt: skip
    for r in rows:
        print(
            f"{r['rate_hz']:>4.0f}Hz {r['outcome']:>10} {r['ticks']:>6} {r['missed']:>6} "
            f"{r['median_ms']:>6.2f} ms {r['p99_ms']:>6.2f} ms {r['max_ms']:>6.2f} ms"
            + (f"  ({r['reason']})" if r["reason"] else "")
        )
    ok = rows[0]["missed"] == 0 and all(r["p99_ms"] <= 2.0 for r in rows)
    print("target (p99 <= 2 ms, no missed ticks at 100 Hz):", "met" if ok else "NOT met")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
