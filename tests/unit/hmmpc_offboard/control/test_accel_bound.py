"""The pre-stabilised angle MPC's angular-acceleration bound (torque authority): the predicted
body-rate increments stay inside it where the clipped law's would not. The factory derives the
bound from the vehicle on request (test_planned.py has the planned form's)."""

import numpy as np
import pytest

from hmmpc_offboard.control.attitude import AngleLoop, AngleLoopConfig
from hmmpc_offboard.control.factory import build_controller
from hmmpc_offboard.errors import ConfigError
from hmmpc_offboard.frames import quat_from_euler
from hmmpc_offboard.model import NominalModel
from hmmpc_offboard.types import AttitudeSetpoint, VehicleState


def _state(omega=(0.0, 0.0, 0.0)):
    return VehicleState(
        t_s=0.0,
        pos_ned=np.zeros(3),
        vel_ned=np.zeros(3),
        q_ned_frd=quat_from_euler(0.0, 0.0, 0.0),
        omega_frd=np.asarray(omega, float),
    )


def _sp(roll):
    return AttitudeSetpoint(q_ned_frd=quat_from_euler(roll, 0.0, 0.0), thrust_n=5.0)


def test_the_bound_limits_the_first_predicted_acceleration():
    accel = (30.0, 30.0, 10.0)
    pre = "prestabilised"
    free = AngleLoop(AngleLoopConfig(mpc_form=pre), mode="hmmpc")
    bound = AngleLoop(AngleLoopConfig(accel_max_rad_s2=accel, mpc_form=pre), mode="hmmpc")
    u_free = free.update(_state(), _sp(0.05), 0.0).omega_frd
    u_bound = bound.update(_state(), _sp(0.05), 0.0).omega_frd
    assert bound.constraint_active and not free.constraint_active
    # Design model: omega+ = a omega + (1 - a) u, so |delta omega| = (1 - a) |u| from rest.
    a = np.exp(-(1.0 / 250.0) / np.asarray(AngleLoopConfig().rate_tau_s))
    assert abs((1 - a[0]) * u_bound[0]) <= accel[0] / 250.0 * (1 + 1e-3)
    assert abs((1 - a[0]) * u_free[0]) > accel[0] / 250.0
    assert u_bound[0] > 0.0  # still turning the right way


def test_small_errors_leave_the_law_untouched():
    cfg = AngleLoopConfig(accel_max_rad_s2=(200.0, 200.0, 40.0), mpc_form="prestabilised")
    bound, law = AngleLoop(cfg, mode="hmmpc"), AngleLoop(AngleLoopConfig(), mode="hinf")
    u_b = bound.update(_state(), _sp(0.01), 0.0).omega_frd
    u_l = law.update(_state(), _sp(0.01), 0.0).omega_frd
    assert not bound.constraint_active
    np.testing.assert_array_equal(u_b, u_l)


def test_factory_derives_it_from_the_torque_authority(paper_params):
    model = NominalModel.from_params(paper_params)
    ctrl = build_controller("hmmpc", model, accel_limit_frac=0.5)
    want = 0.5 * model.torque_max_nm / model.inertia_kg_m2
    assert ctrl.attitude.cfg.accel_max_rad_s2 == pytest.approx(tuple(want))
    assert (
        build_controller("hinf", model, accel_limit_frac=0.5).attitude.cfg.accel_max_rad_s2 is None
    )
    assert build_controller("hmmpc", model).attitude.cfg.accel_max_rad_s2 is None
    with pytest.raises(ConfigError, match=r"accel_limit_frac = 1.5: allowed \[0, 1\]"):
        build_controller("hmmpc", model, accel_limit_frac=1.5)
