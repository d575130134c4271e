"""Wall time of `IncrementalMPC.solve` for an angle-loop-sized problem, in closed loop.

Problem: 3 axes x [angle, rate] (n_x = 6), input = body-rate setpoint (n_u = 3), the rate
loop a first-order lag (tau = 50 ms), 100 Hz, horizon N = 10, |rate sp| <= 4 rad/s,
|d rate sp| <= 1 rad/s per step, soft |angle| <= 0.6 rad and |rate| <= 3.5 rad/s. The
reference steps to random angles within +-0.5 rad every second, and a random-walk "gust"
kicks the rates every step. When `solve` returns None, an LQR law stands in as the fallback.

The time is measured with ``time.perf_counter`` around the whole ``solve()`` call, here
outside the control module (which has no clocks). OSQP's own reported update + solve time
is printed next to it.

Usage::

    PYTHONPATH=. python benchmarks/mpc_solve_time.py [--steps 10000] [--seed 0]
"""

from __future__ import annotations

import argparse
import time
from collections import Counter

import numpy as np
import scipy.linalg as sla

from hmmpc_offboard.control.mpc import IncrementalMPC, MPCSpec


def build(**kw) -> tuple[np.ndarray, np.ndarray, np.ndarray, IncrementalMPC]:
    """Return ``A, B, K_lqr, mpc`` for the angle-loop benchmark problem."""
    dt, tau = 0.01, 0.05
    a = np.array([[1.0, dt], [0.0, 1.0 - dt / tau]])
    b = np.array([[0.0], [dt / tau]])
    A, B = np.kron(np.eye(3), a), np.kron(np.eye(3), b)
    Q = np.kron(np.eye(3), np.diag([40.0, 1.0]))
    Rd, Ru = 0.05 * np.eye(3), 0.01 * np.eye(3)
    X = sla.solve_discrete_are(A, B, Q, Ru + Rd)
    K = np.linalg.solve(Ru + Rd + B.T @ X @ B, B.T @ X @ A)
    opts = {
        "horizon": 10,
        "Q": Q,
        "Rd": Rd,
        "Ru": Ru,
        "P": X,
        "u_min": -4.0,
        "u_max": 4.0,
        "du_max": 1.0,
        "x_min": np.tile([-0.6, -3.5], 3),
        "x_max": np.tile([0.6, 3.5], 3),
    }
    opts.update(kw)
    return A, B, K, IncrementalMPC(MPCSpec(A, B, **opts))


def run(steps: int, seed: int, **kw) -> dict:
    """Closed loop for ``steps`` steps; return timing and solver statistics."""
    A, B, K, mpc = build(**kw)
    rng = np.random.default_rng(seed)
    x, up, r = np.zeros(6), np.zeros(3), np.zeros(6)
    wall = np.empty(steps)
    osqp_t = np.empty(steps)
    iters = np.empty(steps, dtype=int)
    status: Counter[str] = Counter()
    for k in range(steps):
        if k % 100 == 0:
            r = np.zeros(6)
            r[::2] = rng.uniform(-0.5, 0.5, 3)
        t0 = time.perf_counter()
        u, info = mpc.solve(x, up, r)
        wall[k] = time.perf_counter() - t0
        osqp_t[k] = info.solve_time_s
        iters[k] = info.iterations
        status[info.status] += 1
        if u is None:
            u = np.clip(-K @ (x - r), -4.0, 4.0)
        x = A @ x + B @ u
        x[1::2] += 0.05 * rng.standard_normal(3)
        up = u
    return {"wall_us": wall * 1e6, "osqp_us": osqp_t * 1e6, "iters": iters, "status": status}


def report(name: str, res: dict) -> None:
    """Print one result block."""
    w, o, it = res["wall_us"], res["osqp_us"], res["iters"]
    print(f"{name}")
    print(
        f"  solve() wall  median {np.median(w):7.1f} us   p99 {np.percentile(w, 99):7.1f} us"
        f"   mean {w.mean():7.1f} us   max {w.max():8.1f} us"
    )
    print(f"  OSQP reported median {np.median(o):7.1f} us   p99 {np.percentile(o, 99):7.1f} us")
    print(
        f"  iterations    mean {it.mean():5.1f}   median {np.median(it):4.0f}"
        f"   p99 {np.percentile(it, 99):4.0f}   max {it.max():4d}"
    )
    print(f"  status        {dict(res['status'])}")


def main() -> None:
    """Parse arguments, run the benchmark variants, print the results."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--steps", type=int, default=10_000)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    run(200, args.seed)  # warm up imports and caches
    print(f"angle loop n_x=6 n_u=3 N=10, {args.steps} closed-loop steps")
    report("warm start (default)", run(args.steps, args.seed))
    report("cold start (warm_start=False)", run(args.steps, args.seed, warm_start=False))
    report("no soft state bounds", run(args.steps, args.seed, x_min=None, x_max=None))


if __name__ == "__main__":
    main()
