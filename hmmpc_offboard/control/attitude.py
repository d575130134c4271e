"""Angle loop: robust H-infinity law and the MPC built on it ("H-MMPC"), plus the LQR and
plain-MPC ablations, all mapping an attitude setpoint to a body-rate setpoint.

Owns the angle-loop design (docs/paper-notes.md#h-infinity, #h-mmpc: the corrected maths):

* Design model (`model.angle_model`): per body axis ``theta' = omega``,
  ``omega' = (omega_sp - omega) / tau_r`` -- the rate loop below (our rate MPC, or the
  autopilot's over MAVLink) closing as a first-order lag, so the angle law is not designed
  against an ideal rate actuator. A disturbance ``d`` (rad/s^2) enters the rate channel
  (E = [0; I]): a torque disturbance over J, the thing gusts and pulses do.
* H-infinity: the discrete game DARE at the loop rate (`hinf.synthesize`, margin over
  gamma_opt) gives ``u = -K x`` with ``||T_zd||_inf < gamma`` and the value matrix X.
* H-MMPC (default form, ``mpc_form = "prestabilised"``): pre-stabilised prediction
  ``u = -K x + c`` around the H-infinity law with the QP over ``c`` (`prestab`), so the
  robust law is kept exactly when no limit is active and constraints (rate-setpoint bounds,
  increments) only perturb it. The alternative ``"terminal_cost"`` form -- incremental MPC
  whose terminal cost is the game-ARE X (Chen, Scherer & Allgower 1997; Magni et al. 2003)
  -- is kept for comparison: with N = 10 its unconstrained first move is a finite-horizon
  gain, measurably softer than K (about 40 % larger roll-error peaks under torque pulses in
  the paper scenario), which is why it is not the default. In both forms the H-infinity
  law is the fallback whenever the solver fails, hits its iteration cap or is non-finite.
* Ablations: ``"hinf"`` (the law alone), ``"lqr"`` (gamma -> inf), ``"mpc"`` (the same MPC
  with the LQR Riccati solution as terminal cost and LQR fallback).

State: ``x = [theta(3), omega(3)]`` with ``theta`` the small-angle attitude relative to the
setpoint (minus the rotation vector from the attitude to the setpoint, body FRD) and
``omega`` the body rate; the reference is ``[0, omega_ff]`` with the yaw-rate feed-forward.
With ``rate_delay_s`` (a real autopilot over MAVLink answers a setpoint only after tens of
ms: the link, its estimator and filters) the last n = round(delay x rate) setpoints join
the state, ``[theta, omega, u(k-1), ..., u(k-n)]``, and the design model is driven by
u(k-n): the law and the MPC predict what is already on its way instead of ignoring it.

Conventions: FRD, rad, rad/s; ``t`` in seconds. Pure: no clocks, no I/O.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

import numpy as np

from hmmpc_common.configschema import param
from hmmpc_offboard.control.hinf import HinfDesign, lqr, synthesize
from hmmpc_offboard.control.mpc import IncrementalMPC, MPCSpec
from hmmpc_offboard.control.planned import PlannedMPC
from hmmpc_offboard.control.prestab import PrestabilisedMPC
from hmmpc_offboard.errors import ConfigError
from hmmpc_offboard.frames import quat_error_tilt_first_xyz, quat_error_xyz
from hmmpc_offboard.model import angle_model, zoh
from hmmpc_offboard.types import (
    AttitudeSetpoint,
    RateSetpoint,
    SolveInfo,
    VehicleState,
    slot_constructor,
)

__all__ = ["MODES", "AngleLoop", "AngleLoopConfig", "ModeDef", "design_angle_loop"]

# `RateSetpoint(u, thrust)` through its slots (`update` runs every angle-loop tick).
_make_rate_sp = slot_constructor(RateSetpoint)

Mode = Literal["hmmpc", "mpc", "hinf", "lqr"]


@dataclass(frozen=True, kw_only=True)
class AngleLoopConfig:
    rate_hz: float = param(250.0, lo=20.0, hi=2000.0, unit="Hz")
    horizon: int = param(10, lo=1, hi=200)
    rate_tau_s: tuple[float, ...] = param(
        (0.025, 0.025, 0.04),
        lo=0.001,
        hi=1.0,
        length=3,
        unit="s",
        doc="inner rate-loop lag: 0.025 s matches our rate MPC; use ~0.05 s for PX4's rate loop",
    )
    rate_delay_s: float = param(
        0.0,
        lo=0.0,
        hi=0.25,
        unit="s",
        doc="pure delay before the rate loop responds (MAVLink, the autopilot's filters): "
        "designed for as whole ticks of past setpoints in the state",
    )
    q_angle: tuple[float, ...] = param((300.0, 300.0, 100.0), lo=0.0, hi=1e6, length=3)
    q_rate: tuple[float, ...] = param((1.0, 1.0, 1.0), lo=0.0, hi=1e6, length=3)
    r_rate_sp: tuple[float, ...] = param((2.0, 2.0, 4.0), lo=1e-9, hi=1e9, length=3)
    rd_rate_sp: tuple[float, ...] = param((0.02, 0.02, 0.02), lo=0.0, hi=1e9, length=3)
    gamma_margin: float = param(1.1, lo=1.0, lo_open=True, hi=10.0, doc="gamma / gamma_opt")
    rate_max_rad_s: tuple[float, ...] = param(
        (3.84, 3.84, 3.49), lo=0.1, hi=50.0, length=3, unit="rad/s"
    )
    rate_sp_step_max_rad_s: float = param(
        2.0, lo=0.01, hi=100.0, unit="rad/s", doc="|delta u| per tick"
    )
    accel_max_rad_s2: tuple[float, ...] | None = param(
        None,
        lo=0.1,
        hi=1e5,
        length=3,
        unit="rad/s^2",
        doc="MPC modes: bound on the predicted angular acceleration (the rate loop's torque "
        "authority / J; `build_controller(accel_limit_frac=)` derives it); None: no bound",
    )
    soft_rate_factor: float = param(1.2, lo=1.0, hi=10.0, doc="soft |omega| bound / rate_max")
    rate_observer_hz: float = param(
        0.0,
        lo=0.0,
        hi=1000.0,
        unit="Hz",
        doc="0: feed back the measured body rate; > 0: a model-based estimate of it, "
        "corrected by the measurement at this bandwidth (a noisy gyro)",
    )
    accel_limit_frac: float = param(
        0.9,
        lo=0.0,
        hi=1.0,
        doc="planned form with accel_max_rad_s2 unset: the bound is this fraction of the "
        "vehicle's torque authority at hover over its inertia (0: none)",
    )
    max_iter: int = param(60, lo=1, hi=10000)
    law_slew_clip: bool = param(
        False,
        doc="the law (hinf, lqr, and the planned form's unplanned axes) also clips the "
        "setpoint's change per tick at accel_max_rad_s2 (derived from the airframe as for "
        "the planned form when unset): the planned form's slew limit as a clip, for a "
        "like-for-like ablation",
    )
    error_form: str = param(
        "tilt_first",
        choices=("rotvec", "tilt_first"),
        doc="the attitude error the loop acts on: rotvec, the shortest rotation to the "
        "setpoint; tilt_first, the tilt (roll / pitch) and the yaw about z apart, so a large "
        "yaw error does not tilt the vehicle (`frames.quat_error_tilt_first_xyz`)",
    )
    mpc_form: str = param(
        "prestabilised",
        choices=("prestabilised", "planned", "terminal_cost"),
        doc="prestabilised: u = -Kx + c with QP over c; planned: per-axis QPs over a braking "
        "horizon with the airframe's rate and acceleration limits (`control.planned`); "
        "terminal_cost: MPC with the value matrix as terminal cost",
    )
    plan_horizon_s: float = param(
        1.0,
        lo=0.05,
        hi=5.0,
        unit="s",
        doc="planned form: how far it looks ahead; must cover a stop from rate_max at the "
        "acceleration bound",
    )
    plan_ratio: float = param(
        2.0,
        lo=0.0,
        hi=1e3,
        doc="planned form: an axis plans where the law's braking from the rate limit "
        "(angle gain x rate_max) exceeds the acceleration bound this many times; the others "
        "fly the clipped law",
    )
    plan_free_s: float = param(
        0.1,
        lo=0.0,
        hi=1.0,
        unit="s",
        doc="planned form: the acceleration bound applies from this long after the delay on; "
        "before that the rate loop's own torque limit shapes the response, and a bound there "
        "only slows disturbance rejection (the plan is for the braking)",
    )
    plan_limit: str = param(
        "slew",
        choices=("slew", "accel"),
        doc="planned form: the acceleration bound on the setpoint's own slew, or on the "
        "predicted body rate (which also bounds the command by the rate it measures: a rate "
        "loop slower than its model then brakes late)",
    )
    plan_block_s: float = param(
        0.04,
        lo=0.0,
        hi=1.0,
        unit="s",
        doc="planned form: each move held this long (4 free ticks first)",
    )


@dataclass(frozen=True)
class AngleLoopDesign:
    """Everything the angle loop derives from the config once: discrete model, gains.

    The three axes are decoupled in the design model, so each gets its own H-infinity
    problem (its own gamma_opt and gamma, as the paper designs per channel); ``K`` and ``X``
    are the axis solutions assembled in the stacked state order [theta(3), omega(3)].
    """

    ad: np.ndarray
    bd: np.ndarray
    ed: np.ndarray
    q: np.ndarray
    r: np.ndarray
    axes: tuple[HinfDesign, ...]
    k_hinf: np.ndarray
    x_hinf: np.ndarray
    k_lqr: np.ndarray
    p_lqr: np.ndarray


def _axis_index(i: int, n_delay: int = 0) -> np.ndarray:
    return np.array([i + 3 * j for j in range(2 + n_delay)])


def delay_ticks(cfg: AngleLoopConfig) -> int:
    """The rate loop's pure delay in whole ticks of the angle loop."""
    return round(cfg.rate_delay_s * cfg.rate_hz)


def _with_input_delay(
    ad: np.ndarray, bd: np.ndarray, ed: np.ndarray, n: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Append ``n`` ticks of input delay: the state gains the last ``n`` setpoints
    [u(k-1), ..., u(k-n)] (3 each), the plant is driven by u(k-n), the new u(k) enters the
    shift register. n = 0 returns the model unchanged."""
    if n == 0:
        return ad, bd, ed
    nx, nu = ad.shape[0], bd.shape[1]
    size = nx + n * nu
    a = np.zeros((size, size))
    a[:nx, :nx] = ad
    a[:nx, nx + (n - 1) * nu :] = bd  # the oldest setpoint drives the plant
    for j in range(1, n):  # shift: u(k-j) becomes u(k-j-1)
        a[nx + j * nu : nx + (j + 1) * nu, nx + (j - 1) * nu : nx + j * nu] = np.eye(nu)
    b = np.zeros((size, nu))
    b[nx : nx + nu] = np.eye(nu)
    e = np.zeros((size, ed.shape[1]))
    e[:nx] = ed
    return a, b, e


def design_angle_loop(cfg: AngleLoopConfig) -> AngleLoopDesign:
    """Discretise the design model (with the rate loop's delay as past setpoints in the
    state) and solve the H-infinity and LQR problems per axis."""
    dt = 1.0 / cfg.rate_hz
    a, b, e = angle_model(np.asarray(cfg.rate_tau_s))
    ad, bd = zoh(a, b, dt)
    _, ed = zoh(a, e, dt)
    n_delay = delay_ticks(cfg)
    ad, bd, ed = _with_input_delay(ad, bd, ed, n_delay)
    # Per-sample weights without a dt factor: K and the margin over gamma_opt do not change
    # under a common scaling of Q and R, but OSQP's absolute tolerances need O(1) costs.
    # Past setpoints carry no weight of their own: they are known, not tracked.
    q = np.diag(np.concatenate([cfg.q_angle, cfg.q_rate, np.zeros(3 * n_delay)]))
    r = np.diag(cfg.r_rate_sp)
    nx = ad.shape[0]
    k_h = np.zeros((3, nx))
    x_h = np.zeros((nx, nx))
    axes = []
    for i in range(3):
        ix = _axis_index(i, n_delay)
        h = synthesize(
            ad[np.ix_(ix, ix)],
            bd[np.ix_(ix, [i])],
            ed[np.ix_(ix, [i])],
            q[np.ix_(ix, ix)],
            r[np.ix_([i], [i])],
            margin=cfg.gamma_margin,
            dt_s=dt,
        )
        axes.append(h)
        k_h[np.ix_([i], ix)] = h.K
        x_h[np.ix_(ix, ix)] = h.X
    k_lqr, p_lqr = lqr(ad, bd, q, r, dt_s=dt)
    return AngleLoopDesign(ad, bd, ed, q, r, tuple(axes), k_h, x_h, k_lqr, p_lqr)


@dataclass(frozen=True)
class ModeDef:
    """What an angle-loop mode is made of: its law (``"hinf"`` or ``"lqr"``: the gain, the
    MPC's value matrix and the fallback) and whether an MPC runs around it."""

    law: str
    mpc: bool


# mode -> its parts; `control.factory` builds one stack per mode.
MODES: dict[str, ModeDef] = {
    "hmmpc": ModeDef(law="hinf", mpc=True),
    "mpc": ModeDef(law="lqr", mpc=True),
    "hinf": ModeDef(law="hinf", mpc=False),
    "lqr": ModeDef(law="lqr", mpc=False),
}

# law -> (gain K, value matrix) of the design.
_LAWS: dict[str, Callable[[AngleLoopDesign], tuple[np.ndarray, np.ndarray]]] = {
    "hinf": lambda d: (d.k_hinf, d.x_hinf),
    "lqr": lambda d: (d.k_lqr, d.p_lqr),
}


def _prestabilised_mpc(
    cfg: AngleLoopConfig, d: AngleLoopDesign, k: np.ndarray, value: np.ndarray, n_delay: int
) -> PrestabilisedMPC:
    """``u = -K x + c`` with the QP over ``c`` (see the module doc)."""
    rate_max = np.asarray(cfg.rate_max_rad_s, float)
    accel: dict[str, object] = {}
    if cfg.accel_max_rad_s2 is not None:
        # Bound the predicted body-rate increments (rows 3:6 of the state) from the first
        # step the setpoints can still change (after the delay).
        sel = np.zeros((3, d.ad.shape[0]))
        sel[:, 3:6] = np.eye(3)
        accel = {
            "dx_select": sel,
            "dx_max": np.asarray(cfg.accel_max_rad_s2, float) * (1.0 / cfg.rate_hz),
            "dx_from": min(n_delay, cfg.horizon - 1),
        }
    return PrestabilisedMPC(
        d.ad,
        d.bd,
        k,
        value,
        d.r,
        horizon=cfg.horizon,
        u_min=-rate_max,
        u_max=rate_max,
        du_max=np.full(3, cfg.rate_sp_step_max_rad_s),
        max_iter=cfg.max_iter,
        **accel,  # type: ignore[arg-type]
    )


def _terminal_cost_mpc(
    cfg: AngleLoopConfig, d: AngleLoopDesign, k: np.ndarray, value: np.ndarray, n_delay: int
) -> IncrementalMPC:
    """Incremental MPC with the law's value matrix as terminal cost (see the module doc)."""
    rate_max = np.asarray(cfg.rate_max_rad_s, float)
    soft = rate_max * cfg.soft_rate_factor
    inf3 = np.full(3, np.inf)
    return IncrementalMPC(
        MPCSpec(
            d.ad,
            d.bd,
            horizon=cfg.horizon,
            Q=d.q,
            Rd=np.diag(cfg.rd_rate_sp),
            Ru=d.r,
            P=value,
            u_min=-rate_max,
            u_max=rate_max,
            du_max=np.full(3, cfg.rate_sp_step_max_rad_s),
            x_min=np.concatenate([-inf3, -soft, np.tile(-inf3, n_delay)]),
            x_max=np.concatenate([inf3, soft, np.tile(inf3, n_delay)]),
            max_iter=cfg.max_iter,
        )
    )


def _planned_mpc(
    cfg: AngleLoopConfig, d: AngleLoopDesign, k: np.ndarray, value: np.ndarray, n_delay: int
) -> PlannedMPC:
    """Per-axis QPs over a braking horizon (`control.planned`).

    Sized from the vehicle at design time: the horizon is at least ``plan_horizon_s`` and
    covers a whole stop from the rate limit at the acceleration bound (plus the rate loop's
    lag and delay) with a fifth to spare, or the plan would brake as late as the clipped law
    does; the blocks grow with it, so every axis's QP stays near 30 moves."""
    rate_max = np.asarray(cfg.rate_max_rad_s, float)
    accel = None if cfg.accel_max_rad_s2 is None else np.asarray(cfg.accel_max_rad_s2, float)
    horizon_s = cfg.plan_horizon_s
    if accel is not None:
        stop_s = rate_max / accel + 2.0 * np.asarray(cfg.rate_tau_s, float) + cfg.rate_delay_s
        need_s = 1.2 * float(np.max(stop_s))
        if need_s > _PLAN_HORIZON_MAX_S:
            raise ConfigError(
                f"angle.accel_max_rad_s2 = {tuple(np.round(accel, 3))}: a stop from "
                f"rate_max_rad_s {tuple(rate_max)} takes {need_s / 1.2:.2f} s, beyond the "
                f"planned MPC's {_PLAN_HORIZON_MAX_S / 1.2:.2f} s; lower angle.rate_max_rad_s "
                "or use angle.mpc_form = 'prestabilised'"
            )
        horizon_s = max(horizon_s, need_s)
    horizon = max(round(horizon_s * cfg.rate_hz), n_delay + 2)
    # After `AxisPlanMPC`'s 4 free ticks, ~28 blocks at most.
    block = max(1, round(cfg.plan_block_s * cfg.rate_hz), -(-(horizon - 4) // 28))
    return PlannedMPC(
        d.ad,
        d.bd,
        k,
        value,
        d.r,
        dt_s=1.0 / cfg.rate_hz,
        horizon=horizon,
        block=block,
        rate_max=rate_max,
        accel_max=accel,
        delay=n_delay,
        plan_ratio=cfg.plan_ratio,
        slew_clip=cfg.law_slew_clip,
        free_accel=min(round(cfg.plan_free_s * cfg.rate_hz), horizon - n_delay - 2),
        limit=cfg.plan_limit,
    )


# The planned form's longest horizon: its QPs stay small (blocks grow with the horizon), but
# its prediction matrices are horizon x moves.
_PLAN_HORIZON_MAX_S = 6.0


# mpc_form -> the MPC built around the law.
_MPC_FORMS: dict[str, Callable[..., IncrementalMPC | PrestabilisedMPC | PlannedMPC]] = {
    "planned": _planned_mpc,
    "prestabilised": _prestabilised_mpc,
    "terminal_cost": _terminal_cost_mpc,
}


class AngleLoop:
    """Attitude setpoint -> body-rate setpoint, in one of the four modes (`MODES`)."""

    def __init__(self, cfg: AngleLoopConfig | None = None, mode: Mode = "hmmpc") -> None:
        if mode not in MODES:
            raise ValueError(f"mode = {mode!r}: allowed 'hmmpc', 'mpc', 'hinf', 'lqr'")
        self.cfg = cfg = cfg or AngleLoopConfig()
        self.mode: Mode = mode
        self.design = d = design_angle_loop(cfg)
        self._n_delay = delay_ticks(cfg)
        self._error = (
            quat_error_tilt_first_xyz if cfg.error_form == "tilt_first" else quat_error_xyz
        )
        self.k, value = _LAWS[MODES[mode].law](d)
        self.rate_max = np.asarray(cfg.rate_max_rad_s, float)
        self._rate_max_l = self.rate_max.tolist()
        self._neg_rate_max_l = (-self.rate_max).tolist()
        dt = 1.0 / cfg.rate_hz
        self._slew_l: list[float] | None = None
        if cfg.law_slew_clip and not MODES[mode].mpc:
            if cfg.accel_max_rad_s2 is None:
                raise ConfigError(
                    "law_slew_clip: set accel_max_rad_s2 (or build it through "
                    "control.factory, which derives it from the airframe)"
                )
            self._slew_l = [a * dt for a in cfg.accel_max_rad_s2]
        # Rate observer: the design's own rate-loop model (lag after the delay) predicts the
        # body rate from the setpoints sent; the measurement corrects it at rate_observer_hz.
        self._obs_a = np.exp(-dt / np.asarray(cfg.rate_tau_s, float))
        self._obs_gain = 1.0 - math.exp(-2.0 * math.pi * cfg.rate_observer_hz * dt)
        self.mpc: IncrementalMPC | PrestabilisedMPC | PlannedMPC | None = None
        self._affine_l: list[float] = []
        if MODES[mode].mpc:
            if cfg.mpc_form not in _MPC_FORMS:
                raise ValueError(f"mpc_form = {cfg.mpc_form!r}: allowed {', '.join(_MPC_FORMS)}")
            self.mpc = _MPC_FORMS[cfg.mpc_form](cfg, d, self.k, value, self._n_delay)
            if isinstance(self.mpc, IncrementalMPC):
                self._affine_l = self.mpc.spec.affine.tolist()
        self.reset()

    def reset(self) -> None:
        if self.mpc is not None:
            self.mpc.reset()
        self._u_prev = np.zeros(3)
        self._u_prev_l = [0.0, 0.0, 0.0]  # the same as floats, for `solve_packed`
        # The setpoints still in flight to the rate loop, newest first (rate_delay_s).
        self._in_flight = np.zeros(3 * self._n_delay)
        self.last_info = SolveInfo(status="law", ok=True)
        self.fallback_count = 0
        # Whether a limit shaped the last output: for the MPC modes the law's own prediction
        # left the bounds somewhere on the horizon (the QP ran); for the law modes the clip
        # changed the law. The campaigns report its time fraction (where the MPC can matter).
        self.constraint_active = False
        self._omega_hat: np.ndarray | None = None

    def _rate_estimate(self, omega_meas: np.ndarray) -> np.ndarray:
        """The body rate the law feeds back: measured, or observed (`rate_observer_hz`)."""
        if self.cfg.rate_observer_hz <= 0.0:
            return omega_meas
        if self._omega_hat is None:
            self._omega_hat = np.array(omega_meas, float)
            return self._omega_hat
        arriving = self._in_flight[-3:] if self._n_delay else self._u_prev
        pred = self._obs_a * self._omega_hat + (1.0 - self._obs_a) * arriving
        self._omega_hat = pred + self._obs_gain * (omega_meas - pred)
        return self._omega_hat

    def _law(self, e0: np.ndarray, u_ref: np.ndarray) -> np.ndarray:
        return np.clip(u_ref - self.k @ e0, -self.rate_max, self.rate_max)

    def _clipped_law(self, e0: np.ndarray, u_ref: np.ndarray) -> np.ndarray:
        raw = (u_ref - self.k @ e0).tolist()
        # The clip in floats (np.clip's wrapper costs ~4 us on a 3-vector). NaN stays NaN and
        # counts as "shaped" (nan != nan), as it did with np.clip and np.any(u != raw).
        lo, hi = self._neg_rate_max_l, self._rate_max_l
        u = [min(max(raw[i], lo[i]), hi[i]) for i in range(3)]
        if self._slew_l is not None:
            prev = self._u_prev.tolist()
            u = [min(max(u[i], prev[i] - d), prev[i] + d) for i, d in enumerate(self._slew_l)]
        self.constraint_active = any(a != b for a, b in zip(u, raw, strict=True))
        return np.array(u)

    def update(self, state: VehicleState, sp: AttitudeSetpoint, t: float) -> RateSetpoint:
        ex, ey, ez = self._error(state.q_ned_frd, sp.q_ned_frd)
        ff_z = sp.yaw_rate_ff_rad_s
        omega = self._rate_estimate(state.omega_frd)
        mpc = self.mpc
        if isinstance(mpc, PlannedMPC):
            ff = (
                np.array([0.0, 0.0, ff_z])
                if sp.rate_ff_frd is None
                else np.asarray(sp.rate_ff_frd, float)
            )
            return self._update_planned(mpc, ex, ey, ez, omega, ff, sp.thrust_n)
        if sp.rate_ff_frd is not None:
            return self._update_ff(ex, ey, ez, omega, sp)
        if not self._n_delay and mpc is not None:
            # The MPC modes without delay, every tick: the step data as floats in one go
            # (`solve_packed`), arrays only when the solver fails. Pre-stabilised:
            # p = [e0, u_ref, u_prev] with e0 = [theta, omega] - [0, ff] (v - 0.0 is v
            # exactly, -0.0 included, so only the yaw rate's subtraction is left) and
            # u_ref = ff. Terminal cost: [x, u_prev, x_ref, u_ref, affine] with
            # x_ref = [0, ff], u_ref = ff and the spec's affine term.
            w0, w1, w2 = np.asarray(omega, dtype=float).tolist()
            if isinstance(mpc, PrestabilisedMPC):
                p = [-ex, -ey, -ez, w0, w1, w2 - ff_z, 0.0, 0.0, ff_z, *self._u_prev_l]
            else:
                p = [-ex, -ey, -ez, w0, w1, w2, *self._u_prev_l, 0.0, 0.0, 0.0, 0.0, 0.0]
                p += [ff_z, 0.0, 0.0, ff_z, *self._affine_l]
            u, info = mpc.solve_packed(p)
            self.constraint_active = info.status != "law_feasible"
            if u is None:
                e0 = np.array([-ex, -ey, -ez, w0, w1, w2 - ff_z])
                u = self._law(e0, np.array([0.0, 0.0, ff_z]))
                info = SolveInfo(info.status, False, info.iterations, info.solve_time_s, True)
                self.fallback_count += 1
            self.last_info = info
            self._u_prev = u
            self._u_prev_l = u.tolist()
            return _make_rate_sp(u, sp.thrust_n)
        ff = np.array([0.0, 0.0, ff_z])
        if self._n_delay:
            theta = np.array([-ex, -ey, -ez])
            x = np.concatenate([theta, omega, self._in_flight])
            x_ref = np.concatenate([np.zeros(3), ff, np.tile(ff, self._n_delay)])
            e0 = x - x_ref
        else:
            # e0 = [theta, omega] - [0, ff] in floats as one array (np.concatenate and the
            # array difference per tick cost more): v - 0.0 is v exactly (-0.0 included), so
            # only the yaw rate's subtraction is left.
            w0, w1, w2 = np.asarray(omega, dtype=float).tolist()
            e0 = np.array([-ex, -ey, -ez, w0, w1, w2 - ff_z])
        if mpc is None:
            u = self._clipped_law(e0, ff)
        else:
            if isinstance(mpc, PrestabilisedMPC):
                u, info = mpc.solve_error(e0, ff, self._u_prev)
            else:
                if not self._n_delay:
                    x = np.array([-ex, -ey, -ez, w0, w1, w2])
                    x_ref = np.array([0.0, 0.0, 0.0, 0.0, 0.0, ff_z])
                u, info = mpc.solve(x, self._u_prev, x_ref, ff)
            self.constraint_active = info.status != "law_feasible"
            if u is None:
                u = self._law(e0, ff)
                info = SolveInfo(info.status, False, info.iterations, info.solve_time_s, True)
                self.fallback_count += 1
            self.last_info = info
        self._u_prev = u
        if self._n_delay:
            self._in_flight = np.concatenate([u, self._in_flight[:-3]])
        return _make_rate_sp(u, sp.thrust_n)

    def _update_planned(
        self,
        mpc: PlannedMPC,
        ex: float,
        ey: float,
        ez: float,
        omega: np.ndarray,
        ff: np.ndarray,
        thrust_n: float,
    ) -> RateSetpoint:
        """`update` with the planned MPC: the error about ``[0, ff]`` (and the setpoints in
        flight about ff), three axis QPs, each the law where the law keeps its limits."""
        _, e0 = self._error_state(ex, ey, ez, omega, ff)
        u, info, active = mpc.solve_error(e0, ff, self._u_prev)
        self.constraint_active = active
        if info.fallback:
            self.fallback_count += 1
        self.last_info = info
        return self._send(u, thrust_n)

    def _error_state(
        self, ex: float, ey: float, ez: float, omega: np.ndarray, ff: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """The state ``x`` (with the setpoints in flight) and its error ``e0`` about the
        reference ``[0, ff]`` (the setpoints in flight about ff)."""
        theta = np.array([-ex, -ey, -ez])
        if self._n_delay:
            x = np.concatenate([theta, omega, self._in_flight])
            return x, x - np.concatenate([np.zeros(3), ff, np.tile(ff, self._n_delay)])
        x = np.concatenate([theta, omega])
        return x, x - np.concatenate([np.zeros(3), ff])

    def _send(self, u: np.ndarray, thrust_n: float) -> RateSetpoint:
        """Record ``u`` as the last setpoint (and in flight) and return it."""
        self._u_prev = u
        self._u_prev_l = u.tolist()
        if self._n_delay:
            self._in_flight = np.concatenate([u, self._in_flight[:-3]])
        return _make_rate_sp(u, thrust_n)

    def _update_ff(
        self, ex: float, ey: float, ez: float, omega: np.ndarray, sp: AttitudeSetpoint
    ) -> RateSetpoint:
        """`update` with a full body-rate feed-forward (flatness, `AttitudeSetpoint.
        rate_ff_frd`): the reference is ``[0, ff]`` on every axis, the law and the MPC
        act on the error about it, so the setpoint sent carries the feed-forward."""
        ff = np.asarray(sp.rate_ff_frd, float)
        x, e0 = self._error_state(ex, ey, ez, omega, ff)
        mpc = self.mpc
        if mpc is None:
            u = self._clipped_law(e0, ff)
        else:
            if isinstance(mpc, PrestabilisedMPC):
                u, info = mpc.solve_error(e0, ff, self._u_prev)
            else:
                x_ref = x - e0
                u, info = mpc.solve(x, self._u_prev, x_ref, ff)
            self.constraint_active = info.status != "law_feasible"
            if u is None:
                u = self._law(e0, ff)
                info = SolveInfo(info.status, False, info.iterations, info.solve_time_s, True)
                self.fallback_count += 1
            self.last_info = info
        return self._send(u, sp.thrust_n)
