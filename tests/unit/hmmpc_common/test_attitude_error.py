"""The attitude errors: the tilt-first split the angle loop acts on, and PX4's reduced-attitude
error the PX4 emulations (in-process `AttitudeP`, the bridge's `AttitudeControl`) act on."""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial.transform import Rotation

from hmmpc_common.quat import (
    px4_attitude_error,
    quat_conj,
    quat_error_tilt_first_xyz,
    quat_from_euler,
    quat_mul,
    rot_from_quat,
)
from hmmpc_offboard.control.attitude import AngleLoop, AngleLoopConfig
from hmmpc_offboard.frames import quat_error_xyz
from hmmpc_offboard.types import AttitudeSetpoint, VehicleState
from sim_bridge.autopilot.loops import AttitudeControl


def _random_pair(rng: np.random.Generator, tilt_sd: float) -> tuple[np.ndarray, np.ndarray]:
    q = quat_from_euler(*rng.normal(0.0, tilt_sd, 2), rng.uniform(-math.pi, math.pi))
    q_sp = quat_from_euler(*rng.normal(0.0, tilt_sd, 2), rng.uniform(-math.pi, math.pi))
    return q, q_sp


def test_tilt_then_twist_is_the_whole_rotation() -> None:
    rng = np.random.default_rng(3)
    for _ in range(500):
        q, q_sp = _random_pair(rng, 0.6)
        ex, ey, ez = quat_error_tilt_first_xyz(q, q_sp)
        c = rot_from_quat(q).T @ rot_from_quat(q_sp)
        split = Rotation.from_rotvec([ex, ey, 0.0]) * Rotation.from_rotvec([0.0, 0.0, ez])
        np.testing.assert_allclose(split.as_matrix(), c, atol=1e-12)
        assert -math.pi <= ez <= math.pi


def test_it_is_the_rotation_vector_to_first_order() -> None:
    rng = np.random.default_rng(4)
    for _ in range(200):
        q = quat_from_euler(*rng.normal(0.0, 0.3, 3))
        q_sp = quat_mul(q, quat_from_euler(*rng.normal(0.0, 0.01, 3)))
        e = np.array(quat_error_xyz(q, q_sp))
        diff = np.array(quat_error_tilt_first_xyz(q, q_sp)) - e
        # They differ at second order only (the tilt and the twist do not commute).
        assert np.linalg.norm(diff) <= 0.5 * float(e @ e)


def test_a_large_yaw_error_does_not_turn_the_tilt_correction() -> None:
    """The case it exists for: level, the setpoint 10 deg pitched and 170 deg away in yaw.
    The tilt the vehicle needs is 10 deg of pitch. The shortest rotation is nearly a
    half-turn about an axis 5 deg off z: its vector asks for the correction turned about 85
    deg (mostly roll), so a law acting on it tilts the vehicle the wrong way until the yaw
    has come round (the 45 deg transients of a yaw step in wind)."""
    q = quat_from_euler(0.0, 0.0, 0.0)
    q_sp = quat_mul(quat_from_euler(0.0, math.radians(10.0), 0.0), quat_from_euler(0, 0, 3.0))
    ex, ey, ez = quat_error_tilt_first_xyz(q, q_sp)
    assert abs(ex) < 1e-12
    assert math.isclose(ey, math.radians(10.0), rel_tol=1e-9)
    assert math.isclose(ez, 3.0, rel_tol=1e-9)
    rx, ry, _ = quat_error_xyz(q, q_sp)
    assert abs(rx) > 3.0 * abs(ry)


def test_a_flip_is_the_shortest_rotation() -> None:
    q = quat_from_euler(0.0, 0.0, 0.3)
    q_sp = quat_from_euler(0.0, math.pi - 1e-4, 0.3)
    np.testing.assert_allclose(
        quat_error_tilt_first_xyz(q, q_sp), quat_error_xyz(q, q_sp), atol=1e-12
    )


def _px4_reference(q: np.ndarray, qd: np.ndarray, yaw_w: float) -> np.ndarray:
    """PX4's AttitudeControl::update, step by step in quaternions (its own form)."""
    e_z, e_z_d = rot_from_quat(q)[:, 2], rot_from_quat(qd)[:, 2]
    q_tilt = np.array([1.0 + e_z @ e_z_d, *np.cross(e_z, e_z_d)])
    qd_red = quat_mul(q_tilt / np.linalg.norm(q_tilt), q)
    q_mix = quat_mul(quat_conj(qd_red), qd)
    q_mix = q_mix if q_mix[0] >= 0 else -q_mix
    w, z = np.clip(q_mix[0], -1, 1), np.clip(q_mix[3], -1, 1)
    qd2 = quat_mul(
        qd_red, np.array([math.cos(yaw_w * math.acos(w)), 0, 0, math.sin(yaw_w * math.asin(z))])
    )
    qe = quat_mul(quat_conj(q), qd2)
    return 2.0 * (qe[1:] if qe[0] >= 0 else -qe[1:])


def test_px4_error_is_px4s() -> None:
    rng = np.random.default_rng(5)
    for k in range(500):
        q, q_sp = _random_pair(rng, 0.5)
        yaw_w = [0.4, 1.0, 0.0, 0.7][k % 4]
        np.testing.assert_allclose(
            px4_attitude_error(q, q_sp, yaw_w), _px4_reference(q, q_sp, yaw_w), atol=1e-12
        )


def test_bridge_px4_small_yaw_error_gets_mc_yaw_p() -> None:
    """PX4 divides MC_YAW_P by MC_YAW_WEIGHT, so a small yaw error is answered at MC_YAW_P
    (the bridge had answered at MC_YAW_P x MC_YAW_WEIGHT, 2.5x too slow in yaw)."""
    ctrl = AttitudeControl()
    ctrl.gain, ctrl.yaw_weight = np.array([6.5, 6.5, 2.8]), 0.4
    rate = ctrl.update(quat_from_euler(0, 0, 0), quat_from_euler(0, 0, 0.01))
    assert math.isclose(rate[2], 2.8 * 0.01, rel_tol=1e-3)


def test_angle_loop_corrects_the_tilt_it_needs_during_a_yaw_turn() -> None:
    """The angle loop's first command in the case above: with the tilt-first error, pitch
    only; with the rotation vector, mostly roll."""
    q_sp = quat_mul(quat_from_euler(0.0, math.radians(10.0), 0.0), quat_from_euler(0, 0, 3.0))
    sp = AttitudeSetpoint(q_sp, 10.0, 0.0)
    state = VehicleState(0.0, q_ned_frd=quat_from_euler(0.0, 0.0, 0.0))
    rates = {}
    for form in ("tilt_first", "rotvec"):
        loop = AngleLoop(AngleLoopConfig(error_form=form), mode="hinf")
        rates[form] = loop.update(state, sp, 0.0).omega_frd
    assert abs(rates["tilt_first"][0]) < 1e-6 < rates["tilt_first"][1]
    assert abs(rates["rotvec"][0]) > 2.0 * abs(rates["rotvec"][1])
    assert abs(rates["tilt_first"][2]) > 1.0
