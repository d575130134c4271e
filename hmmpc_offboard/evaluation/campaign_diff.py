"""Do two campaign folders hold the same per-run results? (e.g. the local engine vs Ray)

Owns `diff`: rows paired by ``run_id``, every column compared except those that depend on
the machine or the moment (`VOLATILE`: wall time, real-time factor, finish time, engine);
the same seeds must give the same numbers, bit for bit, on any engine. `load` reads a
folder's ``runs.parquet``. ``benchmarks/campaign_diff.py`` is the command line.
"""

from __future__ import annotations

import math
from pathlib import Path

__all__ = ["VOLATILE", "diff", "load"]

VOLATILE = {"wall_time_s", "realtime_factor", "finished_unix_s", "engine"}


def load(folder: Path) -> dict[str, dict]:
    import pyarrow.parquet as pq

    return {r["run_id"]: r for r in pq.read_table(folder / "runs.parquet").to_pylist()}


def diff(a: dict[str, dict], b: dict[str, dict]) -> tuple[int, dict[str, float], list[str]]:
    """(rows compared, {column: max |difference|} of differing columns, run_ids in one only)."""
    only = sorted(set(a) ^ set(b))
    worst: dict[str, float] = {}
    common = sorted(set(a) & set(b))
    for rid in common:
        ra, rb = a[rid], b[rid]
        for k in ra:
            if k in VOLATILE or ra[k] == rb.get(k):
                continue
            x, y = ra[k], rb.get(k)
            d = abs(x - y) if isinstance(x, float) and isinstance(y, float) else math.inf
            worst[k] = max(worst.get(k, 0.0), d)
    return len(common), worst, only
