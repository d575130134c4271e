"""`hmmpc design`: the report's numbers are the flying controller's and verify independently."""

import json

import numpy as np

from hmmpc_offboard.cli import main
from hmmpc_offboard.control.attitude import AngleLoop
from hmmpc_offboard.evaluation.design_report import design_report


def test_report_matches_the_flying_angle_loop_and_norms_agree(paper_params):
    rep = design_report(paper_params)
    loop = AngleLoop(mode="hmmpc")
    for i, ax in enumerate(rep["angle_loop"]["axes"].values()):
        assert np.allclose(ax["K"][0], loop.k[i, [i, 3 + i]])
        assert ax["gamma"] > ax["gamma_opt"] > 0
        assert ax["achieved_norm_hamiltonian"] <= ax["gamma"]
        assert abs(ax["achieved_norm_sweep"] - ax["achieved_norm_hamiltonian"]) < 1e-3 * ax["gamma"]
        assert ax["achieved_norm_hamiltonian"] < ax["lqr_norm_same_weights"]
        assert ax["closed_loop_pole_radius"] < 1.0


def test_design_cli_prints_json(capsys, tmp_path):
    assert main(["design", "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert set(rep["angle_loop"]["axes"]) == {"roll", "pitch", "yaw"}
    assert "Q" in rep["angle_loop"]["axes"]["roll"]["matrices"]
    bad = tmp_path / "bad.toml"
    bad.write_text("[vehicle]\nmass_kg = -1\n")
    assert main(["design", "--vehicle", str(bad)]) == 2
    assert "mass_kg" in capsys.readouterr().err
