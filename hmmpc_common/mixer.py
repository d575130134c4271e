"""The mixer's geometry: rotor speeds squared <-> [collective thrust, body torques].

Owns the X-layout allocation matrix built from a vehicle's parameters and the torque
authority derived from it, in plain numpy, so a controller can size its torque bounds
without loading the plant (its numba-compiled allocation lives in `sim_bridge.dynamics`).

Conventions: body frame FRD; thrust along -z in N, torques in N m; rotor speeds in rad/s.
"""

from __future__ import annotations

import numpy as np

from hmmpc_common.vehicle import VehicleParams

__all__ = ["MixerGeometry"]


class MixerGeometry:
    """X-layout allocation between rotor speeds and [collective thrust, body torques].

    ``wrench = M @ Omega^2`` with rows [T; tau_x; tau_y; tau_z] (N, N m; FRD), built from
    C_T, C_m, the rotor positions and spin directions. What a controller needs of the
    mixer (its torque authority); the plant's `sim_bridge.dynamics.Mixer` adds the compiled
    allocation.
    """

    def __init__(self, params: VehicleParams) -> None:
        pos = params.rotor_positions_frd_m
        ct, cm = params.thrust_coeff_n_s2, params.torque_coeff_nm_s2
        s = np.asarray(params.rotor_direction, float)
        self.matrix = np.vstack([ct * np.ones(4), -pos[:, 1] * ct, pos[:, 0] * ct, -s * cm])
        self.inverse = np.linalg.inv(self.matrix)
        self.w2_min = params.rotor_speed_min_rad_s**2
        self.w2_max = params.rotor_speed_max_rad_s**2
        self._params = params

    def wrench(self, rotor_speed_rad_s: np.ndarray) -> np.ndarray:
        """[T, tau_x, tau_y, tau_z] produced by the given rotor speeds."""
        w = np.asarray(rotor_speed_rad_s, float)
        return self.matrix @ (w * w)

    def torque_limits_nm(self, thrust_n: float | None = None) -> np.ndarray:
        """Largest symmetric |tau| per axis achievable at the given collective (default:
        hover), each axis alone: the bounds a rate MPC may use."""
        t = self._params.weight_n if thrust_n is None else thrust_n
        w2_t = self.inverse[:, 0] * t
        out = np.empty(3)
        for k in range(3):
            col = self.inverse[:, k + 1]
            room = []
            for b, c in zip(w2_t, col, strict=True):
                if abs(c) < 1e-15:
                    continue
                room.append((self.w2_max - b) / abs(c))
                room.append((b - self.w2_min) / abs(c))
            out[k] = max(0.0, min(room))
        return out
