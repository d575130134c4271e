"""StateEstimator: sources fused on autopilot time, staleness per source, reboot reset."""

from __future__ import annotations

import numpy as np
import pytest

from hmmpc_offboard.estimation import EstimatorConfig, StateEstimator, TelemetrySample


def att(t, q=(1.0, 0.0, 0.0, 0.0), w=(0.0, 0.0, 0.0)):
    return TelemetrySample("attitude", t, q_ned_frd=np.array(q), omega_frd=np.array(w))


def pos(t, p=(0.0, 0.0, -1.0), v=(0.0, 0.0, 0.0)):
    return TelemetrySample("position", t, pos_ned=np.array(p), vel_ned=np.array(v))


def test_no_state_until_both_attitude_and_position_arrived():
    e = StateEstimator()
    assert e.state() is None
    e.update(att(1.0))
    assert e.state() is None and e.stale_sources() == ["position"]
    e.update(pos(1.0))
    s = e.state()
    assert s is not None and s.t_s == 1.0


def test_position_is_carried_forward_to_the_attitude_time_with_its_velocity():
    e = StateEstimator()
    e.update(pos(1.00, p=(1.0, 0.0, -2.0), v=(2.0, 0.0, 0.0)))
    e.update(att(1.05, q=(2.0, 0.0, 0.0, 0.0)))  # not unit on the wire: normalised
    s = e.state()
    assert s.t_s == 1.05
    assert s.pos_ned == pytest.approx([1.1, 0.0, -2.0])
    assert s.q_ned_frd == pytest.approx([1, 0, 0, 0])


def test_each_source_goes_stale_on_its_own_age_in_autopilot_time():
    e = StateEstimator(EstimatorConfig(attitude_max_age_s=0.1, position_max_age_s=0.25))
    e.update(pos(1.0))
    for k in range(25):
        e.update(att(1.0 + 0.01 * k))
    assert e.state() is not None  # position 0.24 s old: still fresh
    e.update(att(1.30))
    assert e.state() is None
    assert e.stale_sources() == ["position"]
    assert e.ages()["position"] == pytest.approx(0.30)
    e.update(pos(1.45))  # attitude is now 0.15 s behind the newest sample
    assert e.stale_sources() == ["attitude"]


def test_autopilot_reboot_resets_the_estimator():
    e = StateEstimator()
    e.update(att(100.0))
    e.update(pos(100.0))
    e.update(att(0.5))  # time ran backwards by far more than jitter: a reboot
    assert e.reboots == 1
    assert e.state() is None


def test_odometry_serves_both_sources_and_out_of_order_samples_are_dropped():
    e = StateEstimator()
    e.update(
        TelemetrySample(
            "odometry", 2.0, pos_ned=np.array([1.0, 2.0, -3.0]), vel_ned=np.zeros(3),
            q_ned_frd=np.array([1.0, 0, 0, 0]), omega_frd=np.array([0.1, 0, 0]),
        )
    )  # fmt: skip
    assert e.state().pos_ned == pytest.approx([1, 2, -3])
    e.update(pos(1.9, p=(9.0, 9.0, 9.0)))
    assert e.out_of_order == 1
    assert e.state().pos_ned == pytest.approx([1, 2, -3])
