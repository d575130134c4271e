"""`sim-bridge run` at real time streams smoothly, as a plain listener sees it.

GIVEN the bridge as a separate process at --speed 1, WHEN a plain UDP listener records the
kernel's receive time of every ATTITUDE (benchmarks/telemetry_jitter.py), THEN the messages
arrive at the nominal 100 Hz with a median spacing of 10 ms (not 8 / 12 ms on the 4 ms step
grid), many gaps within 15 % of it, and essentially none back-to-back (no catch-up bursts).

Only 1x is tested, with margins that hold on a busy machine (two nice-10 busy loops beside
it: benchmarks/loaded_suite.sh): at 4x a gap is 2.5 ms, inside the scheduling floor of a
loaded VM. The 4x figures are measured by `python benchmarks/telemetry_jitter.py`. The
largest gap is bounded by the floor a trivial sleep loop meets at the same time (a bare 4 ms
sleep loop is sometimes woken tens of ms late there, which no process can stream through).
"""

from __future__ import annotations

import pytest

from hmmpc_offboard.evaluation import telemetry_jitter as jitter


@pytest.mark.slow
def test_attitude_arrives_at_its_nominal_wall_spacing_without_bursts():
    r = jitter.measure(1.0, 4.0, warmup_s=1.0)
    assert r["rate_hz"] == pytest.approx(100.0, rel=0.05), r
    med, _p99, worst = r["kernel"]
    # Before the per-message deadlines: median 8.2-8.9 ms (the 4 ms step grid), 0.4-10 % of
    # the gaps within 15 % of nominal, 2.7-9 % back-to-back. After: 65-95 %, 0-0.3 % (idle).
    assert med == pytest.approx(10.0, rel=0.08), r
    assert r["on_time"] > 0.4, r
    assert r["burst"] < 0.015, r
    _floor_p99, floor_max = r["floor"]
    assert worst < max(250.0, floor_max + 100.0), r
