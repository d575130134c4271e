"""Campaigns end to end: the table, resuming, a SIGKILL halfway, faults isolated to their
run, and the Ray engine giving the local engine's numbers."""

import dataclasses
import json
import os
import signal
import subprocess
import sys
import time

import pytest

from hmmpc_offboard.evaluation.campaign import JOURNAL, TABLE, read_journal, run_campaign
from hmmpc_offboard.evaluation.campaign_config import load_campaign
from hmmpc_offboard.evaluation.engines import LocalEngine

# Campaigns: process pools (and Ray) of many runs each; the campaign's parts have unit
# tests in tests/unit/hmmpc_offboard/evaluation/. Run by `python -m pytest` and CI.
pytestmark = pytest.mark.slow

TINY = """
name = "tiny"
scenario = "paper"
duration_s = {dur}
controllers = ["pid", "hinf"]
seeds = {seeds}
champion = "hinf"
pairs = ["pid-hinf"]
[sweep]
design = "grid"
[[sweep.params]]
name = "wind_w20_m_s"
values = [0.0, 4.0]
[[sweep.params]]
name = "mass_scale"
values = [1.0, 1.4]
"""

# Columns that depend on the machine or the moment, not on the run.
VOLATILE = {"wall_time_s", "realtime_factor", "finished_unix_s", "engine"}


def _camp(tmp_path, dur=0.4, seeds=2):
    p = tmp_path / "tiny.toml"
    p.write_text(TINY.format(dur=dur, seeds=seeds))
    return load_campaign(p)


def _stable(rows):
    return {r["run_id"]: {k: v for k, v in r.items() if k not in VOLATILE} for r in rows}


def test_campaign_writes_one_row_per_run_and_a_report(tmp_path):
    import pyarrow.parquet as pq

    camp = _camp(tmp_path)
    out = tmp_path / "out"
    s = run_campaign(camp, out, progress=False)
    assert s["runs_total"] == 16 and s["runs_done_now"] == 16
    table = pq.read_table(out / TABLE).to_pylist()
    assert len(table) == 16 and len({r["run_id"] for r in table}) == 16
    assert {r["outcome"] for r in table} == {"ok"}
    assert {(r["p_wind_w20_m_s"], r["p_mass_scale"]) for r in table} == {
        (0.0, 1.0),
        (0.0, 1.4),
        (4.0, 1.0),
        (4.0, 1.4),
    }
    # Common random numbers: both controllers saw the same wind at a point and seed.
    winds = {}
    for r in table:
        winds.setdefault((r["p_wind_w20_m_s"], r["p_mass_scale"], r["seed"]), set()).add(
            r["wind_sha256"]
        )
    assert all(len(v) == 1 for v in winds.values())
    assert (out / "report.md").exists() and (out / "envelope_mass_scale.png").exists()
    summary = json.loads((out / "summary.json").read_text())
    assert summary["paired"]["vs"]["pid"]["rmse_3d_m"]["n"] == 8
    by_mass = summary["pairs"]["pid-hinf"]["by"]["mass_scale"]
    assert [e["level"] for e in by_mass] == [1.0, 1.4]
    assert all(e["max_att_err_rad"]["n"] == 4 for e in by_mass)
    assert "## Paired: pid - hinf" in (out / "report.md").read_text()


def test_rerun_skips_finished_runs_and_a_torn_line_is_dropped(tmp_path):
    camp = _camp(tmp_path)
    out = tmp_path / "out"
    first = run_campaign(camp, out, progress=False, max_runs=5, report=False)
    assert first["runs_done_now"] == 5
    with (out / JOURNAL).open("a") as fh:
        fh.write('{"run_id": "torn", "contr')  # a kill in the middle of a write
    second = run_campaign(camp, out, progress=False)
    assert second["runs_skipped"] == 5 and second["runs_done_now"] == 11
    assert second["torn_journal_lines"] == 1
    rows, _ = read_journal(out)
    assert len(rows) == 16


def test_an_edited_tolerance_reclassifies_finished_runs(tmp_path):
    out = tmp_path / "out"
    run_campaign(_camp(tmp_path), out, progress=False, report=False)
    camp = _camp(tmp_path)
    strict = dataclasses.replace(
        camp, tolerance=dataclasses.replace(camp.tolerance, rmse_3d_m=1e-6)
    )
    s = run_campaign(strict, out, progress=False)
    assert s["runs_done_now"] == 0
    summary = json.loads((out / "summary.json").read_text())
    assert all(v["in_tolerance_rate"] == 0.0 for v in summary["overall"].values())


def test_a_changed_scenario_is_not_mixed_with_old_results(tmp_path):
    out = tmp_path / "out"
    run_campaign(_camp(tmp_path, dur=0.4), out, progress=False, report=False)
    s = run_campaign(_camp(tmp_path, dur=0.5), out, progress=False, report=False)
    assert s["runs_skipped"] == 0 and s["runs_done_now"] == 16


def test_a_crashed_worker_loses_only_its_own_run(tmp_path):
    from fakes.faulty_runs import crash_on_seed_2

    camp = _camp(tmp_path, seeds=3)
    out = tmp_path / "out"
    s = run_campaign(camp, out, engine=LocalEngine(2, run=crash_on_seed_2), progress=False)
    rows, _ = read_journal(out)
    by_outcome = {}
    for r in rows.values():
        by_outcome.setdefault(r["outcome"], []).append(r["seed"])
    assert sorted(set(by_outcome["crashed"])) == [2] and len(by_outcome["crashed"]) == 8
    assert sorted(set(by_outcome["ok"])) == [1, 3] and len(by_outcome["ok"]) == 16
    assert s["outcomes"] == {"ok": 16, "crashed": 8}
    # Crashed runs are retried on the next run of the campaign (finished ones are not).
    again = run_campaign(camp, out, progress=False, report=False)
    assert again["runs_done_now"] == 8 and again["outcomes"] == {"ok": 24}


def test_an_exception_in_a_run_is_a_row_not_a_stop(tmp_path):
    from fakes.faulty_runs import raise_on_seed_2

    camp = _camp(tmp_path, seeds=2)
    out = tmp_path / "out"
    s = run_campaign(camp, out, engine=LocalEngine(1, run=raise_on_seed_2), progress=False)
    assert s["outcomes"] == {"ok": 8, "error": 8}
    rows, _ = read_journal(out)
    assert {r["message"] for r in rows.values() if r["outcome"] == "error"} == {
        "RuntimeError: injected failure"
    }


def test_sigkill_halfway_then_rerun_completes_without_redoing(tmp_path):
    camp_file = tmp_path / "tiny.toml"
    camp_file.write_text(TINY.format(dur=1.0, seeds=3))
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "hmmpc_offboard.cli", "campaign", str(camp_file)]
    cmd += ["--out", str(out), "--workers", "2"]
    proc = subprocess.Popen(cmd, start_new_session=True, stderr=subprocess.DEVNULL)
    journal = out / JOURNAL
    deadline = time.monotonic() + 240
    while time.monotonic() < deadline:
        if journal.exists() and journal.read_text().count("\n") >= 6:
            break
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    before, _ = read_journal(out)
    assert 6 <= len(before) < 24
    s = run_campaign(load_campaign(camp_file), out, progress=False)
    after, _ = read_journal(out)
    assert s["runs_skipped"] == len(before)
    assert s["runs_done_now"] == 24 - len(before)
    assert len(after) == 24
    for rid, row in before.items():  # not redone: the journal still holds the first row
        assert after[rid]["finished_unix_s"] == row["finished_unix_s"]


def test_ray_engine_gives_the_local_engines_numbers(tmp_path):
    ray = pytest.importorskip("ray", reason="ray is in the dev extra; install .[dev]")
    from hmmpc_offboard.evaluation.engines import RayEngine

    camp = _camp(tmp_path, seeds=1)
    local = run_campaign(camp, tmp_path / "local", progress=False, report=False)
    eng = RayEngine(workers=2)
    try:
        remote = run_campaign(camp, tmp_path / "ray", engine=eng, progress=False, report=False)
    finally:
        eng.shutdown()
    assert not ray.is_initialized()
    assert local["runs_done_now"] == remote["runs_done_now"] == 8
    a, _ = read_journal(tmp_path / "local")
    b, _ = read_journal(tmp_path / "ray")
    # Equal to 1e-9, not bit for bit: the preview MPC's condensed matrices (50 steps) are
    # large enough for numpy's BLAS to thread their products, and Ray's workers run it on
    # one thread: the same sums in another order (1e-15 relative, grown to ~1e-12 by a flight).
    sa, sb = _stable(a.values()), _stable(b.values())
    assert sa.keys() == sb.keys()
    for run_id, ra in sa.items():
        rb = sb[run_id]
        assert ra.keys() == rb.keys(), run_id
        for k, v in ra.items():
            if isinstance(v, float) and isinstance(rb[k], float):
                assert rb[k] == pytest.approx(v, rel=1e-9, abs=1e-15, nan_ok=True), (run_id, k)
            else:
                assert rb[k] == v, (run_id, k)
    assert {r["engine"] for r in b.values()} == {"ray"}
