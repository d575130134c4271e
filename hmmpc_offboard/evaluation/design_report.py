"""The controller design report behind ``hmmpc design``: what every loop was designed from
and what it achieves, as JSON-ready data.

Owns no design logic: it asks the loops for their designs (built exactly as the flying
controller builds them) and re-verifies each H-infinity axis independently -- the achieved
``||T_zd||_inf`` of the sampled closed loop by Hamiltonian bisection (inside `synthesize`)
and again by a dense frequency sweep here, which must agree.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from hmmpc_common.vehicle import VehicleParams
from hmmpc_offboard.control.attitude import AngleLoopConfig, design_angle_loop
from hmmpc_offboard.control.hinf import hinf_norm_sweep
from hmmpc_offboard.control.position import PositionMPC
from hmmpc_offboard.control.rate import RateMPC
from hmmpc_offboard.model import NominalModel, angle_model

__all__ = ["design_report"]

AXES = ("roll", "pitch", "yaw")


def _m(a: np.ndarray) -> list:
    return np.asarray(a, float).tolist()


def design_report(params: VehicleParams, cfg: AngleLoopConfig | None = None) -> dict[str, Any]:
    """Design every loop for ``params`` and return the report (see module docstring)."""
    cfg = cfg or AngleLoopConfig()
    d = design_angle_loop(cfg)
    dt = 1.0 / cfg.rate_hz
    a_c, b_c, e_c = angle_model(np.asarray(cfg.rate_tau_s))
    axes = {}
    for i, (name, h) in enumerate(zip(AXES, d.axes, strict=True)):
        ix = np.array([i, 3 + i])
        ad, bd, ed = d.ad[np.ix_(ix, ix)], d.bd[np.ix_(ix, [i])], d.ed[np.ix_(ix, [i])]
        q, r = d.q[np.ix_(ix, ix)], d.r[np.ix_([i], [i])]
        acl = ad - bd @ h.K
        c = np.vstack([np.sqrt(q), -np.sqrt(r) @ h.K])
        sweep = hinf_norm_sweep(acl, ed, c, np.zeros((3, 1)), dt_s=dt)
        axes[name] = {
            "gamma_opt": h.gamma_opt,
            "gamma": h.gamma,
            "K": _m(h.K),
            "closed_loop_poles": [[float(p.real), float(p.imag)] for p in h.closed_loop_poles],
            "closed_loop_pole_radius": float(np.max(np.abs(h.closed_loop_poles))),
            "achieved_norm_hamiltonian": h.achieved_norm,
            "achieved_norm_sweep": sweep,
            "lqr_norm_same_weights": h.lqr_norm,
            "K_lqr": _m(d.k_lqr[np.ix_([i], ix)]),
            "matrices": {
                "state": [f"{name}_angle_rad", f"{name}_rate_rad_s"],
                "input": f"{name}_rate_setpoint_rad_s",
                "disturbance": f"{name}_angular_accel_rad_s2",
                "A_continuous": _m(a_c[np.ix_(ix, ix)]),
                "B_continuous": _m(b_c[np.ix_(ix, [i])]),
                "E_continuous": _m(e_c[np.ix_(ix, [i])]),
                "A": _m(ad),
                "B": _m(bd),
                "E": _m(ed),
                "Q": _m(q),
                "R": _m(r),
            },
        }
    model = NominalModel.from_params(params)
    rate = RateMPC(model)
    pos = PositionMPC(model)
    return {
        "vehicle": params.name,
        "angle_loop": {
            "rate_hz": cfg.rate_hz,
            "dt_s": dt,
            "rate_loop_lag_s": list(cfg.rate_tau_s),
            "gamma_margin": cfg.gamma_margin,
            "design": "discrete game DARE per axis; u = -K x",
            "axes": axes,
        },
        "rate_loop": {
            "rate_hz": rate.cfg.rate_hz,
            "torque_limits_nm": _m(rate.tau_max),
            "K_lqr_fallback": _m(rate.k_lqr),
            "closed_loop_pole_radius": float(
                np.max(np.abs(np.linalg.eigvals(rate.ad - rate.bd @ rate.k_lqr)))
            ),
        },
        "position_loop": {
            "rate_hz": pos.cfg.rate_hz,
            "accel_bounds_m_s2": {"min": _m(pos.u_min), "max": _m(pos.u_max)},
            "K_lqr_fallback": _m(pos.k_lqr),
            "thrust_to_weight": model.thrust_to_weight,
            "design_notes": list(pos.design_notes),
        },
    }
