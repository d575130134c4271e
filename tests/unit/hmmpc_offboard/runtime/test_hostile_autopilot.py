"""The runner against a hostile or broken autopilot: it never flies blind, never arms on
garbage, and every abort after an arm command ends disarmed or in a confirmed safe mode.

`HostileAutopilot` is the scripted fake of ``tests/fakes/fake_autopilot.py`` (written from
``docs/protocol.md``, not from the bundled bridge) whose telemetry can be replaced, from a
chosen time on, by what a corrupt, hostile or misconfigured source sends: NaN / inf / zero /
non-unit quaternions, NaN or 1e30 positions, NaN body rates, another component of the same
system claiming an 80 deg attitude. The physics underneath stays honest, so what the runner
does with the garbage is all that is tested. Every test also checks that every setpoint that
reached the autopilot was finite with thrust <= 0.9.

Over the in-memory link (deterministic); `test_hostile_udp.py` repeats the core cases over
real UDP sockets.
"""

from __future__ import annotations

import math
from dataclasses import replace

import pytest
from fakes.fake_autopilot import PX4_HOLD, PX4_OFFBOARD, Script
from fakes.hostile_autopilot import (
    CFG,
    HOVER,
    INF,
    MODEL,
    NAN,
    Garbage,
    HostileAutopilot,
    QuietAfterArm,
)

from hmmpc_offboard.runtime.runner import Phase, Runner


def fly(garbage: Garbage, cfg=CFG, mission=HOVER, script=None, t_max=120.0):
    ap = HostileAutopilot(garbage, script)
    runner = Runner(ap.make_link(), MODEL, mission, cfg, wall=ap.wall)
    runner.setup()
    while runner.step(0.002):
        assert ap.t < t_max, runner.events[-5:]
    runner.close()
    ap.assert_every_setpoint_was_sane()
    return runner.result, runner, ap


# -- never fly blind ------------------------------------------------------------------------
BAD_Q = {
    "nan": (NAN, 0.0, 0.0, 0.0),
    "inf": (INF, 0.0, 0.0, 0.0),
    "zero": (0.0, 0.0, 0.0, 0.0),
    "norm 0.1": (0.1, 0.0, 0.0, 0.0),
    "norm 3.06": (3.06, 0.0, 0.0, 0.0),
}


# (the fake computes its own IMU sample from the garbage quaternion: numpy warns there)
@pytest.mark.filterwarnings("ignore:invalid value encountered:RuntimeWarning")
# NaN and the once silently normalised 3.06 in the inner loop, all of them in the full run.
@pytest.mark.parametrize(
    "q",
    [
        pytest.param(q, id=k, marks=() if k in ("nan", "norm 3.06") else pytest.mark.slow)
        for k, q in BAD_Q.items()
    ],
)
def test_garbage_attitude_in_flight_is_a_stale_failsafe_not_blind_flight(q):
    # Before: no failsafe, a level hover-thrust target streamed on and the mission clock
    # ran from TAKEOFF into MISSION for 24 s while blind (|q| = 3.06 silently normalised).
    res, runner, ap = fly(Garbage(from_s=8.0, q=q))
    assert res.outcome == "failsafe" and res.confirmed, res
    assert "telemetry stale" in res.reason and "rejected" in res.reason, res.reason
    assert res.safe_mode == "AUTO.LOITER" and ap.custom_mode == PX4_HOLD
    assert runner.est.rejected.get("attitude", 0) > 0
    # It acted within the stale timeout of the garbage's start, not after the mission.
    t_fs = next(t for t, e in runner.events if e.startswith("FAILSAFE"))
    assert t_fs < 8.0 + 1.0, runner.events


# -- never arm on garbage --------------------------------------------------------------------
BEFORE_TAKEOFF = {
    "position nan": Garbage(from_s=0.0, pos=(NAN, 0.0, 0.0)),
    "position 1e30": Garbage(from_s=0.0, pos=(1e30, 0.0, 0.0)),
    "body rate nan": Garbage(from_s=0.0, omega=(NAN, 0.0, 0.0)),
    "attitude nan": Garbage(from_s=0.0, q=(NAN, 0.0, 0.0, 0.0)),
}


# One kind in the inner loop, all of them in the full run (each waits out the estimate).
@pytest.mark.parametrize(
    "garbage",
    [
        pytest.param(g, id=k, marks=() if k == "position nan" else pytest.mark.slow)
        for k, g in BEFORE_TAKEOFF.items()
    ],
)
def test_garbage_before_take_off_never_arms(garbage):
    # Before: armed, then "controller failing" -> hold, left armed on the ground.
    res, _runner, ap = fly(garbage)
    assert res.outcome == "aborted" and "no healthy estimate" in res.reason, res
    assert "rejected" in res.reason
    assert not ap.ever_armed and ap.setpoints == []


# -- every abort after an arm command ends disarmed --------------------------------------------
def test_telemetry_lost_while_arming_disarms_and_confirms_it():
    # The first-run stall of `hmmpc demo`: telemetry stopped right after the arm. Before:
    # hmmpc exited, the vehicle stayed armed in OFFBOARD (PX4 fell back to Hold, then RTL).
    ap = QuietAfterArm(Garbage(), Script())
    runner = Runner(ap.make_link(), MODEL, HOVER, CFG, wall=ap.wall)
    runner.setup()
    while runner.step(0.002):
        assert ap.t < 60.0, runner.events[-5:]
    res = runner.result
    ap.assert_every_setpoint_was_sane()
    assert ap.ever_armed
    assert res.outcome == "aborted" and "stale before take-off" in res.reason, res
    assert res.safe_mode == "disarm" and res.confirmed and "disarmed" in res.reason, res
    assert not ap.armed and ap.pos[2] > -0.05  # disarmed, on the ground


def test_arm_refused_ends_without_a_disarm_dance_but_confirmed_disarmed():
    res, _runner, ap = fly(Garbage(), script=Script(refuse_arm=True))
    assert res.outcome == "refused", res
    assert not ap.ever_armed
    assert res.confirmed and res.safe_mode == "disarm", res  # checked, not assumed


def test_ctrl_c_while_arming_disarms():
    ap = HostileAutopilot(Garbage())
    runner = Runner(ap.make_link(), MODEL, HOVER, CFG, wall=ap.wall)
    runner.setup()
    while runner.step(0.002):
        if ap.armed and runner.phase == Phase.ARM and not runner.interrupts:
            runner.interrupt()
        assert ap.t < 60.0, runner.events[-5:]
    res = runner.result
    # (the arm is seen in the same poll as the takeoff start, so the interrupt may land in
    # TAKEOFF: then it lands instead; either way it ends disarmed)
    assert res.outcome == "interrupted", res
    assert not ap.armed and res.confirmed, res
    ap.assert_every_setpoint_was_sane()


# -- only the autopilot component is believed ----------------------------------------------------
@pytest.mark.slow
def test_another_component_claiming_80_deg_roll_is_ignored():
    # Before: component 100 of system 1 sending an 80 deg attitude was fused and tripped the
    # tilt failsafe.
    res, runner, _ap = fly(Garbage(from_s=5.0, foreign_tilt_rad=math.radians(80.0)))
    assert res.outcome == "completed", res
    assert runner.link.stats.foreign > 100


# -- what already held, so it keeps holding --------------------------------------------------------
def test_huge_rates_in_flight_are_rejected_and_end_in_a_failsafe():
    res, _runner, _ap = fly(Garbage(from_s=8.0, omega=(0.0, 1e3, 0.0)))
    assert res.outcome == "failsafe" and res.confirmed, res


@pytest.mark.slow
def test_autopilot_time_jump_backwards_resets_and_keeps_flying_or_fails_safe():
    class Jumpy(HostileAutopilot):
        def _telemetry(self) -> None:
            if 8.0 <= self.t < 8.002:
                self.t -= 5.0  # a reboot-like jump in time_boot_ms
                super()._telemetry()
                self.t += 5.0
                return
            super()._telemetry()

    ap = Jumpy(Garbage())
    runner = Runner(ap.make_link(), MODEL, HOVER, replace(CFG), wall=ap.wall)
    runner.setup()
    while runner.step(0.002):
        assert ap.t < 120.0
    ap.assert_every_setpoint_was_sane()
    assert runner.result.outcome in ("completed", "failsafe"), runner.result
    assert ap.custom_mode != PX4_OFFBOARD or not ap.armed
