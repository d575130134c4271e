"""hmmpc against PX4's own position controller, on a real PX4 SIH SITL.

For each mission x controller x run: a clean start of PX4 SIH (parameters, dataman and
eeprom deleted; ``PX4_SYS_AUTOSTART=10040`` quadx, headless), wait for ``Ready for takeoff``
and then ``--settle-s`` (5 s), fly, stop PX4 (its own process group, by the pid started
here, never by name), compute the flight's metrics
(`hmmpc_offboard.realsitl.metrics.flight_metrics`, MISSION rows only). Controllers:

- ``hmmpc``: ``python -m hmmpc_offboard.cli fly`` as a subprocess with the default
  controller config (body-rate setpoints; it requests ATTITUDE_QUATERNION at its 100 Hz tick
  rate and logs one row per tick);
- ``px4-own``: `hmmpc_offboard.realsitl.own_flight.Px4OwnFlight`, position + velocity +
  acceleration + yaw setpoints from the same mission reference and take-off rule, PX4's
  mc_pos_control closing the loops (ATTITUDE_QUATERNION at 250 Hz, a row per sample).

Output in ``--out``: one CSV (+ ``.meta.json``) per flight, PX4's console output per flight
(``*.px4.log``), ``results.json`` (every flight, its outcome and metrics; rewritten after
each flight) and ``summary.md`` (medians per mission x controller over completed flights and
the ratio hmmpc / px4-own of each metric). A failed flight is recorded with its outcome and
the benchmark goes on; PX4 is stopped whatever happens (try/finally, atexit, SIGTERM).

Only one PX4 may run at a time (its UDP ports are fixed): a start waits for them to be free.

    python benchmarks/real_sitl.py --px4 /path/to/PX4-Autopilot/build/px4_sitl_default \\
        [--runs 1] [--missions hover,helix_paper] [--controllers hmmpc,px4-own] --out DIR

``--px4`` defaults to ``$HMMPC_PX4_BUILD``. Units SI; positions NED; times s. The flights
are `hmmpc_offboard.realsitl` (`px4.fly_px4_sih`, `campaign.run_campaign`); this is their CLI.
"""

from __future__ import annotations

import argparse
import signal
import sys
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # run as a script: the repo

from hmmpc_offboard.realsitl.campaign import (  # noqa: E402
    add_flight_arguments,
    check_flight_arguments,
    mission_path,
    run_campaign,
    tree_state,
)
from hmmpc_offboard.realsitl.process import on_sigterm  # noqa: E402
from hmmpc_offboard.realsitl.px4 import SETTLE_S, Px4Sih, fly_px4_sih  # noqa: E402

CONTROLLERS = ("hmmpc", "px4-own")
BUILD = (
    "px4",
    "HMMPC_PX4_BUILD",
    "PX4 build dir (px4_sitl_default); default $HMMPC_PX4_BUILD",
)


def _args(argv: list[str] | None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    vehicle = ROOT / "configs/vehicles/px4_sih_quadx.toml"
    add_flight_arguments(ap, BUILD, CONTROLLERS, vehicle)
    ap.add_argument("--settle-s", type=float, default=SETTLE_S,
                    help="wait after PX4's 'Ready for takeoff' before flying")  # fmt: skip
    ap.add_argument("--out", required=True)
    a = ap.parse_args(argv)
    check_flight_arguments(ap, a, BUILD, CONTROLLERS)
    return a


def main(argv: list[str] | None = None) -> int:
    a = _args(argv)
    signal.signal(signal.SIGTERM, on_sigterm)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    missions = [mission_path(m) for m in a.missions.split(",")]
    controllers = a.controllers.split(",")
    header = (
        f"PX4 build `{a.px4}`; vehicle `{a.vehicle}`; hmmpc controller "
        f"`{a.hmmpc_controller or 'default'}`; runs {a.runs}; settle {a.settle_s:g} s "
        "after PX4's READY; started "
        f"{time.strftime('%Y-%m-%d %H:%M:%S')} on checkout {tree_state()}."
    )

    def one(mission: Path, ctrl: str, name: str) -> dict[str, Any]:
        return fly_px4_sih(
            Path(a.px4),
            mission,
            ctrl,
            name,
            out,
            Path(a.vehicle),
            a.settle_s,
            Path(a.hmmpc_controller) if a.hmmpc_controller else None,
        )

    return run_campaign(out, missions, controllers, a.runs, header, one, Px4Sih.stop_live)


if __name__ == "__main__":
    raise SystemExit(main())
