"""H-infinity static state feedback (game Riccati equations) and an independent H-inf norm.

What this package owns
----------------------
The corrected H-infinity design of docs/paper-notes.md#h-infinity (Doyle, Glover, Khargonekar,
Francis 1989 for continuous time; the discrete full-information game for the sampled loop),
the bisection for the optimal attenuation level ``gamma_opt``, the plain LQR limit
(``gamma -> inf``, for the LQR ablation), and an H-inf norm computed independently of the
Riccati equations (Hamiltonian bisection, Bruinsma-Steinbuch) plus a dense frequency sweep
used as a cross-check. Pure maths: numpy/scipy in, numpy/floats out; no I/O, no clocks.

Convention (continuous time, ``dt_s=None``)
--------------------------------------------
Plant and performance output::

    x' = A x + B u + E d,        z = [Q^1/2 x; R^1/2 u],        u = -K x

``A`` is (n, n), ``B`` is (n, m), ``E`` is (n, q), ``Q`` is (n, n) symmetric PSD, ``R`` is
(m, m) symmetric PD. The closed loop from ``d`` to ``z`` is ``(A - B K, E, [Q^1/2; -R^1/2 K],
0)`` and the design guarantees ``||T_zd||_inf < gamma``. ``K = R^-1 B' X`` where ``X >= 0`` is
the stabilising solution of the game ARE::

    A'X + XA - X (B R^-1 B' - gamma^-2 E E') X + Q = 0

with ``A - (B R^-1 B' - gamma^-2 E E') X`` Hurwitz.

Convention (discrete time, ``dt_s`` given)
------------------------------------------
``A, B, E`` are then the *discrete* matrices (e.g. zero-order-hold discretisation at
``dt_s``): ``x[k+1] = A x[k] + B u[k] + E d[k]``, ``z[k] = [Q^1/2 x[k]; R^1/2 u[k]]``,
``u[k] = -K x[k]``, and the norm is the l2-induced (discrete H-inf) norm. With
``G = [B E]`` and ``R~ = blkdiag(R, -gamma^2 I)``, ``X`` is the stabilising solution of the
game DARE::

    X = A'XA - A'XG (R~ + G'XG)^-1 G'XA + Q

accepted only if ``X >= 0``, ``gamma^2 I - E'XE > 0`` and the saddle-point closed loop
``A - G F`` is Schur, where ``F = (R~ + G'XG)^-1 G'XA`` (the saddle point is
``[u; d] = -F x``). The control gain is the first block row ``K = F[:m]``; equivalently
``K = (R + B' Xb B)^-1 B' Xb A`` with ``Xb = X + X E (gamma^2 I - E'XE)^-1 E'X``
(the controller does not need to measure ``d``). The worst-case disturbance is
``d = -F[m:] x``.

``gamma_opt`` is an infimum and is not attained: :func:`gamma_optimal` returns the smallest
*feasible* gamma found by bisection, i.e. an upper estimate within ``rtol``.

Failures to find a stabilising solution raise :class:`hmmpc_offboard.errors.DesignError`;
malformed inputs (shapes, non-symmetric weights) raise ``ValueError``.

Modules: `checks` (input checks and tolerances), `riccati` (game CARE/DARE, the discrete
saddle-point gain, LQR), `norm` (`hinf_norm`, `hinf_norm_sweep`), `design`
(`gamma_optimal`, `synthesize`, `HinfDesign`). Every name is re-exported here.
"""

from hmmpc_offboard.control.hinf.checks import PSD_TOL, RESIDUAL_TOL, SYM_TOL
from hmmpc_offboard.control.hinf.design import HinfDesign, gamma_optimal, synthesize
from hmmpc_offboard.control.hinf.norm import (
    _tustin_to_continuous as _tustin_to_continuous,  # the tests check the map itself
)
from hmmpc_offboard.control.hinf.norm import hinf_norm, hinf_norm_sweep
from hmmpc_offboard.control.hinf.riccati import game_care, game_dare, lqr

__all__ = [
    "PSD_TOL",
    "RESIDUAL_TOL",
    "SYM_TOL",
    "HinfDesign",
    "game_care",
    "game_dare",
    "gamma_optimal",
    "hinf_norm",
    "hinf_norm_sweep",
    "lqr",
    "synthesize",
]
