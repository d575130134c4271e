"""A campaign's report: per swept parameter and controller, the success rate, the in-tolerance
rate, max tilt, max attitude error and RMSE; paired differences on common random numbers;
the envelope (where each controller first loses the vehicle or leaves the tolerance).

Owns `summarise` (rows -> a JSON-ready dict), `format_report` (markdown), the plots (one PNG
per swept parameter) and `write_campaign_report` (``report.md``, ``summary.json``,
``envelope_<param>.png`` in the output folder).

Grouping: a parameter's level is its value for a grid; for a Latin hypercube its runs are
binned into ``LHS_BINS`` quantile bins (a level is then the bin's median value). Every other
parameter is marginalised over (all its values pooled at each level).

Pairing: runs of two controllers pair when they share point and seed (the same wind, the
same pulses: common random numbers); a pair's difference is champion - other (lower is
better), summarised by the median difference, a bootstrap 95 % interval of that median
(seeded, 2000 resamples), the champion's win fraction (ties count half) and the two-sided
Wilcoxon signed-rank p-value. A lost run's metric counts as +inf (it loses every pair).

Units: those of the columns (SI; angles in rad).
"""

from __future__ import annotations

import json
import math
from collections import defaultdict
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from hmmpc_offboard.evaluation.campaign_config import CampaignConfig
from hmmpc_offboard.evaluation.report import json_safe
from hmmpc_offboard.evaluation.sweep import PARAMS

__all__ = ["LHS_BINS", "PAIRED_METRICS", "format_report", "summarise", "write_campaign_report"]

LHS_BINS = 5
PAIRED_METRICS = ("rmse_3d_m", "max_att_err_rad", "max_tilt_rad")
_LEVEL_METRICS = ("max_tilt_rad", "max_att_err_rad", "rmse_3d_m", "angle_constraint_active_frac")


def _swept(camp: CampaignConfig) -> list[str]:
    return [p.name for p in camp.sweep.params]


def _levels(camp: CampaignConfig, rows: Sequence[Mapping[str, Any]], name: str) -> list[float]:
    """Each row's level of parameter ``name`` (see the module docstring)."""
    vals = np.array([float(r[f"p_{name}"]) for r in rows])
    if camp.sweep.design == "grid":
        return vals.tolist()
    edges = np.quantile(vals, np.linspace(0.0, 1.0, LHS_BINS + 1))
    idx = np.clip(np.searchsorted(edges, vals, side="right") - 1, 0, LHS_BINS - 1)
    med = [
        float(np.median(vals[idx == b])) if np.any(idx == b) else math.nan for b in range(LHS_BINS)
    ]
    return [med[i] for i in idx]


# Lower is better for these; a lost run is their worst value. Others are reported as flown.
_WORST_WHEN_LOST = {"rmse_3d_m", "max_att_err_rad", "max_tilt_rad"}


def _value(r: Mapping[str, Any], key: str) -> float:
    if r["outcome"] == "lost" and key in _WORST_WHEN_LOST:
        return math.inf
    v = r.get(key)
    return math.nan if v is None else float(v)


def _median(xs: Sequence[float]) -> float:
    a = np.array([x for x in xs if not math.isnan(x)], float)
    return float(np.median(a)) if a.size else math.nan


def _pair_key(r: Mapping[str, Any]) -> tuple[Any, ...]:
    """Point and seed: what two controllers' runs share under common random numbers."""
    pt = tuple(sorted((k, v) for k, v in r.items() if k.startswith("p_") and v is not None))
    return pt, r["seed"]


def _pair(
    ra: Sequence[Mapping[str, Any]], rb: Sequence[Mapping[str, Any]], rng: np.random.Generator
) -> dict[str, Any]:
    """`_paired` per metric over the runs of ``ra`` and ``rb`` sharing point and seed."""
    a_by = {_pair_key(r): r for r in ra}
    b_by = {_pair_key(r): r for r in rb}
    common = [k for k in a_by if k in b_by]
    out: dict[str, Any] = {}
    for m in PAIRED_METRICS:
        a = np.array([_value(a_by[k], m) for k in common])
        b = np.array([_value(b_by[k], m) for k in common])
        out[m] = _paired(a, b, rng)
    act = [a_by[k].get("angle_constraint_active_frac") for k in common]
    out["angle_constraint_active_frac_median"] = _median(
        [math.nan if v is None else float(v) for v in act]
    )
    return out


def _paired(a: np.ndarray, b: np.ndarray, rng: np.random.Generator) -> dict[str, float]:
    from scipy.stats import wilcoxon

    ok = ~(np.isnan(a) | np.isnan(b))
    a, b = a[ok], b[ok]
    n = len(a)
    if n == 0:
        return {"n": 0}
    wins = float(np.count_nonzero(a < b) + 0.5 * np.count_nonzero(a == b)) / n
    finite = np.isfinite(a) & np.isfinite(b)
    d = a[finite] - b[finite]
    out: dict[str, float] = {"n": n, "win_fraction": wins, "n_finite": int(d.size)}
    if d.size:
        out["median_diff"] = float(np.median(d))
        boot = np.median(d[rng.integers(0, d.size, size=(2000, d.size))], axis=1)
        out["ci95"] = [float(np.percentile(boot, 2.5)), float(np.percentile(boot, 97.5))]
        if np.any(d != 0.0):
            out["wilcoxon_p"] = float(wilcoxon(d).pvalue)
    return out


def _stats(rs: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """Counts, rates and medians of a group of runs."""
    n = len(rs)
    out: dict[str, Any] = {
        "n": n,
        "success_rate": sum(r["outcome"] == "ok" for r in rs) / n if n else math.nan,
        "in_tolerance_rate": sum(bool(r["in_tolerance"]) for r in rs) / n if n else math.nan,
        "failed_runs": sum(r["outcome"] in ("error", "crashed") for r in rs),
    }
    for k in _LEVEL_METRICS:
        out[f"median_{k}"] = _median([_value(r, k) for r in rs])
    return out


def _mildest(camp: CampaignConfig) -> dict[str, float]:
    """Each swept parameter's mildest value (its first listed value for a controller option)."""
    mild: dict[str, float] = {}
    for p in camp.sweep.params:
        if p.values:
            sev = PARAMS[p.name]
            mild[p.name] = (
                float(min(p.values, key=sev.severity_key)) if sev.severity else float(p.values[0])
            )
    return mild


def _envelope_edge(
    camp: CampaignConfig, sliced: Mapping[float, list[Mapping[str, Any]]], levels: list[float]
) -> dict[str, Any]:
    """The first level (mild to severe) where a run is lost / the in-tolerance rate drops."""
    edge = [_stats(sliced[x]) | {"level": x} for x in levels if sliced[x]]
    first_lost = next((x["level"] for x in edge if x["success_rate"] < 1.0), None)
    first_out = next(
        (x["level"] for x in edge if x["in_tolerance_rate"] < camp.tolerance.envelope_rate),
        None,
    )
    return {"first_loss": first_lost, "first_out_of_tolerance": first_out}


def _param_summary(
    camp: CampaignConfig,
    rows: Sequence[Mapping[str, Any]],
    by_c: Mapping[str, list[Mapping[str, Any]]],
    name: str,
    mild: Mapping[str, float],
) -> tuple[dict[str, Any], dict[str, Any]]:
    """Per controller and level of parameter ``name``: the stats, and the envelope."""
    levels_all = _levels(camp, rows, name)
    lv = {id(r): x for r, x in zip(rows, levels_all, strict=True)}
    levels = sorted(set(levels_all), key=PARAMS[name].severity_key)
    table: dict[str, Any] = {}
    env: dict[str, Any] = {}
    for c, rs in by_c.items():
        rs_by_level: dict[float, list[Mapping[str, Any]]] = defaultdict(list)
        for r in rs:
            rs_by_level[lv[id(r)]].append(r)
        table[c] = [{"level": x, **_stats(rs_by_level[x])} for x in levels]
        # The edge along this parameter with every other one at its mildest (a grid's
        # one-factor slice); pooled over the others for a hypercube, which has no slice.
        sliced: dict[float, list[Mapping[str, Any]]] = defaultdict(list)
        for r in rs:
            if camp.sweep.design != "grid" or all(
                r[f"p_{o}"] == mild[o] for o in mild if o != name
            ):
                sliced[lv[id(r)]].append(r)
        if PARAMS[name].severity:
            env[c] = _envelope_edge(camp, sliced, levels)
    entry = {
        "unit": PARAMS[name].unit,
        "harder_when_higher": PARAMS[name].harder_when_higher,
        "levels": levels,
        "controllers": table,
    }
    return entry, env


def _extra_pair(
    camp: CampaignConfig,
    rows: Sequence[Mapping[str, Any]],
    ra: Sequence[Mapping[str, Any]],
    rb: Sequence[Mapping[str, Any]],
    rng: np.random.Generator,
) -> dict[str, Any]:
    """One of ``pairs``: overall and at every level of every swept parameter."""
    entry: dict[str, Any] = {"overall": _pair(ra, rb, rng), "by": {}}
    for name in _swept(camp):
        lv = dict(zip(map(id, rows), _levels(camp, rows, name), strict=True))
        levels = sorted({lv[id(r)] for r in rows})
        entry["by"][name] = [
            {
                "level": x,
                **_pair([r for r in ra if lv[id(r)] == x], [r for r in rb if lv[id(r)] == x], rng),
            }
            for x in levels
        ]
    return entry


def summarise(camp: CampaignConfig, rows: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """Per controller overall, per swept parameter and level, paired and the envelope."""
    ctrls = camp.labels()
    rng = np.random.default_rng(0)  # one stream, drawn in this order: champion, then pairs
    by_c: dict[str, list[Mapping[str, Any]]] = {
        c: [r for r in rows if r["controller"] == c] for c in ctrls
    }
    per_param: dict[str, Any] = {}
    envelope: dict[str, Any] = {}
    mild = _mildest(camp)
    for name in _swept(camp):
        per_param[name], env = _param_summary(camp, rows, by_c, name, mild)
        if env:
            envelope[name] = env
    paired: dict[str, Any] = {"champion": camp.champion, "vs": {}}
    if camp.champion in ctrls:
        for c in ctrls:
            if c != camp.champion:
                paired["vs"][c] = _pair(by_c[camp.champion], by_c[c], rng)
    # Extra pairs (``pairs = ["mpc-lqr", ...]``): overall and at every level of every
    # swept parameter, i.e. where one beats the other and where it does not.
    extra: dict[str, Any] = {}
    for spec in camp.pairs:
        a_name, b_name = spec.split("-", 1)
        extra[spec] = _extra_pair(camp, rows, by_c[a_name], by_c[b_name], rng)
    return {
        "campaign": camp.name,
        "scenario": camp.scenario,
        "design": camp.sweep.design,
        "controllers": ctrls,
        "runs": len(rows),
        "overall": {c: _stats(by_c[c]) for c in ctrls},
        "per_param": per_param,
        "paired": paired,
        "pairs": extra,
        "envelope": envelope,
        "tolerance": {
            "rmse_3d_m": camp.tolerance.rmse_3d_m,
            "max_att_err_rad": camp.tolerance.max_att_err_rad,
            "envelope_rate": camp.tolerance.envelope_rate,
        },
    }


def _f(x: Any, d: int = 3) -> str:
    if x is None:
        return "-"
    x = float(x)
    if math.isnan(x):
        return "n/a"
    if math.isinf(x):
        return "lost"
    return f"{x:.{d}g}"


def _overall_lines(s: Mapping[str, Any]) -> list[str]:
    tol = s["tolerance"]
    lines = [
        f"# Campaign `{s['campaign']}` ({s['runs']} runs, scenario `{s['scenario']}`, "
        f"{s['design']})",
        "",
        f"In tolerance: not lost, RMSE <= {tol['rmse_3d_m']:g} m and max attitude error <= "
        f"{tol['max_att_err_rad']:g} rad. Medians count a lost run as worst.",
        "",
        "| controller | runs | success | in tolerance | max tilt (rad) | max att. err (rad) "
        "| RMSE (m) | angle limits active |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for c in s["controllers"]:
        o = s["overall"][c]
        lines.append(
            f"| {c} | {o['n']} | {o['success_rate']:.1%} | {o['in_tolerance_rate']:.1%} | "
            f"{_f(o['median_max_tilt_rad'])} | {_f(o['median_max_att_err_rad'])} | "
            f"{_f(o['median_rmse_3d_m'])} | {_f(o['median_angle_constraint_active_frac'])} |"
        )
    return lines


def _champion_lines(s: Mapping[str, Any]) -> list[str]:
    pr = s["paired"]
    if not pr["vs"]:
        return []
    lines = [
        "",
        f"## Paired: {pr['champion']} - other (same point and seed; < 0: {pr['champion']} better)",
        "",
        "| other | metric | n | median diff [95 % CI] | win fraction | Wilcoxon p |",
        "|---|---|---|---|---|---|",
    ]
    for c, res in pr["vs"].items():
        for m, v in res.items():
            if not isinstance(v, dict) or not v.get("n"):
                continue
            ci = v.get("ci95")
            cis = f" [{_f(ci[0])}, {_f(ci[1])}]" if ci else ""
            lines.append(
                f"| {c} | {m} | {v['n']} | {_f(v.get('median_diff'))}{cis} | "
                f"{v['win_fraction']:.2f} | {_f(v.get('wilcoxon_p'), 2)} |"
            )
    return lines


def _pair_lines(spec: str, entry: Mapping[str, Any]) -> list[str]:
    a_name, b_name = spec.split("-", 1)
    lines = [
        "",
        f"## Paired: {a_name} - {b_name} (< 0: {a_name} better), overall and per level",
        "",
        "| where | angle limits active | RMSE diff (m) / win | max att. err diff (rad) / win "
        "| max tilt diff (rad) / win | n |",
        "|---|---|---|---|---|---|",
    ]
    rows_ = [("all", entry["overall"])]
    for name, per in entry["by"].items():
        rows_ += [(f"{name} = {_f(e['level'], 4)}", e) for e in per]
    for where, e in rows_:
        cells = []
        for m in PAIRED_METRICS:
            v = e[m]
            cells.append(
                f"{_f(v.get('median_diff'))} / {v['win_fraction']:.2f}" if v.get("n") else "-"
            )
        n = e[PAIRED_METRICS[0]].get("n", 0)
        lines.append(
            f"| {where} | {_f(e['angle_constraint_active_frac_median'])} | "
            + " | ".join(cells)
            + f" | {n} |"
        )
    return lines


def _envelope_lines(s: Mapping[str, Any]) -> list[str]:
    if not s["envelope"]:
        return []
    ctrls = s["controllers"]
    lines = [
        "",
        "## Envelope (first level, from mild to severe, where a run is lost / the "
        f"in-tolerance rate falls below {s['tolerance']['envelope_rate']:.0%}; a grid's other "
        "parameters at their mildest)",
        "",
        "| parameter | " + " | ".join(ctrls) + " |",
        "|---|" + "---|" * len(ctrls),
    ]
    for name, env in s["envelope"].items():
        unit = s["per_param"][name]["unit"]
        cells = [
            f"{_f(env[c]['first_loss'])} / {_f(env[c]['first_out_of_tolerance'])}" for c in ctrls
        ]
        lines.append(f"| {name} ({unit}) | " + " | ".join(cells) + " |")
    return lines


def _param_lines(s: Mapping[str, Any], name: str, pp: Mapping[str, Any]) -> list[str]:
    ctrls = s["controllers"]
    lines = [
        "",
        f"## vs {name} ({pp['unit']})",
        "",
        "| level | " + " | ".join(f"{c}: ok / tol / RMSE / tilt" for c in ctrls) + " |",
        "|---|" + "---|" * len(ctrls),
    ]
    for i, x in enumerate(pp["levels"]):
        cells = []
        for c in ctrls:
            e = pp["controllers"][c][i]
            cells.append(
                f"{e['success_rate']:.0%} / {e['in_tolerance_rate']:.0%} / "
                f"{_f(e['median_rmse_3d_m'])} / {_f(e['median_max_tilt_rad'])}"
            )
        lines.append(f"| {_f(x, 4)} | " + " | ".join(cells) + " |")
    return lines


def format_report(s: Mapping[str, Any]) -> str:
    """The summary as markdown: overall, paired, envelope, then a table per parameter."""
    lines = _overall_lines(s) + _champion_lines(s)
    for spec, entry in s.get("pairs", {}).items():
        lines += _pair_lines(spec, entry)
    lines += _envelope_lines(s)
    for name, pp in s["per_param"].items():
        lines += _param_lines(s, name, pp)
    return "\n".join(lines) + "\n"


def _plot(s: Mapping[str, Any], name: str, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    pp = s["per_param"][name]
    x = pp["levels"]
    fig, axs = plt.subplots(2, 2, figsize=(10, 7), sharex=True)
    panels = (
        ("success_rate", "success rate", False),
        ("in_tolerance_rate", "in-tolerance rate", False),
        ("median_rmse_3d_m", "median RMSE (m)", True),
        ("median_max_tilt_rad", "median max tilt (rad)", True),
    )
    for ax, (key, label, log) in zip(axs.flat, panels, strict=True):
        for c in s["controllers"]:
            y = [e[key] for e in pp["controllers"][c]]
            y = [math.nan if (v is None or math.isinf(v)) else v for v in y]
            ax.plot(x, y, marker="o", label=c)
        ax.set_ylabel(label)
        if log:
            ax.set_yscale("log")
        ax.grid(True, alpha=0.3)
    for ax in axs[1]:
        ax.set_xlabel(
            f"{name} ({pp['unit']})" + ("" if pp["harder_when_higher"] else ", lower = harder")
        )
    axs[0, 0].legend()
    fig.suptitle(f"{s['campaign']}: envelope vs {name}")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def write_campaign_report(
    camp: CampaignConfig, rows: Sequence[Mapping[str, Any]], out_dir: Path
) -> list[str]:
    """``report.md``, ``summary.json`` and a plot per swept parameter; returns their names."""
    s = summarise(camp, rows)
    files = ["report.md", "summary.json"]
    (out_dir / "report.md").write_text(format_report(s), encoding="utf-8")
    (out_dir / "summary.json").write_text(json.dumps(json_safe(s), indent=1), encoding="utf-8")
    for name in s["per_param"]:
        fn = f"envelope_{name}.png"
        _plot(s, name, out_dir / fn)
        files.append(fn)
    return files
