"""Per-step compute time of each control loop and of the whole cascade, in closed loop.

    python benchmarks/controller_latency.py [--controllers hmmpc,pid] [--duration-s 60]

Flies the paper's helix in Dryden wind with gusts and torque pulses in-process (1 kHz plant,
250 Hz cascade) and times every call with ``time.perf_counter`` from OUTSIDE the control
code (the loops have no clocks). Prints median / p99 / max in microseconds over all calls.
Targets (issue 3): full H-MMPC cascade p99 <= 1 ms; each MPC loop median <= 150 us.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from hmmpc_common.vehicle import load_vehicle
from hmmpc_offboard.control.factory import build_controller
from hmmpc_offboard.evaluation.scenarios import hover_gust_wind
from hmmpc_offboard.evaluation.simulate import TorquePulses, simulate
from hmmpc_offboard.model import NominalModel
from hmmpc_offboard.trajectory import Helix

ROOT = Path(__file__).resolve().parents[1]


class Timed:
    """Wraps a loop object and records the wall time of each update call."""

    def __init__(self, inner) -> None:
        self.inner = inner
        self.samples: list[float] = []

    def update(self, *args):
        t0 = time.perf_counter()
        out = self.inner.update(*args)
        self.samples.append(time.perf_counter() - t0)
        return out

    def reset(self) -> None:
        self.inner.reset()

    def __getattr__(self, name):
        return getattr(self.inner, name)


def stats_us(samples: list[float]) -> tuple[int, float, float, float]:
    a = np.asarray(samples) * 1e6
    return len(a), float(np.median(a)), float(np.percentile(a, 99)), float(a.max())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--controllers", default="hmmpc,hinf,mpc,pid,adrc,px4")
    ap.add_argument("--vehicle", default=str(ROOT / "configs/vehicles/paper_quad.toml"))
    ap.add_argument("--duration-s", type=float, default=60.0, help=">= 40 s gives 10,000 steps")
    args = ap.parse_args()
    params = load_vehicle(args.vehicle)
    model = NominalModel.from_params(params)
    pulses = TorquePulses(
        tuple((t, 0.5, (0.04, -0.04, 0.01), (0.0, 0.0, 0.0)) for t in (11.0, 30.0, 51.0))
    )
    print("| controller | loop | calls | median us | p99 us | max us |")
    print("|---|---|---|---|---|---|")
    for name in args.controllers.split(","):
        ctrl = build_controller(name, model)
        for attr in ("position", "attitude", "rate"):
            if getattr(ctrl, attr) is not None:
                setattr(ctrl, attr, Timed(getattr(ctrl, attr)))
        outer = Timed(ctrl)
        simulate(outer, params, Helix(), duration_s=2.0, rng=np.random.default_rng(0))  # warm-up
        for t in (outer, ctrl.position, ctrl.attitude, ctrl.rate):
            if t is not None:
                t.samples.clear()
        simulate(
            outer,
            params,
            Helix(),
            duration_s=args.duration_s,
            rng=np.random.default_rng(1),
            wind=hover_gust_wind(7.71666, 2.8, 31.7),
            disturbance=pulses,
        )
        rows = [("position", ctrl.position), ("angle", ctrl.attitude), ("rate", ctrl.rate)]
        for label, loop in [*rows, ("full cascade", outer)]:
            if loop is None:
                continue
            n, med, p99, mx = stats_us(loop.samples)
            print(f"| {name} | {label} | {n} | {med:.1f} | {p99:.1f} | {mx:.1f} |")


if __name__ == "__main__":
    main()
