"""`condense`: an `MPCSpec` turned into its condensed QP (`CondensedQP`).

What this module owns: the prediction matrices, the condensed Hessian, the constraint matrix
with its row layout and initial bounds, the affine maps from the step data to the QP's
linear term and bounds, the move blocking (docs/mpc.md#move-blocking) and the warm-start
shift indices (docs/mpc.md#condensed-qp). A pure
function: numpy in, numpy out (read-only arrays); no solver object, no state.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Any

import numpy as np

from hmmpc_offboard.control.mpc.spec import MPCSpec

__all__ = ["OSQP_INF", "CondensedQP", "condense"]

#: OSQP's infinity: bounds beyond it are clipped to it.
OSQP_INF = 1e30


def _shift_index(offset: int, steps: int, width: int) -> np.ndarray:
    """Indices that shift ``steps`` stacked ``width``-vectors one step forward (last repeated)."""
    k = np.minimum(np.arange(steps) + 1, steps - 1)
    return (offset + (k[:, None] * width + np.arange(width)[None, :])).reshape(-1)


@dataclass(frozen=True, eq=False)
class CondensedQP:
    r"""The condensed QP of an `MPCSpec` (docs/mpc.md#condensed-qp); all arrays read-only.

    Step data is the vector :math:`v = [x_0; u_\text{prev}; r; u_\text{ref}; w]` of length
    ``3 n + 2 m``. The QP variable is :math:`z = [\Delta\tilde U; \hat\epsilon]`
    (``nz = nb m`` scaled increments, then ``neps`` slacks in penalty units; ``nb = N``
    without move blocking, else the number of blocks). Constraint rows are
    ``[du bounds] [u bounds] [soft lower] [soft upper] [slack >= 0]``, the first block
    present only with ``du_max``; the input-bound rows are one per block (the input is
    constant within a block), the soft rows one per step.
    """

    n: int
    m: int
    N: int
    nb: int  # moves (blocks) per input: N without blocking
    block_len: np.ndarray  # (nb,) steps per block
    nz: int
    neps: int
    row_u: int  # first row of the input-bound block
    row_x: int  # first row of the soft-lower block
    soft_states: np.ndarray  # (ns,) indices of the soft-bounded states
    scale: np.ndarray  # (m,) input scaling D's diagonal: du = scale * du_tilde
    slack_scale: np.ndarray  # (neps,) rho per slack: eps_hat = slack_scale * eps
    # Prediction (unscaled increments, one per block): X = Phi x0 + Gu u_prev + Omega w +
    # S dU, U = 1 u_prev + T dU (T is the running sum through the blocking matrix).
    Phi: np.ndarray  # (N n, n)
    Gamma: np.ndarray  # (N n, N m)
    Omega: np.ndarray  # (N n, n)
    Gu: np.ndarray  # (N n, m)
    T: np.ndarray  # (N m, nb m)
    S: np.ndarray  # (N n, nb m)
    H: np.ndarray  # (nz, nz) condensed Hessian in scaled increments
    P_qp: np.ndarray  # (nz + neps, nz + neps) OSQP's P, both triangles
    A_con: np.ndarray  # (n_con, nz + neps) constraint matrix
    q0: np.ndarray  # OSQP's q before any step: zero on increments, one on slacks
    l0: np.ndarray  # (n_con,) bounds before any step (step-dependent rows zero)
    u0: np.ndarray  # (n_con,)
    Mq: np.ndarray  # (nz, 3n+2m): q[:nz] = Mq v (+ MR R, + MUR U_ref for trajectories)
    MR: np.ndarray  # (nz, N n) state-reference trajectory term
    MUR: np.ndarray  # (nz, N m) input-reference trajectory term
    Mc: np.ndarray  # (N ns, 3n+2m): free response of the soft-bounded states
    neg_inv_2H: np.ndarray  # (nz, nz): unconstrained optimum z = neg_inv_2H q[:nz]
    shift_x: np.ndarray  # gather indices of the one-step-shifted primal warm start
    shift_y: np.ndarray  # gather indices of the one-step-shifted dual warm start
    umin_s: np.ndarray  # (m,) input bounds over scale, clipped at OSQP's infinity
    umax_s: np.ndarray
    xmin_t: np.ndarray  # (N ns,) soft bounds tiled over the horizon, OSQP's infinity
    xmax_t: np.ndarray

    @property
    def n_soft(self) -> int:
        """Number of soft-bounded states ``ns``."""
        return int(self.soft_states.size)

    @property
    def n_var(self) -> int:
        """QP variables ``nz + neps``."""
        return self.nz + self.neps

    @property
    def n_con(self) -> int:
        """Constraint rows."""
        return int(self.A_con.shape[0])


def _prediction(A: np.ndarray, B: np.ndarray, N: int) -> tuple[np.ndarray, ...]:
    """``Phi, Gamma, Omega`` of docs/mpc.md#model."""
    n, m = B.shape
    powers = [np.eye(n)]
    for _ in range(N):
        powers.append(A @ powers[-1])
    Phi = np.vstack(powers[1:])
    Gamma = np.zeros((N * n, N * m))
    for i in range(N):
        for j in range(i + 1):
            Gamma[i * n : (i + 1) * n, j * m : (j + 1) * m] = powers[i - j] @ B
    Omega = np.cumsum(np.stack(powers[:N]), axis=0).reshape(N * n, n)
    return Phi, Gamma, Omega


def _move_shift(offset: int, nb: int, width: int, blocked: bool) -> np.ndarray:
    """Warm-start gather indices of ``nb`` stacked per-move ``width``-vectors: shifted one
    step (`_shift_index`) without blocking. With blocking they are left unshifted: the
    blocks are fixed relative to the current step, so a one-step shift is not a shift of
    moves (an exact block-aware map would mix moves); the previous solution is close to
    the next one anyway."""
    if blocked:
        return np.arange(offset, offset + nb * width)
    return _shift_index(offset, nb, width)


def _constraint_rows(
    spec: MPCSpec, Tu: np.ndarray, Sx: np.ndarray, s: np.ndarray, sig: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, int, int]:
    """Constraint matrix, its initial bounds, the dual shift indices, and the first rows of
    the input-bound and soft-lower blocks. ``Tu`` is the running sum at the block starts
    (the inputs are constant within a block), ``Sx`` the soft states' increment response."""
    N, m, ns = spec.horizon, spec.n_u, spec.soft_states.size
    nz, neps = Tu.shape[1], sig.size
    nb, blocked = nz // m, spec.blocks is not None
    blocks: list[np.ndarray] = []
    lo: list[np.ndarray] = []
    hi: list[np.ndarray] = []
    shift_y: list[np.ndarray] = []
    row = 0
    if spec.du_max is not None:
        blocks.append(np.hstack([np.eye(nz), np.zeros((nz, neps))]))
        if blocked:
            # A block's move stands for the ramp between the block centres, so its bound
            # scales with their distance; the first move is applied and keeps du_max.
            L = np.asarray(spec.blocks, float)
            f = np.concatenate([[1.0], 0.5 * (L[:-1] + L[1:])])
            lim = np.minimum(np.outer(f, spec.du_max / s), OSQP_INF).reshape(-1)
        else:
            lim = np.tile(np.minimum(spec.du_max / s, OSQP_INF), nb)
        lo.append(-lim)
        hi.append(lim)
        shift_y.append(_move_shift(row, nb, m, blocked))
        row += nz
    row_u = row
    blocks.append(np.hstack([Tu, np.zeros((nz, neps))]))
    lo.append(np.zeros(nz))
    hi.append(np.zeros(nz))
    shift_y.append(_move_shift(row, nb, m, blocked))
    row += nz
    row_x = row
    if ns:
        if spec.slack_mode == "per_step":
            E = np.eye(N * ns)
        else:
            E = np.kron(np.ones((N, 1)), np.eye(ns))
        E = E / sig[None, :]
        for sign, lo_b, hi_b in ((1.0, 0.0, OSQP_INF), (-1.0, -OSQP_INF, 0.0)):
            blocks.append(np.hstack([Sx, sign * E]))
            lo.append(np.full(N * ns, lo_b))
            hi.append(np.full(N * ns, hi_b))
            shift_y.append(_shift_index(row, N, ns))
            row += N * ns
        blocks.append(np.hstack([np.zeros((neps, nz)), np.eye(neps)]))
        lo.append(np.zeros(neps))
        hi.append(np.full(neps, OSQP_INF))
        if spec.slack_mode == "per_step":
            shift_y.append(_shift_index(row, N, ns))
        else:
            shift_y.append(np.arange(row, row + neps))
        row += neps
    shift = np.concatenate(shift_y).astype(np.intp)
    return np.vstack(blocks), np.concatenate(lo), np.concatenate(hi), shift, row_u, row_x


def _qp_layout(
    spec: MPCSpec, Tu: np.ndarray, Sx: np.ndarray, H: np.ndarray, s: np.ndarray
) -> dict[str, Any]:
    """The `CondensedQP` fields that depend on the variable and row layout."""
    N, m, sel = spec.horizon, spec.n_u, spec.soft_states
    ns, nz = sel.size, Tu.shape[1]
    per_step = spec.slack_mode == "per_step"
    neps = (N * ns if per_step else ns) if ns else 0
    reps = N if per_step else 1
    # Slack variables in penalty units, eps_hat = rho * eps (docs/mpc.md#constraints).
    sig = np.tile(spec.slack_weight[sel], reps)
    A_con, l0, u0, shift_y, row_u, row_x = _constraint_rows(spec, Tu, Sx, s, sig)
    P_qp = np.zeros((nz + neps, nz + neps))
    P_qp[:nz, :nz] = 2.0 * H
    P_qp[nz:, nz:] = np.diag(2.0 * np.tile(spec.slack_quad_weight[sel], reps) / sig**2)
    shift_x = [_move_shift(0, nz // m, m, spec.blocks is not None)]
    if ns:
        shift_x.append(_shift_index(nz, N, ns) if per_step else np.arange(nz, nz + neps))
    return {
        "nz": nz,
        "neps": neps,
        "row_u": row_u,
        "row_x": row_x,
        "slack_scale": sig,
        "P_qp": P_qp,
        "A_con": A_con,
        "q0": np.concatenate([np.zeros(nz), np.ones(neps)]),
        "l0": l0,
        "u0": u0,
        "shift_x": np.concatenate(shift_x).astype(np.intp),
        "shift_y": shift_y,
    }


def _hessian(
    spec: MPCSpec, St: np.ndarray, Tt: np.ndarray, Dbar: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Condensed Hessian ``H`` and the cost factors ``St' Qbar``, ``Tt' Rubar``."""
    N, n, nb = spec.horizon, spec.n_x, Dbar.shape[0] // spec.n_u
    Qbar = np.kron(np.eye(N), spec.Q)
    Qbar[(N - 1) * n :, (N - 1) * n :] = spec.P
    Rub = np.kron(np.eye(N), spec.Ru)
    # One increment per block: the blocking matrix maps it onto the block's first step, so
    # M' Rdbar M is one Rd per block.
    Rdb = np.kron(np.eye(nb), spec.Rd)
    H = St.T @ Qbar @ St + Tt.T @ Rub @ Tt + Dbar @ Rdb @ Dbar
    H = 0.5 * (H + H.T)
    eig = np.linalg.eigvalsh(H)
    if eig[0] <= 1e-12 * max(1.0, eig[-1]):
        raise ValueError(
            "Rd/Ru: condensed Hessian is singular (need Rd or Ru positive definite, "
            "or Q/P and B such that every input increment is penalised)"
        )
    return H, St.T @ Qbar, Tt.T @ Rub


def condense(spec: MPCSpec) -> CondensedQP:
    """Build the condensed QP of ``spec`` (pure: numpy in, numpy out, read-only arrays).

    Raises
    ------
    ValueError
        ``"Rd/Ru: ..."`` when the condensed Hessian is singular (some input increment is
        not penalised at all).
    """
    n, m, N = spec.n_x, spec.n_u, spec.horizon
    sel = spec.soft_states
    # Input scaling: the decision is du / s with s the half range.
    rng = 0.5 * (spec.u_max - spec.u_min)
    s = np.where(np.isfinite(rng) & (rng > 0.0), rng, 1.0)

    Phi, Gamma, Omega = _prediction(spec.A, spec.B, N)
    ones_m = np.kron(np.ones((N, 1)), np.eye(m))
    ones_n = np.kron(np.ones((N, 1)), np.eye(n))
    block_len = np.ones(N, dtype=np.intp) if spec.blocks is None else np.array(spec.blocks)
    nb = block_len.size
    starts = np.concatenate([[0], np.cumsum(block_len)[:-1]])
    if spec.blocks is None:
        T = np.kron(np.tril(np.ones((N, N))), np.eye(m))
        Tu = T
    else:
        # T M with M the blocking matrix (Delta U = M dU_b): the running sum's columns at
        # the block starts; the input rows only at the block starts.
        T = np.kron(np.tril(np.ones((N, N)))[:, starts], np.eye(m))
        Tu = np.kron(np.tril(np.ones((nb, nb))), np.eye(m))
    Dbar = np.kron(np.eye(nb), np.diag(s))
    Gu = Gamma @ ones_m
    S = Gamma @ T
    St = S @ Dbar
    Tt = T @ Dbar
    H, StQ, TtR = _hessian(spec, St, Tt, Dbar)
    # Gradient times 2 (OSQP's 1/2 z'Pz convention), affine in the step data
    # v = [x0, u_prev, r, u_ref, w].
    Mq = 2.0 * np.hstack(
        [StQ @ Phi, StQ @ Gu + TtR @ ones_m, -StQ @ ones_n, -TtR @ ones_m, StQ @ Omega]
    )
    C = np.kron(np.eye(N), np.eye(n)[sel])
    Mc = np.hstack([C @ Phi, C @ Gu, np.zeros((N * sel.size, n + m)), C @ Omega])
    qp = CondensedQP(
        n=n,
        m=m,
        N=N,
        nb=nb,
        block_len=block_len,
        soft_states=sel,
        scale=s,
        Phi=Phi,
        Gamma=Gamma,
        Omega=Omega,
        Gu=Gu,
        T=T,
        S=S,
        H=H,
        Mq=np.ascontiguousarray(Mq),
        MR=np.ascontiguousarray(-2.0 * StQ),
        MUR=np.ascontiguousarray(-2.0 * TtR),
        Mc=np.ascontiguousarray(Mc),
        neg_inv_2H=-np.linalg.inv(2.0 * H),
        umin_s=np.maximum(spec.u_min / s, -OSQP_INF),
        umax_s=np.minimum(spec.u_max / s, OSQP_INF),
        xmin_t=np.tile(np.maximum(spec.x_min[sel], -OSQP_INF), N),
        xmax_t=np.tile(np.minimum(spec.x_max[sel], OSQP_INF), N),
        **_qp_layout(spec, Tu, C @ St, H, s),
    )
    return _lock_arrays(qp)


def _lock_arrays(qp: CondensedQP) -> CondensedQP:
    """Make every array of ``qp`` read-only (condense built them all: no caller's data)."""
    for f in fields(qp):
        value = getattr(qp, f.name)
        if isinstance(value, np.ndarray):
            value.flags.writeable = False
    return qp
