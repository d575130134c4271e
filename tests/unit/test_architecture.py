"""Import rules (docs/architecture.md#import-rules), checked on the source (AST), not by convention.

Three packages: `hmmpc_common` (the leaf both sides import: quaternions, typed config,
errors, vehicle parameters, mixer geometry, signing keys, CLI argument types), the flight
controller `hmmpc_offboard`, and the bundled SITL `sim_bridge`. `sim_bridge` never imports
the controller; the controller imports the simulator only in its evaluation / simulation
code (`hmmpc_offboard.evaluation`, the demo, the in-memory SITL link), so
``hmmpc fly`` on a real vehicle loads neither the simulator nor numba.
"""

import ast
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


def imports_of(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(), filename=str(path))
    out: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            out.add(node.module)
    return out


def files(pkg: str) -> list[Path]:
    return sorted((ROOT / pkg).rglob("*.py"))


@pytest.mark.parametrize("path", files("sim_bridge"), ids=lambda p: p.name)
def test_sim_bridge_never_imports_the_controller_package(path):
    bad = {m for m in imports_of(path) if m.split(".")[0] == "hmmpc_offboard"}
    assert not bad, f"{path.relative_to(ROOT)} imports {bad}"


FORBIDDEN_IN_CONTROL = {"socket", "time", "asyncio", "threading", "pymavlink", "mavsdk"}


@pytest.mark.parametrize("path", files("hmmpc_offboard/control"), ids=lambda p: p.name)
def test_control_code_is_pure(path):
    mods = imports_of(path)
    bad = {m for m in mods if m.split(".")[0] in FORBIDDEN_IN_CONTROL}
    bad |= {m for m in mods if m.startswith(("hmmpc_offboard.mavlink", "hmmpc_offboard.runtime"))}
    assert not bad, f"{path.relative_to(ROOT)} imports {bad}"


# Evaluation / simulation code of the controller package: the only modules allowed to
# import the simulator.
SIM_ALLOWED = {
    *(str(p.relative_to(ROOT)) for p in files("hmmpc_offboard/evaluation")),
    "hmmpc_offboard/runtime/demo.py",
    "hmmpc_offboard/runtime/simlink.py",
}


@pytest.mark.parametrize("path", files("hmmpc_offboard"), ids=lambda p: p.name)
def test_the_flight_controller_imports_the_simulator_only_where_it_simulates(path):
    rel = str(path.relative_to(ROOT))
    bad = {m for m in imports_of(path) if m.split(".")[0] in ("sim_bridge", "numba")}
    assert rel in SIM_ALLOWED or not bad, f"{rel} imports {bad}"


@pytest.mark.parametrize("path", files("hmmpc_common"), ids=lambda p: p.name)
def test_the_leaf_package_imports_neither_side(path):
    heavy = ("hmmpc_offboard", "sim_bridge", "numba", "scipy", "pymavlink", "mavsdk")
    bad = {m for m in imports_of(path) if m.split(".")[0] in heavy}
    assert not bad, f"{path.relative_to(ROOT)} imports {bad}"


def test_the_runner_and_the_fly_command_load_no_simulator_and_no_numba():
    code = (
        "import sys, hmmpc_offboard.runtime.runner, hmmpc_offboard.runtime.app, "
        "hmmpc_offboard.runtime.mavsdk_flight, hmmpc_offboard.cli; "
        "print(sorted(m for m in sys.modules if m.split('.')[0] in ('sim_bridge', 'numba')))"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "[]", r.stdout


def test_rules_see_real_files():
    assert len(files("sim_bridge")) >= 8 and len(files("hmmpc_offboard/control")) >= 8
    assert len(files("hmmpc_common")) >= 7
    assert all((ROOT / p).is_file() for p in SIM_ALLOWED) and len(SIM_ALLOWED) >= 8
