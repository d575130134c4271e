"""The public trajectory interface: built-ins' flatness derivatives, previews, time
allocation within limits, setpoint CSV derivatives, mission kinds, the Track's preview."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from hmmpc_offboard.errors import ConfigError
from hmmpc_offboard.runtime.missions import load_mission
from hmmpc_offboard.runtime.track import Track
from hmmpc_offboard.trajectory import (
    Circle,
    Figure8,
    FlightLimits,
    Helix,
    Hover,
    PolynomialTrajectory,
    Step,
    WaypointTrajectory,
    preview_of,
    sample_preview,
)
from hmmpc_offboard.types import Reference, VehicleState

ROOT = Path(__file__).resolve().parents[3]


def _fd(src, t: float, h: float = 1e-5):
    """Central differences of position, velocity, acceleration at ``t``."""
    a, b = src.at(t + h), src.at(t - h)
    return (
        (a.pos_ned - b.pos_ned) / (2 * h),
        (a.vel_ned - b.vel_ned) / (2 * h),
        (a.acc_ned - b.acc_ned) / (2 * h),
        (a.yaw_rad - b.yaw_rad) / (2 * h),
    )


@pytest.mark.parametrize(
    "src",
    [
        Figure8(peak_speed_m_s=4.0),
        Figure8(6.0, 3.0, 5.0, (1.0, 2.0, -7.0), ramp_s=2.0, yaw_from_velocity=True),
        Circle(radius_m=3.0, peak_speed_m_s=3.0, yaw_from_velocity=True),
        Helix(ramp_s=3.0),
    ],
)
def test_closed_paths_are_flat_consistent(src) -> None:
    for t in (0.3, 1.1, 2.5, 4.0, 9.7, 101.2, 102.5):
        r = src.at(t)
        dp, dv, da, dyaw = _fd(src, t)
        assert np.allclose(dp, r.vel_ned, atol=1e-6)
        assert np.allclose(dv, r.acc_ned, atol=1e-5)
        assert np.allclose(da, r.jerk_ned, atol=1e-4)
        assert dyaw == pytest.approx(r.yaw_rate_rad_s, abs=1e-5)


def test_figure8_starts_at_rest_at_its_centre_and_reaches_its_peak_speed() -> None:
    f8 = Figure8(4.0, 2.0, 4.0, (0.0, 0.0, -10.0), ramp_s=3.0)
    r0 = f8.at(0.0)
    assert np.allclose(r0.pos_ned, [0, 0, -10]) and not np.any(r0.vel_ned)
    assert not np.any(r0.acc_ned) and not np.any(r0.jerk_ned)
    t = np.linspace(3.0, 3.0 + f8.period_s, 4000)
    speed = [np.linalg.norm(f8.at(x).vel_ned) for x in t]
    assert max(speed) == pytest.approx(4.0, rel=1e-4)
    # The figure: 8.5 m/s^2 at 4 m/s peak (2.1 at 2 m/s).
    assert f8.peak_accel_m_s2 == pytest.approx(8.5, rel=1e-3)
    assert Figure8(peak_speed_m_s=2.0).peak_accel_m_s2 == pytest.approx(2.12, rel=1e-2)
    # Jerk is bounded through the ramp (continuous: no step at its end).
    j = [np.linalg.norm(f8.at(x).jerk_ned) for x in np.linspace(0, 6, 3001)]
    assert max(j) < 60.0
    assert np.allclose(f8.at(3.0 - 1e-7).jerk_ned, f8.at(3.0 + 1e-7).jerk_ned, atol=1e-4)


def test_circle_centripetal_acceleration() -> None:
    c = Circle(radius_m=2.0, peak_speed_m_s=3.0, center_ned=(0, 0, -5), ramp_s=1.0)
    r = c.at(7.0)
    assert np.linalg.norm(r.vel_ned) == pytest.approx(3.0)
    assert np.linalg.norm(r.acc_ned) == pytest.approx(4.5)
    assert np.allclose(c.at(0.0).pos_ned, [2.0, 0.0, -5.0])


@pytest.mark.parametrize(
    "src",
    [
        Figure8(peak_speed_m_s=5.0, yaw_from_velocity=True),
        Circle(),
        Helix(),
        Helix(ramp_s=3.0, duration_s=6.0),
        Hover((1.0, 2.0, -3.0), 0.5),
        PolynomialTrajectory.through([[0, 0, -5], [4, 0, -5], [4, 4, -6]], FlightLimits()),
    ],
)
def test_vectorised_preview_matches_at(src) -> None:
    p = src.preview(-0.5, 0.04, 200)
    q = sample_preview(src, -0.5, 0.04, 200)
    assert p.t0_s == -0.5 and p.dt_s == 0.04 and p.pos_ned.shape == (200, 3)
    for a, b in ((p.pos_ned, q.pos_ned), (p.vel_ned, q.vel_ned), (p.acc_ned, q.acc_ned)):
        assert np.allclose(a, b, atol=1e-9)
    assert np.allclose(np.unwrap(p.yaw_rad), np.unwrap(q.yaw_rad), atol=1e-9)


def test_a_ramped_helix_starts_and_ends_at_rest_on_the_same_path() -> None:
    plain, ramped = Helix(), Helix(ramp_s=3.0)
    assert ramped.total_s == 103.0
    for t in (0.0, ramped.total_s):
        r = ramped.at(t)
        assert not np.any(r.vel_ned) and not np.any(r.acc_ned) and not np.any(r.jerk_ned)
        assert r.yaw_rate_rad_s == 0.0
    # The same start and end points and headings as the paper's helix.
    for a, b in ((0.0, 0.0), (ramped.total_s, plain.duration_s)):
        assert np.allclose(ramped.at(a).pos_ned, plain.at(b).pos_ned, atol=1e-12)
        assert ramped.at(a).yaw_rad == pytest.approx(plain.at(b).yaw_rad, abs=1e-12)
    # Between the ramps: the paper's helix, 1.5 s late, at its speed.
    for t in (3.0, 50.0, 100.0):
        a, b = ramped.at(t), plain.at(t - 1.5)
        assert np.allclose(a.pos_ned, b.pos_ned, atol=1e-12)
        assert np.allclose(a.vel_ned, b.vel_ned, atol=1e-12)
    # Continuous through the joins: no velocity, acceleration or jerk step.
    for t in (3.0, 100.0, 51.5):
        lo, hi = ramped.at(t - 1e-7), ramped.at(t + 1e-7)
        for f in ("vel_ned", "acc_ned", "jerk_ned"):
            assert np.allclose(getattr(lo, f), getattr(hi, f), atol=1e-5), (t, f)


def test_a_helix_ramp_longer_than_the_helix_is_refused(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="ramp_s"):
        Helix(duration_s=10.0, ramp_s=11.0)
    f = tmp_path / "h.toml"
    f.write_text('kind = "helix"\nhelix_duration_s = 10.0\nramp_s = 12.0\n')
    with pytest.raises(ConfigError, match="ramp_s = 12"):
        load_mission(f)


def test_helix_outside_its_duration_is_a_hover_at_its_end_point() -> None:
    """Its position is clamped, so its derivatives are zero there: a preview past the end
    (or before the start) sees a stop, not a circle flown on the spot."""
    h = Helix(duration_s=10.0)
    for t in (-1.0, 10.5, 30.0):
        r = h.at(t)
        assert np.array_equal(r.vel_ned, np.zeros(3)) and np.array_equal(r.acc_ned, np.zeros(3))
        assert r.yaw_rate_rad_s == 0.0
    end, past = h.at(10.0), h.at(12.0)
    assert np.allclose(past.pos_ned, end.pos_ned) and past.yaw_rad == pytest.approx(end.yaw_rad)
    p = h.preview(9.0, 0.5, 8)
    assert np.abs(p.vel_ned[4:]).max() == 0.0 and np.abs(p.vel_ned[:3]).min() >= 0.0
    assert np.linalg.norm(p.vel_ned[2]) > 0.1  # t = 10.0 is still inside


class _Mine:
    """A user trajectory with only ``at``: the generic preview samples it."""

    def at(self, t: float) -> Reference:
        return Reference(t_s=t, pos_ned=np.array([t, 0.0, -2.0]), vel_ned=np.array([1.0, 0, 0]))


def test_a_user_class_with_only_at_gets_a_preview() -> None:
    p = preview_of(_Mine(), 1.0, 0.5, 3)
    assert np.allclose(p.pos_ned[:, 0], [1.0, 1.5, 2.0])
    with pytest.raises(ValueError):
        preview_of(_Mine(), 0.0, 0.0, 3)


def test_polynomial_fastest_is_feasible_and_too_fast_is_refused() -> None:
    lim = FlightLimits(max_thrust_to_weight=1.5, tilt_max_rad=math.radians(30))
    wps = [[0, 0, -5], [5, 0, -5], [5, 5, -7], [0, 5, -5]]
    for order in ("snap", "jerk"):
        pt = PolynomialTrajectory.through(wps, lim, order=order)
        t = np.linspace(0, pt.duration_s, 3001)
        assert lim.feasible(np.array([pt.at(x).acc_ned for x in t])).all()
        for k, w in enumerate(np.concatenate([[0.0], np.cumsum(pt.segment_times_s)])):
            assert np.allclose(pt.at(w).pos_ned, wps[k], atol=1e-9)
        assert not np.any(np.abs(pt.at(0.0).vel_ned) > 1e-9)
        assert not np.any(np.abs(pt.at(pt.duration_s).acc_ned) > 1e-9)
        # 10 % faster breaks a limit somewhere: the allocation is tight.
        fast = PolynomialTrajectory(pt.waypoints_ned, pt.segment_times_s / 1.1, order)
        assert not lim.feasible(np.array([fast.at(x).acc_ned for x in t / 1.1])).all()
    with pytest.raises(ConfigError, match=r"infeasible.*shortest feasible"):
        PolynomialTrajectory.through(wps, lim, duration_s=2.0)
    ok = PolynomialTrajectory.through(wps, lim, duration_s=30.0)
    assert ok.duration_s == pytest.approx(30.0)


def test_flight_limits_from_a_vehicle() -> None:
    from hmmpc_common.vehicle import load_vehicle

    p = load_vehicle(ROOT / "configs/vehicles/x500.toml")
    lim = FlightLimits.from_vehicle(p, thrust_frac=0.8)
    assert lim.max_thrust_to_weight == pytest.approx(0.8 * p.max_thrust_n / p.weight_n)
    g = p.gravity_m_s2
    assert lim.feasible(np.array([[0.0, 0.0, 0.0]])).all()
    assert not lim.feasible(np.array([[0.0, 0.0, 2 * g]])).any()  # free fall and more


def test_setpoint_csv_gains_acceleration_by_differentiation(tmp_path: Path) -> None:
    t = np.arange(0.0, 10.0, 0.02)
    w = 0.5
    rows = ["t_s,n_m,e_m,d_m"] + [f"{x},{np.sin(w * x)},0,-5" for x in t]
    f = tmp_path / "sine.csv"
    f.write_text("\n".join(rows) + "\n")
    wp = WaypointTrajectory.from_csv(f)
    r = wp.at(3.01)  # mid-row: the segment slope is second-order there
    assert r.vel_ned[0] == pytest.approx(w * np.cos(w * 3.01), abs=1e-4)
    assert r.acc_ned[0] == pytest.approx(-w * w * np.sin(w * 3.01), abs=1e-3)
    # Given velocities are used (and their slope is the acceleration).
    g = tmp_path / "vel.csv"
    g.write_text("t_s,n_m,e_m,d_m,vn_m_s,ve_m_s,vd_m_s\n0,0,0,-5,0,0,0\n2,2,0,-5,2,0,0\n")
    r = WaypointTrajectory.from_csv(g).at(1.0)
    assert r.vel_ned[0] == pytest.approx(1.0) and r.acc_ned[0] == pytest.approx(1.0)
    bad = tmp_path / "bad.csv"
    bad.write_text("t_s,n_m,e_m,d_m,vn_m_s\n0,0,0,-5,0\n")
    with pytest.raises(ConfigError, match="all of"):
        WaypointTrajectory.from_csv(bad)


def test_mission_kinds_load_and_place(tmp_path: Path) -> None:
    for name, cls in (("figure8", Figure8), ("circle", Circle), ("polynomial", None)):
        m = load_mission(ROOT / "configs/missions" / f"{name}.toml")
        assert cls is None or isinstance(m.reference, cls)
        assert m.duration_s > 5.0
    m = load_mission(ROOT / "configs/missions/figure8.toml")
    placed = m.placed(np.array([1.0, 2.0, -0.5]))
    r, raw = placed.at(5.0), m.reference.at(5.0)
    assert np.allclose(r.pos_ned, raw.pos_ned + np.array([1.0, 2.0, -0.5]))
    assert np.allclose(r.jerk_ned, raw.jerk_ned) and np.any(r.jerk_ned)
    p = placed.preview(5.0, 0.1, 4)
    assert np.allclose(p.pos_ned[0], r.pos_ned) and p.t0_s == 5.0
    f = tmp_path / "fast.toml"
    f.write_text(
        'kind = "polynomial"\nwaypoints_ned = [[0, 0, -5], [10, 0, -5]]\npath_duration_s = 1.0\n'
    )
    with pytest.raises(ConfigError, match=r"fast\.toml.*infeasible"):
        load_mission(f)


def test_track_attaches_a_preview_on_autopilot_time() -> None:
    m = load_mission(ROOT / "configs/missions/figure8.toml")
    tr = Track(m, takeoff_speed_m_s=1.0, settle_s=1.0)
    s = VehicleState(t_s=100.0, pos_ned=np.array([3.0, 4.0, 0.0]))
    tr.begin_takeoff(s)
    tr.t_mission0 = 100.0
    ref = tr.reference(104.0, s, True, 90.0, (0.02, 10))
    assert ref.preview is not None and ref.preview.t0_s == 104.0
    assert np.allclose(ref.preview.pos_ned[5], tr.placed.at(4.1).pos_ned)
    assert tr.reference(104.0, s, True, 90.0).preview is None
    # The take-off (no vectorised preview) is sampled.
    take = tr.reference(95.0, s, False, 90.0, (0.1, 3))
    assert take.preview is not None and take.preview.pos_ned.shape == (3, 3)


def test_a_step_with_yaw_end_is_a_yaw_step(tmp_path: Path) -> None:
    m = load_mission(ROOT / "configs/missions/yaw_step.toml")
    before, after = m.reference.at(4.99), m.reference.at(5.0)
    assert before.yaw_rad == 0.0 and after.yaw_rad == pytest.approx(math.pi, abs=2e-3)
    np.testing.assert_array_equal(before.pos_ned, after.pos_ned)  # a pure yaw step
    # Without yaw_end_rad a step keeps its yaw.
    assert Step((0.0, 0.0, -5.0), (1.0, 0.0, -5.0), 1.0, 0.3).at(2.0).yaw_rad == 0.3
    f = tmp_path / "bad.toml"
    f.write_text('kind = "step"\nyaw_end_rad = 9.0\n')
    with pytest.raises(ConfigError, match="yaw_end_rad"):
        load_mission(f)
