"""Agile flight, in-process: where each controller stack holds the path and where it loses it.

    python benchmarks/agile.py --quick --jobs 1                 # a short subset (x500)
    python benchmarks/agile.py --jobs 1 --out agile_out         # the whole table
    python benchmarks/agile.py --wind 2.0 --seeds 1,2,3         # the same in Dryden wind
    python benchmarks/agile.py --envelope --jobs 1              # the speed envelope
    python benchmarks/agile.py --controllers hmmpc,hinf --wind 5 --seeds 1,2,3,4,5,6,7,8,9,10 \
        --cases fig8_6,fig8_8,step_6,stop_5,yaw_180 --paired hmmpc,hinf   # the like-for-like
    python benchmarks/agile.py ... --angle 'mpc_form="planned"'   # with the planned angle MPC

Cases, on x500 and paper_quad (configs/vehicles), for every controller of
`control.factory.CONTROLLERS` (or ``--controllers``):

- ``fig8_<v>``: the 4 m x 2 m figure-8 (lemniscate of Gerono, 10 m up; `trajectory.Figure8`)
  at peak speed v = 2, 4, 6, 8 m/s, ramped in from hover over 3 s, then two laps;
- ``step_<d>``: a d = 3 m and 6 m step north at t = 1 s, at 10 m (no feed-forward);
- ``stop_5``: flying north at 5 m/s (the run starts on the line at that speed), the
  reference stops dead at t = 2 s (a velocity step to zero);
- ``yaw_180``: hover at 10 m, the yaw reference steps by 180 deg (less 1 mrad, so the short
  way round is defined) at t = 1 s.

The run starts from the reference (position, velocity, yaw) at t = 0 (`simulate`'s default)
and ends early if the vehicle is lost (`evaluation.lost`). Per case: 3-D position RMSE (the
figure-8 after its ramp; the others over the whole run), max position error, max tilt,
overshoot (steps and the stop: past the target along the move; yaw: past the target),
lost (and why), the fraction of ticks each loop's constraints were active and its fallback
ran (`SimResult.constraint_active`, `SimResult.solve_fallback`). Writes ``agile.json`` and
``agile.md`` to ``--out`` and prints the table. No wind unless ``--wind W20`` (Dryden,
MIL-HDBK-1797, W20 in m/s, one run per ``--seeds`` seed; the tables give the mean).
``--envelope``: the speed envelope instead, the figure-8 from 1 to 8 m/s by 0.5 and the
highest speed up to which every speed keeps RMSE <= 0.2 m without a loss.
"""

from __future__ import annotations

import argparse
import json
import math
import multiprocessing
import statistics
import sys
import time
import tomllib
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from hmmpc_common.vehicle import load_vehicle
from hmmpc_offboard.control.factory import CONTROLLERS, ControllerSpec, build_controller
from hmmpc_offboard.evaluation.scenarios import hover_gust_wind, tilt_rad
from hmmpc_offboard.evaluation.simulate import simulate
from hmmpc_offboard.frames import wrap_pi
from hmmpc_offboard.model import NominalModel
from hmmpc_offboard.trajectory import Figure8, Hover, Step
from hmmpc_offboard.types import Reference

ROOT = Path(__file__).resolve().parents[1]
VEHICLES = ("x500", "paper_quad")
# --vehicles accepts any file of configs/vehicles, e.g. px4_sih_quadx (real SIH's airframe).
ALT_M = 10.0
RAMP_S = 3.0


@dataclass(frozen=True)
class DeadStop:
    """North at ``speed_m_s`` through the origin (10 m up), stopping dead at ``t_stop_s``."""

    speed_m_s: float = 5.0
    t_stop_s: float = 2.0

    def at(self, t: float) -> Reference:
        tc = min(t, self.t_stop_s)
        v = self.speed_m_s if t < self.t_stop_s else 0.0
        return Reference(
            t_s=t,
            pos_ned=np.array([self.speed_m_s * tc, 0.0, -ALT_M]),
            vel_ned=np.array([v, 0.0, 0.0]),
        )


@dataclass(frozen=True)
class YawStep:
    """Hover at 10 m; yaw 0 until ``t_step_s``, then ``yaw_rad``."""

    yaw_rad: float = math.pi - 1e-3
    t_step_s: float = 1.0

    def at(self, t: float) -> Reference:
        yaw = self.yaw_rad if t >= self.t_step_s else 0.0
        return Reference(t_s=t, pos_ned=np.array([0.0, 0.0, -ALT_M]), yaw_rad=yaw)


def case_names(quick: bool) -> list[str]:
    if quick:
        return ["fig8_2", "fig8_4", "step_3", "yaw_180"]
    return ["fig8_2", "fig8_4", "fig8_6", "fig8_8", "step_3", "step_6", "stop_5", "yaw_180"]


def build_case(name: str) -> tuple[Any, float, float]:
    """(reference, duration s, RMSE from s) of a case name."""
    kind, arg = name.split("_")
    if kind == "fig8":
        f8 = Figure8(4.0, 2.0, float(arg), (0.0, 0.0, -ALT_M), RAMP_S)
        return f8, RAMP_S + 2.0 * f8.period_s, RAMP_S
    if kind == "step":
        d = float(arg)
        return Step((0.0, 0.0, -ALT_M), (d, 0.0, -ALT_M), 1.0), 8.0, 0.0
    if kind == "stop":
        return DeadStop(float(arg), 2.0), 8.0, 0.0
    if kind == "yaw":
        return YawStep(), 6.0, 0.0
    if kind == "hover":
        return Hover((0.0, 0.0, -ALT_M)), 5.0, 0.0
    raise ValueError(f"case {name!r}")


def _overshoot(name: str, ref: Any, res: Any) -> float:
    """Past the target along the move (m), or past the yaw target (deg)."""
    kind = name.split("_")[0]
    if kind == "step":
        target = ref.end_ned[0]
        return float(max(0.0, np.max(res.pos_ned[:, 0]) - target))
    if kind == "stop":
        target = ref.speed_m_s * ref.t_stop_s
        return float(max(0.0, np.max(res.pos_ned[:, 0]) - target))
    if kind == "yaw":
        q = res.q_ned_frd
        yaw = np.unwrap(
            np.arctan2(
                2 * (q[:, 0] * q[:, 3] + q[:, 1] * q[:, 2]), 1 - 2 * (q[:, 2] ** 2 + q[:, 3] ** 2)
            )
        )
        # The target on the side the vehicle turned to (whichever way round it went), and
        # the largest excursion past it in the direction of the turn.
        target = yaw[-1] + float(wrap_pi(ref.yaw_rad - yaw[-1]))
        sign = 1.0 if target >= yaw[0] else -1.0
        return float(np.degrees(max(0.0, float(np.max(sign * (yaw - target))))))
    return math.nan


def run_case(job: tuple[Any, ...]) -> dict[str, Any]:
    """One (vehicle, case, controller, seed, W20[, position overrides[, angle overrides]])
    flight and its metrics."""
    vehicle, name, ctrl_name, seed, w20 = job[:5]
    overrides: dict[str, Any] = dict(job[5]) if len(job) > 5 else {}
    angle: dict[str, Any] = dict(job[6]) if len(job) > 6 else {}
    params = load_vehicle(ROOT / "configs" / "vehicles" / f"{vehicle}.toml")
    ref, duration_s, rmse_from_s = build_case(name)
    spec = ControllerSpec(ctrl_name)
    if overrides:
        spec = replace(spec, position=replace(spec.position, **overrides))
    if angle:
        spec = replace(spec, angle=replace(spec.angle, **angle))
    ctrl = build_controller(spec, NominalModel.from_params(params))
    wind = hover_gust_wind(w20, 0.0, 0.0) if w20 > 0 else None
    t0 = time.perf_counter()
    res = simulate(
        ctrl,
        params,
        ref,
        duration_s=duration_s,
        rng=np.random.default_rng(seed or 0),
        wind=wind,
    )
    wall = time.perf_counter() - t0
    err = np.linalg.norm(res.pos_ned - res.ref_pos_ned, axis=1)
    m = res.t_s >= rmse_from_s
    out: dict[str, Any] = {
        "vehicle": vehicle,
        "case": name,
        "controller": ctrl_name,
        "seed": seed,
        "w20_m_s": w20,
        "rmse_m": float(np.sqrt(np.mean(err[m] ** 2))) if np.any(m) else math.nan,
        "max_error_m": float(np.max(err)),
        "max_tilt_deg": float(np.degrees(np.max(tilt_rad(res.q_ned_frd)))),
        "overshoot": _overshoot(name, ref, res),
        "lost": res.lost,
        "lost_reason": res.lost_reason,
        "lost_t_s": res.lost_t_s,
        "flown_s": float(res.t_s[-1]) if len(res.t_s) else 0.0,
        "constraint_active_frac": {k: float(v.mean()) for k, v in res.constraint_active.items()},
        "fallback_frac": {k: float(v.mean()) for k, v in res.solve_fallback.items()},
        "wall_s": wall,
    }
    return out


def _mean(rows: list[dict[str, Any]], key: str) -> float:
    vals = [r[key] for r in rows if isinstance(r[key], float) and math.isfinite(r[key])]
    return statistics.fmean(vals) if vals else math.nan


def _fracs(rows: list[dict[str, Any]], key: str) -> str:
    loops = sorted({k for r in rows for k in r[key]})
    return " ".join(
        f"{lp[0]}{statistics.fmean(r[key].get(lp, 0.0) for r in rows):.2f}" for lp in loops
    )


def table(results: list[dict[str, Any]]) -> str:
    """The markdown tables: a figure-8 RMSE summary, then every case in full."""
    groups: dict[tuple[str, str, str], list[dict[str, Any]]] = {}
    for r in results:
        groups.setdefault((r["vehicle"], r["case"], r["controller"]), []).append(r)
    ctrls = list(dict.fromkeys(r["controller"] for r in results))
    lines = ["| vehicle | case | " + " | ".join(ctrls) + " |", "|---|---|" + "---|" * len(ctrls)]
    for veh in dict.fromkeys(r["vehicle"] for r in results):
        for case in dict.fromkeys(r["case"] for r in results):
            cells = []
            for c in ctrls:
                g = groups.get((veh, case, c), [])
                lost = sum(r["lost"] for r in g)
                cells.append(f"{_mean(g, 'rmse_m'):.3f}" + (f" LOST{lost}" if lost else ""))
            lines.append(f"| {veh} | {case} | " + " | ".join(cells) + " |")
    lines += [
        "",
        "| vehicle | case | controller | RMSE m | max err m | max tilt deg | overshoot | lost "
        "| constraint active | fallback |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for (veh, case, c), g in groups.items():
        lost = [r for r in g if r["lost"]]
        why = (
            f"{len(lost)}/{len(g)} ({lost[0]['lost_reason']} at {lost[0]['lost_t_s']:.2f} s)"
            if lost
            else "no"
        )
        lines.append(
            f"| {veh} | {case} | {c} | {_mean(g, 'rmse_m'):.3f} | {_mean(g, 'max_error_m'):.3f} "
            f"| {_mean(g, 'max_tilt_deg'):.1f} | {_mean(g, 'overshoot'):.3f} "
            f"| {why} | {_fracs(g, 'constraint_active_frac') or '-'} "
            f"| {_fracs(g, 'fallback_frac') or '-'} |"
        )
    return "\n".join(lines)


ENVELOPE_SPEEDS = tuple(0.5 * k for k in range(2, 17))  # 1.0 .. 8.0 m/s
ENVELOPE_RMSE_M = 0.2


def envelope(results: list[dict[str, Any]]) -> str:
    """The speed envelope: per vehicle and controller, the highest figure-8 peak speed up to
    which every speed of the sweep keeps RMSE <= ``ENVELOPE_RMSE_M`` without losing the
    vehicle (a markdown table)."""
    ctrls = list(dict.fromkeys(r["controller"] for r in results))
    vehicles = list(dict.fromkeys(r["vehicle"] for r in results))
    lines = [
        f"| vehicle | {' | '.join(ctrls)} |",
        f"|---|{'---|' * len(ctrls)}",
    ]
    for v in vehicles:
        cells = []
        for c in ctrls:
            rows = sorted(
                (r for r in results if r["vehicle"] == v and r["controller"] == c),
                key=lambda r: float(r["case"].split("_")[1]),
            )
            best = 0.0
            for r in rows:
                if r["lost"] or not r["rmse_m"] <= ENVELOPE_RMSE_M:
                    break
                best = float(r["case"].split("_")[1])
            cells.append(f"{best:.1f}" if best else "< 1")
        lines.append(f"| {v} | {' | '.join(cells)} |")
    return "\n".join(lines)


def paired(results: list[dict[str, Any]], a: str, b: str) -> str:
    """``a`` against ``b`` paired by vehicle, case and seed (a markdown table): mean RMSE and
    max tilt of each, the median paired RMSE difference in % of ``b``'s, how many pairs
    ``a`` wins, losses of each."""
    pairs: dict[tuple[str, str], list[tuple[dict[str, Any], dict[str, Any]]]] = {}
    by_key = {(r["vehicle"], r["case"], r["seed"], r["controller"]): r for r in results}
    for (v, c, s, k), r in by_key.items():
        if k == a and (v, c, s, b) in by_key:
            pairs.setdefault((v, c), []).append((r, by_key[(v, c, s, b)]))
    lines = [
        f"| vehicle | case | {a} RMSE m | {b} RMSE m | median ({a} - {b}) / {b} | {a} wins "
        f"| max tilt deg {a} / {b} | overshoot {a} / {b} | median overshoot change "
        f"| lost {a} / {b} |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for (v, c), ps in pairs.items():
        diff = statistics.median(100.0 * (x["rmse_m"] - y["rmse_m"]) / y["rmse_m"] for x, y in ps)
        wins = sum(x["rmse_m"] < y["rmse_m"] for x, y in ps)
        ra, rb = (statistics.mean(p[i]["rmse_m"] for p in ps) for i in (0, 1))
        ta, tb = (statistics.mean(p[i]["max_tilt_deg"] for p in ps) for i in (0, 1))
        la, lb = (sum(bool(p[i]["lost"]) for p in ps) for i in (0, 1))
        # Overshoot (steps: m past the target; yaw: deg), the attitude metric of a yaw step.
        oa, ob = (statistics.mean(p[i]["overshoot"] for p in ps) for i in (0, 1))
        if math.isfinite(oa) and math.isfinite(ob):
            od = [100.0 * (x["overshoot"] - y["overshoot"]) / y["overshoot"]
                  for x, y in ps if y["overshoot"] > 0.0]  # fmt: skip
            ocell = f"{oa:.3f} / {ob:.3f}"
            ochg = f"{statistics.median(od):+.1f} %" if od else "-"
        else:
            ocell, ochg = "-", "-"
        lines.append(
            f"| {v} | {c} | {ra:.3f} | {rb:.3f} | {diff:+.1f} % | {wins}/{len(ps)} "
            f"| {ta:.1f} / {tb:.1f} | {ocell} | {ochg} | {la} / {lb} |"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="x500, 4 cases, 4 controllers")
    ap.add_argument("--controllers", default=None, help="comma list (default: all)")
    ap.add_argument("--vehicles", default=None, help="comma list (default: x500,paper_quad)")
    ap.add_argument("--cases", default=None, help="comma list of case names")
    ap.add_argument("--wind", type=float, default=0.0, help="Dryden W20, m/s (0: none)")
    ap.add_argument("--seeds", default="1", help="comma list (wind runs)")
    ap.add_argument("--jobs", type=int, default=1)
    ap.add_argument("--out", default=None, help="write agile.json and agile.md here")
    ap.add_argument(
        "--envelope",
        action="store_true",
        help=f"the speed envelope instead: figure-8 at 1-8 m/s by 0.5, highest speed with "
        f"RMSE <= {ENVELOPE_RMSE_M} m at it and below",
    )
    ap.add_argument(
        "--position",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="a PositionMPCConfig field for every stack, TOML value (e.g. preview_horizon=0, "
        "tilt_max_rad=0.6, rate_feedforward=false); repeatable: the ablations of "
        "docs/results.md",
    )
    ap.add_argument(
        "--angle",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="an AngleLoopConfig field for every stack with an angle loop, TOML value (e.g. "
        'mpc_form="planned": the planned angle MPC); repeatable',
    )
    ap.add_argument("--paired", default=None, metavar="A,B", help="also A against B, paired")
    a = ap.parse_args(argv)
    overrides = tuple(tomllib.loads(kv).popitem() for kv in a.position)
    angle = tuple(tomllib.loads(kv).popitem() for kv in a.angle)
    quick_ctrls = ("pid", "hinf", "hmmpc", "px4")
    ctrls = (
        a.controllers.split(",") if a.controllers else list(quick_ctrls if a.quick else CONTROLLERS)
    )
    vehicles = a.vehicles.split(",") if a.vehicles else (["x500"] if a.quick else list(VEHICLES))
    cases = a.cases.split(",") if a.cases else case_names(a.quick)
    if a.envelope:
        cases = [f"fig8_{v:g}" for v in ENVELOPE_SPEEDS]
    seeds: list[int | None] = [int(s) for s in a.seeds.split(",")] if a.wind > 0 else [None]
    jobs = [
        (v, c, k, s, a.wind, overrides, angle)
        for v in vehicles
        for c in cases
        for k in ctrls
        for s in seeds
    ]
    t0 = time.perf_counter()
    if a.jobs > 1:
        with multiprocessing.get_context("spawn").Pool(a.jobs) as pool:
            results = pool.map(run_case, jobs)
    else:
        results = []
        for j in jobs:
            results.append(run_case(j))
            print(
                f"  {j[0]} {j[1]} {j[2]} seed {j[3]}: {results[-1]['rmse_m']:.3f} m",
                file=sys.stderr,
            )
    md = envelope(results) if a.envelope else table(results)
    if a.paired:
        md += "\n\n" + paired(results, *a.paired.split(",")[:2])
    print(md)
    print(f"\n{len(jobs)} runs in {time.perf_counter() - t0:.0f} s", file=sys.stderr)
    if a.out:
        out = Path(a.out)
        out.mkdir(parents=True, exist_ok=True)
        (out / "agile.json").write_text(json.dumps({"args": vars(a), "results": results}, indent=1))
        (out / "agile.md").write_text(md + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
