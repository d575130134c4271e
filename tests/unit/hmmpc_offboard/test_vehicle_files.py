"""The vehicle files in configs/vehicles: each one loads and validates, and
ardupilot_sitl_quad.toml is ArduCopter SITL's `--model +` frame.

The ArduPilot numbers below are the SITL's own model constants (libraries/SITL/SIM_Frame.h
`default_model`), and the expected values are derived from them the way the SITL does
(SIM_Frame.cpp Frame::init, SIM_Motor.cpp calc_thrust / calculate_forces), so a wrong
coefficient in the file fails here rather than as a drifting hover on the real SITL.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from hmmpc_common.mixer import MixerGeometry
from hmmpc_common.vehicle import VehicleParams, load_vehicle
from hmmpc_offboard.control.factory import build_controller
from hmmpc_offboard.model import NominalModel

ROOT = Path(__file__).resolve().parents[3]
VEHICLES = sorted((ROOT / "configs" / "vehicles").glob("*.toml"))
AP_FILE = ROOT / "configs" / "vehicles" / "ardupilot_sitl_quad.toml"

# SIM_Frame.h default_model (ArduPilot V4.7.0-dev) and AP_Math GRAVITY_MSS.
AP_MASS_KG = 3.0
AP_DIAGONAL_SIZE_M = 0.35
AP_HOVER_THR_OUT = 0.39
AP_PROP_EXPO = 0.65
AP_REF_VOLTAGE_V = 12.09
AP_REF_CURRENT_A = 29.3
AP_NUM_MOTORS = 4
AP_GRAVITY_M_S2 = 9.80665
AP_RHO_REF_KG_M3 = 1.1568  # ISA 1976 at refAlt 593 m; cancels in the max thrust


def _ap_expo(c: float) -> float:
    """SIM_Motor::calc_thrust: thrust fraction of the motor command c (at voltage scale 1)."""
    return (1.0 - AP_PROP_EXPO) * c + AP_PROP_EXPO * c * c


def _ap_rotor_thrust_n(c: float) -> float:
    """One SITL rotor's static thrust at command c, through Frame::init's disc model."""
    weight = AP_MASS_KG * AP_GRAVITY_M_S2
    hover_velocity_out = 2.0 * AP_REF_CURRENT_A * AP_REF_VOLTAGE_V / weight
    effective_disc_area = weight / (0.5 * AP_RHO_REF_KG_M3 * hover_velocity_out**2)
    velocity_max = hover_velocity_out / math.sqrt(AP_HOVER_THR_OUT)
    velocity_out = velocity_max * math.sqrt(_ap_expo(c))
    return 0.5 * AP_RHO_REF_KG_M3 * effective_disc_area / AP_NUM_MOTORS * velocity_out**2


def _ap_rotor_yaw_torque_nm(c: float) -> float:
    """SIM_Motor::calculate_forces: |rotor torque| = 0.05 diagonal_size c T(c)."""
    return 0.05 * AP_DIAGONAL_SIZE_M * c * _ap_rotor_thrust_n(c)


def _ap_hover_command() -> float:
    """The motor command at which f(c) = hoverThrOut (root of the expo quadratic)."""
    e = AP_PROP_EXPO
    return ((e - 1.0) + math.sqrt((1.0 - e) ** 2 + 4.0 * e * AP_HOVER_THR_OUT)) / (2.0 * e)


@pytest.fixture(scope="module")
def ap() -> VehicleParams:
    return load_vehicle(AP_FILE)


@pytest.mark.parametrize("path", VEHICLES, ids=[p.stem for p in VEHICLES])
def test_every_vehicle_file_loads_validates_and_is_named_after_its_file(path):
    v = load_vehicle(path)
    v.validate()  # cross-field checks again on the loaded values
    assert v.name == path.stem
    assert v.max_thrust_n > v.weight_n


def test_the_ardupilot_file_is_among_the_vehicle_files():
    assert AP_FILE in VEHICLES


def test_ardupilot_max_thrust_is_the_sitl_motor_model_at_full_command(ap):
    t_max_rotor = _ap_rotor_thrust_n(1.0)
    weight = AP_MASS_KG * AP_GRAVITY_M_S2
    assert ap.mass_kg == pytest.approx(AP_MASS_KG)
    assert ap.weight_n == pytest.approx(weight, rel=1e-9)
    # per rotor: k_f w_max^2 = the SITL's thrust at command 1
    assert ap.thrust_coeff_n_s2 * ap.rotor_speed_max_rad_s**2 == pytest.approx(
        t_max_rotor, rel=1e-3
    )
    # thrust-to-weight 1 / hoverThrOut = 2.56
    assert ap.max_thrust_n / ap.weight_n == pytest.approx(
        AP_NUM_MOTORS * t_max_rotor / weight, rel=1e-3
    )
    assert ap.max_thrust_n / ap.weight_n == pytest.approx(1.0 / AP_HOVER_THR_OUT, rel=1e-3)


def test_ardupilot_hover_sits_where_the_sitl_hovers(ap):
    c_hover = _ap_hover_command()
    weight = AP_MASS_KG * AP_GRAVITY_M_S2
    assert AP_NUM_MOTORS * _ap_rotor_thrust_n(c_hover) == pytest.approx(weight, rel=1e-9)
    # normalised hover thrust under our model = the SITL's hover thrust fraction
    assert ap.weight_n / ap.max_thrust_n == pytest.approx(_ap_expo(c_hover), rel=1e-3)
    # ... reached at a higher fraction of rotor speed than of ArduPilot's motor command
    w_frac = ap.hover_rotor_speed_rad_s / ap.rotor_speed_max_rad_s
    assert w_frac == pytest.approx(math.sqrt(AP_HOVER_THR_OUT), rel=1e-3)
    assert w_frac > c_hover + 0.05


def test_ardupilot_yaw_torque_slope_matches_the_sitl_at_hover(ap):
    c, dc = _ap_hover_command(), 1e-5
    d_torque = _ap_rotor_yaw_torque_nm(c + dc) - _ap_rotor_yaw_torque_nm(c - dc)
    d_thrust = _ap_rotor_thrust_n(c + dc) - _ap_rotor_thrust_n(c - dc)
    assert ap.torque_coeff_nm_s2 / ap.thrust_coeff_n_s2 == pytest.approx(
        d_torque / d_thrust, rel=0.01
    )


def test_ardupilot_inertia_is_frame_init_estimate_from_mass_and_diagonal(ap):
    r = 0.5 * AP_DIAGONAL_SIZE_M
    expected = (0.25 * AP_MASS_KG * r * r, 0.25 * AP_MASS_KG * r * r, 0.5 * AP_MASS_KG * r * r)
    assert ap.inertia_kg_m2 == pytest.approx(expected, rel=1e-6)


def test_ardupilot_rotors_form_a_plus_in_arducopter_motor_order(ap):
    pos = ap.rotor_positions_frd_m
    assert np.linalg.norm(pos, axis=1) == pytest.approx([AP_DIAGONAL_SIZE_M] * 4, rel=1e-9)
    # each rotor on a body axis: one horizontal coordinate is zero
    assert np.all(np.min(np.abs(pos[:, :2]), axis=1) < 1e-9)
    d = AP_DIAGONAL_SIZE_M
    # AP_MotorsMatrix PLUS: 1 right, 2 left, 3 front, 4 back (FRD: x forward, y right)
    assert pos[:, :2] == pytest.approx(np.array([[0, d], [0, -d], [d, 0], [-d, 0]]), abs=1e-9)
    # 1, 2 CCW (YAW_FACTOR_CCW) = our -1; 3, 4 CW = +1: opposite rotors spin alike
    assert list(ap.rotor_direction) == [-1, -1, 1, 1]


def test_ardupilot_plus_mixer_rolls_on_side_rotors_and_pitches_on_front_back(ap):
    m = MixerGeometry(ap).matrix  # rows [T, tau_x, tau_y, tau_z]
    assert m[1, 2:] == pytest.approx([0.0, 0.0], abs=1e-15)  # front / back: no roll
    assert m[2, :2] == pytest.approx([0.0, 0.0], abs=1e-15)  # right / left: no pitch
    assert m[1, 0] < 0 < m[1, 1]  # right rotor rolls left (-x), left rotor rolls right
    assert m[2, 2] > 0 > m[2, 3]  # front rotor pitches up (+y)
    assert m[3, 0] > 0 and m[3, 2] < 0  # CCW rotors yaw the body clockwise (+z FRD)


def test_the_controllers_accept_the_ardupilot_vehicle(ap):
    # thrust-to-weight 2.56: the position loop's thrust bounds fit without being lowered
    ctrl = build_controller("hmmpc", NominalModel.from_params(ap))
    assert not any("floor lowered" in n for n in ctrl.design_notes), ctrl.design_notes
