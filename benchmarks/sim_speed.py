"""Real-time factor of the in-process simulator (1 kHz RK4 plant, 250 Hz cascade).

    python benchmarks/sim_speed.py                         # issue 2: hover + Dryden + gust, px4
    python benchmarks/sim_speed.py --scenario paper --controller hmmpc   # issue 3: paper run

``hover``: the hover-and-gust flight of `hmmpc simulate` for ``--duration-s`` (100 s).
``paper``: the full 100 s `paper` scenario (helix, Dryden, gusts, torque pulses; clean start).
One warm-up run first (numba's compile-cache load, OSQP setup), then the median wall time of
``--repeats`` runs on different seeds. Prints a markdown table.
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import numpy as np

from hmmpc_common.vehicle import load_vehicle
from hmmpc_offboard.control.factory import build_controller
from hmmpc_offboard.evaluation.scenario_build import (
    build_disturbance,
    build_reference,
    build_wind_layers,
)
from hmmpc_offboard.evaluation.scenario_config import load_scenario
from hmmpc_offboard.evaluation.scenarios import hover_gust_run
from hmmpc_offboard.evaluation.simulate import simulate
from hmmpc_offboard.model import NominalModel

ROOT = Path(__file__).resolve().parents[1]


def paper_run(controller: str, seed: int, duration_s: float | None) -> tuple[float, float]:
    cfg = load_scenario("paper")
    params = load_vehicle(ROOT / cfg.vehicle)
    ctrl = build_controller(controller, NominalModel.from_params(params))
    dur = cfg.duration_s if duration_s is None else duration_s
    t0 = time.perf_counter()
    simulate(
        ctrl,
        params,
        build_reference(cfg),
        duration_s=dur,
        rng=np.random.default_rng(seed),
        wind=build_wind_layers(cfg),
        disturbance=build_disturbance(cfg),
        plant_dt_s=cfg.plant_dt_s,
        control_dt_s=cfg.control_dt_s,
    )
    return dur, time.perf_counter() - t0


def hover_run(controller: str, vehicle: str, seed: int, duration_s: float) -> tuple[float, float]:
    _, s = hover_gust_run(
        vehicle_path=Path(vehicle),
        controller=controller,
        duration_s=duration_s,
        seed=seed,
        wall_clock=time.perf_counter,
    )
    return duration_s, s["wall_time_s"]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", choices=("hover", "paper"), default="hover")
    ap.add_argument("--controller", default="px4")
    ap.add_argument("--vehicle", default=str(ROOT / "configs/vehicles/paper_quad.toml"))
    ap.add_argument("--duration-s", type=float, default=None)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()

    def run(seed: int, duration: float | None) -> tuple[float, float]:
        if args.scenario == "paper":
            return paper_run(args.controller, seed, duration)
        return hover_run(args.controller, args.vehicle, seed, duration or 100.0)

    run(0, 2.0)  # warm-up
    walls = []
    sim_s = 0.0
    for seed in range(1, args.repeats + 1):
        sim_s, wall = run(seed, args.duration_s)
        walls.append(wall)
    med = statistics.median(walls)
    vehicle = "paper_quad" if args.scenario == "paper" else Path(args.vehicle).stem
    print("| scenario | controller | vehicle | sim s | plant Hz | ctrl Hz | wall s | x real time |")
    print("|---|---|---|---|---|---|---|---|")
    print(
        f"| {args.scenario} | {args.controller} | {vehicle} | {sim_s:.0f} | 1000 | 250 "
        f"| {med:.3f} (median of {args.repeats}) | {sim_s / med:.1f} |"
    )


if __name__ == "__main__":
    main()
