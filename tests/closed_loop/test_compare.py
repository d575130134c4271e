"""The paper comparison end to end on a short run: files, metrics.json structure, common
random numbers across controllers, scenario loading and argument errors."""

import csv
import json
import math
from pathlib import Path

import numpy as np
import pytest

from hmmpc_offboard.cli import main
from hmmpc_offboard.control.factory import CONTROLLERS
from hmmpc_offboard.errors import ConfigError
from hmmpc_offboard.evaluation.compare import run_comparison
from hmmpc_offboard.evaluation.scenario_build import build_reference
from hmmpc_offboard.evaluation.scenario_config import load_scenario
from hmmpc_offboard.evaluation.stats import aggregate, paired

ROOT = Path(__file__).resolve().parents[2]
PAPER_TOML = ROOT / "configs" / "scenarios" / "paper.toml"
# Two controllers keep the run short; prefer the pair the paper's claim is about.
PAIR = [c for c in ("px4", "hmmpc") if c in CONTROLLERS] or list(CONTROLLERS[:2])


def _wind_columns(path: Path) -> np.ndarray:
    with path.open() as fh:
        rows = list(csv.DictReader(fh))
    return np.array([[float(r[f"wind_{a}_m_s"]) for a in "ned"] for r in rows])


@pytest.fixture(scope="module")
def short_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("cmp")
    summary = run_comparison(
        "paper", controllers=PAIR, seeds=2, out_dir=out, duration_s=10.0, jobs=2, progress=False
    )
    return out, summary


@pytest.mark.slow
def test_writes_metrics_table_plots_and_csv(short_run):
    out, _ = short_run
    data = json.loads((out / "metrics.json").read_text())
    assert data["controllers"] == PAIR and data["seeds"] == [1, 2]
    assert data["scenario"]["variant"] == "clean" and data["scenario"]["duration_s"] == 10.0
    for c in PAIR:
        r = data["results"][c]
        assert set(r["per_seed"]) == {"1", "2"}
        m = r["per_seed"]["1"]
        for axis in ("roll", "pitch", "yaw"):
            a = m["attitude"][axis]
            assert a["max_abs_err_rad"] > 0.0
            assert {e["t_s"] for e in a["events"]} == {1.2}  # only the first gust in 10 s
        assert len(m["position"]["rmse_m"]) == 3
        assert all(0.0 < v < 1.0 for v in m["position"]["rmse_m"])
        assert m["non_finite_outputs"] == 0
        for key in ("attitude.pitch.max_abs_rad", "position.rmse_m.2", "saturation.any"):
            assert key in r["median"] and len(r["ci95"][key]) == 2
            lo, hi = r["ci95"][key]
            assert lo <= r["median"][key] <= hi
        assert (out / f"history_{c}_seed1.csv").stat().st_size > 0
    if "hmmpc" in PAIR:
        vs = data["paired"]["vs"]
        assert set(vs) == set(PAIR) - {"hmmpc"}
        p = next(iter(vs.values()))["position.rmse_3d_m"]
        assert p["n"] == 2 and 0.0 <= p["win_fraction"] <= 1.0
    for name in ("tracking_3d", "attitude", "attitude_error", "running_rmse", "wind"):
        assert (out / f"{name}.png").stat().st_size > 10_000
    table = (out / "table.md").read_text()
    assert "paper" in table and "max \\|pitch\\|" in table
    assert set(data["files"]) <= {p.name for p in out.iterdir()}


def test_runs_table_has_a_row_per_run_agreeing_with_metrics_json(short_run):
    import pyarrow.parquet as pq

    out, _ = short_run
    data = json.loads((out / "metrics.json").read_text())
    assert "runs.parquet" in data["files"]
    rows = pq.read_table(out / "runs.parquet").to_pylist()
    assert sorted((r["controller"], r["seed"]) for r in rows) == sorted(
        (c, s) for c in PAIR for s in (1, 2)
    )
    for r in rows:
        m = data["results"][r["controller"]]["per_seed"][str(r["seed"])]
        assert r["rmse_3d_m"] == m["position"]["rmse_3d_m"]
        assert r["p_mass_scale"] == 1.0 and r["outcome"] == "ok"
    assert len({r["run_id"] for r in rows}) == len(rows) and all(r["run_id"] for r in rows)


def test_common_random_numbers_same_wind_for_every_controller(short_run):
    out, summary = short_run
    digests = summary["crn"]["wind_sha256"]
    assert summary["crn"]["ok"]
    for s in ("1", "2"):
        assert len(set(digests[s].values())) == 1, digests[s]
    assert digests["1"][PAIR[0]] != digests["2"][PAIR[0]]  # seeds really differ
    w = [_wind_columns(out / f"history_{c}_seed1.csv") for c in PAIR]
    assert np.abs(w[0]).max() > 0.5  # the first gust blew
    assert np.array_equal(w[0], w[1])


def test_faithful_reference_takes_off_smoothly():
    cfg = load_scenario("paper")
    ref = build_reference(cfg, "faithful")
    start = cfg.variants.faithful
    r0 = ref.at(0.0)
    assert np.allclose(r0.pos_ned, start.pos_ned) and np.allclose(r0.vel_ned, 0.0)
    assert r0.yaw_rad == pytest.approx(start.start_yaw_rad)
    t1, eps = start.takeoff_s, 1e-6
    a, b = ref.at(t1 - eps), ref.at(t1)
    assert np.allclose(a.pos_ned, b.pos_ned, atol=1e-5)
    assert np.allclose(a.vel_ned, b.vel_ned, atol=1e-5)
    assert np.allclose(a.acc_ned, b.acc_ned, atol=1e-4)
    assert a.yaw_rad == pytest.approx(b.yaw_rad, abs=1e-5)
    speeds = [np.linalg.norm(ref.at(t).vel_ned) for t in np.linspace(0.0, t1, 200)]
    assert max(speeds) < 2.0  # a climb, not a teleport


def test_scenario_loader_names_bad_keys(tmp_path):
    text = PAPER_TOML.read_text()
    bad = tmp_path / "bad.toml"
    bad.write_text(text.replace("w20_m_s = 2.0", "w20_m_s = -1.0"))
    with pytest.raises(ConfigError, match=r"wind\.dryden\.w20_m_s = -1\.0.*allowed"):
        load_scenario(bad)
    bad.write_text(text.replace("peak_m_s = 2.7989", "peak_m_s = 2.7989\nbogus = 1"))
    with pytest.raises(ConfigError, match=r"unknown key 'wind\.gusts.*bogus"):
        load_scenario(bad)
    with pytest.raises(ConfigError, match=r"known: .*paper"):
        load_scenario("no_such_scenario")
    cfg = load_scenario(PAPER_TOML)  # a path works like a name
    assert cfg.vehicle_path().exists() and cfg.duration_s == 100.0


def test_unknown_controller_lists_allowed_names(tmp_path):
    with pytest.raises(ConfigError, match="unknown 'nope'; allowed: " + ", ".join(CONTROLLERS)):
        run_comparison("paper", controllers=["nope"], seeds=1, out_dir=tmp_path)


def test_mismatched_plant_runs_and_is_recorded():
    s = run_comparison(
        "paper",
        controllers=PAIR[:1],
        seeds=1,
        duration_s=1.0,
        jobs=1,
        progress=False,
        mass_scale=1.2,
        inertia_scale=1.3,
    )
    assert s["mass_scale"] == 1.2 and s["inertia_scale"] == 1.3
    assert s["results"][PAIR[0]]["per_seed"]["1"]["non_finite_outputs"] == 0
    with pytest.raises(ConfigError, match="mass_scale"):
        run_comparison("paper", controllers=PAIR[:1], seeds=1, mass_scale=5.0, jobs=1)


def test_aggregate_and_paired_statistics():
    a = [
        {"x": float(v), "settle_s": s}
        for v, s in zip(range(1, 6), [1.0, 2.0, math.nan, 3.0, math.nan], strict=True)
    ]
    agg = aggregate(a)
    assert agg["median"]["x"] == 3.0
    assert agg["ci95"]["x"] == pytest.approx([1.1, 4.9])
    assert agg["median"]["settle_s"] == 3.0  # NaN ("never") sorts last
    assert agg["nan_count"] == {"settle_s": 2}
    champ = [{"position": {"rmse_3d_m": v}} for v in (1.0, 2.0, 3.0, 4.0)]
    other = [{"position": {"rmse_3d_m": v}} for v in (2.0, 1.0, 3.5, 4.0)]
    p = paired(champ, other, keys=("position.rmse_3d_m",))["position.rmse_3d_m"]
    assert p["median_diff"] == pytest.approx(np.median([-1.0, 1.0, -0.5, 0.0]))
    assert p["win_fraction"] == pytest.approx((2 + 0.5) / 4)
    assert p["n"] == 4


def test_cli_compare_rejects_unknown_controller(tmp_path, capsys):
    rc = main(["compare", "--controllers", "pid,nope", "--seeds", "1", "--out", str(tmp_path)])
    assert rc == 2
    err = capsys.readouterr().err
    assert "nope" in err and "allowed" in err


def test_compare_a_stack_with_controller_files(tmp_path, capsys):
    """`--controllers` takes controller files: the runs go by the file's stem, fly its
    tuning, and a file stating a stack's simulator defaults flies exactly that stack."""
    from hmmpc_offboard.control.attitude import AngleLoopConfig

    a = AngleLoopConfig()  # the simulator's hmmpc tuning where `AngleTuning`'s differs
    same = tmp_path / "sim_hmmpc.toml"
    same.write_text(
        f'[runner]\ncontroller = "hmmpc"\n[runner.angle]\nrate_tau_s = {list(a.rate_tau_s)}\n'
        f"rate_delay_s = {a.rate_delay_s}\nq_angle = {list(a.q_angle)}\n"
        f"r_rate_sp = {list(a.r_rate_sp)}\n"
    )
    px4_file = ROOT / "configs" / "controllers" / "hmmpc_px4.toml"
    out = tmp_path / "out"
    argv = ["compare", "--controllers", f"hmmpc,{px4_file},{same}", "--seeds", "1"]
    argv += ["--duration-s", "3", "--jobs", "1", "--out", str(out)]
    assert main(argv) == 0
    data = json.loads((out / "metrics.json").read_text())
    assert data["controllers"] == ["hmmpc", "hmmpc_px4", "sim_hmmpc"]
    res = {c: data["results"][c]["per_seed"]["1"] for c in data["controllers"]}
    hist = {c: (out / f"history_{c}_seed1.csv").read_bytes() for c in data["controllers"]}
    assert hist["sim_hmmpc"] == hist["hmmpc"] != hist["hmmpc_px4"]
    strip = {"wall_time_s", "realtime_factor"}
    assert {k: v for k, v in res["sim_hmmpc"].items() if k not in strip} == {
        k: v for k, v in res["hmmpc"].items() if k not in strip
    }
    assert set(data["paired"]["vs"]) == {"hmmpc_px4", "sim_hmmpc"}
    assert "hmmpc_px4" in capsys.readouterr().out
