"""No numba compilation ever happens in flight: everything is compiled before the first step.

GIVEN `sim_bridge.jit.precompile` has run, WHEN the SITL flies every phase a flight has
(boot on the ground, arm, take-off, a mission in Dryden wind that follows the altitude, the
autopilot's landing and disarm) over the in-memory MAVLink link, the in-process simulator
flies in gusty wind, and the batch Dryden path generates a wind file, THEN no kernel gains a
signature that `jit.KERNELS` does not list -- a new one would have been a mid-flight JIT stall
(4 s on a cold cache: the first-run failure of `hmmpc demo`).
"""

from __future__ import annotations

import importlib
import pkgutil
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from numba.core.registry import CPUDispatcher

import sim_bridge
from hmmpc_offboard.control.factory import build_controller
from hmmpc_offboard.evaluation.simulate import simulate
from hmmpc_offboard.model import NominalModel
from hmmpc_offboard.runtime.config import RunnerConfig
from hmmpc_offboard.runtime.missions import load_mission
from hmmpc_offboard.runtime.runner import Runner
from hmmpc_offboard.runtime.simlink import InProcessSitl
from hmmpc_offboard.trajectory import Hover
from sim_bridge import jit
from sim_bridge.bridge import BridgeConfig
from sim_bridge.wind import DrydenWind, load_wind

ROOT = Path(__file__).resolve().parents[2]


def test_every_compiled_kernel_of_the_bridge_is_listed():
    listed = {id(d) for d, _ in jit.KERNELS.values()} | {id(d) for d in jit.INTERNAL.values()}
    found = []
    # Every module of every subpackage (the Dryden kernels live in sim_bridge/wind/).
    for info in pkgutil.walk_packages(sim_bridge.__path__, "sim_bridge."):
        mod = importlib.import_module(info.name)
        for name, obj in vars(mod).items():
            if isinstance(obj, CPUDispatcher) and obj.__module__ == mod.__name__:
                found.append((f"{info.name}.{name}", id(obj) in listed))
    assert found, "no numba kernel found: the scan is broken"
    assert any(n.startswith("sim_bridge.wind.") for n, _ in found), "wind kernels not scanned"
    assert [n for n, ok in found if not ok] == []


@pytest.mark.slow
def test_a_whole_flight_compiles_nothing_that_precompile_did_not(paper_params):
    jit.precompile()
    assert jit.signatures() == jit.declared()

    # Boot, arm, take-off, mission in altitude-following Dryden wind, land, disarm.
    mission = replace(load_mission(ROOT / "configs/missions/hover.toml"), duration_s=2.0)
    sitl = InProcessSitl(
        paper_params,
        wind=load_wind(ROOT / "configs/wind/light_dryden.toml"),
        config=BridgeConfig(seed=2),
    )
    cfg = RunnerConfig(controller="hmmpc", settle_s=0.5)
    runner = Runner(
        sitl.make_link(), NominalModel.from_params(paper_params), mission, cfg, wall=sitl.wall
    )
    runner.setup()
    while runner.step(0.002):
        assert sitl.t_s < 200.0, runner.events[-5:]
    runner.close()
    assert runner.result.outcome == "completed", runner.result
    assert not sitl.core.autopilot.armed  # it really went through landing and disarm

    # The in-process simulator in wind with gusts (the comparison's path).
    ctrl = build_controller("hmmpc", NominalModel.from_params(paper_params))
    simulate(
        ctrl,
        paper_params,
        Hover((0.0, 0.0, -5.0)),
        duration_s=1.0,
        rng=np.random.default_rng(1),
        wind=load_wind(ROOT / "configs/missions/demo_wind.toml"),
    )
    # The batch wind path (`sim-bridge wind --out`).
    w = DrydenWind(w20_m_s=7.7, altitude_m=10.0, airspeed_m_s=5.0, dt_s=0.01)
    w.reset(np.random.default_rng(0))
    assert w.generate(3000).shape == (3000, 3)

    assert jit.signatures() == jit.declared()


def test_precompile_reports_what_it_did():
    first = jit.precompile()
    again = jit.precompile()
    assert first.cache_dir and again.cache_dir == first.cache_dir
    assert (again.compiled, again.loaded) == (0, 0)
    assert "already compiled" in again.describe()
