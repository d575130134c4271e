"""`hmmpc fly`'s closing lines say what the flight ended in, even when the autopilot moved on."""

from __future__ import annotations

from hmmpc_offboard.runtime.app import summary_lines
from hmmpc_offboard.runtime.supervisor import RunResult

STATS = {
    "ticks": 10,
    "missed_ticks": 0,
    "latency_median_s": 0.001,
    "latency_p99_s": 0.002,
    "hover_thrust": 0.5,
    "fallback_used": False,
}


def test_a_landing_confirmed_in_land_mode_is_not_reported_as_offboard():
    # Seen on real PX4 SIH: after AUTO.LAND disarmed, its heartbeat said OFFBOARD again.
    res = RunResult(
        "completed", "mission complete", "DONE", "AUTO.LAND", True, "OFFBOARD", None, STATS
    )
    (line,) = [s for s in summary_lines(res) if "safe mode" in s]
    assert line.strip().startswith("safe mode: AUTO.LAND (confirmed by heartbeat)")
    assert "reports OFFBOARD now" in line


def test_the_usual_case_is_one_plain_line():
    res = RunResult(
        "completed", "mission complete", "DONE", "AUTO.LAND", True, "AUTO.LAND", None, STATS
    )
    (line,) = [s for s in summary_lines(res) if "safe mode" in s]
    assert line.strip() == "safe mode: AUTO.LAND (confirmed by heartbeat)"
