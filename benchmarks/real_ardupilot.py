"""hmmpc against ArduCopter's own GUIDED position controller, on a real ArduCopter SITL.

The ArduCopter counterpart of `benchmarks/real_sitl.py` (PX4 SIH), with its flight runner,
metrics and summary format (`hmmpc_offboard.realsitl`, shared with it).
For each mission x controller x run: a clean start of ArduCopter SITL (``arducopter --model +
--speedup 1 --defaults <ardupilot>/Tools/autotest/default_params/copter.parm -I0 --home
<CMAC>,<heading>`` in a fresh working directory: no eeprom.bin, logs or terrain from an
earlier flight), ``GUID_OPTIONS = 8`` set over a short connection of its own (SET_ATTITUDE_
TARGET's thrust is thrust, which hmmpc requires; position setpoints do not read it), fly,
stop ArduCopter (by the pid started here, never by name), the flight's metrics
(`hmmpc_offboard.realsitl.metrics.flight_metrics`, MISSION rows only). Controllers:

- ``hmmpc``: ``python -m hmmpc_offboard.cli fly --connect tcp:127.0.0.1:5760`` as a
  subprocess (`realsitl.flights.run_hmmpc`), default controller config, ``--vehicle`` x500;
- ``ap-own``: `realsitl.own_flight.fly_ap_own`, position + velocity + acceleration + yaw
  setpoints from the same mission reference, ArduCopter's GUIDED position controller
  closing the loops (after its own climb to the start height: GUIDED does not take off
  from position setpoints).

Neither controller needs a settle time after boot: both wait for ArduCopter's EKF origin and
pre-arm checks (GPS + EKF, ~40 s after boot) before arming.

ArduCopter SITL blocks until a client connects to TCP 5760 and exits when its parent process
does: this process stays its parent for the flight. Only one can run at a time (fixed TCP
ports 5760, 5762, 5763): a start waits for them to be free.

Output in ``--out``: per flight its CSV (+ ``.meta.json``), ArduCopter's console
(``*.ap.log``) and working directory (``*.ap/``, its dataflash log in ``logs/``),
``results.json`` (every flight; rewritten after each) and ``summary.md`` (real_sitl's
format, ap-own in the baseline's column).

    python benchmarks/real_ardupilot.py --ardupilot /path/to/ardupilot [--runs 1] \\
        [--missions hover,helix_paper] [--controllers hmmpc,ap-own] \\
        [--home-heading-deg 353] [--wait-idle] --out DIR

``--ardupilot`` (the source tree holding ``build/sitl/bin/arducopter``) defaults to
``$HMMPC_ARDUPILOT_BUILD``. Units SI; positions NED; headings degrees from north; times s.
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

from hmmpc_offboard.realsitl import campaign  # noqa: E402
from hmmpc_offboard.realsitl.ardupilot import HEADING_DEG, ArduCopterSitl, fly_ardupilot, wait_idle  # noqa: E402
from hmmpc_offboard.realsitl.process import on_sigterm  # noqa: E402

CONTROLLERS = ("hmmpc", "ap-own")
BUILD = (
    "ardupilot",
    "HMMPC_ARDUPILOT_BUILD",
    "ArduPilot tree with build/sitl/bin/arducopter; default $HMMPC_ARDUPILOT_BUILD",
)


def summary_markdown(records: list[dict[str, Any]], header: str = "") -> str:
    """`campaign.summary_markdown` with ArduCopter's own controller as the baseline."""
    return campaign.summary_markdown(
        records,
        header,
        baseline="ap-own",
        title="hmmpc vs ArduCopter's own controller on ArduCopter SITL",
    )


def _args(argv: list[str] | None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    vehicle = ROOT / "configs/vehicles/x500.toml"
    campaign.add_flight_arguments(ap, BUILD, CONTROLLERS, vehicle)
    ap.add_argument("--home-heading-deg", type=float, default=HEADING_DEG,
                    help="the vehicle's heading at home (take-off), deg from north")  # fmt: skip
    ap.add_argument("--wait-idle", action="store_true",
                    help="before each flight: wait while another benchmark runs")  # fmt: skip
    ap.add_argument("--out", required=True)
    a = ap.parse_args(argv)
    campaign.check_flight_arguments(ap, a, BUILD, CONTROLLERS)
    return a


def main(argv: list[str] | None = None) -> int:
    a = _args(argv)
    signal.signal(signal.SIGTERM, on_sigterm)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    missions = [campaign.mission_path(m) for m in a.missions.split(",")]
    controllers = a.controllers.split(",")
    suffix = "" if a.home_heading_deg == HEADING_DEG else f"-hdg{a.home_heading_deg:g}"
    header = (
        f"ArduPilot `{a.ardupilot}`; vehicle `{a.vehicle}`; hmmpc controller "
        f"`{a.hmmpc_controller or 'default'}`; runs {a.runs}; home heading "
        f"{a.home_heading_deg:g} deg; started {time.strftime('%Y-%m-%d %H:%M:%S')} on "
        f"checkout {campaign.tree_state()}."
    )

    def one(mission: Path, ctrl: str, name: str) -> dict[str, Any]:
        return fly_ardupilot(
            Path(a.ardupilot),
            mission,
            ctrl,
            name,
            out,
            Path(a.vehicle),
            a.home_heading_deg,
            Path(a.hmmpc_controller) if a.hmmpc_controller else None,
        )

    def idle() -> None:
        wait_idle(say=lambda s: print(s, flush=True))

    return campaign.run_campaign(
        out,
        missions,
        controllers,
        a.runs,
        header,
        one,
        ArduCopterSitl.stop_live,
        suffix=suffix,
        summary=summary_markdown,
        before_each=idle if a.wait_idle else None,
    )


if __name__ == "__main__":
    raise SystemExit(main())
