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
    e.update(att(1.05, q=(1.005, 0.0, 0.0, 0.0)))  # float round-off on the wire: normalised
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


@pytest.mark.parametrize(
    "bad",
    [
        att(1.0, q=(float("nan"), 0.0, 0.0, 0.0)),
        att(1.0, q=(float("inf"), 0.0, 0.0, 0.0)),
        att(1.0, q=(0.0, 0.0, 0.0, 0.0)),
        att(1.0, q=(0.1, 0.0, 0.0, 0.0)),  # |q| = 0.1: was normalised and flown on
        att(1.0, q=(3.06, 0.0, 0.0, 0.0)),  # |q| = 3.06: was silently normalised
        att(1.0, w=(float("nan"), 0.0, 0.0)),
        att(1.0, w=(0.0, 1e3, 0.0)),
        pos(1.0, p=(float("nan"), 0.0, -1.0)),
        pos(1.0, p=(1e30, 0.0, -1.0)),
        pos(1.0, v=(0.0, float("inf"), 0.0)),
        TelemetrySample("imu", 1.0, accel_frd=np.array([0.0, 0.0, float("nan")])),
        TelemetrySample("attitude", float("nan"), q_ned_frd=np.array([1.0, 0, 0, 0])),
    ],
)
def test_an_implausible_sample_is_rejected_counted_and_never_refreshes_its_source(bad):
    e = StateEstimator()
    e.update(att(0.95))
    e.update(pos(0.95))
    assert e.update(bad) is False
    assert e.rejected == {bad.kind: 1} and "rejected" in e.last_rejection
    assert e.samples == 2 and e.t_newest_s == 0.95  # nothing of it was fused


def test_garbage_attitude_makes_the_estimate_stale_instead_of_flying_on_it():
    e = StateEstimator(EstimatorConfig(attitude_max_age_s=0.1))
    e.update(att(1.0))
    for k in range(1, 30):
        e.update(pos(1.0 + 0.01 * k))
        e.update(att(1.0 + 0.01 * k, q=(0.1, 0.0, 0.0, 0.0)))
    assert e.state() is None and e.stale_sources() == ["attitude"]
    assert "not a unit quaternion" in e.last_rejection
