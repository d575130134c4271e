"""The planned angle MPC (`control.planned`, H-MMPC's ``mpc_form = "planned"``): it brakes
in time where the clipped law overshoots, is the law exactly where no limit binds, plans only
the axes where braking binds, counts its fallbacks and sizes its horizon from the vehicle."""

import dataclasses

import numpy as np
import pytest

from hmmpc_offboard.control import planned
from hmmpc_offboard.control.attitude import AngleLoop, AngleLoopConfig
from hmmpc_offboard.control.factory import ControllerSpec, build_controller
from hmmpc_offboard.errors import ConfigError
from hmmpc_offboard.frames import quat_from_euler
from hmmpc_offboard.model import NominalModel
from hmmpc_offboard.types import AttitudeSetpoint, VehicleState

DT = 1.0 / 250.0
# x500's yaw: 5.8 rad/s^2 of torque authority at hover, 0.9 of it as the bound.
ACCEL = (105.0, 105.0, 5.2)


def _state(yaw=0.0, omega=(0.0, 0.0, 0.0)):
    return VehicleState(
        t_s=0.0,
        pos_ned=np.zeros(3),
        vel_ned=np.zeros(3),
        q_ned_frd=quat_from_euler(0.0, 0.0, yaw),
        omega_frd=np.asarray(omega, float),
    )


def _yaw_step(loop: AngleLoop, accel_true: float, steps: int = 900) -> np.ndarray:
    """Yaw from 0 to 180 deg (less 1 mrad) on the design's own rate-loop lag with the torque
    limit a real rate loop has: |d omega / dt| <= accel_true. Returns the yaw history."""
    tau = loop.cfg.rate_tau_s[2]
    yaw, wz = 0.0, 0.0
    sp = AttitudeSetpoint(q_ned_frd=quat_from_euler(0.0, 0.0, np.pi - 1e-3), thrust_n=20.0)
    out = []
    for _ in range(steps):
        u = loop.update(_state(yaw, (0.0, 0.0, wz)), sp, 0.0).omega_frd[2]
        wz += DT * float(np.clip((u - wz) / tau, -accel_true, accel_true))
        yaw += DT * wz
        out.append(yaw)
    return np.degrees(np.array(out))


@pytest.mark.parametrize("limit", ["slew", "accel"])
def test_it_brakes_in_time_where_the_clipped_law_overshoots(limit):
    cfg = AngleLoopConfig(accel_max_rad_s2=ACCEL, mpc_form="planned", plan_limit=limit)
    plan = AngleLoop(cfg, mode="hmmpc")
    law = AngleLoop(AngleLoopConfig(accel_max_rad_s2=ACCEL, mpc_form="planned"), mode="hinf")
    assert plan.mpc.planned_axes == [False, False, True]
    over_plan = _yaw_step(plan, 5.8).max() - 180.0
    over_law = _yaw_step(law, 5.8).max() - 180.0
    assert over_law > 15.0  # the linear law brakes too late at 5.8 rad/s^2
    assert over_plan < 3.0
    assert plan.fallback_count == 0


def test_where_no_limit_binds_it_is_the_law_exactly():
    plan = AngleLoop(AngleLoopConfig(accel_max_rad_s2=ACCEL, mpc_form="planned"), mode="hmmpc")
    law = AngleLoop(AngleLoopConfig(), mode="hinf")
    for yaw in (0.002, -0.01, 0.03):
        for omega in ((0.0, 0.0, 0.0), (0.1, -0.05, 0.02)):
            u_p = plan.update(_state(yaw, omega), _level(), 0.0).omega_frd
            u_l = law.update(_state(yaw, omega), _level(), 0.0).omega_frd
            assert not plan.constraint_active
            np.testing.assert_allclose(u_p, u_l, rtol=0, atol=1e-12)


def _level():
    return AttitudeSetpoint(q_ned_frd=quat_from_euler(0.0, 0.0, 0.0), thrust_n=20.0)


def test_unplanned_axes_fly_the_clipped_law():
    plan = AngleLoop(AngleLoopConfig(accel_max_rad_s2=ACCEL, mpc_form="planned"), mode="hmmpc")
    law = AngleLoop(AngleLoopConfig(), mode="hinf")
    sp = AttitudeSetpoint(q_ned_frd=quat_from_euler(0.6, 0.0, 0.0), thrust_n=20.0)
    u_p = plan.update(_state(), sp, 0.0).omega_frd
    u_l = law.update(_state(), sp, 0.0).omega_frd
    assert abs(u_l[0]) == pytest.approx(plan.rate_max[0])  # the roll clip binds
    np.testing.assert_allclose(u_p, u_l, rtol=0, atol=1e-12)
    assert plan.constraint_active


def test_a_failed_solve_is_counted_and_stays_inside_the_limits(monkeypatch):
    plan = AngleLoop(AngleLoopConfig(accel_max_rad_s2=ACCEL, mpc_form="planned"), mode="hmmpc")
    _yaw_step(plan, 5.8, steps=50)  # a plan exists
    monkeypatch.setattr(
        planned.daqp, "solve", lambda *a, **k: (np.full(3, np.nan), 0.0, -1, {"iterations": 7})
    )
    for k in range(3):
        out = plan.update(_state(0.1, (0.0, 0.0, 1.0)), _far_yaw(), 0.0).omega_frd
        assert plan.fallback_count == k + 1
        assert plan.last_info.fallback and not plan.last_info.ok
        assert np.all(np.abs(out) <= plan.rate_max)
        assert out[2] > 0.0  # the last plan's next move: still turning the right way


def _far_yaw():
    return AttitudeSetpoint(q_ned_frd=quat_from_euler(0.0, 0.0, 3.0), thrust_n=20.0)


def test_with_the_autopilots_delay_it_still_brakes_in_time():
    cfg = AngleLoopConfig(
        accel_max_rad_s2=ACCEL,
        rate_hz=100.0,
        rate_delay_s=0.03,
        rate_tau_s=(0.05, 0.05, 0.06),
        mpc_form="planned",
    )
    plan = AngleLoop(cfg, mode="hmmpc")
    assert plan.mpc.planned_axes[2]
    yaw, wz, pipe = 0.0, 0.0, [0.0, 0.0, 0.0]
    sp = _far_yaw()
    peak = 0.0
    for _ in range(400):
        pipe.append(plan.update(_state(yaw, (0.0, 0.0, wz)), sp, 0.0).omega_frd[2])
        u = pipe.pop(0)  # 3 ticks of delay at 100 Hz
        wz += 0.01 * float(np.clip((u - wz) / 0.06, -5.8, 5.8))
        yaw += 0.01 * wz
        peak = max(peak, yaw)
    assert np.degrees(peak - 3.0) < 3.0
    assert abs(yaw - 3.0) < 0.02


def test_the_horizon_grows_to_cover_a_stop_and_refuses_what_cannot_stop():
    slow = AngleLoop(
        AngleLoopConfig(accel_max_rad_s2=(100.0, 100.0, 1.5), mpc_form="planned"), mode="hmmpc"
    )
    axis = slow.mpc.axes[2]
    # 3.49 rad/s at 1.5 rad/s^2 is a 2.3 s stop: the horizon covers it, the QP stays small.
    assert axis.N * DT >= 1.2 * 3.49 / 1.5
    assert axis.n_moves <= 33
    with pytest.raises(ConfigError, match=r"angle\.accel_max_rad_s2"):
        AngleLoop(
            AngleLoopConfig(accel_max_rad_s2=(100.0, 100.0, 0.2), mpc_form="planned"), mode="hmmpc"
        )


def test_the_factory_bounds_it_from_the_airframe(paper_params):
    model = NominalModel.from_params(paper_params)
    spec = ControllerSpec("hmmpc", angle=AngleLoopConfig(mpc_form="planned"))
    ctrl = build_controller(spec, model)
    want = 0.9 * model.torque_max_nm / model.inertia_kg_m2
    assert ctrl.attitude.cfg.accel_max_rad_s2 == pytest.approx(tuple(want))
    none = dataclasses.replace(ctrl.attitude.cfg, accel_limit_frac=0.0, accel_max_rad_s2=None)
    assert AngleLoop(none, mode="hmmpc").mpc.planned_axes == [False, False, False]


def test_the_law_with_the_slew_clip_keeps_the_same_bound_and_brakes_later(paper_params):
    """The like-for-like: hinf with `law_slew_clip` slews its setpoint at the plan's bound
    every tick, and so overshoots the yaw step more than the unclipped law, which overshoots
    more than the plan."""
    clipped = AngleLoop(AngleLoopConfig(accel_max_rad_s2=ACCEL, law_slew_clip=True), "hinf")
    law = AngleLoop(AngleLoopConfig(accel_max_rad_s2=ACCEL), mode="hinf")
    sp = AttitudeSetpoint(q_ned_frd=quat_from_euler(0.0, 0.0, np.pi - 1e-3), thrust_n=20.0)
    u = [clipped.update(_state(), sp, 0.0).omega_frd for _ in range(5)]
    steps = np.abs(np.diff(np.array([np.zeros(3), *u]), axis=0))
    assert np.all(steps <= np.array(ACCEL) * DT + 1e-12)
    assert steps[0, 2] == pytest.approx(ACCEL[2] * DT)  # the law asks for more: clipped
    clipped.reset()
    assert _yaw_step(clipped, 5.8).max() > _yaw_step(law, 5.8).max() > 195.0
    with pytest.raises(ConfigError, match="law_slew_clip"):
        AngleLoop(AngleLoopConfig(law_slew_clip=True), mode="hinf")
    # Where no axis plans, the planned form with the clip is that clipped law, exactly.
    fast = (105.0, 105.0, 60.0)
    cfg = AngleLoopConfig(accel_max_rad_s2=fast, law_slew_clip=True, mpc_form="planned")
    plan = AngleLoop(cfg, mode="hmmpc")
    assert plan.mpc.planned_axes == [False, False, False]
    np.testing.assert_array_equal(
        _yaw_step(plan, 5.8, steps=300), _yaw_step(AngleLoop(cfg, mode="hinf"), 5.8, steps=300)
    )
    # The factory gives the law the planned form's bound from the airframe.
    model = NominalModel.from_params(paper_params)
    spec = ControllerSpec("hinf", angle=AngleLoopConfig(law_slew_clip=True))
    want = 0.9 * model.torque_max_nm / model.inertia_kg_m2
    cfg = build_controller(spec, model).attitude.cfg
    assert cfg.accel_max_rad_s2 == pytest.approx(tuple(want))
