"""Dependency rules of DESIGN.md section 1, checked on the source (AST), not by convention."""

import ast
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


def test_rules_see_real_files():
    assert len(files("sim_bridge")) >= 8 and len(files("hmmpc_offboard/control")) >= 8
