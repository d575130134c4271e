"""Tests against a real PX4 SITL build (outside the repository; docs in REAL-SITL notes).

They run only when ``HMMPC_PX4_BUILD`` names a PX4 build directory with ``bin/px4`` (e.g.
``.../PX4-Autopilot/build/px4_sitl_default``); otherwise they are skipped with that reason.
PX4 SITL binds fixed UDP ports: one PX4 at a time on the machine.
"""

from __future__ import annotations

import importlib.util
import os
from pathlib import Path
from types import ModuleType

import pytest

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="session")
def px4_build() -> Path:
    env = os.environ.get("HMMPC_PX4_BUILD")
    if not env:
        pytest.skip("HMMPC_PX4_BUILD is not set (a PX4 SITL build dir with bin/px4)")
    build = Path(env)
    if not (build / "bin" / "px4").is_file():
        pytest.skip(f"HMMPC_PX4_BUILD = {env}: no bin/px4 there")
    return build


@pytest.fixture(scope="session")
def real_sitl() -> ModuleType:
    """``benchmarks/real_sitl.py`` as a module (it is a script, not a package)."""
    spec = importlib.util.spec_from_file_location("real_sitl", ROOT / "benchmarks/real_sitl.py")
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod
