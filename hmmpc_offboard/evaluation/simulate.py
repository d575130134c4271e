"""In-process closed loop: a controller object flying the `sim_bridge` plant, no sockets.

Owns the fixed-step co-simulation (plant at ``plant_dt_s`` with RK4, controller every
``control_dt_s``, wind sampled at the control rate and held), disturbance injection, the
run's outcome (``completed``, or ``lost``: `hmmpc_offboard.evaluation.lost`, which ends the
run), the reference the controller sees (with the preview it asks for,
`Cascade.preview_request`), and the recorded time history (`SimResult`, exportable to CSV /
NPZ; per tick also which loops' constraints were active and which loops fell back).

Conventions: NED/FRD, ``q_ned_frd`` [w, x, y, z], SI units, simulated time in seconds.
The controller sees the true state (sensor models live in the bridge), optionally
``sensor_delay_s`` old; its command reaches the rotors ``actuator_delay_s`` late (a link or
an ESC), both whole control ticks.
"""

from __future__ import annotations

import bisect
import csv
import math
import struct
from collections import deque
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np
from threadpoolctl import threadpool_limits

from hmmpc_common.vehicle import VehicleParams
from hmmpc_offboard.control.cascade import Cascade
from hmmpc_offboard.evaluation.lost import LostCriteria, LostWatch
from hmmpc_offboard.frames import quat_from_euler
from hmmpc_offboard.trajectory.base import sample_preview, with_preview
from hmmpc_offboard.types import (
    Reference,
    SolveInfo,
    TorqueCommand,
    VehicleState,
    slot_constructor,
)
from sim_bridge.dynamics import N_STATE, OMEGA, POS, QUAT, ROTOR, VEL, Quadrotor
from sim_bridge.jit import precompile

if TYPE_CHECKING:
    from sim_bridge.wind import WindModel

__all__ = ["Disturbance", "LostCriteria", "SimResult", "TorquePulses", "simulate"]

_LOST_SCAN_TICKS = 25  # the lost scan runs every 25 ticks (0.1 s at 250 Hz), vectorised


class Controller(Protocol):
    def update(self, state: VehicleState, ref: Reference, t: float) -> TorqueCommand: ...
    def reset(self) -> None: ...


class ReferenceSource(Protocol):
    def at(self, t: float) -> Reference: ...


class Disturbance(Protocol):
    """External force (NED, N) and torque (FRD, N m) applied to the plant at time t."""

    def wrench(self, t: float) -> tuple[np.ndarray, np.ndarray]: ...


@dataclass(frozen=True)
class TorquePulses:
    """Rectangular body-torque (and optional force) pulses: ``(t_start_s, duration_s,
    tau_frd_nm, force_ned_n)`` each.

    `wrench` returns read-only arrays that are reused while the set of active pulses does
    not change (the simulator calls it every control tick; the set changes only at pulse
    edges): the arrays of one interval between edges are computed once, with the same sums
    in the same order as summing the active pulses afresh."""

    pulses: tuple[tuple[float, float, tuple[float, float, float], tuple[float, float, float]], ...]

    def __post_init__(self) -> None:
        edges = sorted({e for t0, dur, _tq, _fo in self.pulses for e in (t0, t0 + dur)})
        # The interval [lo, hi) between neighbouring edges that `wrench` last served, and
        # its (force, torque): inside it no pulse condition ``t0 <= t < t0 + dur`` changes.
        object.__setattr__(self, "_edges", tuple(edges))
        object.__setattr__(self, "_held", (math.inf, -math.inf, None, None))

    def _sum_at(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        f = np.zeros(3)
        tau = np.zeros(3)
        for t0, dur, tq, fo in self.pulses:
            if t0 <= t < t0 + dur:
                tau += tq
                f += fo
        f.flags.writeable = False
        tau.flags.writeable = False
        return f, tau

    def wrench(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        lo, hi, f, tau = self._held  # type: ignore[attr-defined]
        if lo <= t < hi:
            return f, tau
        f, tau = self._sum_at(t)
        edges = self._edges  # type: ignore[attr-defined]
        i = bisect.bisect_right(edges, t)
        lo = edges[i - 1] if i > 0 else -math.inf
        hi = edges[i] if i < len(edges) else math.inf
        object.__setattr__(self, "_held", (lo, hi, f, tau))
        return f, tau


@dataclass
class SimResult:
    """Time history at the control rate. Arrays have one row per control tick."""

    t_s: np.ndarray
    pos_ned: np.ndarray
    vel_ned: np.ndarray
    q_ned_frd: np.ndarray
    omega_frd: np.ndarray
    rotor_speed_rad_s: np.ndarray
    ref_pos_ned: np.ndarray
    ref_yaw_rad: np.ndarray
    thrust_cmd_n: np.ndarray
    tau_cmd_nm: np.ndarray
    wind_ned: np.ndarray
    q_sp_ned_frd: np.ndarray
    omega_sp_frd: np.ndarray
    solve_time_s: dict[str, np.ndarray] = field(default_factory=dict)
    solve_ok: dict[str, np.ndarray] = field(default_factory=dict)
    # Per tick, whether a limit shaped the angle loop's output (`AngleLoop.constraint_active`);
    # None when the controller has no such angle loop.
    angle_constraint_active: np.ndarray | None = None
    wall_time_s: float = 0.0
    # Per tick and loop ("position", "attitude", "rate"): whether that loop's limits shaped
    # its output (loops with a ``constraint_active``), and whether its fallback produced it
    # (`SolveInfo.fallback` or not ``ok``, loops that report one).
    constraint_active: dict[str, np.ndarray] = field(default_factory=dict)
    solve_fallback: dict[str, np.ndarray] = field(default_factory=dict)
    outcome: str = "completed"  # or "lost" (the history ends at the lost tick)
    lost_reason: str = ""
    lost_t_s: float | None = None

    @property
    def lost(self) -> bool:
        return self.outcome == "lost"

    def columns(self, detail: bool = False) -> dict[str, np.ndarray]:
        """Flat named columns (units in names) for CSV / pandas / PlotJuggler; ``detail``
        adds the per-loop constraint-active and fallback flags (``<loop>_constraint_active``,
        ``<loop>_fallback``), left out by default so the comparison's histories keep their
        columns."""
        cols: dict[str, np.ndarray] = {"t_s": self.t_s}

        def put(prefix: str, arr: np.ndarray, names: str) -> None:
            for i, n in enumerate(names.split()):
                cols[f"{prefix}_{n}"] = arr[:, i]

        put("pos", self.pos_ned, "n_m e_m d_m")
        put("vel", self.vel_ned, "n_m_s e_m_s d_m_s")
        put("q", self.q_ned_frd, "w x y z")
        put("omega", self.omega_frd, "x_rad_s y_rad_s z_rad_s")
        put("rotor", self.rotor_speed_rad_s, "1_rad_s 2_rad_s 3_rad_s 4_rad_s")
        put("ref_pos", self.ref_pos_ned, "n_m e_m d_m")
        cols["ref_yaw_rad"] = self.ref_yaw_rad
        cols["thrust_cmd_n"] = self.thrust_cmd_n
        put("tau_cmd", self.tau_cmd_nm, "x_nm y_nm z_nm")
        put("wind", self.wind_ned, "n_m_s e_m_s d_m_s")
        put("q_sp", self.q_sp_ned_frd, "w x y z")
        put("omega_sp", self.omega_sp_frd, "x_rad_s y_rad_s z_rad_s")
        for k, v in self.solve_time_s.items():
            cols[f"solve_{k}_s"] = v
        for k, v in self.solve_ok.items():
            cols[f"solve_{k}_ok"] = v.astype(float)
        if self.angle_constraint_active is not None:
            cols["angle_constraint_active"] = self.angle_constraint_active.astype(float)
        if detail:
            for k, v in self.constraint_active.items():
                cols[f"{k}_constraint_active"] = v.astype(float)
            for k, v in self.solve_fallback.items():
                cols[f"{k}_fallback"] = v.astype(float)
        return cols

    def to_csv(self, path: str | Path, detail: bool = False) -> None:
        cols = self.columns(detail)
        names = list(cols)
        data = np.column_stack([cols[n] for n in names])
        with Path(path).open("w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(names)
            w.writerows(data.tolist())

    def to_npz(self, path: str | Path, detail: bool = False) -> None:
        np.savez_compressed(path, **self.columns(detail))

    def position_rmse_m(self, t_from_s: float = 0.0) -> np.ndarray:
        """Whole-run position RMSE per NED axis from ``t_from_s`` on."""
        m = self.t_s >= t_from_s
        e = self.pos_ned[m] - self.ref_pos_ned[m]
        return np.sqrt(np.mean(e * e, axis=0))


def simulate(
    controller: Controller,
    params: VehicleParams,
    reference: ReferenceSource,
    *,
    duration_s: float,
    rng: np.random.Generator,
    wind: WindModel | None = None,
    disturbance: Disturbance | None = None,
    plant_dt_s: float = 0.001,
    control_dt_s: float = 0.004,
    initial_pos_ned: np.ndarray | None = None,
    initial_q_ned_frd: np.ndarray | None = None,
    initial_vel_ned: np.ndarray | None = None,
    on_ground: bool = False,
    sensor_delay_s: float = 0.0,
    actuator_delay_s: float = 0.0,
    progress: Callable[[float], None] | None = None,
    wall_clock: Callable[[], float] | None = None,
    lost: LostCriteria | None = LostCriteria(),  # noqa: B008 (frozen, shared)
) -> SimResult:
    """Fly ``controller`` against the nonlinear plant for ``duration_s``, or until it is
    lost (``lost``, `LostCriteria`; None: never: the run goes on whatever the state).

    ``control_dt_s`` must be an integer multiple of ``plant_dt_s``. The plant starts at
    ``initial_pos_ned``, ``initial_vel_ned`` and ``initial_q_ned_frd`` (default: the
    reference at t = 0, level at its yaw, so a "clean" start is on the path at the path's
    speed and heading) with hover rotor speeds, or at rest on the ground when
    ``on_ground``. A controller with a ``preview_request`` (`Cascade`) gets the reference's
    preview on the grid it asks for each tick. ``wall_clock`` (e.g. ``time.perf_counter``)
    only fills `SimResult.wall_time_s`; simulated time never depends on it. ``sensor_delay_s`` /
    ``actuator_delay_s`` are rounded to whole control ticks (the state and the command are
    held in FIFOs that start filled with the initial state and the first command).
    """
    n_sub = _substeps(control_dt_s, plant_dt_s)
    delays = []
    for key, val in (("sensor_delay_s", sensor_delay_s), ("actuator_delay_s", actuator_delay_s)):
        if not (0.0 <= val <= 1.0):
            raise ValueError(f"{key} = {val!r}: allowed [0, 1] s")
        delays.append(round(val / control_dt_s))
    n = round(duration_s / control_dt_s)
    # Every kernel compiled (or loaded) before the loop, so no run pays a mid-flight JIT.
    precompile()
    plant = _start_plant(
        params,
        reference,
        initial_pos_ned=initial_pos_ned,
        initial_vel_ned=initial_vel_ned,
        initial_q_ned_frd=initial_q_ned_frd,
        on_ground=on_ground,
    )
    if wind is not None:
        wind.reset(rng)
    controller.reset()
    tape = _Tape.zeros(n)
    watch = None if lost is None else LostWatch(lost, tape.x, tape.rows[:, _R_REF], not on_ground)
    t0_wall = wall_clock() if wall_clock else 0.0
    # OpenBLAS wakes its thread pool for every small matrix-vector product the controllers
    # make (none is above 100 x 100): one thread is measurably cheaper (~20 % CPU for
    # hmmpc) and keeps parallel runs from oversubscribing the cores.
    with threadpool_limits(limits=1, user_api="blas"):
        _fly_ticks(
            controller,
            plant,
            reference,
            tape,
            n_sub=n_sub,
            plant_dt_s=plant_dt_s,
            control_dt_s=control_dt_s,
            wind=wind,
            disturbance=disturbance,
            progress=progress,
            sensor_delay_ticks=delays[0],
            actuator_delay_ticks=delays[1],
            watch=watch,
        )
    wall = (wall_clock() - t0_wall) if wall_clock else 0.0
    return tape.result(control_dt_s, wall, watch)


def _substeps(control_dt_s: float, plant_dt_s: float) -> int:
    """Plant steps per control tick; raises unless ``control_dt_s`` is a whole multiple."""
    ratio = control_dt_s / plant_dt_s
    n_sub = round(ratio)
    if n_sub < 1 or abs(ratio - n_sub) > 1e-9:
        raise ValueError(
            f"control_dt_s = {control_dt_s!r} must be an integer multiple of "
            f"plant_dt_s = {plant_dt_s!r}"
        )
    return n_sub


def _start_plant(
    params: VehicleParams,
    reference: ReferenceSource,
    *,
    initial_pos_ned: np.ndarray | None,
    initial_vel_ned: np.ndarray | None,
    initial_q_ned_frd: np.ndarray | None,
    on_ground: bool,
) -> Quadrotor:
    """The plant at its initial state (see `simulate`)."""
    plant = Quadrotor(params)
    ref0 = reference.at(0.0)
    p0 = ref0.pos_ned if initial_pos_ned is None else np.asarray(initial_pos_ned, float)
    v0 = ref0.vel_ned if initial_vel_ned is None else np.asarray(initial_vel_ned, float)
    if initial_q_ned_frd is None:
        initial_q_ned_frd = quat_from_euler(0.0, 0.0, float(ref0.yaw_rad))
    if on_ground:
        p0 = np.array([p0[0], p0[1], 0.0])
        v0 = np.zeros(3)
    plant.reset(
        pos_ned=p0,
        vel_ned=v0,
        q_ned_frd=initial_q_ned_frd,
        rotor_speed_rad_s=0.0 if on_ground else None,
    )
    return plant


# Layout of `_Tape.rows`: what the loop records per tick besides the state, in one row.
_R_REF, _R_YAW, _R_THRUST, _R_TAU, _R_WIND, _R_QSP, _R_WSP = (
    slice(0, 3),
    3,
    4,
    slice(5, 8),
    slice(8, 11),
    slice(11, 15),
    slice(15, 18),
)
_N_ROW = 18


@dataclass
class _Tape:
    """Recording buffers, one row per control tick; solver logs appear as loops report.

    ``x`` holds the true state, ``rows`` everything else (`_R_*` columns), so a tick records
    with two row assignments; `result` splits ``rows`` into contiguous arrays."""

    x: np.ndarray
    rows: np.ndarray
    solve_t: dict[str, np.ndarray] = field(default_factory=dict)
    solve_ok: dict[str, np.ndarray] = field(default_factory=dict)
    solve_fb: dict[str, np.ndarray] = field(default_factory=dict)
    active: np.ndarray | None = None
    loop_active: dict[str, np.ndarray] = field(default_factory=dict)

    @classmethod
    def zeros(cls, n: int) -> _Tape:
        return cls(x=np.zeros((n, N_STATE)), rows=np.zeros((n, _N_ROW)))

    def truncate(self, m: int) -> None:
        """Keep the first ``m`` ticks (a run that ended early)."""
        if m >= len(self.x):
            return
        self.x, self.rows = self.x[:m], self.rows[:m]
        if self.active is not None:
            self.active = self.active[:m]
        for d in (self.solve_t, self.solve_ok, self.solve_fb, self.loop_active):
            for k in d:
                d[k] = d[k][:m]

    def result(
        self, control_dt_s: float, wall_time_s: float, watch: LostWatch | None = None
    ) -> SimResult:
        """The recording as a `SimResult` (lost, if ``watch`` found a lost tick)."""
        n = len(self.x)
        r = self.rows
        lost = watch is not None and watch.lost_tick is not None

        def col(c: slice | int) -> np.ndarray:
            return np.ascontiguousarray(r[:, c])

        return SimResult(
            t_s=np.arange(n) * control_dt_s,
            pos_ned=self.x[:, POS],
            vel_ned=self.x[:, VEL],
            q_ned_frd=self.x[:, QUAT],
            omega_frd=self.x[:, OMEGA],
            rotor_speed_rad_s=self.x[:, ROTOR],
            ref_pos_ned=col(_R_REF),
            ref_yaw_rad=col(_R_YAW),
            thrust_cmd_n=col(_R_THRUST),
            tau_cmd_nm=col(_R_TAU),
            wind_ned=col(_R_WIND),
            q_sp_ned_frd=col(_R_QSP),
            omega_sp_frd=col(_R_WSP),
            solve_time_s=self.solve_t,
            solve_ok=self.solve_ok,
            angle_constraint_active=self.active,
            wall_time_s=wall_time_s,
            constraint_active=self.loop_active,
            solve_fallback=self.solve_fb,
            outcome="lost" if lost else "completed",
            lost_reason=watch.reason if watch is not None else "",
            lost_t_s=watch.lost_tick * control_dt_s if lost else None,  # type: ignore[union-attr,operator]
        )


def _solve_columns(controller: Controller) -> tuple[tuple[str, Any], ...] | None:
    """The (name, loop) pairs whose ``last_info`` `Cascade.solve_infos` would report, when
    the loop may read them directly (a `Cascade` that does not override `solve_infos`);
    None: call ``solve_infos()`` every tick."""
    if isinstance(controller, Cascade) and type(controller).solve_infos is Cascade.solve_infos:
        return controller.reporting_loops
    return None


def _row_packer(rows: np.ndarray) -> tuple[Callable[..., None], int]:
    """One tape row of floats written straight into the buffer (a third of the cost of
    ``rows[k] = [...]``, the same float64 values): the packer and the row stride."""
    row_bytes = rows.strides[0]
    if not rows.flags.c_contiguous or row_bytes != 8 * _N_ROW:
        raise ValueError("tape rows: expected a C-contiguous (n, 18) float64 array")
    return struct.Struct(f"{_N_ROW}d").pack_into, row_bytes


def _solve_reports(controller: Controller) -> tuple[Any, list[list[Any]], list[Any], Any]:
    """The reporting loops (`_solve_columns`), their per-tick report lists, a (loop, append)
    per loop, and the controller's ``solve_infos`` when it has no such loops."""
    loops = _solve_columns(controller)
    infos = None if loops is not None else getattr(controller, "solve_infos", None)
    # Per reporting loop: its ``last_info`` after every tick (turned into columns after the
    # flight, `_fill_solve_columns`).
    reports: list[list[Any]] = [[] for _ in (loops or ())]
    report_slots = [(loop, lst.append) for (_, loop), lst in zip(loops or (), reports, strict=True)]
    return loops, reports, report_slots, infos


def _delayed(fifo: deque[Any], item: Any, ticks: int) -> Any:
    """``item`` in, the one ``ticks`` ticks old out (the first one until the FIFO fills)."""
    fifo.append(item)
    while len(fifo) <= ticks:
        fifo.appendleft(fifo[0])
    return fifo.popleft()


def _record_infos(tape: _Tape, infos: Mapping[str, SolveInfo], k: int, n: int) -> None:
    """Tick ``k``'s solve reports of a controller with ``solve_infos`` into the tape."""
    solve_t, solve_ok = tape.solve_t, tape.solve_ok
    for name, info in infos.items():
        col = solve_t.get(name)
        if col is None:
            col = solve_t[name] = np.zeros(n)
            solve_ok[name] = np.ones(n, bool)
            tape.solve_fb[name] = np.zeros(n, bool)
        col[k] = info.solve_time_s
        solve_ok[name][k] = info.ok
        tape.solve_fb[name][k] = info.fallback or not info.ok


def _wrench_floats(
    fe: tuple[np.ndarray, np.ndarray],
) -> tuple[list[float], tuple[np.ndarray, np.ndarray] | None]:
    """The disturbance's force and torque as six floats, and the arrays they came from if
    both are read-only (then never changed in place: the floats hold while they are
    returned again)."""
    ro = not (fe[0].flags.writeable or fe[1].flags.writeable)
    return _floats(fe[0]) + _floats(fe[1]), ((fe[0], fe[1]) if ro else None)


def _setpoint_floats(
    controller: Any, none: tuple[list[float], list[float]]
) -> tuple[list[float], list[float]]:
    """The cascade's attitude setpoint quaternion and body-rate setpoint as floats (those
    of ``none`` for a loop that set none this tick)."""
    q_l, w_l = none
    att_sp, rate_sp = controller.attitude_sp, controller.rate_sp
    if att_sp is not None:
        q_l = att_sp.q_ned_frd.tolist()
    if rate_sp is not None:
        w_l = rate_sp.omega_frd.tolist()
    return q_l, w_l


def _reference_former(controller: Controller, reference: ReferenceSource) -> Any:
    """``t -> Reference``: the reference's ``at``, or, for a controller with a
    ``preview_request`` (read every tick: a loop may want a preview only on its own ticks),
    ``at`` with the preview on the grid it asks for attached (the source's ``preview``,
    else `sample_preview`)."""
    at = reference.at
    if not hasattr(controller, "preview_request"):
        return at
    prev = getattr(reference, "preview", None)
    if prev is None:

        def prev(t0: float, dt: float, n: int) -> Any:
            return sample_preview(reference, t0, dt, n)

    due = getattr(controller, "preview_due", None)

    def ref_at(t: float) -> Reference:
        ref = at(t)
        req = due(t) if due is not None else controller.preview_request  # type: ignore[attr-defined]
        if req is None:
            return ref
        return with_preview(ref, prev(t, req[0], req[1]))

    return ref_at


def _constraint_flags(controller: Controller, tape: _Tape, n: int) -> list[tuple[Any, Any]]:
    """(loop, column) of each cascade loop with a ``constraint_active``, the columns of
    `SimResult.constraint_active` (the tick loop fills them); the angle loop's is also
    ``tape.active`` (`SimResult.angle_constraint_active`)."""
    angle_loop = getattr(controller, "attitude", None)
    tape.active = np.zeros(n, bool) if hasattr(angle_loop, "constraint_active") else None
    out = []
    if tape.active is not None:
        tape.loop_active["attitude"] = tape.active
        out.append((angle_loop, tape.active))
    for name in ("position", "rate"):
        loop = getattr(controller, name, None)
        if hasattr(loop, "constraint_active"):
            out.append((loop, tape.loop_active.setdefault(name, np.zeros(n, bool))))
    return out


def _fly_ticks(
    controller: Controller,
    plant: Quadrotor,
    reference: ReferenceSource,
    tape: _Tape,
    *,
    n_sub: int,
    plant_dt_s: float,
    control_dt_s: float,
    wind: WindModel | None,
    disturbance: Disturbance | None,
    progress: Callable[[float], None] | None,
    sensor_delay_ticks: int = 0,
    actuator_delay_ticks: int = 0,
    watch: LostWatch | None = None,
) -> None:
    """The co-simulation loop: each control tick records the true state, asks the
    controller, samples the wind (held over the tick), steps the plant ``n_sub`` times;
    ``watch`` scans every `_LOST_SCAN_TICKS` ticks (a lost run stops, cut at its lost tick).
    A tick has 40 us at 100x real time: lookups resolved once, wind and disturbance floats
    only when their read-only arrays change, one packed row (`_row_packer`), solve reports
    after the flight (`_fill_solve_columns`), mixer + RK4 one compiled call on floats
    (`Quadrotor.wrench_stepper`)."""
    n, x, xrec, rows = len(tape.x), plant.x, tape.x, tape.rows
    pack_row, row_bytes = _row_packer(rows)
    update, step = controller.update, plant.wrench_stepper()
    ref_at = _reference_former(controller, reference)
    make_state = slot_constructor(VehicleState)
    wind_at = None if wind is None else wind.wind_ned
    wrench = None if disturbance is None else disturbance.wrench
    has_sp = hasattr(controller, "attitude_sp") and hasattr(controller, "rate_sp")
    loops, reports, report_slots, infos = _solve_reports(controller)
    flags = _constraint_flags(controller, tape, n)
    sensor_fifo: deque[np.ndarray] = deque()  # delayed states, then commands
    cmd_fifo: deque[TorqueCommand] = deque()
    zero3 = [0.0, 0.0, 0.0]
    wind_l, ext_l, no_sp = zero3, zero3 + zero3, ([0.0, 0.0, 0.0, 0.0], zero3)
    wind_arr: np.ndarray | None = None  # the array wind_l came from (read-only ones only)
    ext_arrs: tuple[np.ndarray, np.ndarray] | None = None
    f64, scan_every = _F64, _LOST_SCAN_TICKS
    plant_dt_s, n_sub = float(plant_dt_s), int(n_sub)  # the kernel's float64 / int64 args
    for k in range(n):
        t = k * control_dt_s
        xs = x.copy()  # one copy; the state's fields are views into it
        xrec[k] = xs
        if sensor_delay_ticks:
            xs = _delayed(sensor_fifo, xs, sensor_delay_ticks)
        pos, vel = xs[0:3], xs[3:6]
        ref = ref_at(t)
        cmd = update(make_state(t, pos, vel, xs[6:10], xs[10:13]), ref, t)
        for loop, col in flags:
            col[k] = loop.constraint_active
        if actuator_delay_ticks:
            cmd = _delayed(cmd_fifo, cmd, actuator_delay_ticks)
        if wind_at is not None:
            w = wind_at(t, pos, vel)
            # A read-only array is never changed in place (`WindModel`): same floats.
            if w is not wind_arr:
                wind_l, wind_arr = _floats(w), (None if w.flags.writeable else w)
        if wrench is not None:
            fe = wrench(t)
            if ext_arrs is None or fe[0] is not ext_arrs[0] or fe[1] is not ext_arrs[1]:
                ext_l, ext_arrs = _wrench_floats(fe)
        thrust_n = float(cmd.thrust_n)
        tau = cmd.tau_frd
        tau_l = tau.tolist() if tau.dtype is f64 else _floats(tau)  # `_floats`, inline
        q_l, w_l = _setpoint_floats(controller, no_sp) if has_sp else no_sp
        pack_row(rows, k * row_bytes, *ref.pos_ned.tolist(), ref.yaw_rad, thrust_n, *tau_l,
                 *wind_l, *q_l, *w_l)  # fmt: skip
        if loops is not None:
            for loop, record in report_slots:
                record(loop.last_info)
        elif infos is not None:
            _record_infos(tape, infos(), k, n)
        step(thrust_n, *tau_l, *wind_l, *ext_l, plant_dt_s, n_sub)
        if progress is not None and k % 250 == 0:
            progress(t)
        if watch is not None and (k + 1) % scan_every == 0 and watch.scan(k + 1):
            break
    _finish_tape(tape, watch, loops, reports)


def _finish_tape(
    tape: _Tape, watch: LostWatch | None, loops: Any, reports: list[list[Any]]
) -> None:
    """After the tick loop: the last lost scan, the cut at the lost tick, solve columns."""
    if watch is not None:
        watch.scan(len(tape.x))  # the loop ran to the end, or stopped at a lost tick
        if watch.lost_tick is not None:
            tape.truncate(watch.lost_tick + 1)
    if loops is not None:
        _fill_solve_columns(tape, [name for name, _ in loops], reports, SolveInfo)


def _fill_solve_columns(
    tape: _Tape, names: list[str], reports: list[list[Any]], info_cls: type
) -> None:
    """The solve-time and ok columns from the per-tick ``last_info`` of each loop: what the
    tick loop wrote into them directly before. A column exists from a loop's first
    `SolveInfo` on (zero time and ok before it, and on ticks whose report is not one), and
    the columns are in the order in which the loops first reported (ties in loop order)."""
    first: list[tuple[int, int]] = []
    for i, infos in enumerate(reports):
        k0 = next((k for k, info in enumerate(infos) if isinstance(info, info_cls)), None)
        if k0 is not None:
            first.append((k0, i))
    n = len(tape.x)
    for _, i in sorted(first):
        infos = reports[i]
        infos = infos[:n]
        col, ok, fb = np.zeros(n), np.ones(n, bool), np.zeros(n, bool)
        if set(map(type, infos)) == {info_cls}:  # the usual case, in one pass each
            col[: len(infos)] = [info.solve_time_s for info in infos]
            ok[: len(infos)] = [info.ok for info in infos]
            fb[: len(infos)] = [info.fallback or not info.ok for info in infos]
        else:
            for k, info in enumerate(infos):
                if isinstance(info, info_cls):
                    col[k] = info.solve_time_s
                    ok[k] = info.ok
                    fb[k] = info.fallback or not info.ok
        tape.solve_t[names[i]] = col
        tape.solve_ok[names[i]] = ok
        tape.solve_fb[names[i]] = fb


def _floats(a: np.ndarray) -> list[float]:
    """A vector as Python float64 values (what the compiled plant takes), whatever its
    dtype; ``tolist`` alone on a float64 array."""
    if a.dtype != _F64:
        a = np.asarray(a, dtype=_F64)
    return a.tolist()  # type: ignore[no-any-return]


_F64 = np.dtype(np.float64)
