"""Real-time factor of the in-process simulator (1 kHz RK4 plant, 250 Hz cascade).

    python benchmarks/sim_speed.py                         # issue 2: hover + Dryden + gust, px4
    python benchmarks/sim_speed.py --scenario paper --controller hmmpc   # issue 3: paper run
    python benchmarks/sim_speed.py --all                   # px4 hover, px4 paper, hmmpc paper
    python benchmarks/sim_speed.py --all --baseline 942914d    # old vs new, side by side

``hover``: the hover-and-gust flight of `hmmpc simulate` for ``--duration-s`` (100 s).
``paper``: the full 100 s `paper` scenario (helix, Dryden, gusts, torque pulses; clean start).
One warm-up run first (numba's compile-cache load, OSQP setup), then the median wall time of
``--repeats`` runs on different seeds. Prints a markdown table, and the median / p99 wall time
of one ``controller.update`` call per cascade (a separate timed run, so the timer does not
slow the measured ones).

``--baseline REV`` extracts that git revision with ``git archive REV | tar -x`` into a
temporary directory (the repository is only read: no worktree, no checkout) and runs the same
measurement there in a subprocess with ``PYTHONPATH`` and cwd on it, so it imports the old
code; old and new runs alternate per case, so a load change on a shared machine hits both.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tarfile
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from hmmpc_common.vehicle import load_vehicle
from hmmpc_offboard.control.factory import build_controller
from hmmpc_offboard.evaluation import scenarios
from hmmpc_offboard.evaluation.scenario_build import (
    build_disturbance,
    build_reference,
    build_wind_layers,
)
from hmmpc_offboard.evaluation.scenario_config import load_scenario
from hmmpc_offboard.evaluation.simulate import simulate
from hmmpc_offboard.model import NominalModel

ROOT = Path(__file__).resolve().parents[1]
# The cases `--all` measures: (scenario, controller).
ALL_CASES = (("hover", "px4"), ("paper", "px4"), ("paper", "hmmpc"))


def _timed(ctrl: Any) -> list[float]:
    """Wrap ``ctrl.update`` (on the instance) so every call's wall time is appended to the
    returned list."""
    times: list[float] = []
    inner = ctrl.update
    clock = time.perf_counter

    def update(*args: Any, **kwargs: Any) -> Any:
        t0 = clock()
        out = inner(*args, **kwargs)
        times.append(clock() - t0)
        return out

    ctrl.update = update
    return times


def paper_run(
    controller: str, seed: int, duration_s: float | None, *, timed: bool = False
) -> tuple[float, float, list[float]]:
    """(simulated s, wall s, per-update wall times if ``timed``) of one paper-scenario run."""
    cfg = load_scenario("paper")
    params = load_vehicle(ROOT / cfg.vehicle)
    ctrl = build_controller(controller, NominalModel.from_params(params))
    times = _timed(ctrl) if timed else []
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
    return dur, time.perf_counter() - t0, times


def hover_run(
    controller: str, vehicle: str, seed: int, duration_s: float, *, timed: bool = False
) -> tuple[float, float, list[float]]:
    """(simulated s, wall s, per-update wall times if ``timed``) of one hover-and-gust run."""
    built: list[list[float]] = []
    real_build = scenarios.build_controller

    def build(*args: Any, **kwargs: Any) -> Any:
        ctrl = real_build(*args, **kwargs)
        built.append(_timed(ctrl))
        return ctrl

    if timed:  # hover_gust_run builds its own controller: time the one it builds
        scenarios.build_controller = build  # type: ignore[assignment]
    try:
        _, s = scenarios.hover_gust_run(
            vehicle_path=Path(vehicle),
            controller=controller,
            duration_s=duration_s,
            seed=seed,
            wall_clock=time.perf_counter,
        )
    finally:
        scenarios.build_controller = real_build  # type: ignore[assignment]
    return duration_s, s["wall_time_s"], built[0] if built else []


def measure(
    scenario: str, controller: str, vehicle: str, duration_s: float | None, repeats: int
) -> dict[str, Any]:
    """One case: warm-up, ``repeats`` timed runs (median wall), then one run timing
    ``controller.update``. JSON-ready."""

    def run(seed: int, duration: float | None, timed: bool = False) -> tuple:
        if scenario == "paper":
            return paper_run(controller, seed, duration, timed=timed)
        return hover_run(controller, vehicle, seed, duration or 100.0, timed=timed)

    run(0, 2.0)  # warm-up: numba cache load, OSQP setup, imports
    walls, cpus = [], []
    sim_s = 0.0
    for seed in range(1, repeats + 1):
        c0 = time.process_time()
        sim_s, wall, _ = run(seed, duration_s)
        # CPU time of the whole run (set-up included): on a VM whose neighbours steal time,
        # this tracks the code's cost when the wall clock does not.
        cpus.append(time.process_time() - c0)
        walls.append(wall)
    _, _, times = run(1, duration_s, timed=True)
    med = statistics.median(walls)
    upd = np.asarray(times) * 1e6
    return {
        "scenario": scenario,
        "controller": controller,
        "vehicle": "paper_quad" if scenario == "paper" else Path(vehicle).stem,
        "sim_s": sim_s,
        "wall_s": med,
        "walls_s": walls,
        "x_real_time": sim_s / med,
        # Best of the repeats: what the code does when nothing else takes the CPU (this VM's
        # speed drifts by up to 2x within minutes; the median shows that, the best does not).
        "x_real_time_best": sim_s / min(walls),
        "x_real_time_cpu": sim_s / statistics.median(cpus),
        "update_median_us": float(np.median(upd)) if upd.size else float("nan"),
        "update_p99_us": float(np.percentile(upd, 99)) if upd.size else float("nan"),
    }


def _extract(rev: str, into: Path) -> None:
    """``git archive REV | tar -x -C into``: read-only for the repository."""
    archive = subprocess.run(
        ["git", "-C", str(ROOT), "archive", "--format=tar", rev],
        check=True,
        capture_output=True,
    ).stdout
    tar_path = into / "rev.tar"
    tar_path.write_bytes(archive)
    with tarfile.open(tar_path) as tf:
        tf.extractall(into / "src", filter="data")
    tar_path.unlink()


def _measure_in(src: Path, case: tuple[str, str], args: argparse.Namespace) -> dict[str, Any]:
    """Run this script's ``--case-json`` mode on the code in ``src`` (a subprocess whose
    imports resolve there first)."""
    env = dict(os.environ, PYTHONPATH=str(src))
    cmd = [
        sys.executable,
        str(Path(__file__).resolve()),
        "--case-json",
        "--scenario",
        case[0],
        "--controller",
        case[1],
        "--vehicle",
        args.vehicle,
        "--repeats",
        str(args.repeats),
    ]
    if args.duration_s is not None:
        cmd += ["--duration-s", str(args.duration_s)]
    out = subprocess.run(cmd, cwd=src, env=env, check=True, capture_output=True, text=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def _row(r: dict[str, Any]) -> str:
    return (
        f"| {r['scenario']} | {r['controller']} | {r['vehicle']} | {r['sim_s']:.0f} | 1000 | 250 "
        f"| {r['wall_s']:.3f} (median of {len(r['walls_s'])}) | {r['x_real_time']:.1f} "
        f"| {r['x_real_time_best']:.1f} | {r['x_real_time_cpu']:.1f} |"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", choices=("hover", "paper"), default="hover")
    ap.add_argument("--controller", default="px4")
    ap.add_argument("--vehicle", default=str(ROOT / "configs/vehicles/paper_quad.toml"))
    ap.add_argument("--duration-s", type=float, default=None)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument(
        "--all", action="store_true", help="measure px4 hover, px4 paper and hmmpc paper"
    )
    ap.add_argument(
        "--baseline",
        metavar="REV",
        default=None,
        help="also measure git revision REV (extracted with git archive) and compare",
    )
    ap.add_argument("--case-json", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()

    cases = list(ALL_CASES) if args.all else [(args.scenario, args.controller)]
    if args.case_json:  # one case, machine-readable (what --baseline runs in the old tree)
        print(json.dumps(measure(*cases[0][:2], args.vehicle, args.duration_s, args.repeats)))
        return

    new: list[dict[str, Any]] = []
    old: list[dict[str, Any] | None] = []
    with tempfile.TemporaryDirectory(prefix="sim_speed_") as tmp:
        old_src = None
        if args.baseline:
            _extract(args.baseline, Path(tmp))
            old_src = Path(tmp) / "src"
        for case in cases:
            # Old then new per case: a load change on a shared machine hits both alike.
            old.append(_measure_in(old_src, case, args) if old_src else None)
            new.append(_measure_in(ROOT, case, args))
    _report(new, old, args.baseline)


def _report(
    new: list[dict[str, Any]], old: list[dict[str, Any] | None], baseline: str | None
) -> None:
    print(
        "| scenario | controller | vehicle | sim s | plant Hz | ctrl Hz | wall s "
        "| x real time (median) | x real time (best) | x real time (CPU s, median) |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|")
    for r in new:
        print(_row(r))
    print()
    print("controller.update wall time per call (one timed run):")
    print()
    extra = " old median us | old p99 us |" if baseline else ""
    print("| scenario | controller | median us | p99 us |" + extra)
    print("|---|---|---|---|" + ("---|---|" if baseline else ""))
    for r, o in zip(new, old, strict=True):
        line = (
            f"| {r['scenario']} | {r['controller']} | {r['update_median_us']:.0f} "
            f"| {r['update_p99_us']:.0f} |"
        )
        if o is not None:
            line += f" {o['update_median_us']:.0f} | {o['update_p99_us']:.0f} |"
        print(line)
    if baseline:
        print()
        print(
            f"Old = {baseline}, new = working tree; x real time = sim s / wall s, median "
            "(best) of the repeats; speed-up of the medians."
        )
        print()
        print(
            "| scenario | controller | old x real time | new x real time | speed-up "
            "| old / new x real time (CPU s) |"
        )
        print("|---|---|---|---|---|---|")
        for r, o in zip(new, old, strict=True):
            assert o is not None
            print(
                f"| {r['scenario']} | {r['controller']} | {o['x_real_time']:.1f} "
                f"({o.get('x_real_time_best', float('nan')):.1f}) "
                f"| {r['x_real_time']:.1f} ({r['x_real_time_best']:.1f}) "
                f"| {r['x_real_time'] / o['x_real_time']:.2f}x "
                f"| {o.get('x_real_time_cpu', float('nan')):.1f} / {r['x_real_time_cpu']:.1f} |"
            )


if __name__ == "__main__":
    main()
