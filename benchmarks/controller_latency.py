"""Per-step compute time of each control loop and of the whole cascade, in closed loop.

    python benchmarks/controller_latency.py [--controllers hmmpc,pid] [--duration-s 60]
    python benchmarks/controller_latency.py --case fig8_6 --vehicle configs/vehicles/x500.toml \
        --preview-horizon 50     # agile, limits binding, the preview MPC on
    python benchmarks/controller_latency.py --controllers hmmpc --case yaw_180 \
        --vehicle configs/vehicles/x500.toml --angle 'mpc_form="planned"'   # the planned MPC

Flies the paper's helix in Dryden wind with gusts and torque pulses in-process (1 kHz plant,
250 Hz cascade), or with ``--case`` one of `benchmarks/agile.py`'s cases without wind, and
times every call with ``time.perf_counter`` from OUTSIDE the control code (the loops have no
clocks). Prints median / p99 / max in microseconds over all calls. With a preview
(``--preview-horizon``) the reference's preview sampling, which the runner does every tick
before the cascade, is timed too (row "preview sampling"). Targets (issues 3, 22): full
H-MMPC cascade p99 <= 1 ms; each MPC loop median <= 150 us.
"""

from __future__ import annotations

import argparse
import sys
import time
import tomllib
from dataclasses import replace
from pathlib import Path

import numpy as np

from hmmpc_common.vehicle import load_vehicle
from hmmpc_offboard.control.factory import ControllerSpec, build_controller
from hmmpc_offboard.evaluation.scenarios import hover_gust_wind
from hmmpc_offboard.evaluation.simulate import TorquePulses, simulate
from hmmpc_offboard.model import NominalModel
from hmmpc_offboard.trajectory import Helix, preview_of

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


class TimedSource:
    """Wraps a trajectory and records the wall time of each preview it samples."""

    def __init__(self, inner) -> None:
        self.inner = inner
        self.samples: list[float] = []

    def at(self, t: float):
        return self.inner.at(t)

    def preview(self, t0: float, dt: float, n: int):
        t_start = time.perf_counter()
        out = preview_of(self.inner, t0, dt, n)
        self.samples.append(time.perf_counter() - t_start)
        return out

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
    ap.add_argument("--case", default="", help="an agile.py case (fig8_6, stop_5, ...); no wind")
    ap.add_argument("--preview-horizon", type=int, default=None, help="position preview steps")
    ap.add_argument("--angle", action="append", default=[], metavar="KEY=VALUE",
                    help="an AngleLoopConfig field, TOML value; repeatable")  # fmt: skip
    args = ap.parse_args()
    angle = dict(tomllib.loads(kv).popitem() for kv in args.angle)
    params = load_vehicle(args.vehicle)
    model = NominalModel.from_params(params)
    pulses = TorquePulses(
        tuple((t, 0.5, (0.04, -0.04, 0.01), (0.0, 0.0, 0.0)) for t in (11.0, 30.0, 51.0))
    )
    print("| controller | loop | calls | median us | p99 us | max us |")
    print("|---|---|---|---|---|---|")
    for name in args.controllers.split(","):
        spec = ControllerSpec(name)
        if args.preview_horizon is not None:
            spec = replace(
                spec, position=replace(spec.position, preview_horizon=args.preview_horizon)
            )
        if angle:
            spec = replace(spec, angle=replace(spec.angle, **angle))
        ctrl = build_controller(spec, model)
        for attr in ("position", "attitude", "rate"):
            if getattr(ctrl, attr) is not None:
                setattr(ctrl, attr, Timed(getattr(ctrl, attr)))
        outer = Timed(ctrl)
        if args.case:
            sys.path.insert(0, str(ROOT / "benchmarks"))
            from agile import build_case

            ref, duration_s, _ = build_case(args.case)
            source, wind, dist = TimedSource(ref), None, None
        else:
            source, duration_s = TimedSource(Helix()), args.duration_s
            wind, dist = hover_gust_wind(7.71666, 2.8, 31.7), pulses
        simulate(outer, params, source, duration_s=2.0, rng=np.random.default_rng(0))  # warm-up
        for t in (outer, ctrl.position, ctrl.attitude, ctrl.rate, source):
            if t is not None:
                t.samples.clear()
        simulate(
            outer,
            params,
            source,
            duration_s=duration_s,
            rng=np.random.default_rng(1),
            wind=wind,
            disturbance=dist,
        )
        rows = [("position", ctrl.position), ("angle", ctrl.attitude), ("rate", ctrl.rate)]
        for label, loop in [*rows, ("full cascade", outer), ("preview sampling", source)]:
            if loop is None or not loop.samples:
                continue
            n, med, p99, mx = stats_us(loop.samples)
            print(f"| {name} | {label} | {n} | {med:.1f} | {p99:.1f} | {mx:.1f} |")


if __name__ == "__main__":
    main()
