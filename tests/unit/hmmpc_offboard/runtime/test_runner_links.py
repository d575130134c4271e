"""The pymavlink runner over a bad link, against the scripted fake autopilot (in-memory,
lockstep, deterministic): it never fights the autopilot after an outage, names reboots and
clock jumps, keeps its stream alive, and flies one vehicle only."""

from __future__ import annotations

import math

import numpy as np
import pytest
from fakes.fake_autopilot import PX4_HOLD, PX4_LAND, PX4_RTL, FakeAutopilot, Script

from hmmpc_offboard.model import NominalModel
from hmmpc_offboard.runtime.config import RunnerConfig
from hmmpc_offboard.runtime.missions import Mission
from hmmpc_offboard.runtime.runner import Runner
from hmmpc_offboard.trajectory import Hover

MODEL = NominalModel(1.0, 9.80665, np.array([0.01, 0.01, 0.02]), 20.0, np.array([0.5, 0.5, 0.1]),
                     0.03)  # fmt: skip
CFG = RunnerConfig(controller="px4", fallback="none", settle_s=1.0)
HOVER = Mission("hover", Hover((0.0, 0.0, -3.0)), 20.0)


def fly(script: Script, cfg=CFG, t_max=90.0, ap=None):
    ap = ap or FakeAutopilot("px4", script)
    runner = Runner(ap.make_link(), MODEL, HOVER, cfg, wall=ap.wall)
    runner.setup()
    while runner.step(0.002):
        assert ap.t < t_max, runner.events[-5:]
    runner.close()
    return runner.result, runner, ap


def test_a_2_s_cut_with_land_as_offboard_loss_action_lets_px4_land_and_names_its_failsafe():
    # Before: the safe-mode request retried into the returning link switched PX4 from its
    # own Land to Hold, and the outcome said "its own failsafe" of a mode we had chosen.
    res, runner, ap = fly(Script(cut_link_at_s=(12.0, 14.0), offboard_loss_mode=PX4_LAND))
    modes_after = [cm for t, cm in ap.mode_log if t >= 12.0]
    assert modes_after == [PX4_LAND], ap.mode_log  # never switched away from its Land
    assert res.safe_mode == "AUTO.LAND" and res.confirmed, res
    assert res.mode_chosen_by == "autopilot failsafe", res
    assert res.outcome == "failsafe" and "link outage" in res.reason, res
    assert not any("no setpoint sent" in e for _, e in runner.events)


@pytest.mark.slow
def test_heartbeats_lost_while_telemetry_flows_are_no_link_loss():
    res, _runner, _ap = fly(Script(drop_heartbeats=(10.0, 14.0)))
    assert res.outcome == "completed", res


def test_a_reboot_mid_flight_is_named_and_the_stream_never_stops_silently():
    # Before: the tick grid waited for the old time: no setpoint, no watchdog, and the
    # autopilot's offboard-loss RTL was blamed on "the pilot, a GCS or the autopilot".
    res, _runner, ap = fly(Script(reboot_at_s=15.0))
    assert res.outcome == "rebooted" and res.confirmed, res
    assert "went back" in res.reason and "disarmed" in res.reason, res.reason
    assert res.mode_chosen_by == "autopilot reboot"
    assert not ap.armed


@pytest.mark.slow
def test_a_forward_clock_jump_is_re_anchored_and_the_mission_flies_its_full_length():
    # Before: +3 h made the mission "complete" at once (LAND and LOITER requested at once).
    res, runner, ap = fly(Script(clock_jump_at=(14.0, 10800.0)))
    assert res.outcome == "completed", res
    assert any("jumped forward" in e for _, e in runner.events)
    t_land = next(t for t, cm in ap.mode_log if cm == PX4_LAND)
    t_start = runner.track.t_mission0
    assert t_start is not None and t_land - 0.0 > 14.0 + 5.0  # not ended by the jump
    assert math.isfinite(res.stats["latency_median_s"])


class TwoAutopilots(FakeAutopilot):
    """A second vehicle with the same ids on the link: its own heartbeat and clock."""

    def _telemetry(self) -> None:
        super()._telemetry()
        if self._due(900):
            self.mav.send(self.mav.heartbeat_encode(2, 12, 1, PX4_HOLD, 3))
            self.mav.send(
                self.mav.attitude_quaternion_encode(
                    round((self.t + 500.0) * 1000), 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
                )
            )


def test_two_autopilots_with_one_system_id_refuse_the_arm():
    ap = TwoAutopilots("px4", Script())
    ap.intervals[900] = 0.5
    ap._next[900] = 0.25
    res, _runner, ap = fly(Script(), ap=ap)
    assert res.outcome == "refused" and "not one vehicle" in res.reason, res
    assert not ap.ever_armed if hasattr(ap, "ever_armed") else not ap.armed


def test_another_autopilot_on_the_link_refuses_the_arm_naming_both_and_the_flag():
    # Before: the runner locked onto whichever heartbeat came first and flew it.
    res, _runner, ap = fly(Script(other_autopilot_sysid=2))
    assert res.outcome == "refused" and "more than one autopilot" in res.reason, res
    assert "system 2" in res.reason and "--target-system 1" in res.reason
    assert not ap.armed and not [c for c, _ in ap.acks_sent if c == 400]


def test_another_controller_commanding_our_autopilot_in_flight_is_a_failsafe():
    # Before: system 42's SET_ATTITUDE_TARGET stream went unnoticed.
    res, runner, _ap = fly(Script(foreign_setpoints=(13.0, 20.0)))
    assert res.outcome == "failsafe" and "system 42" in res.reason, res
    assert "SET_ATTITUDE_TARGET" in res.reason and res.confirmed
    assert runner.link.foreign_control


def test_a_link_losing_40_percent_of_frames_is_refused_before_arming_with_the_loss():
    res, runner, ap = fly(Script(drop_down_fraction=0.4))
    assert res.outcome == "refused" and "loss" in res.reason, res
    assert not ap.armed and not [c for c, _ in ap.acks_sent if c == 400]
    assert runner.probe.report["loss"] > 0.3


def test_our_own_3_s_stall_lets_px4_keep_the_rtl_it_chose_meanwhile():
    # Bundled battery, sigstop_3s: PX4 went to RTL while hmmpc was stopped; the backlog's
    # ticks then streamed setpoints, and PX4 (as real SIH does) returned to OFFBOARD: the
    # mission went on as if nothing had happened ("fight: AUTO.LAND after AUTO.RTL").
    ap = FakeAutopilot("px4", Script())
    runner = Runner(ap.make_link(), MODEL, HOVER, CFG, wall=ap.wall)
    runner.setup()
    stopped = False
    while runner.step(0.002):
        if not stopped and runner.phase.name == "MISSION" and ap.t > 14.0:
            stopped = True
            ap.advance(3.0)  # hmmpc does nothing for 3 s; the autopilot goes on
        assert ap.t < 90.0, runner.events[-5:]
    res = runner.result
    assert stopped and res.safe_mode == "AUTO.RTL" and res.confirmed, res
    assert res.mode_chosen_by == "autopilot failsafe", res
    assert [cm for t, cm in ap.mode_log if t > 14.0][-1] == PX4_RTL, ap.mode_log
