"""Agile-flight check of the position MPC's preview and feed-forward (issue 22), in-process.

    python benchmarks/preview_check.py [--speeds 2,4,6,8] [--controllers hmmpc,hinf]
        [--vehicles x500,paper_quad] [--duration-s 12] [--no-preview] [--latency]

Flies a 4 m x 2 m figure-8 (lemniscate of Gerono, 10 m up, yaw 0) at the given peak speeds,
no wind, starting on the path at the path's speed. When the controller asks for a preview
(`Cascade.preview_request`), the reference is sampled ahead on that grid from the figure-8's
own ``at`` and attached to every reference (what a trajectory producer does); with
``--no-preview`` it is not (the controller extrapolates the reference, as before issue 22).
Prints per case the 3-D position RMSE and max error, max tilt, whether the vehicle was lost
(non-finite, below ground, tilt > 80 deg or 10 m off the path) and the simulator's speed
over real time. ``--latency`` also times every cascade call (p50 / p99 / max, us).
"""

from __future__ import annotations

import argparse
import math
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hmmpc_common.vehicle import load_vehicle
from hmmpc_offboard.control.factory import build_controller
from hmmpc_offboard.evaluation.simulate import simulate
from hmmpc_offboard.model import NominalModel
from hmmpc_offboard.types import Reference, ReferencePreview

ROOT = Path(__file__).resolve().parents[1]


@dataclass(frozen=True)
class Figure8:
    """Lemniscate of Gerono ``x = a sin(w t)``, ``y = (b / 2) sin(2 w t)`` (``a`` and ``b``
    the half width and the full height... here 2 m and 2 m: 4 m x 2 m), altitude ``alt_m``,
    ``w`` set so the peak speed (at the crossing) is ``speed_m_s``."""

    speed_m_s: float
    half_x_m: float = 2.0
    half_y_m: float = 1.0
    alt_m: float = 10.0

    @property
    def w(self) -> float:
        return self.speed_m_s / math.hypot(self.half_x_m, 2.0 * self.half_y_m)

    def at(self, t: float) -> Reference:
        a, b, w = self.half_x_m, self.half_y_m, self.w
        s1, c1 = math.sin(w * t), math.cos(w * t)
        s2, c2 = math.sin(2 * w * t), math.cos(2 * w * t)
        return Reference(
            t_s=t,
            pos_ned=np.array([a * s1, b * s2, -self.alt_m]),
            vel_ned=np.array([a * w * c1, 2 * b * w * c2, 0.0]),
            acc_ned=np.array([-a * w * w * s1, -4 * b * w * w * s2, 0.0]),
            jerk_ned=np.array([-a * w**3 * c1, -8 * b * w**3 * c2, 0.0]),
        )


class Previewed:
    """A reference source whose references carry the preview the controller asks for."""

    def __init__(self, source, request: tuple[float, int] | None) -> None:
        self.source, self.request = source, request

    def at(self, t: float) -> Reference:
        ref = self.source.at(t)
        if self.request is None:
            return ref
        dt, n = self.request
        rows = [self.source.at(t + k * dt) for k in range(n)]
        pv = ReferencePreview(
            t0_s=t,
            dt_s=dt,
            pos_ned=np.array([r.pos_ned for r in rows]),
            vel_ned=np.array([r.vel_ned for r in rows]),
            acc_ned=np.array([r.acc_ned for r in rows]),
            yaw_rad=np.array([r.yaw_rad for r in rows]),
        )
        return Reference(
            ref.t_s, ref.pos_ned, ref.vel_ned, ref.acc_ned, ref.yaw_rad, ref.yaw_rate_rad_s,
            ref.jerk_ned, pv,
        )  # fmt: skip


class Timed:
    def __init__(self, inner) -> None:
        self.inner, self.samples = inner, []

    def update(self, *args):
        t0 = time.perf_counter()
        out = self.inner.update(*args)
        self.samples.append(time.perf_counter() - t0)
        return out

    def __getattr__(self, name):
        return getattr(self.inner, name)


def fly(name: str, vehicle: str, speed: float, duration: float, preview: bool, timed: bool):
    params = load_vehicle(ROOT / f"configs/vehicles/{vehicle}.toml")
    ctrl = build_controller(name, NominalModel.from_params(params))
    request = getattr(ctrl, "preview_request", None) if preview else None
    fig = Figure8(speed)
    src = Previewed(fig, request)
    outer = Timed(ctrl) if timed else ctrl
    t0 = time.perf_counter()
    res = simulate(outer, params, src, duration_s=duration, rng=np.random.default_rng(0))
    wall = time.perf_counter() - t0
    pos, q = res.pos_ned, res.q_ned_frd
    err = np.linalg.norm(pos - res.ref_pos_ned, axis=1)
    cos_tilt = 1.0 - 2.0 * (q[:, 1] ** 2 + q[:, 2] ** 2)
    tilt = np.degrees(np.arccos(np.clip(cos_tilt, -1.0, 1.0)))
    lost = bool(
        not np.all(np.isfinite(pos))
        or pos[:, 2].max() > 0.0
        or tilt.max() > 80.0
        or err.max() > 10.0
    )
    out = {
        "rmse": float(np.sqrt(np.mean(err**2))),
        "max": float(err.max()),
        "tilt": float(tilt.max()),
        "lost": lost,
        "rt": duration / wall,
    }
    if timed:
        a = np.asarray(outer.samples) * 1e6
        out["lat"] = (float(np.median(a)), float(np.percentile(a, 99)), float(a.max()))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--speeds", default="2,4,6,8")
    ap.add_argument("--controllers", default="hmmpc,hinf")
    ap.add_argument("--vehicles", default="x500,paper_quad")
    ap.add_argument("--duration-s", type=float, default=12.0)
    ap.add_argument("--no-preview", action="store_true")
    ap.add_argument("--latency", action="store_true")
    args = ap.parse_args()
    head = "| vehicle | controller | peak m/s | RMSE m | max err m | max tilt deg | lost | x RT |"
    print(head + (" cascade p50/p99/max us |" if args.latency else ""))
    print("|---|---|---|---|---|---|---|---|" + ("---|" if args.latency else ""))
    for vehicle in args.vehicles.split(","):
        for name in args.controllers.split(","):
            for speed in (float(s) for s in args.speeds.split(",")):
                r = fly(name, vehicle, speed, args.duration_s, not args.no_preview, args.latency)
                lat = " {:.0f} / {:.0f} / {:.0f} |".format(*r["lat"]) if "lat" in r else ""
                print(
                    f"| {vehicle} | {name} | {speed:g} | {r['rmse']:.4f} | {r['max']:.3f} | "
                    f"{r['tilt']:.1f} | {'LOST' if r['lost'] else 'no'} | {r['rt']:.0f} |{lat}",
                    flush=True,
                )


if __name__ == "__main__":
    main()
