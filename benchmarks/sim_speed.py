"""Real-time factor of the in-process simulator: 100 s of flight, 1 kHz RK4 plant,
250 Hz controller (PX4-style cascade; position loop 50 Hz), Dryden wind + a gust.

    python benchmarks/sim_speed.py [--controller pid] [--vehicle configs/vehicles/x500.toml]

Prints wall time and real-time factor (median of --repeats runs, after one warm-up run that
pays numba's compile/cache load).
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

from hmmpc_offboard.scenarios import hover_gust_run

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--controller", default="pid")
    ap.add_argument("--vehicle", default=str(ROOT / "configs/vehicles/paper_quad.toml"))
    ap.add_argument("--duration-s", type=float, default=100.0)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    hover_gust_run(vehicle_path=Path(args.vehicle), controller=args.controller, duration_s=2.0)
    walls = []
    for seed in range(args.repeats):
        _, s = hover_gust_run(
            vehicle_path=Path(args.vehicle),
            controller=args.controller,
            duration_s=args.duration_s,
            seed=seed,
            wall_clock=time.perf_counter,
        )
        walls.append(s["wall_time_s"])
    med = statistics.median(walls)
    head = f"| controller | vehicle | sim s | plant Hz | ctrl Hz | wall s (median of {args.repeats}"
    print(head + ") | x real time |")
    print("|---|---|---|---|---|---|---|")
    print(
        f"| {args.controller} | {Path(args.vehicle).stem} | {args.duration_s:.0f} | 1000 | 250 "
        f"| {med:.3f} | {args.duration_s / med:.0f} |"
    )


if __name__ == "__main__":
    main()
