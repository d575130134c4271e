"""`simulate` as a user expects: a lost outcome that ends the run, the start from the
reference, the preview the controller asks for, per-loop constraint and fallback columns,
and `hmmpc simulate --mission`."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from hmmpc_common.vehicle import load_vehicle
from hmmpc_offboard.control.factory import build_controller
from hmmpc_offboard.evaluation.lost import LostCriteria, LostWatch
from hmmpc_offboard.evaluation.simulate import simulate
from hmmpc_offboard.frames import euler_from_quat
from hmmpc_offboard.model import NominalModel
from hmmpc_offboard.trajectory import Figure8, Hover
from hmmpc_offboard.types import Reference, TorqueCommand, VehicleState

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def x500():
    return load_vehicle(ROOT / "configs/vehicles/x500.toml")


class _Open:
    """Open loop: a fixed torque and thrust (a share of the weight)."""

    def __init__(self, weight_n: float, share: float, tau=(0.0, 0.0, 0.0)) -> None:
        self.cmd = TorqueCommand(np.array(tau, float), share * weight_n)

    def reset(self) -> None: ...

    def update(self, state: VehicleState, ref: Reference, t: float) -> TorqueCommand:
        return self.cmd


def _fly(params, ctrl, ref=None, dur=6.0, **kw):
    ref = ref or Hover((0.0, 0.0, -10.0))
    return simulate(ctrl, params, ref, duration_s=dur, rng=np.random.default_rng(0), **kw)


def test_lost_ends_the_run_with_its_reason(x500) -> None:
    fall = _fly(x500, _Open(x500.weight_n, 0.0))
    assert fall.lost and fall.lost_reason == "ground contact in flight"
    # Free fall from 10 m takes 1.43 s; the rotors spin down from hover first.
    assert math.sqrt(2 * 10 / 9.81) < fall.lost_t_s < 1.8
    assert len(fall.t_s) == round(fall.lost_t_s / 0.004) + 1 and fall.t_s[-1] == fall.lost_t_s
    flip = _fly(x500, _Open(x500.weight_n, 1.0, (0.3, 0.0, 0.0)))
    assert flip.lost and flip.lost_reason.startswith("tilt beyond 90")
    away = _fly(x500, _Open(x500.weight_n, 1.6), dur=20.0)
    assert away.lost and "from the reference" in away.lost_reason
    # The plant clamps a NaN command (the state stays finite), so the scan itself here.
    x = np.zeros((40, 17))
    x[:, 2], x[:, 6] = -10.0, 1.0
    x[7, 4] = math.nan
    watch = LostWatch(LostCriteria(), x, np.tile([0.0, 0.0, -10.0], (40, 1)), True)
    assert not watch.scan(7) and watch.scan(40)
    assert watch.lost_tick == 7 and watch.reason == "non-finite state"
    # Told not to watch: the run goes on to its end.
    full = _fly(x500, _Open(x500.weight_n, 0.0), lost=None)
    assert not full.lost and len(full.t_s) == 1500
    # A wider tilt bound lets the same flip go on longer.
    wide = _fly(x500, _Open(x500.weight_n, 1.0, (0.3, 0.0, 0.0)), lost=LostCriteria(math.pi))
    assert wide.lost_t_s is None or wide.lost_t_s > flip.lost_t_s


def test_a_good_flight_completes(x500) -> None:
    res = _fly(x500, build_controller("hmmpc", NominalModel.from_params(x500)), dur=2.0)
    assert res.outcome == "completed" and not res.lost and len(res.t_s) == 500


def test_the_start_is_the_reference_at_zero(x500) -> None:
    f8 = Figure8(peak_speed_m_s=3.0, ramp_s=0.0, yaw_rad=1.0)
    res = _fly(x500, _Open(x500.weight_n, 1.0), ref=f8, dur=0.1)
    r0 = f8.at(0.0)
    assert np.allclose(res.pos_ned[0], r0.pos_ned) and np.allclose(res.vel_ned[0], r0.vel_ned)
    assert np.linalg.norm(r0.vel_ned) == pytest.approx(3.0)
    assert euler_from_quat(res.q_ned_frd[0])[2] == pytest.approx(1.0)
    told = _fly(x500, _Open(x500.weight_n, 1.0), ref=f8, dur=0.1, initial_vel_ned=np.zeros(3),
                initial_q_ned_frd=np.array([1.0, 0, 0, 0]))  # fmt: skip
    assert not np.any(told.vel_ned[0]) and euler_from_quat(told.q_ned_frd[0])[2] == 0.0


class _Looking(_Open):
    """Asks for a preview on every other tick and keeps what it got."""

    def __init__(self, weight_n: float) -> None:
        super().__init__(weight_n, 1.0)
        self.k, self.seen = 0, []

    @property
    def preview_request(self):
        self.k += 1
        return (0.1, 8) if self.k % 2 else None

    def update(self, state, ref, t):
        self.seen.append((t, ref.preview))
        return self.cmd


class _OnlyAt:
    def at(self, t: float) -> Reference:
        return Reference(t_s=t, pos_ned=np.array([0.0, 0.0, -10.0 - 0.01 * t]))


@pytest.mark.parametrize("ref", [Figure8(peak_speed_m_s=2.0), _OnlyAt()])
def test_the_controller_gets_the_preview_it_asks_for(x500, ref) -> None:
    ctrl = _Looking(x500.weight_n)
    _fly(x500, ctrl, ref=ref, dur=0.2)
    with_p = [(t, p) for t, p in ctrl.seen if p is not None]
    assert len(with_p) == len(ctrl.seen) // 2
    t, p = with_p[3]
    assert p.t0_s == t and p.dt_s == 0.1 and p.pos_ned.shape == (8, 3)
    assert np.allclose(p.pos_ned[4], ref.at(t + 0.4).pos_ned)


def test_per_loop_constraint_and_fallback_columns(x500, tmp_path: Path) -> None:
    ctrl = build_controller("hmmpc", NominalModel.from_params(x500))
    res = _fly(x500, ctrl, ref=Figure8(peak_speed_m_s=6.0, ramp_s=1.0), dur=3.0)
    assert "attitude" in res.constraint_active and res.constraint_active["attitude"].any()
    assert set(res.solve_fallback) >= {"attitude"}
    assert len(res.solve_fallback["attitude"]) == len(res.t_s)
    assert "attitude_constraint_active" not in res.columns()  # the comparison's columns
    res.to_csv(tmp_path / "h.csv", detail=True)
    head = (tmp_path / "h.csv").read_text().splitlines()[0].split(",")
    assert "attitude_constraint_active" in head and "attitude_fallback" in head


def test_cli_simulate_flies_a_mission(tmp_path: Path, capsys) -> None:
    from hmmpc_offboard.cli import main

    rc = main(["simulate", "--mission", str(ROOT / "configs/missions/circle.toml"),
               "--vehicle", str(ROOT / "configs/vehicles/x500.toml"), "--controller", "pid",
               "--duration-s", "4", "--json", "--out", str(tmp_path / "c.csv")])  # fmt: skip
    out = json.loads(capsys.readouterr().out)
    assert rc == 0 and out["outcome"] == "completed" and out["mission"] == "circle"
    assert out["position_rmse_3d_m"] < 0.5 and (tmp_path / "c.csv").is_file()
