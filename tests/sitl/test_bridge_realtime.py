"""`sim-bridge run` at real time (and 4x) streams smoothly, as a plain listener sees it.

GIVEN the bridge as a separate process at --speed 1 / 4, WHEN a plain UDP listener records
the kernel's receive time of every ATTITUDE (benchmarks/telemetry_jitter.py), THEN the
messages arrive at the nominal 100 Hz with a median spacing of 10 ms / speed (not 8 / 12 ms
on the 4 ms step grid), most gaps within 15 % of it, and essentially none back-to-back (no
catch-up bursts). The largest
gap is bounded generously: on a loaded VM even a bare 4 ms sleep loop is sometimes woken
tens of ms late, which no process can stream through.
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
_spec = importlib.util.spec_from_file_location(
    "telemetry_jitter", ROOT / "benchmarks/telemetry_jitter.py"
)
assert _spec is not None and _spec.loader is not None
jitter = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(jitter)


@pytest.mark.slow
@pytest.mark.parametrize("speed, seconds", [(1.0, 4.0), (4.0, 2.0)])
def test_attitude_arrives_at_its_nominal_wall_spacing_without_bursts(speed, seconds):
    r = jitter.measure(speed, seconds, warmup_s=1.0)
    nominal_ms = 10.0 / speed
    assert r["rate_hz"] == pytest.approx(100.0 * speed, rel=0.03)
    med, _p99, worst = r["kernel"]
    # Before: 8.2-8.9 ms at 1x, 2.1-2.2 ms at 4x (the 4 ms step grid); 0.4-10 % of the gaps
    # within 15 % of nominal, 2.7-9 % back-to-back. Measured after: 65-91 %, 0-0.3 %.
    assert med == pytest.approx(nominal_ms, rel=0.08), r
    assert r["on_time"] > 0.4, r
    assert r["burst"] < 0.015, r
    assert worst < 250.0, r  # ~290 ms gaps were seen before; the VM's own floor reaches ~100
