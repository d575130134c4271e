r"""Linear incremental (delta-u) MPC solved as a condensed QP with OSQP.

What this package owns
----------------------
The constrained receding-horizon law that every MPC loop of the package uses (position,
angle, angular velocity), one thing per module:

* `spec`: `MPCSpec`, the frozen, validated problem statement (model, horizon, weights,
  bounds, slack layout, OSQP settings). A wrong value raises ValueError naming the field.
* `condensed`: `condense`, a pure function from a spec to the `CondensedQP` (prediction
  matrices, condensed Hessian, constraint matrix, affine maps from the step data to the
  QP's linear term and bounds).
* `fastpath`: `AffineBoundTest`, the one-mat-vec bound test of the per-tick fast paths, and
  the unconstrained step folded into one.
* `osqp_backend`: OSQP set up once, then per step update, warm-start, solve.
* `incremental`: `IncrementalMPC`, one step per `IncrementalMPC.solve` call.

Conventions. Pure maths: numpy/scipy/osqp in, numpy out, no clocks and no I/O; timing
comes from OSQP's own ``info`` fields. It never raises on a solver outcome: a failed step
returns ``None`` plus a `~hmmpc_offboard.types.SolveInfo` that says why, and the caller
applies its fallback law (the H-infinity gain, never zero). Units are the caller's: nothing
is converted, and every vector is in the frame of the model ``(A, B)``.

Formulation (the derivation, the slack design and the measured numbers: docs/mpc.md). The model
``x_{k+1} = A x_k + B u_k + w`` with ``u_k = u_{k-1} + du_k``; the cost is
``sum_{k<N} e_k' Q e_k + e_N' P e_N + sum_k (du_k' Rd du_k + (u_k - u_ref)' Ru (u_k - u_ref))``
plus an exact L1 (and small quadratic) penalty on the slacks of the soft state bounds, with
``e_k = x_k - r_k`` and ``P`` (default ``Q``) replacing ``Q`` at ``k = N``. Input and
increment bounds are hard. The decision is the input increments scaled by the inputs' half
range, then the slacks in penalty units; the Hessian and the constraint matrix are
constant, so OSQP factorises once and each step only updates ``q``, ``l`` and ``u``.
"""

from hmmpc_offboard.control.mpc.condensed import CondensedQP, condense
from hmmpc_offboard.control.mpc.fastpath import AffineBoundTest
from hmmpc_offboard.control.mpc.incremental import IncrementalMPC, UnconstrainedGain
from hmmpc_offboard.control.mpc.spec import MPCSpec

__all__ = [
    "AffineBoundTest",
    "CondensedQP",
    "IncrementalMPC",
    "MPCSpec",
    "UnconstrainedGain",
    "condense",
]
