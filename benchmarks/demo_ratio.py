"""`hmmpc demo`'s number over several seeds: helix tracking over MAVLink / in-process.

Flies the demo (``configs/missions/helix_demo.toml`` in ``demo_wind.toml``, paper_quad,
H-MMPC at 100 Hz body-rate setpoints to the bundled SITL's PX4 personality) and scores the
TRUE trajectory (the SITL's ground truth) against the reference, then flies the same
controller in-process (`simulate`, true state, 250 Hz torque cascade) in the same wind
file and seed with the gusts shifted to the same mission time, and prints the ratio of the
RMSE norms (issue 5's target: <= 2).

The in-process run starts as the flight's mission does, hovering at the helix's first
point; the ratio against an in-process run started on the path at the path's speed (what
``simulate`` does by default) is printed beside it, since that one also scores the flight's
start-up transient.

``--link memory`` (default): the SITL in-process on the in-memory MAVLink link, lockstep, so
every number is reproducible: `hmmpc demo`'s own flight (`runtime.demo.fly_lockstep`).
``--link udp``: the bridge as a subprocess on 127.0.0.1 at ``--speed`` x real time, as
``hmmpc demo --realtime`` runs it (timing-dependent).
``--ideal-sensors``: the SITL's estimate equals the truth, which isolates the link and the
autopilot's rate loop from the emulated EKF error (memory link only).

Measured (2-core VM, seeds 1-5, memory link, 2026-12-25): true RMSE norm over MAVLink
14.2-16.3 mm, in-process from hover 12.3-12.6 mm, ratio median 1.27, max 1.29; against the
on-path start median 2.10, max 2.38 (the same numbers whatever the load: seed 5 took 490 s
of wall on a machine shared with other jobs, seed 1 17 s). ``--ideal-sensors`` (seeds 1-2,
2026-12-15): 1.05-1.06.

    PYTHONPATH=. python benchmarks/demo_ratio.py [--seeds 1,2,3,4,5] [--link memory|udp]
"""

from __future__ import annotations

import argparse
import io
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from hmmpc_offboard.runtime.app import FlyOptions, _fly  # noqa: E402
from hmmpc_offboard.runtime.config import RunnerConfig  # noqa: E402
from hmmpc_offboard.runtime.demo import (  # noqa: E402
    _free_udp_port,
    _in_process_reference,
    bridge_command,
    fly_lockstep,
)
from hmmpc_offboard.runtime.missions import Mission, load_mission  # noqa: E402
from hmmpc_offboard.runtime.runner import RunResult  # noqa: E402

VEHICLE = ROOT / "configs/vehicles/paper_quad.toml"
WIND = ROOT / "configs/missions/demo_wind.toml"
MISSION = ROOT / "configs/missions/helix_demo.toml"


def fly_memory(mission: Mission, cfg: RunnerConfig, seed: int, ideal: bool) -> RunResult:
    """`hmmpc demo`'s default (lockstep) flight, without its log and progress lines."""
    res = fly_lockstep(mission, cfg, vehicle=VEHICLE, wind=WIND, seed=seed, ideal_sensors=ideal)
    assert res is not None  # silent (no stream): a flight that does not end raises
    return res


def fly_udp(mission: Mission, cfg: RunnerConfig, seed: int, speed: float) -> RunResult:
    bp, cp = _free_udp_port(), _free_udp_port()
    cmd, env = bridge_command(bp, cp, vehicle=VEHICLE, wind=WIND, speed=speed, seed=seed)
    procs: list[subprocess.Popen] = []
    opts = FlyOptions(connect=f"udpin://127.0.0.1:{cp}", vehicle=VEHICLE, controller=cfg,
                      time_scale=speed, connect_timeout_s=30.0, quiet=True)  # fmt: skip

    def start() -> None:
        procs.append(subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL,
                                      stderr=subprocess.DEVNULL))  # fmt: skip

    try:
        return _fly(opts, mission, io.StringIO(), on_open=start)
    finally:
        for p in procs:
            p.terminate()
            p.wait(10)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", default="1,2,3,4,5")
    ap.add_argument("--link", choices=("memory", "udp"), default="memory")
    ap.add_argument("--speed", type=float, default=4.0, help="udp link: bridge speed-up")
    ap.add_argument("--controller", default="hmmpc")
    ap.add_argument("--duration-s", type=float, default=None)
    ap.add_argument("--ideal-sensors", action="store_true")
    args = ap.parse_args()
    if args.ideal_sensors and args.link != "memory":
        ap.error("--ideal-sensors needs --link memory")
    mission = load_mission(MISSION)
    if args.duration_s is not None:
        mission = replace(mission, duration_s=args.duration_s)
    cfg = RunnerConfig(controller=args.controller, ground_truth=True)
    print(f"{args.controller} over the {args.link} link, {mission.name} {mission.duration_s:g} s"
          f"{', ideal sensors' if args.ideal_sensors else ''}")  # fmt: skip
    print("seed  MAVLink true RMSE N/E/D mm  | in-process from hover | ratio | on-path ratio")
    ratios, on_path_ratios = [], []
    for seed in (int(s) for s in args.seeds.split(",")):
        t0 = time.perf_counter()
        if args.link == "memory":
            res = fly_memory(mission, cfg, seed, args.ideal_sensors)
        else:
            res = fly_udp(mission, cfg, seed, args.speed)
        if not res.ok or res.truth_rmse_m is None:
            print(f"{seed:4d}  flight failed: {res.outcome} ({res.reason})")
            return 1
        start = float(res.stats.get("mission_start_s") or 0.0)
        rest = _in_process_reference(VEHICLE, args.controller, mission, WIND, seed, start)
        path = _in_process_reference(VEHICLE, args.controller, mission, WIND, seed, start,
                                     from_rest=False)  # fmt: skip
        flown = np.asarray(res.truth_rmse_m) * 1000.0
        r = np.linalg.norm(flown) / (1000.0 * np.linalg.norm(rest))
        rp = np.linalg.norm(flown) / (1000.0 * np.linalg.norm(path))
        ratios.append(r)
        on_path_ratios.append(rp)
        wall = time.perf_counter() - t0
        print(f"{seed:4d}  {flown[0]:5.1f} {flown[1]:5.1f} {flown[2]:5.1f} (norm "
              f"{np.linalg.norm(flown):5.1f})  | {1000 * np.linalg.norm(rest):5.1f} mm"
              f"              | {r:5.2f} | {rp:5.2f}   ({wall:.0f} s)")  # fmt: skip
    print(f"ratio: median {np.median(ratios):.2f}, max {max(ratios):.2f} (target <= 2); "
          f"on-path reference: median {np.median(on_path_ratios):.2f}, "
          f"max {max(on_path_ratios):.2f}")  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
