"""Plant physics: equilibria, conservation laws, allocation signs, ground contact."""

import math

import numpy as np
import pytest

from hmmpc_offboard.frames import euler_from_quat, quat_from_euler, rot_from_quat
from sim_bridge.dynamics import Mixer, Quadrotor, pack_params, state_derivative


def test_hover_rotor_speed_holds_position(paper_params):
    p = paper_params
    w_hover = math.sqrt(p.mass_kg * p.gravity_m_s2 / (4 * p.thrust_coeff_n_s2))
    quad = Quadrotor(p)
    quad.reset(pos_ned=[0, 0, -10])
    assert quad.rotor_speed_rad_s == pytest.approx(np.full(4, w_hover))
    d = state_derivative(quad.x, np.full(4, w_hover), pack_params(p))
    assert np.abs(d[3:6]).max() < 1e-12 and np.abs(d[10:13]).max() < 1e-12
    quad.step(np.full(4, w_hover), 0.001, 5000)
    assert np.abs(quad.pos_ned - [0, 0, -10]).max() < 1e-6


def test_free_fall_matches_g_t2_over_2(paper_params):
    p = paper_params.scaled(drag_linear_n_s_m=(0, 0, 0), drag_quadratic_n_s2_m2=(0, 0, 0))
    quad = Quadrotor(p)
    quad.reset(pos_ned=[0, 0, -100], rotor_speed_rad_s=0.0)
    quad.step(np.zeros(4), 0.001, 2000)
    assert quad.pos_ned[2] == pytest.approx(-100 + 0.5 * p.gravity_m_s2 * 2.0**2, abs=1e-9)
    assert quad.vel_ned[2] == pytest.approx(p.gravity_m_s2 * 2.0, abs=1e-9)


def test_pure_yaw_torque_gives_yaw_only(paper_params):
    p = paper_params
    quad = Quadrotor(p)
    quad.reset(pos_ned=[0, 0, -10])
    cmd = quad.mixer.allocate(p.weight_n, np.array([0.0, 0.0, 0.02]))
    quad.step(cmd, 0.001, 1000)
    roll, pitch, yaw = euler_from_quat(quad.q_ned_frd)
    assert yaw > 0.1
    assert abs(roll) < 1e-9 and abs(pitch) < 1e-9
    assert np.abs(quad.pos_ned[:2]).max() < 1e-9


def test_allocation_round_trip_and_table1_signs(paper_params):
    mixer = Mixer(paper_params)
    wrench = np.array([7.0, 0.05, -0.03, 0.01])
    w = mixer.allocate(wrench[0], wrench[1:])
    assert mixer.wrench(w) == pytest.approx(wrench, rel=1e-9)
    # Table 1 (paper numbering 1 FR, 2 FL, 3 RL, 4 RR): sign of each rotor's speed change.
    hover = mixer.allocate(paper_params.weight_n, np.zeros(3))
    table1 = {
        "vertical": ((1.0, 0, 0, 0), [+1, +1, +1, +1]),
        "pitch_forward": ((0, 0, -0.02, 0), [-1, -1, +1, +1]),  # nose down = negative pitch torque
        "roll_right": ((0, 0.02, 0, 0), [-1, +1, +1, -1]),
        "yaw_right": ((0, 0, 0, 0.005), [+1, -1, +1, -1]),
    }
    for name, (dw, signs) in table1.items():
        w = mixer.allocate(paper_params.weight_n + dw[0], np.array(dw[1:]))
        assert np.sign(w - hover).tolist() == signs, name


def test_x500_allocation_uses_its_own_numbering(x500_params):
    mixer = Mixer(x500_params)
    hover = mixer.allocate(x500_params.weight_n, np.zeros(3))
    w = mixer.allocate(x500_params.weight_n, np.array([0.05, 0, 0]))
    # PX4 quad X: 1 front-right, 2 rear-left, 3 front-left, 4 rear-right; roll right: left up
    assert np.sign(w - hover).tolist() == [-1, +1, +1, -1]


def test_saturation_keeps_roll_pitch_and_drops_yaw_first(paper_params):
    mixer = Mixer(paper_params)
    w = mixer.allocate(paper_params.weight_n, np.array([0.3, 0.0, 10.0]))
    wr = mixer.wrench(w)
    assert wr[1] == pytest.approx(0.3, rel=1e-6)
    assert 0 <= wr[3] < 10.0
    assert np.all(w <= paper_params.rotor_speed_max_rad_s + 1e-9)
    assert np.all(np.isfinite(mixer.allocate(float("nan"), np.zeros(3))))


def test_zero_input_free_space_conserves_energy_and_momentum(paper_params):
    p = paper_params.scaled(gravity_m_s2=0.0, rotor_inertia_kg_m2=0.0)
    quad = Quadrotor(p)
    quad.reset(
        pos_ned=[0, 0, -100],
        vel_ned=[1.0, -2.0, -0.5],
        omega_frd=[3.0, -1.0, 2.0],
        rotor_speed_rad_s=0.0,
    )
    drag_free = p.scaled(drag_linear_n_s_m=(0, 0, 0), drag_quadratic_n_s2_m2=(0, 0, 0))
    quad = Quadrotor(drag_free)
    quad.reset(
        pos_ned=[0, 0, -100],
        vel_ned=[1.0, -2.0, -0.5],
        omega_frd=[3.0, -1.0, 2.0],
        rotor_speed_rad_s=0.0,
    )
    j = drag_free.inertia_matrix
    w0 = quad.omega_frd.copy()
    e0 = 0.5 * w0 @ j @ w0
    h0 = rot_from_quat(quad.q_ned_frd) @ j @ w0
    v0 = quad.vel_ned.copy()
    quad.step(np.zeros(4), 0.001, 5000)
    w1 = quad.omega_frd
    assert 0.5 * w1 @ j @ w1 == pytest.approx(e0, rel=1e-9)
    assert rot_from_quat(quad.q_ned_frd) @ j @ w1 == pytest.approx(h0, rel=1e-8)
    assert quad.vel_ned == pytest.approx(v0, abs=1e-12)
    assert np.linalg.norm(w1 - w0) > 0.1  # it really tumbled (omega x J omega acted)


def test_gyroscopic_term_couples_roll_into_pitch(paper_params):
    quad = Quadrotor(paper_params.scaled(gravity_m_s2=0.0))
    quad.reset(pos_ned=[0, 0, -100], omega_frd=[1.0, 0.0, 0.0], rotor_speed_rad_s=[600, 0, 600, 0])
    d = state_derivative(quad.x, quad.rotor_speed_rad_s, quad.p)
    # h_r = J_m sum(s_i W_i) e_z = 1.302e-6 * (-1200) ; pitch accel = omega_x h_r / Jyy
    expected = 1.0 * 1.302e-6 * (-1200.0) / 0.0034
    assert d[11] == pytest.approx(expected, rel=1e-9)


def test_ground_contact_rests_and_never_tunnels(paper_params):
    quad = Quadrotor(paper_params)
    quad.reset(pos_ned=[0, 0, 0.0], rotor_speed_rad_s=0.0)
    quad.step(np.zeros(4), 0.001, 2000)
    assert quad.pos_ned[2] == 0.0 and quad.vel_ned[2] == 0.0
    quad.reset(pos_ned=[0, 0, -1.0], vel_ned=[0, 0, 3.0], rotor_speed_rad_s=0.0)
    for _ in range(3000):
        quad.step(np.zeros(4), 0.001, 1)
        assert quad.pos_ned[2] <= 0.0
    assert quad.vel_ned[2] == pytest.approx(0.0, abs=1e-9)
    # full thrust lifts off the ground
    quad.step(np.full(4, paper_params.rotor_speed_max_rad_s), 0.001, 500)
    assert quad.pos_ned[2] < -0.1


def test_tilted_landing_levels_the_airframe(paper_params):
    quad = Quadrotor(paper_params)
    quad.reset(pos_ned=[0, 0, 0.0], q_ned_frd=quat_from_euler(0.2, 0.1, 0.5), rotor_speed_rad_s=0.0)
    quad.step(np.zeros(4), 0.001, 10)
    roll, pitch, yaw = euler_from_quat(quad.q_ned_frd)
    assert abs(roll) < 1e-9 and abs(pitch) < 1e-9 and yaw == pytest.approx(0.5, abs=1e-6)


def test_wind_enters_through_relative_airspeed(paper_params):
    quad = Quadrotor(paper_params)
    quad.reset(pos_ned=[0, 0, -10])
    d_still = state_derivative(quad.x, quad.rotor_speed_rad_s, quad.p)
    d_wind = state_derivative(quad.x, quad.rotor_speed_rad_s, quad.p, wind_ned=[5.0, 0, 0])
    assert d_still[3] == pytest.approx(0.0, abs=1e-12)
    expected = (0.05 * 5.0 + 0.018 * 25.0) / paper_params.mass_kg
    assert d_wind[3] == pytest.approx(expected, rel=1e-9)
    quad.reset(pos_ned=[0, 0, -10], vel_ned=[5.0, 0, 0])
    d_same = state_derivative(quad.x, quad.rotor_speed_rad_s, quad.p, wind_ned=[5.0, 0, 0])
    assert d_same[3] == pytest.approx(0.0, abs=1e-12)


def test_motor_lag_and_saturation(paper_params):
    quad = Quadrotor(paper_params)
    quad.reset(pos_ned=[0, 0, -50], rotor_speed_rad_s=400.0)
    quad.step(np.full(4, 5000.0), 0.0005, int(0.03 / 0.0005))
    w = quad.rotor_speed_rad_s[0]
    w_max = paper_params.rotor_speed_max_rad_s
    assert w == pytest.approx(w_max - (w_max - 400) * math.exp(-1), rel=1e-3)


@pytest.mark.parametrize(
    ("thrust", "tau"),
    [(6.0, (0.02, -0.01, 0.005)), (40.0, (0.5, 0.5, 0.3)), (float("nan"), (0.0, 0.0, 0.0))],
)
def test_step_wrench_is_allocate_then_step_bit_for_bit(paper_params, thrust, tau):
    # The simulator's fused mixer + RK4 call must be exactly the two calls it replaces,
    # including the saturated and the non-finite (idle command) cases.
    a, b = Quadrotor(paper_params), Quadrotor(paper_params)
    for q in (a, b):
        q.reset(pos_ned=[0.0, 0.0, -5.0], vel_ned=[1.0, -0.5, 0.2], omega_frd=[0.1, -0.2, 0.3])
    wind, f_ext, tau_ext = np.array([2.0, -1.0, 0.5]), np.array([0.1, 0, 0]), np.zeros(3)
    for _ in range(50):
        cmd = a.mixer.allocate(thrust, np.array(tau))
        a.step(cmd, 0.001, 4, wind, f_ext, tau_ext)
        cmd_b = b.step_wrench(thrust, np.array(tau), 0.001, 4, wind, f_ext, tau_ext)
        assert np.array_equal(cmd, cmd_b)
    assert np.array_equal(a.x, b.x)
