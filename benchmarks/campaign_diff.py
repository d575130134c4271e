"""Do two campaign folders hold the same per-run results? (e.g. the local engine vs Ray)

    python benchmarks/campaign_diff.py OUT_LOCAL OUT_RAY

Reads both ``runs.parquet`` tables, pairs rows by ``run_id`` and compares every column except
those that depend on the machine or the moment (wall time, real-time factor, finish time,
engine). Prints the rows compared, the columns that differ and the largest absolute
difference; exits 1 if any row or value differs, 0 if all are identical (bit for bit: the
same seeds must give the same numbers on any engine).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run as a script: the repo

from hmmpc_offboard.evaluation.campaign_diff import diff, load


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("a", type=Path)
    ap.add_argument("b", type=Path)
    args = ap.parse_args()
    n, worst, only = diff(load(args.a), load(args.b))
    print(f"{n} runs compared; {len(only)} run(s) in one folder only")
    for k, d in sorted(worst.items()):
        print(f"  differs: {k} (max |diff| {d:.3g})")
    if not worst and not only:
        print("identical: every per-run metric, outcome and wind digest")
        return 0
    return 1


if __name__ == "__main__":
    sys.exit(main())
