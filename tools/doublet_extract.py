"""Cut the rate doublets out of a flight log: a small, CI-sized recording of a real SITL.

Keeps, of an hmmpc flight log flown with an ``[excitation]`` doublet mission
(``configs/missions/rate_steps.toml``), the rows from ``--before-s`` before each doublet's
start to ``--after-s`` after it, and only the columns a step-response comparison needs
(time, phase, excited axis, body-rate setpoints sent, body rates reported). Rows keep their
original time stamps; windows never overlap in these missions.

    python tools/doublet_extract.py SRC.csv DST.csv [--before-s 0.2] [--after-s 1.1]

Units: seconds, rad/s (FRD body axes).
"""

from __future__ import annotations

import argparse
import csv
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from hmmpc_offboard.runtime.flightlog import read_log  # noqa: E402

COLUMNS = (
    "t_s", "phase", "excite_axis",
    "sp_rate_x_rad_s", "sp_rate_y_rad_s", "sp_rate_z_rad_s",
    "omega_x_rad_s", "omega_y_rad_s", "omega_z_rad_s",
)  # fmt: skip


def doublet_rows(cols: dict[str, np.ndarray], before_s: float, after_s: float) -> np.ndarray:
    """Boolean mask of the rows inside any doublet's window."""
    ex = np.nan_to_num(cols["excite_axis"], nan=-1.0)
    t = cols["t_s"]
    on = ex >= 0
    starts = np.where(on[1:] & ~on[:-1])[0] + 1
    keep = np.zeros(t.size, bool)
    for i in starts:
        keep |= (t >= t[i] - before_s) & (t < t[i] + after_s)
    return keep


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("src")
    ap.add_argument("dst")
    ap.add_argument("--before-s", type=float, default=0.2)
    ap.add_argument("--after-s", type=float, default=1.1)
    a = ap.parse_args(argv)
    cols = read_log(a.src)
    keep = doublet_rows(cols, a.before_s, a.after_s)
    if not keep.any():
        print(f"{a.src}: no doublet in this log (no excite_axis >= 0)", file=sys.stderr)
        return 1
    with open(a.dst, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(COLUMNS)
        for i in np.where(keep)[0]:
            w.writerow([f"{cols[c][i]:.6g}" for c in COLUMNS])
    print(f"{a.dst}: {int(keep.sum())} rows of {keep.size}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
