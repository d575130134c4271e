"""The comparison's report: ``metrics.json``, a Table-3-like markdown table beside the
paper's numbers (`PAPER`), and the plots of the first seed.

Owns the paper's printed values, strict-JSON conversion (`json_safe`), the table
(`format_table`: "median [2.5 %, 97.5 %]" over seeds, the paired comparison below it) and
`write_report`, which writes all of it to the output folder. Plots use ENU (see
`hmmpc_offboard.evaluation.plots`); numbers are SI as in the metrics.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from hmmpc_offboard.evaluation.montecarlo import RunOutput

__all__ = ["PAPER", "format_table", "json_safe", "write_report"]

# The paper's numbers (Table 3 and Fig. 10), as printed. Table 3 most likely reports max
# |angle| (docs/paper-notes.md#table-3-and-fig-10); its roll entry for PID is printed signed.
PAPER: dict[str, dict[str, float]] = {
    "pid": {
        "pitch_max": 0.018,
        "pitch_settle": 10.0,
        "roll_max": -0.038,
        "roll_settle": 10.0,
        "yaw_max": 0.1572,
        "yaw_settle": 0.67,
    },
    "adrc": {
        "pitch_max": 0.0156,
        "pitch_settle": 4.4,
        "roll_max": 0.0318,
        "roll_settle": 6.5,
        "yaw_max": 0.1489,
        "yaw_settle": 1.5,
    },
    "hmmpc": {
        "pitch_max": 0.0039,
        "pitch_settle": 4.3,
        "roll_max": 0.0051,
        "roll_settle": 4.8,
        "yaw_max": 0.1391,
        "yaw_settle": 0.25,
        "rmse_x": 0.017712,
        "rmse_y": 0.013494,
        "rmse_z": 0.48828,
    },
}


def json_safe(x: Any) -> Any:
    """Strict JSON: NaN / inf -> null, numpy scalars and arrays -> Python."""
    if isinstance(x, dict):
        return {str(k): json_safe(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [json_safe(v) for v in x]
    if isinstance(x, np.ndarray):
        return json_safe(x.tolist())
    if isinstance(x, bool | np.bool_):
        return bool(x)
    if isinstance(x, np.integer):
        return int(x)
    if isinstance(x, float | np.floating):
        return float(x) if math.isfinite(x) else None
    return x


def _fmt(x: float | None, digits: int = 4, inf_text: str = "n/a") -> str:
    """Number for the table; None / NaN -> "n/a", inf -> ``inf_text`` ("never" for settle
    times, whose NaN is ordered as +inf by the aggregation)."""
    if x is None or not math.isfinite(x):
        return inf_text if x is not None and math.isinf(x) else "n/a"
    if x == 0.0:
        return "0"
    return f"{x:.{digits}g}"


def format_table(summary: dict[str, Any]) -> str:
    """Markdown: one row per metric, one column per controller, "median [2.5 %, 97.5 %]"
    over seeds, the paper's value in parentheses where it printed one."""
    names: list[str] = summary["controllers"]
    res = summary["results"]
    n = len(summary["seeds"])
    sc = summary["scenario"]
    head = (
        f"Scenario {sc['name']}/{sc['variant']}, {sc['duration_s']:g} s, {n} seed(s); "
        f"plant mass x{summary['mass_scale']:g}, inertia x{summary['inertia_scale']:g} "
        "(controllers designed on nominal). Cells: median [2.5 %, 97.5 %] over seeds "
        "(paper's value). Paper: Table 3 (probably max |angle|; its yaw number is set beside"
        " our max |yaw error|, as max |yaw| on the helix is ~pi) and Fig. 10 (final RMSE, "
        "its Z includes a take-off: compare Z with --variant faithful_jump)."
    )
    lines = [head, "", "| metric | " + " | ".join(names) + " |", "|---" * (len(names) + 1) + "|"]
    for label, key, pk in _table_rows(summary):
        if not any(key in res[c]["median"] for c in names):
            continue
        digits = 3 if "solve" in key or "realtime" in key else 4
        cells = " | ".join(_cell(res[c], n, PAPER.get(c, {}), key, pk, digits) for c in names)
        lines.append(f"| {label} | " + cells + " |")
    lines += _paired_lines(summary["paired"])
    if not summary["crn"]["ok"]:
        lines += ["", "WARNING: common random numbers broken: wind differs across controllers"]
    return "\n".join(lines)


def _cell(
    res: dict[str, Any],
    n: int,
    paper: dict[str, float],
    key: str,
    paper_key: str | None = None,
    digits: int = 4,
) -> str:
    """One controller's cell: median [interval] over ``n`` seeds, NaN count, paper value."""
    med = res["median"].get(key)
    lo, hi = res["ci95"].get(key, [None, None])
    settle = "settle" in key
    inf_text = "never" if settle else "n/a"
    s = _fmt(med, digits, inf_text)
    if n > 1 and med is not None:
        s += f" [{_fmt(lo, 3, inf_text)}, {_fmt(hi, 3, inf_text)}]"
    nan = res["nan_count"].get(key)
    if nan and (settle or nan < n):
        s += f" ({nan}/{n} {inf_text})"
    pv = paper.get(paper_key) if paper_key else None
    if pv is not None:
        s += f" (paper {pv:g})"
    return s


def _table_rows(summary: dict[str, Any]) -> list[tuple[str, str, str | None]]:
    """(label, flattened metric key, key in `PAPER` or None) of every row, in order."""
    names: list[str] = summary["controllers"]
    res = summary["results"]
    sc = summary["scenario"]
    rows: list[tuple[str, str, str | None]] = []
    for axis in ("pitch", "roll"):
        rows += [
            (f"max \\|{axis}\\| (rad)", f"attitude.{axis}.max_abs_rad", f"{axis}_max"),
            (f"max \\|{axis} - sp\\| (rad)", f"attitude.{axis}.max_abs_err_rad", None),
            (
                f"{axis} settle, worst event (s)",
                f"attitude.{axis}.settle_worst_s",
                f"{axis}_settle",
            ),
        ]
    rows += [
        ("max \\|yaw - sp\\| (rad)", "attitude.yaw.max_abs_err_rad", "yaw_max"),
        ("yaw settle, worst event (s)", "attitude.yaw.settle_worst_s", "yaw_settle"),
        ("position RMSE X/N (m)", "position.rmse_m.0", "rmse_x"),
        ("position RMSE Y/E (m)", "position.rmse_m.1", "rmse_y"),
        ("position RMSE Z/D (m)", "position.rmse_m.2", "rmse_z"),
    ]
    late = f"t >= {_fmt(sc['metrics']['rmse_exclude_s'])} s"
    rows += [
        (f"position RMSE X/N, {late} (m)", "position.rmse_late_m.0", None),
        (f"position RMSE Y/E, {late} (m)", "position.rmse_late_m.1", None),
        (f"position RMSE Z/D, {late} (m)", "position.rmse_late_m.2", None),
        ("torque effort, int \\|tau\\|^2 (N^2 m^2 s)", "effort.torque_sq_int_total_nm2_s", None),
        ("rotor speed dev. RMS (rad/s)", "effort.rotor_dev_rms_rad_s", None),
        ("saturated ticks (fraction)", "saturation.any", None),
        ("real-time factor", "realtime_factor", None),
    ]
    loops = sorted(
        {k.split(".")[1] for c in names for k in res[c]["median"] if k.startswith("solve_time.")}
    )
    for loop in loops:
        for st in ("median_s", "p99_s", "max_s"):
            rows.append((f"{loop} solve {st[:-2]} (s)", f"solve_time.{loop}.{st}", None))
    return rows


def _paired_lines(pair: dict[str, Any]) -> list[str]:
    """The paired-comparison table (champion minus each other controller), if any."""
    vs = pair.get("vs", {})
    if not vs:
        return []
    ch = pair["champion"]
    lines = [
        "",
        f"Paired over seeds, {ch} minus other (negative = {ch} better), "
        f"and fraction of seeds {ch} wins:",
        "",
    ]
    keys = list(next(iter(vs.values())).keys())
    lines += ["| metric | " + " | ".join(vs) + " |", "|---" * (len(vs) + 1) + "|"]
    for k in keys:
        cells = []
        for o in vs:
            p = vs[o].get(k)
            cells.append(
                "n/a"
                if p is None
                else f"{_fmt(p['median_diff'], 3)} (wins {p['win_fraction']:.0%})"
            )
        lines.append(f"| {k} | " + " | ".join(cells) + " |")
    return lines


def write_report(
    summary: dict[str, Any],
    runs: Mapping[tuple[str, int], RunOutput],
    out: Path,
    *,
    csv: bool,
    plots: bool,
    title: str,
) -> None:
    """Write the plots, ``table.md`` and ``metrics.json`` of ``summary`` into ``out``;
    ``summary["files"]`` lists what the folder holds (the history CSVs, written by the runs
    themselves, included when ``csv``). ``runs``: every (controller, seed) output."""
    names: list[str] = summary["controllers"]
    seeds: list[int] = summary["seeds"]
    files = ["metrics.json", "table.md"]
    if csv:
        files += [f"history_{c}_seed{seeds[0]}.csv" for c in names]
    if plots:
        files += _plot(summary, runs, out, title)
    summary["files"] = files
    (out / "table.md").write_text(format_table(summary) + "\n")
    (out / "metrics.json").write_text(
        json.dumps(json_safe(summary), indent=1, allow_nan=False) + "\n"
    )


def _plot(
    summary: dict[str, Any], runs: Mapping[tuple[str, int], RunOutput], out: Path, title: str
) -> list[str]:
    """The comparison figures (first seed's histories, every seed's running RMSE)."""
    from hmmpc_offboard.evaluation import plots as P

    names: list[str] = summary["controllers"]
    seeds: list[int] = summary["seeds"]
    hist = {c: runs[(c, seeds[0])].history for c in names}
    hist = {c: h for c, h in hist.items() if h is not None}
    curves = {
        c: (
            runs[(c, seeds[0])].rmse_t_s,
            np.stack([runs[(c, s)].running_rmse_m for s in seeds]),
        )
        for c in names
    }
    ev_t = [e["t_s"] for e in summary["events"]]
    return [
        p.name
        for p in P.all_plots(
            hist, curves, out, events_s=ev_t, paper_rmse=PAPER["hmmpc"], title=title
        )
    ]
