"""`hmmpc` command line: demo, simulate (and, as they land, compare, design, fly, plot).

Owns argument parsing and user-facing messages only; the work lives in the modules it calls.
Bad arguments or configs print one clear line and exit with code 2.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from hmmpc_offboard.errors import ConfigError, DesignError

__all__ = ["main"]

REPO_CONFIGS = Path(__file__).resolve().parents[1] / "configs"


def _default_vehicle() -> Path:
    return REPO_CONFIGS / "vehicles" / "paper_quad.toml"


def _cmd_simulate(args: argparse.Namespace) -> int:
    from hmmpc_offboard.scenarios import hover_gust_run

    res, summary = hover_gust_run(
        vehicle_path=Path(args.vehicle),
        controller=args.controller,
        duration_s=args.duration_s,
        seed=args.seed,
        w20_m_s=args.w20_m_s,
        gust_m_s=args.gust_m_s,
        wall_clock=time.perf_counter,
    )
    if args.out:
        out = Path(args.out)
        out.parent.mkdir(parents=True, exist_ok=True)
        res.to_csv(out)
        summary["log"] = str(out)
    if args.json:
        print(json.dumps(summary, indent=2))
    else:
        print(
            f"{summary['vehicle']}: {summary['controller']} hover {summary['duration_s']:.0f} s in "
            f"Dryden W20 = {summary['w20_m_s']:.2f} m/s + {summary['gust_m_s']:.1f} m/s gust "
            f"at t = {summary['gust_t_s']:.0f} s"
        )
        rm = summary["position_rmse_m"]
        print(f"  position RMSE  N {rm[0]:.3f}  E {rm[1]:.3f}  D {rm[2]:.3f} m")
        print(
            f"  max deviation  {summary['max_deviation_m']:.3f} m (quiet: "
            f"{summary['max_deviation_quiet_m']:.3f} m), max tilt {summary['max_tilt_deg']:.1f} deg"
        )
        print(
            f"  {summary['sim_time_s']:.0f} s simulated in {summary['wall_time_s']:.2f} s wall "
            f"({summary['realtime_factor']:.0f}x real time)"
        )
        if args.out:
            print(f"  log: {args.out}")
    return 0


def _build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="hmmpc", description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="cmd", required=True)

    def sim_args(p: argparse.ArgumentParser, duration: float) -> None:
        p.add_argument("--vehicle", default=str(_default_vehicle()), help="vehicle TOML")
        p.add_argument("--controller", default="px4", help="controller name (default px4)")
        p.add_argument("--duration-s", type=float, default=duration)
        p.add_argument("--seed", type=int, default=1)
        p.add_argument("--w20-m-s", type=float, default=7.71666, help="Dryden W20 (15 kt)")
        p.add_argument("--gust-m-s", type=float, default=3.0, help="1-cosine gust peak")
        p.add_argument("--out", default=None, help="write the time history CSV here")
        p.add_argument("--json", action="store_true", help="print the summary as JSON")

    sim_args(sub.add_parser("simulate", help="in-process hover-and-gust flight"), 60.0)
    sim_args(sub.add_parser("demo", help="the default demo (in-process for now)"), 30.0)
    return ap


class _Parser(argparse.ArgumentParser):
    pass


def main(argv: Sequence[str] | None = None) -> int:
    ap = _build_parser()
    try:
        args = ap.parse_args(argv)
    except SystemExit as exc:  # argparse already printed the message
        return int(exc.code or 0)
    try:
        if args.cmd in ("simulate", "demo"):
            return _cmd_simulate(args)
    except (ConfigError, DesignError, ValueError) as exc:
        print(f"hmmpc {args.cmd}: {exc}", file=sys.stderr)
        return 2
    return 2  # pragma: no cover


if __name__ == "__main__":
    raise SystemExit(main())

_ = np  # numpy is imported early so import errors surface before work starts
