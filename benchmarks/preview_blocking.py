"""Solve time and tracking of the position loop's preview MPC, with and without move blocking.

    python benchmarks/preview_blocking.py [--cases fig8_4,fig8_6] [--horizon 50]
        [--blocks 0,10] [--vehicle x500] [--repeat 3]

Flies `agile.build_case`'s figure-8 cases in-process under the H-MMPC cascade with the agile
position settings (tilt limit from the thrust-to-weight ratio, body-rate feed-forward) and a
preview MPC of ``--horizon`` steps on the 0.02 s grid, once per ``--blocks`` value
(`PositionMPCConfig.preview_blocks`: 0 is one move per step). Every call of the preview
MPC's ``solve_packed_floats`` is timed with ``time.perf_counter`` from outside (fast-path
ticks included); the flight is deterministic, so it is flown ``--repeat`` times and each
call's time is its minimum over the repeats (the machine's other load filtered out).
Prints per run: the blocks, the solve wall time over all calls and over the calls that ran
OSQP (median / p99 / max, us), OSQP iterations (mean / max), fallbacks, and the 3-D
position RMSE after the ramp and the max error (m).
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import agile

from hmmpc_common.vehicle import load_vehicle
from hmmpc_offboard.control.factory import ControllerSpec, build_controller
from hmmpc_offboard.control.position import preview_block_lengths
from hmmpc_offboard.evaluation.simulate import simulate
from hmmpc_offboard.model import NominalModel


def _timed(mpc, wall: list[float], infos: list) -> None:
    """Time every ``solve_packed_floats`` call of ``mpc`` (an instance attribute shadows
    the method)."""
    inner = mpc.solve_packed_floats

    def call(*args):
        t0 = time.perf_counter()
        out = inner(*args)
        wall.append(time.perf_counter() - t0)
        infos.append(out[1])
        return out

    mpc.solve_packed_floats = call


def _stats_us(a: np.ndarray) -> str:
    if a.size == 0:
        return "- / - / -"
    a = a * 1e6
    return f"{np.median(a):.0f} / {np.percentile(a, 99):.0f} / {a.max():.0f}"


def fly(vehicle: str, case: str, horizon: int, blocks: int) -> tuple[list, list, object, float]:
    """One flight: the preview MPC's per-call wall times and infos, the result, and the
    time the RMSE is taken from."""
    params = load_vehicle(agile.ROOT / "configs" / "vehicles" / f"{vehicle}.toml")
    ref, duration, t_from = agile.build_case(case)
    base = ControllerSpec("hmmpc")
    pos = replace(
        base.position,
        tilt_max_rad=None,
        rate_feedforward=True,
        preview_horizon=horizon,
        preview_blocks=blocks,
    )
    ctrl = build_controller(replace(base, position=pos), NominalModel.from_params(params))
    wall: list[float] = []
    infos: list = []
    _timed(ctrl.position.preview_mpc, wall, infos)
    res = simulate(ctrl, params, ref, duration_s=duration, rng=np.random.default_rng(0))
    return wall, infos, res, t_from


def run(vehicle: str, case: str, horizon: int, blocks: int, repeat: int) -> dict:
    """``repeat`` flights; the preview MPC's timing (per-call minimum) and the tracking
    error."""
    walls = []
    for _ in range(repeat):
        wall, infos, res, t_from = fly(vehicle, case, horizon, blocks)
        walls.append(wall)
    err = np.linalg.norm(res.pos_ned - res.ref_pos_ned, axis=1)
    after = res.t_s >= t_from
    w = np.min(np.array(walls), axis=0)
    osqp = np.array([i.status != "unconstrained_optimum" for i in infos], bool)
    iters = np.array([i.iterations for i in infos])[osqp]
    return {
        "blocks": preview_block_lengths(horizon, blocks),
        "calls": w.size,
        "all": _stats_us(w),
        "osqp": _stats_us(w[osqp]),
        "osqp_frac": float(osqp.mean()) if osqp.size else 0.0,
        "iters": f"{iters.mean():.0f} / {iters.max()}" if iters.size else "-",
        "fallbacks": int(sum(not i.ok for i in infos)),
        "rmse": float(np.sqrt(np.mean(err[after] ** 2))),
        "max_err": float(err.max()),
        "lost": res.lost,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", default="fig8_4,fig8_6")
    ap.add_argument("--horizon", type=int, default=50)
    ap.add_argument("--blocks", default="0,10", help="preview_blocks values, comma-separated")
    ap.add_argument("--vehicle", default="x500")
    ap.add_argument("--repeat", type=int, default=3, help="flights per run (per-call min)")
    args = ap.parse_args()
    print(
        "| case | preview_blocks | calls | all calls us (p50/p99/max) | OSQP calls us "
        "(p50/p99/max) | OSQP share | iters (mean/max) | fallbacks | RMSE m | max err m |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|")
    for case in args.cases.split(","):
        for b in (int(x) for x in args.blocks.split(",")):
            r = run(args.vehicle, case, args.horizon, b, args.repeat)
            lost = " LOST" if r["lost"] else ""
            print(
                f"| {case} | {b} {r['blocks'] or ''} | {r['calls']} | {r['all']} | "
                f"{r['osqp']} | {r['osqp_frac']:.0%} | {r['iters']} | {r['fallbacks']} | "
                f"{r['rmse']:.4f}{lost} | {r['max_err']:.3f} |",
                flush=True,
            )


if __name__ == "__main__":
    main()
