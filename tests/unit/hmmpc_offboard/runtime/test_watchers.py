"""The failsafe watchers (`runtime.watchers`): each rule alone on synthetic ticks, the
registry's order, and the controller-health counter. Pure: no link, no clock."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from hmmpc_offboard.mavlink.encode import AttitudeTarget, level_hover_target
from hmmpc_offboard.mavlink.profiles import MASK_RATES_THRUST
from hmmpc_offboard.runtime.config import Geofence, LimitsConfig, RunnerConfig
from hmmpc_offboard.runtime.missions import Mission
from hmmpc_offboard.runtime.watchers import (
    WATCHERS,
    BodyRateWatch,
    ControllerHealth,
    GeofenceWatch,
    RotationWatcher,
    TickView,
    TiltWatch,
    build_watchers,
)
from hmmpc_offboard.runtime.watchers.geofence import mission_leaves_fence
from hmmpc_offboard.trajectory import Hover
from hmmpc_offboard.types import VehicleState

LEVEL = level_hover_target(0.0, 0.5)


def rates(x: float, y: float = 0.0, z: float = 0.0) -> AttitudeTarget:
    return AttitudeTarget(MASK_RATES_THRUST, (1.0, 0.0, 0.0, 0.0), x, y, z, 0.5)


def view(t=0.0, tilt_deg=0.0, omega=(0.0, 0.0, 0.0), rel=(0.0, 0.0, -5.0), tgt=LEVEL):
    h = math.radians(tilt_deg) / 2.0
    s = VehicleState(
        t, np.array(rel, float), np.zeros(3), np.array([math.cos(h), math.sin(h), 0.0, 0.0]),
        np.array(omega, float),
    )  # fmt: skip
    return TickView(t, s, tgt, np.array(rel, float))


def test_tilt_fires_just_beyond_its_bound_and_streams_level():
    w = TiltWatch(50.0)
    assert w.check(view(tilt_deg=49.5)) is None
    v = w.check(view(tilt_deg=50.5))
    assert v is not None and v.stream == "level" and not v.hold
    assert "tilt 50 deg beyond 50" in v.reason


def test_body_rate_judges_the_largest_axis():
    w = BodyRateWatch(7.0)
    assert w.check(view(omega=(6.9, -6.9, 6.9))) is None
    v = w.check(view(omega=(0.0, -7.2, 0.0)))
    assert v is not None and "7.2 rad/s beyond 7" in v.reason


def test_geofence_holds_and_keeps_the_controller():
    w = GeofenceWatch(Geofence(radius_m=20.0))
    assert w.check(view(rel=(10.0, 0.0, -5.0))) is None
    v = w.check(view(rel=(25.0, 0.0, -5.0)))
    assert v is not None and v.stream == "control" and v.hold
    assert v.reason.startswith("geofence: ")


def test_rotation_fires_after_its_hold_time_only_on_rate_setpoints():
    w = RotationWatcher.from_config(RunnerConfig())  # 1.5 rad/s unanswered for 1 s
    assert w.check(view(0.0, tgt=rates(2.0))) is None
    assert w.check(view(0.5, tgt=rates(2.0))) is None
    # An attitude setpoint ends the stretch being timed: the clock starts again after it.
    assert w.check(view(0.9, tgt=LEVEL)) is None
    assert w.check(view(1.2, tgt=rates(2.0))) is None
    assert w.check(view(2.1, tgt=rates(2.0))) is None
    v = w.check(view(2.3, tgt=rates(2.0)))
    assert v is not None and "not rotating" in v.reason
    # Answered (the vehicle turns at the commanded rate): nothing.
    w2 = RotationWatcher.from_config(RunnerConfig())
    for t in np.arange(0.0, 3.0, 0.1):
        assert w2.check(view(float(t), omega=(2.0, 0.0, 0.0), tgt=rates(2.0))) is None


def test_registry_builds_every_rule_in_order_from_the_config():
    cfg = RunnerConfig(limits=LimitsConfig(max_tilt_deg=30.0, max_rate_rad_s=3.0))
    ws = build_watchers(cfg)
    assert [type(w) for w in ws] == [TiltWatch, BodyRateWatch, GeofenceWatch, RotationWatcher]
    assert len(ws) == len(WATCHERS)
    assert ws[0].max_tilt_deg == 30.0 and ws[1].max_rate_rad_s == 3.0
    # A tick past two limits: the first rule in the registry names it.
    reasons = [v.reason for w in ws if (v := w.check(view(tilt_deg=40.0, omega=(4.0, 0, 0))))]
    assert reasons[0].startswith("tilt")


def test_mission_outside_the_fence_is_named_before_flight():
    fence = Geofence(alt_max_m=10.0)
    inside = Mission("low", Hover((0.0, 0.0, -5.0)), 3.0, origin="takeoff")
    high = replace(inside, name="high", reference=Hover((0.0, 0.0, -15.0)))
    assert mission_leaves_fence(inside, fence) is None
    why = mission_leaves_fence(high, fence)
    assert why is not None and "'high' leaves the geofence at t = 0.0 s" in why


class _Ctrl:
    non_finite_count = 0
    rejected_input_count = 0


class _Info:
    def __init__(self, ok: bool) -> None:
        self.ok = ok


@pytest.mark.parametrize("cause", ["solver", "nonfinite", "rejected", "target"])
def test_controller_health_counts_bad_ticks_in_a_row(cause):
    h, c = ControllerHealth(3), _Ctrl()
    good = rates(0.1)

    def bad_tick():
        infos, tgt = {"attitude": _Info(True)}, good
        if cause == "solver":
            infos = {"attitude": _Info(False)}
        elif cause == "nonfinite":
            c.non_finite_count += 1
        elif cause == "rejected":
            c.rejected_input_count += 1
        else:
            tgt = rates(math.nan)
        return h.failing(c, infos, tgt)

    assert not bad_tick() and not bad_tick()
    assert not h.failing(c, {}, good)  # a good tick resets the run
    assert not bad_tick() and not bad_tick()
    assert bad_tick()  # the third in a row
    assert not h.failing(c, {}, good)


def test_controller_health_follows_the_fallback_counters():
    h, old, new = ControllerHealth(1), _Ctrl(), _Ctrl()
    new.non_finite_count = 7  # failures of the fallback before it took over do not count
    h.follow(new)
    assert not h.failing(new, {}, rates(0.0))
    new.non_finite_count = 8
    assert h.failing(new, {}, rates(0.0))
    assert old.non_finite_count == 0
