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
import sys
from pathlib import Path

os.environ["MAVLINK20"] = "1"

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # run as a script: the repo

from hmmpc_offboard.evaluation.telemetry_jitter import measure  # noqa: E402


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
