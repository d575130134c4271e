"""Band powers of flight-log signals: where a body rate's motion sits, and where an
autopilot's reported position and velocity disagree.

What `docs/real-sitl.md` quotes when it says a band holds so much power (the pitch rate's
0.3-1 Hz band, EKF2's position noise there): Welch estimates over the MISSION rows of hmmpc
flight-log CSVs (`hmmpc_offboard.realsitl.metrics` reads the same files), integrated per
band. A column is held (each row's value until the next row) onto a 100 Hz grid: linear
interpolation between the jittered rows would low-pass what lies above ~10 Hz.

    python benchmarks/log_bands.py LOG.csv [LOG.csv ...] --columns omega_y_rad_s
    python benchmarks/log_bands.py LOG.csv --consistency n   # d(pos_n)/dt, vel_n, their difference

``--consistency AXIS`` takes the reported position only where it changed (each new
LOCAL_POSITION_NED sample), its derivative on a 50 Hz grid, and the reported velocity: a
velocity that is its position's rate shows nothing in the third row. Units: the column's
unit squared (x 1e-4 as printed); bands in Hz.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run as a script: the repo

from hmmpc_offboard.realsitl.bands import report


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("logs", nargs="+", type=Path)
    ap.add_argument("--columns", default="omega_x_rad_s,omega_y_rad_s,omega_z_rad_s")
    ap.add_argument("--consistency", choices=("n", "e", "d"), default=None)
    a = ap.parse_args(argv)
    return report(a.logs, tuple(a.columns.split(",")), a.consistency)


if __name__ == "__main__":
    sys.exit(main())
