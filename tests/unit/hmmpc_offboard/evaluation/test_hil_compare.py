"""`hmmpc compare --autopilot px4-sitl`: its argument checks and its report of flights."""

from __future__ import annotations

import json
import math

import pytest

from hmmpc_offboard.cli import main
from hmmpc_offboard.errors import ConfigError
from hmmpc_offboard.evaluation.hil_compare import _check, summarise, table_markdown


def _rec(ctrl, seed, truth_rmse, rate_rms, outcome="completed"):
    return {
        "controller": ctrl,
        "seed": seed,
        "outcome": outcome,
        "metrics": {"rmse_m": truth_rmse * 0.9, "omega_x_rms_rad_s": rate_rms},
        "truth": {"truth_rmse_m": truth_rmse},
        "lockstep_realtime_factor": 1.0,
    }


def test_paired_differences_use_only_seeds_both_completed():
    recs = [
        _rec("hmmpc", 1, 0.10, 0.03),
        _rec("px4-own", 1, 0.20, 0.01),
        _rec("hmmpc", 2, 0.30, 0.03),
        _rec("px4-own", 2, 0.25, 0.01),
        _rec("hmmpc", 3, 0.05, 0.03),
        _rec("px4-own", 3, math.nan, 0.01, outcome="failsafe"),
    ]
    s = summarise(recs, ["hmmpc", "px4-own"])
    p = s["paired_hmmpc_minus_px4_own"]["truth_rmse_m"]
    assert p["n"] == 2 and p["hmmpc_wins"] == 1
    assert p["per_seed"] == pytest.approx([-0.10, 0.05])
    assert s["controllers"]["px4-own"]["completed"] == 2
    assert s["controllers"]["hmmpc"]["median"]["truth_rmse_m"] == pytest.approx(0.10)
    md = table_markdown({**s, "scenario": "paper", "autopilot": "px4-sitl", "setup": "x"})
    assert "| position RMSE vs truth [m] | 0.1 | 0.225 | -0.025 (1/2) |" in md
    json.dumps(s, allow_nan=True)


def test_bad_arguments_name_what_is_allowed(tmp_path):
    with pytest.raises(ConfigError, match="allowed hmmpc, px4-own"):
        _check(["pid"], 1, str(tmp_path), "paper")
    with pytest.raises(ConfigError, match="allowed paper, hover"):
        _check(["hmmpc"], 1, str(tmp_path), "stress")
    with pytest.raises(ConfigError, match="no bin/px4 there"):
        _check(["hmmpc"], 1, str(tmp_path), "paper")
    with pytest.raises(ConfigError, match=r"seeds = 0"):
        _check(["hmmpc"], 0, str(tmp_path), "paper")


def test_cli_refuses_px4_flags_without_the_autopilot(tmp_path, capsys, monkeypatch):
    monkeypatch.delenv("HMMPC_PX4_BUILD", raising=False)
    assert main(["compare", "--wind", "w.toml", "--seeds", "1", "--out", str(tmp_path)]) == 2
    assert "--wind is for --autopilot px4-sitl" in capsys.readouterr().err
    assert main(["compare", "--autopilot", "px4-sitl", "--seeds", "1", "--out", str(tmp_path)]) == 2
    assert "needs --px4" in capsys.readouterr().err
