"""Import rules (docs/architecture.md#import-rules), checked on the source (AST), not by convention.

Three packages: `hmmpc_common` (the leaf both sides import: quaternions, typed config,
errors, vehicle parameters, mixer geometry, signing keys, CLI argument types), the flight
controller `hmmpc_offboard`, and the bundled SITL `sim_bridge`. `sim_bridge` never imports
the controller; the controller imports the simulator only in its evaluation / simulation
code (`hmmpc_offboard.evaluation`, the demo, the in-memory SITL link), so
``hmmpc fly`` on a real vehicle loads neither the simulator nor numba.
"""

import ast
import itertools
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


# --- Structure: no import cycle, and size limits (issue 25) -------------------------------
#
# The helpers below take a root and package names, so the synthetic-source tests at the end
# check them on small trees whose answer is known; the real-tree tests call them on ROOT.

PACKAGES = ("hmmpc_offboard", "sim_bridge", "hmmpc_common")
MAX_FILE_LINES = 800
MAX_CLASS_METHODS = 30
MAX_FUNCTION_LINES = 80


def module_index(root: Path, packages: tuple[str, ...] = PACKAGES) -> dict[str, Path]:
    """Dotted module name -> file, for every .py under the packages (``pkg/__init__.py`` is
    ``pkg``)."""
    out: dict[str, Path] = {}
    for pkg in packages:
        for path in sorted((root / pkg).rglob("*.py")):
            parts = list(path.relative_to(root).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts.pop()
            out[".".join(parts)] = path
    return out


def _is_type_checking(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING"
    )


def _runtime_imports(tree: ast.AST) -> list[ast.Import | ast.ImportFrom]:
    """Every import statement that can run: at module level, in functions and classes, in
    try / if blocks; not the body of ``if TYPE_CHECKING:`` (never executed: annotations)."""
    found: list[ast.Import | ast.ImportFrom] = []

    def visit(node: ast.AST) -> None:
        if isinstance(node, (ast.Import, ast.ImportFrom)):
            found.append(node)
            return
        if isinstance(node, ast.If) and _is_type_checking(node.test):
            children: list[ast.AST] = list(node.orelse)
        else:
            children = list(ast.iter_child_nodes(node))
        for child in children:
            visit(child)

    visit(tree)
    return found


def module_imports(name: str, path: Path, known: set[str]) -> dict[str, int]:
    """The modules of ``known`` that module ``name`` (file ``path``) imports -> the line of
    the first such import. Relative imports are resolved against the module's package;
    ``from pkg import sub`` names the submodule ``pkg.sub`` when it is one, else ``pkg``."""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    out: dict[str, int] = {}

    def add(target: str, line: int) -> None:
        if target in known and target != name:
            out.setdefault(target, line)

    for node in _runtime_imports(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            for alias in node.names:
                add(alias.name, node.lineno)
            continue
        if node.level:
            base_parts = package.split(".")[: len(package.split(".")) - (node.level - 1)]
            base = ".".join([*base_parts, *([node.module] if node.module else [])])
        else:
            base = node.module or ""
        for alias in node.names:
            sub = f"{base}.{alias.name}"
            add(sub if sub in known else base, node.lineno)
    return out


def import_graph(
    root: Path, packages: tuple[str, ...] = PACKAGES
) -> dict[str, dict[str, tuple[Path, int]]]:
    """module -> {imported module -> (file, line) of the import}, within the packages."""
    index = module_index(root, packages)
    known = set(index)
    return {
        name: {t: (path, line) for t, line in module_imports(name, path, known).items()}
        for name, path in index.items()
    }


def import_cycles(graph: dict[str, dict[str, tuple[Path, int]]]) -> list[list[str]]:
    """One shortest cycle ``[a, b, ..., a]`` per strongly connected component of more than
    one module (Tarjan), each started at the component's first module by name."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    components: list[set[str]] = []

    def strongconnect(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph.get(v, {})):
            if w not in index:
                strongconnect(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = set()
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.add(w)
                if w == v:
                    break
            if len(comp) > 1:
                components.append(comp)

    for v in sorted(graph):
        if v not in index:
            strongconnect(v)

    cycles = []
    for comp in sorted(components, key=min):
        start = min(comp)
        # Breadth-first from start inside the component, back to start: the shortest cycle.
        prev: dict[str, str] = {}
        frontier = [start]
        end = None
        while frontier and end is None:
            nxt = []
            for v in frontier:
                for w in sorted(graph[v]):
                    if w not in comp:
                        continue
                    if w == start:
                        end = v
                        break
                    if w not in prev:
                        prev[w] = v
                        nxt.append(w)
                if end is not None:
                    break
            frontier = nxt
        path = [start]
        v = end
        while v != start:
            path.append(v)
            v = prev[v]
        cycles.append([start, *reversed(path[1:]), start])
    return cycles


def format_cycle(
    cycle: list[str], graph: dict[str, dict[str, tuple[Path, int]]], root: Path
) -> str:
    steps = []
    for a, b in itertools.pairwise(cycle):
        path, line = graph[a][b]
        steps.append(f"  {a} -> {b}  ({path.relative_to(root)}:{line})")
    return "\n".join([" -> ".join(cycle), *steps])


def long_files(
    root: Path, packages: tuple[str, ...] = PACKAGES, limit: int = MAX_FILE_LINES
) -> list[str]:
    """``path: N lines`` of every file over ``limit`` lines."""
    out = []
    for path in module_index(root, packages).values():
        n = len(path.read_text().splitlines())
        if n > limit:
            out.append(f"{path.relative_to(root)}: {n} lines")
    return out


def _defs(tree: ast.AST, prefix: str = ""):
    """(qualified name, node) of every class and function, nested ones included."""
    for node in ast.iter_child_nodes(tree):
        if isinstance(node, (ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)):
            qual = f"{prefix}{node.name}"
            yield qual, node
            yield from _defs(node, qual + ".")
        else:
            yield from _defs(node, prefix)


def big_classes(
    root: Path, packages: tuple[str, ...] = PACKAGES, limit: int = MAX_CLASS_METHODS
) -> list[str]:
    """``path:Class: N methods`` of every class with more than ``limit`` defs directly in its
    body."""
    out = []
    for path in module_index(root, packages).values():
        for qual, node in _defs(ast.parse(path.read_text(), filename=str(path))):
            if isinstance(node, ast.ClassDef):
                n = sum(isinstance(b, (ast.FunctionDef, ast.AsyncFunctionDef)) for b in node.body)
                if n > limit:
                    out.append(f"{path.relative_to(root)}:{qual}: {n} methods")
    return out


def long_functions(
    root: Path, packages: tuple[str, ...] = PACKAGES, limit: int = MAX_FUNCTION_LINES
) -> list[str]:
    """``path:qualname: N lines`` of every function (methods and nested ones included) over
    ``limit`` lines, counted from the def line to its last line (docstring included,
    decorators not)."""
    out = []
    for path in module_index(root, packages).values():
        for qual, node in _defs(ast.parse(path.read_text(), filename=str(path))):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                n = node.end_lineno - node.lineno + 1
                if n > limit:
                    out.append(f"{path.relative_to(root)}:{qual}: {n} lines")
    return out


def test_no_import_cycle_among_the_packages_modules():
    """Function-level imports count: deferring an import hides a cycle from Python, not from
    the reader. Only ``if TYPE_CHECKING:`` blocks are left out (they never run)."""
    graph = import_graph(ROOT)
    cycles = import_cycles(graph)
    if cycles:
        pytest.fail("import cycles:\n" + "\n".join(format_cycle(c, graph, ROOT) for c in cycles))


def test_no_file_over_800_lines():
    bad = long_files(ROOT)
    if bad:
        pytest.fail(f"files over {MAX_FILE_LINES} lines:\n  " + "\n  ".join(bad))


def test_no_class_over_30_methods():
    bad = big_classes(ROOT)
    if bad:
        pytest.fail(f"classes over {MAX_CLASS_METHODS} methods:\n  " + "\n  ".join(bad))


def test_no_function_over_80_lines():
    bad = long_functions(ROOT)
    if bad:
        pytest.fail(f"functions over {MAX_FUNCTION_LINES} lines:\n  " + "\n  ".join(bad))


def test_structure_checks_see_real_files():
    graph = import_graph(ROOT)
    assert len(graph) >= 100
    # Absolute, relative and function-level imports all make edges.
    assert "hmmpc_common.vehicle" in graph["sim_bridge.bridge"]
    assert sum(len(v) for v in graph.values()) >= 300


# --- The structure helpers on small synthetic trees ---------------------------------------


def _tree(root: Path, files: dict[str, str]) -> Path:
    for rel, text in files.items():
        path = root / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
    return root


CLEAN = {
    "pa/__init__.py": "from pa.core import run\n",
    "pa/core.py": "import os\nfrom . import util\nfrom .sub.leaf import X\n\ndef run():\n"
    "    import pa.sub\n    return pa.sub\n",
    "pa/util.py": "import math\n",
    "pa/sub/__init__.py": "",
    "pa/sub/leaf.py": "from .. import util\nfrom ..util import math\nX = 1\n",
    "pb/__init__.py": "",
    "pb/user.py": "import pa.core\nfrom pa import util\n",
}


def test_the_import_graph_resolves_relative_absolute_and_submodule_imports(tmp_path):
    graph = import_graph(_tree(tmp_path, CLEAN), ("pa", "pb"))
    edges = {k: set(v) for k, v in graph.items()}
    assert edges == {
        "pa": {"pa.core"},
        # `from . import util` names the submodule; the function-level import counts.
        "pa.core": {"pa.util", "pa.sub.leaf", "pa.sub"},
        "pa.util": set(),
        "pa.sub": set(),
        "pa.sub.leaf": {"pa.util"},  # `from ..util import math`: the module, not the name
        "pb": set(),
        "pb.user": {"pa.core", "pa.util"},
    }
    assert graph["pa.core"]["pa.sub"] == (tmp_path / "pa/core.py", 6)
    assert import_cycles(graph) == []


def test_a_function_level_import_closing_a_cycle_is_reported(tmp_path):
    files = dict(CLEAN)
    files["pa/util.py"] = "import math\n\ndef f():\n    from .sub import leaf\n    return leaf\n"
    files["pb/user.py"] = "import pb.other\n"
    files["pb/other.py"] = "from pb import user\n"
    graph = import_graph(_tree(tmp_path, files), ("pa", "pb"))
    cycles = import_cycles(graph)
    # `from .sub import leaf` names the module pa.sub.leaf, which imports pa.util back. One
    # cycle per component, started at its first module by name.
    assert cycles == [
        ["pa.sub.leaf", "pa.util", "pa.sub.leaf"],
        ["pb.other", "pb.user", "pb.other"],
    ]
    text = format_cycle(cycles[0], graph, tmp_path)
    assert "pa.util -> pa.sub.leaf  (pa/util.py:4)" in text


def test_the_shortest_cycle_of_a_component_is_reported(tmp_path):
    files = {
        "p/__init__.py": "",
        "p/a.py": "from p import b\nfrom p import d\n",
        "p/b.py": "from p import c\n",
        "p/c.py": "from p import a\n",
        "p/d.py": "from p import a\n",
    }
    graph = import_graph(_tree(tmp_path, files), ("p",))
    assert import_cycles(graph) == [["p.a", "p.d", "p.a"]]


def test_type_checking_imports_make_no_edge(tmp_path):
    files = {
        "p/__init__.py": "",
        "p/a.py": "from typing import TYPE_CHECKING\nimport typing\nif TYPE_CHECKING:\n"
        "    from p.b import B\nelse:\n    from p import c\nif typing.TYPE_CHECKING:\n"
        "    import p.b\n",
        "p/b.py": "from p.a import x\n",
        "p/c.py": "",
    }
    graph = import_graph(_tree(tmp_path, files), ("p",))
    assert set(graph["p.a"]) == {"p.c"}
    assert import_cycles(graph) == []


def test_size_limits_report_offenders_by_path_and_name(tmp_path):
    method = "    def m{}(self):\n        pass\n"
    files = {
        "p/__init__.py": "",
        "p/ok.py": "\n" * 799 + "x = 1\n",  # 800 lines: at the limit
        "p/long.py": "\n" * 800 + "x = 1\n",  # 801
        "p/classes.py": "class Ok:\n"
        + "".join(method.format(i) for i in range(30))
        + "class Big:\n"
        + "".join(method.format(i) for i in range(31))
        + "    class Inner:\n        pass\n",  # a nested class is not a method
        # def line to last line inclusive: 1 + 79 = 80 lines passes, 1 + 80 = 81 fails.
        "p/funcs.py": "def ok():\n" + "    x = 1\n" * 79 + "@staticmethod\ndef long():\n"
        '    """Doc."""\n' + "    x = 1\n" * 79 + "class K:\n    async def meth(self):\n"
        "        def inner():\n" + "            x = 1\n" * 80,
    }
    _tree(tmp_path, files)
    assert long_files(tmp_path, ("p",)) == ["p/long.py: 801 lines"]
    assert big_classes(tmp_path, ("p",)) == ["p/classes.py:Big: 31 methods"]
    assert long_functions(tmp_path, ("p",)) == [
        "p/funcs.py:long: 81 lines",
        "p/funcs.py:K.meth: 82 lines",
        "p/funcs.py:K.meth.inner: 81 lines",
    ]
    assert long_files(tmp_path, ("p",), limit=801) == []
