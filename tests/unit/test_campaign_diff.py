"""evaluation.campaign_diff (benchmarks/campaign_diff.py): identical tables pass, a changed
metric or a missing run fails."""

from hmmpc_offboard.evaluation import campaign_diff


def test_identical_apart_from_volatile_columns():
    a = {"r1": {"run_id": "r1", "rmse_3d_m": 0.1, "wall_time_s": 1.0, "engine": "local"}}
    b = {"r1": {"run_id": "r1", "rmse_3d_m": 0.1, "wall_time_s": 2.0, "engine": "ray"}}
    assert campaign_diff.diff(a, b) == (1, {}, [])


def test_a_changed_value_and_a_missing_run_are_reported():
    a = {"r1": {"run_id": "r1", "rmse_3d_m": 0.1, "outcome": "ok"}, "r2": {"run_id": "r2"}}
    b = {"r1": {"run_id": "r1", "rmse_3d_m": 0.1 + 1e-12, "outcome": "lost"}}
    n, worst, only = campaign_diff.diff(a, b)
    assert n == 1 and only == ["r2"]
    assert worst["rmse_3d_m"] > 0 and worst["outcome"] == float("inf")
