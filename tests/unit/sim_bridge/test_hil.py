"""The physics side of px4-sim: raw sensors, PX4's allocation geometry, actuator map, faults."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from hmmpc_common.errors import ConfigError
from hmmpc_common.mixer import MixerGeometry
from hmmpc_common.vehicle import load_vehicle
from sim_bridge.hil import HilCore, HilFaults, px4_airframe_params
from sim_bridge.hil_sensors import HilSensorConfig, HilSensors, isa_pressure_hpa, ned_to_geodetic
from sim_bridge.px4sim import load_px4sim_config

ROOT = Path(__file__).resolve().parents[3]
X500 = load_vehicle(ROOT / "configs/vehicles/x500.toml")
LEVEL = np.array([1.0, 0.0, 0.0, 0.0])


def _hover_core(**kw) -> HilCore:
    core = HilCore(X500, **kw)
    core.quad.reset(pos_ned=np.array([0.0, 0.0, -10.0]))  # airborne, hover rotor speeds
    return core


def test_px4_geometry_matches_the_plant_mixer():
    """PX4's effectiveness from CA_ROTOR* must be the plant's: same roll/pitch arms, same
    yaw sign convention (PX4 KM > 0 = counter-clockwise from above = our direction -1)."""
    p = px4_airframe_params(X500)
    geo = MixerGeometry(X500)
    for i in range(4):
        px, py, km = p[f"CA_ROTOR{i}_PX"], p[f"CA_ROTOR{i}_PY"], p[f"CA_ROTOR{i}_KM"]
        ct = X500.thrust_coeff_n_s2
        assert geo.matrix[1, i] == pytest.approx(-py * ct, rel=1e-5)  # roll torque per w^2
        assert geo.matrix[2, i] == pytest.approx(px * ct, rel=1e-5)
        # Our yaw torque -s C_m w^2; PX4's for KM > 0 (CCW) is +KM T about z down.
        assert geo.matrix[3, i] == pytest.approx(km * ct, rel=1e-5)
    # x500 is PX4's own numbering: motor 1 front-right CCW.
    assert p["CA_ROTOR0_PX"] > 0 and p["CA_ROTOR0_PY"] > 0 and p["CA_ROTOR0_KM"] > 0


def test_the_hover_output_holds_the_vehicle_up():
    p = px4_airframe_params(X500)
    u = math.sqrt(p["MPC_THR_HOVER"])  # THR_MDL_FAC = 1: thrust quadratic in the output
    core = _hover_core()
    core.set_controls(np.full(16, u), mode=128 | 1)
    for _ in range(250):  # 1 s
        core.step()
    assert abs(core.quad.vel_ned[2]) < 0.02
    assert abs(core.quad.pos_ned[2] + 10.0) < 0.02


def test_disarmed_or_nan_outputs_stop_the_rotors():
    core = _hover_core()
    core.set_controls(np.full(16, 0.8), mode=1)  # not armed
    assert np.all(core.rotor_cmd == 0)
    cmd = core.motor_speed_cmd(np.array([np.nan, 2.0, -1.0, 0.5]), armed=True)
    assert list(cmd) == [0.0, X500.rotor_speed_max_rad_s, 0.0, 0.5 * X500.rotor_speed_max_rad_s]


def test_imu_at_rest_reads_gravity_and_noise_at_its_density():
    cfg = HilSensorConfig(gyro_turn_on_bias_rad_s=0.0, gyro_bias_drift_rad_s=0.0,
                          accel_turn_on_bias_m_s2=0.0, accel_bias_drift_m_s2=0.0)  # fmt: skip
    s = HilSensors(cfg, 0.004)
    s.reset(np.random.default_rng(1))
    f = np.array([0.0, 0.0, -9.80665])
    r = [s.imu(np.zeros(3), LEVEL, np.zeros(3), f) for _ in range(5000)]
    g = np.array([x.gyro_frd_rad_s for x in r])
    a = np.array([x.accel_frd_m_s2 for x in r])
    assert np.mean(a[:, 2]) == pytest.approx(-9.80665, abs=0.01)
    assert np.std(g[:, 0]) == pytest.approx(cfg.gyro_noise_density / math.sqrt(0.004), rel=0.05)
    mags = [x.mag_frd_gauss for x in r if x.mag_frd_gauss is not None]
    baros = [x.abs_pressure_hpa for x in r if x.abs_pressure_hpa is not None]
    assert len(mags) == pytest.approx(5000 * 0.004 * 100, rel=0.02)  # 100 Hz
    assert len(baros) == pytest.approx(5000 * 0.004 * 50, rel=0.02)  # 50 Hz
    m = np.mean(mags, axis=0)
    assert np.linalg.norm(m) == pytest.approx(cfg.mag_intensity_gauss, rel=0.01)
    assert math.degrees(math.atan2(m[1], m[0])) == pytest.approx(cfg.mag_declination_deg, abs=0.5)
    assert np.mean(baros) == pytest.approx(isa_pressure_hpa(cfg.home_alt_m), abs=0.1)


def test_gps_fix_at_10_hz_near_the_true_position():
    s = HilSensors(HilSensorConfig(), 0.004)
    s.reset(np.random.default_rng(2))
    pos = np.array([30.0, -20.0, -5.0])
    fixes = []
    for _ in range(2500):  # 10 s
        s.imu(pos, LEVEL, np.zeros(3), np.array([0, 0, -9.8]))
        if s.gps_due():
            fixes.append(s.gps(pos, np.zeros(3)))
    assert len(fixes) == 100
    lat, _lon, alt = ned_to_geodetic(pos, 47.397742, 8.545594, 488.0)
    f = fixes[-1]
    assert abs(f.lat_e7 - lat * 1e7) < 3.0 / 0.0111  # within ~3 m (1e-7 deg ~ 1.1 cm)
    assert abs(f.alt_mm - alt * 1e3) < 3000


def test_faults_weaken_a_motor_glitch_the_gps_and_delay_the_imu():
    faults = HilFaults(motor_efficiency=(0.8, 1.0, 1.0, 1.0), gps_glitch_start_s=0.0,
                       gps_glitch_offset_m=(50.0, 0.0, 0.0), sensor_delay_s=0.02)  # fmt: skip
    core = _hover_core(faults=faults)
    cmd = core.motor_speed_cmd(np.ones(4), armed=True)
    thrust = X500.thrust_coeff_n_s2 * cmd**2
    assert thrust[0] / thrust[1] == pytest.approx(0.8)
    st = core.sample()
    lat_true, _, _ = ned_to_geodetic(core.quad.pos_ned, 47.397742, 8.545594, 488.0)
    assert st.gps is not None and (st.gps.lat_e7 / 1e7 - lat_true) * 111_000 > 45.0
    # A 20 ms delay: the gyro reports a rate the plant had 5 steps earlier.
    core.quad.x[10] = 1.0
    seen = []
    for _ in range(8):
        seen.append(core.sample().imu.gyro_frd_rad_s[0])
    assert seen[0] < 0.2 and seen[5] > 0.8


def test_config_file_errors_name_the_key(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[faults]\nmotor_efficiency = [1.0, 1.0, 1.0, 1.5]\n")
    with pytest.raises(ConfigError, match=r"faults\.motor_efficiency"):
        load_px4sim_config(bad)
    bad.write_text("[sensor]\n")
    with pytest.raises(ConfigError, match="unknown table 'sensor'"):
        load_px4sim_config(bad)


def test_shipped_px4sim_configs_load_and_default_is_the_defaults():
    from sim_bridge.hil_sensors import HilSensorConfig as S

    for f in sorted((ROOT / "configs/px4sim").glob("*.toml")):
        load_px4sim_config(f)
    assert load_px4sim_config(ROOT / "configs/px4sim/default.toml") == (S(), HilFaults())
