"""How far apart two px4-sim flights' true trajectories are: the reproducibility of a seed.

Reads two ``sim-bridge px4-sim --truth-log`` files (50 Hz, time = PX4's clock, which lockstep
makes the bridge's) and reports, over the time both cover (or ``--from-s``..``--to-s``), the
largest and RMS distance between the true positions, the largest attitude difference, and
when they first part by more than ``--tol-m``.

    python benchmarks/truth_diff.py A.truth.csv B.truth.csv [--from-s 20] [--tol-m 0.01]
"""

from __future__ import annotations

import argparse
import json
import math

import numpy as np


def truth_diff(
    a_path: str, b_path: str, t0: float = 0.0, t1: float = math.inf, tol_m: float = 0.01
) -> dict[str, float]:
    a = np.genfromtxt(a_path, delimiter=",", names=True)
    b = np.genfromtxt(b_path, delimiter=",", names=True)
    n = min(len(a), len(b))
    a, b = a[:n], b[:n]
    if not np.allclose(a["t_s"], b["t_s"]):
        raise SystemExit("the two logs are not on the same time grid")
    m = (a["t_s"] >= t0) & (a["t_s"] <= t1)
    t = a["t_s"][m]
    dp = np.sqrt(sum((a[f"pos_{x}_m"][m] - b[f"pos_{x}_m"][m]) ** 2 for x in "ned"))
    datt = np.max(
        [
            np.abs(np.angle(np.exp(1j * (a[f"{k}_rad"][m] - b[f"{k}_rad"][m]))))
            for k in ("roll", "pitch", "yaw")
        ],
        axis=0,
    )
    apart = np.flatnonzero(dp > tol_m)
    return {
        "t_from_s": float(t[0]),
        "t_to_s": float(t[-1]),
        "max_pos_diff_m": float(dp.max()),
        "rms_pos_diff_m": float(np.sqrt(np.mean(dp * dp))),
        "max_att_diff_rad": float(datt.max()),
        "first_apart_s": float(t[apart[0]]) if apart.size else math.nan,
        "tol_m": tol_m,
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("a")
    ap.add_argument("b")
    ap.add_argument("--from-s", type=float, default=0.0)
    ap.add_argument("--to-s", type=float, default=math.inf)
    ap.add_argument("--tol-m", type=float, default=0.01)
    a = ap.parse_args(argv)
    print(json.dumps(truth_diff(a.a, a.b, a.from_s, a.to_s, a.tol_m), indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
