"""Vehicle config loading and validation: every bad value is named with its allowed range."""

import math

import pytest

from hmmpc_common.errors import ConfigError
from hmmpc_common.vehicle import load_vehicle

GOOD = """
[vehicle]
mass_kg = 0.698
inertia_kg_m2 = [0.0034, 0.0034, 0.006]
arm_length_m = 0.171
thrust_coeff_n_s2 = 6.947e-6
torque_coeff_nm_s2 = 2.447e-7
rotor_speed_max_rad_s = 702.0
"""


def write(tmp_path, text):
    p = tmp_path / "v.toml"
    p.write_text(text)
    return p


def test_paper_values_match_table_2(paper_params):
    p = paper_params
    assert p.mass_kg == 0.698 and p.arm_length_m == 0.171 and p.gravity_m_s2 == 9.8
    assert p.thrust_coeff_n_s2 == pytest.approx(7.6184e-8 * (60 / (2 * math.pi)) ** 2, rel=1e-7)
    assert p.torque_coeff_nm_s2 == pytest.approx(2.6839e-9 * (60 / (2 * math.pi)) ** 2, rel=1e-7)
    assert p.inertia_kg_m2 == (0.0034, 0.0034, 0.006)
    assert p.rotor_inertia_kg_m2 == 1.302e-6
    assert p.hover_rotor_speed_rad_s == pytest.approx(496.14, abs=0.01)
    assert p.max_thrust_n / p.weight_n == pytest.approx(2.0, abs=0.01)


def test_x500_is_a_different_airframe(x500_params):
    assert x500_params.mass_kg == 2.0
    assert 1.5 < x500_params.max_thrust_n / x500_params.weight_n < 2.5


def test_minimal_file_loads_with_defaults(tmp_path):
    p = load_vehicle(write(tmp_path, GOOD))
    assert p.motor_tau_s == 0.03 and p.rotor_direction == (-1, 1, -1, 1)


@pytest.mark.parametrize(
    ("old", "new", "needle"),
    [
        ("mass_kg = 0.698", "mass_kg = -1.0", "vehicle.mass_kg = -1.0: out of range, allowed (0"),
        ("[0.0034, 0.0034, 0.006]", "[0.0, 0.0034, 0.006]", "vehicle.inertia_kg_m2[0] = 0.0"),
        ("mass_kg = 0.698", 'mass_kg = "heavy"', "vehicle.mass_kg = 'heavy': expected a number"),
        ("mass_kg = 0.698", "mass_kg = 0.698\nmas_kg = 1.0", "unknown key 'vehicle.mas_kg'"),
        ("[0.0034, 0.0034, 0.006]", "[0.0034, 0.0034]", "expected 3 elements"),
        ("rotor_speed_max_rad_s = 702.0", "rotor_speed_max_rad_s = 300.0", "cannot lift"),
        ("mass_kg = 0.698", "mass_kg = nan", "must be finite"),
    ],
)
def test_bad_values_name_key_value_and_range(tmp_path, old, new, needle):
    with pytest.raises(ConfigError) as exc:
        load_vehicle(write(tmp_path, GOOD.replace(old, new)))
    assert needle in str(exc.value)


def test_missing_key_and_bad_toml(tmp_path):
    with pytest.raises(ConfigError, match=r"missing required key 'vehicle\.mass_kg'"):
        load_vehicle(write(tmp_path, GOOD.replace("mass_kg = 0.698", "")))
    with pytest.raises(ConfigError, match="invalid TOML"):
        load_vehicle(write(tmp_path, "[vehicle\n"))
    with pytest.raises(ConfigError, match="file not found"):
        load_vehicle(tmp_path / "nope.toml")


def test_scaled_copy_for_robustness_sweeps(paper_params):
    s = paper_params.scaled(mass=1.2, inertia=1.3)
    assert s.mass_kg == pytest.approx(0.698 * 1.2)
    assert s.inertia_kg_m2[2] == pytest.approx(0.006 * 1.3)
