"""The metrics of real-SITL flight logs, as JSON: what ``tests/data/*_flight_metrics.json`` hold.

    python tools/real_sitl_metrics.py --out F.json --source TEXT CSV...

Each CSV's metrics are `hmmpc_offboard.realsitl.metrics.flight_metrics` (MISSION rows only),
keyed by the file's stem; ``--source`` is the provenance written beside them.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run as a script: the repo

from hmmpc_offboard.realsitl.metrics import flight_metrics


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description="flight metrics of hmmpc flight logs, as JSON")
    ap.add_argument("csv", nargs="+")
    ap.add_argument("--out", required=True)
    ap.add_argument("--source", default="", help="where the flights come from (provenance)")
    a = ap.parse_args(argv)
    flights = {Path(p).stem: flight_metrics(p) for p in a.csv}
    Path(a.out).write_text(json.dumps({"source": a.source, "flights": flights}, indent=1) + "\n")
    print(f"{a.out}: {len(flights)} flights")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
