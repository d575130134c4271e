"""In-process closed loop: a controller object flying the `sim_bridge` plant, no sockets.

Owns the fixed-step co-simulation (plant at ``plant_dt_s`` with RK4, controller every
``control_dt_s``, wind sampled at the control rate and held), disturbance injection, and the
recorded time history (`SimResult`, exportable to CSV / NPZ).

Conventions: NED/FRD, ``q_ned_frd`` [w, x, y, z], SI units, simulated time in seconds.
The controller sees the true state (sensor models live in the bridge), optionally
``sensor_delay_s`` old; its command reaches the rotors ``actuator_delay_s`` late (a link or
an ESC), both whole control ticks.
"""

from __future__ import annotations

import csv
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Protocol

import numpy as np

from hmmpc_common.vehicle import VehicleParams
from hmmpc_offboard.types import Reference, TorqueCommand, VehicleState
from sim_bridge.dynamics import N_STATE, OMEGA, POS, QUAT, ROTOR, VEL, Quadrotor
from sim_bridge.jit import precompile

if TYPE_CHECKING:
    from sim_bridge.wind import WindModel

__all__ = ["Disturbance", "SimResult", "TorquePulses", "simulate"]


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
    tau_frd_nm, force_ned_n)`` each."""

    pulses: tuple[tuple[float, float, tuple[float, float, float], tuple[float, float, float]], ...]

    def wrench(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        f = np.zeros(3)
        tau = np.zeros(3)
        for t0, dur, tq, fo in self.pulses:
            if t0 <= t < t0 + dur:
                tau += tq
                f += fo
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

    def columns(self) -> dict[str, np.ndarray]:
        """Flat named columns (units in names) for CSV / pandas / PlotJuggler."""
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
        return cols

    def to_csv(self, path: str | Path) -> None:
        cols = self.columns()
        names = list(cols)
        data = np.column_stack([cols[n] for n in names])
        with Path(path).open("w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(names)
            w.writerows(data.tolist())

    def to_npz(self, path: str | Path) -> None:
        np.savez_compressed(path, **self.columns())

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
) -> SimResult:
    """Fly ``controller`` against the nonlinear plant for ``duration_s``.

    ``control_dt_s`` must be an integer multiple of ``plant_dt_s``. The plant starts at
    ``initial_pos_ned`` and ``initial_vel_ned`` (default: the reference at t = 0, so a
    "clean" start is on the path at the path's speed) with hover rotor speeds, or at rest on
    the ground when ``on_ground``. ``wall_clock`` (e.g. ``time.perf_counter``) only fills
    `SimResult.wall_time_s`; simulated time never depends on it. ``sensor_delay_s`` /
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
    t0_wall = wall_clock() if wall_clock else 0.0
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
    )
    wall = (wall_clock() - t0_wall) if wall_clock else 0.0
    return tape.result(control_dt_s, wall)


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


@dataclass
class _Tape:
    """Recording buffers, one row per control tick; solver logs appear as loops report."""

    x: np.ndarray
    ref: np.ndarray
    tau: np.ndarray
    wind: np.ndarray
    qsp: np.ndarray
    wsp: np.ndarray
    ref_yaw: np.ndarray
    thrust: np.ndarray
    solve_t: dict[str, np.ndarray] = field(default_factory=dict)
    solve_ok: dict[str, np.ndarray] = field(default_factory=dict)
    active: np.ndarray | None = None

    @classmethod
    def zeros(cls, n: int) -> _Tape:
        return cls(
            x=np.zeros((n, N_STATE)),
            ref=np.zeros((n, 3)),
            tau=np.zeros((n, 3)),
            wind=np.zeros((n, 3)),
            qsp=np.zeros((n, 4)),
            wsp=np.zeros((n, 3)),
            ref_yaw=np.zeros(n),
            thrust=np.zeros(n),
        )

    def result(self, control_dt_s: float, wall_time_s: float) -> SimResult:
        n = len(self.x)
        return SimResult(
            t_s=np.arange(n) * control_dt_s,
            pos_ned=self.x[:, POS],
            vel_ned=self.x[:, VEL],
            q_ned_frd=self.x[:, QUAT],
            omega_frd=self.x[:, OMEGA],
            rotor_speed_rad_s=self.x[:, ROTOR],
            ref_pos_ned=self.ref,
            ref_yaw_rad=self.ref_yaw,
            thrust_cmd_n=self.thrust,
            tau_cmd_nm=self.tau,
            wind_ned=self.wind,
            q_sp_ned_frd=self.qsp,
            omega_sp_frd=self.wsp,
            solve_time_s=self.solve_t,
            solve_ok=self.solve_ok,
            angle_constraint_active=self.active,
            wall_time_s=wall_time_s,
        )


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
) -> None:
    """The co-simulation loop: every control tick records the true state, asks the
    controller, samples the wind (held over the tick), then steps the plant ``n_sub`` times.

    At 100x real time a tick has 40 us for everything, so the loop resolves attribute and
    method lookups once, keeps per-tick work to what changes, and hands the mixer and the
    RK4 steps to one compiled call (`Quadrotor.step_wrench`)."""
    n = len(tape.x)
    zero3 = np.zeros(3)
    wind_now = zero3
    f_ext, tau_ext = zero3, zero3
    x = plant.x
    xrec, ref_yaw, thrust = tape.x, tape.ref_yaw, tape.thrust
    rec_ref, rec_tau, rec_wind = tape.ref, tape.tau, tape.wind
    rec_qsp, rec_wsp = tape.qsp, tape.wsp
    solve_t, solve_ok = tape.solve_t, tape.solve_ok
    update, ref_at, step = controller.update, reference.at, plant.step_wrench
    wind_at = None if wind is None else wind.wind_ned
    wrench = None if disturbance is None else disturbance.wrench
    has_sp = hasattr(controller, "attitude_sp") and hasattr(controller, "rate_sp")
    infos = getattr(controller, "solve_infos", None)
    angle_loop = getattr(controller, "attitude", None)
    active = None
    if hasattr(angle_loop, "constraint_active"):
        active = tape.active = np.zeros(n, bool)
    sensor_fifo: deque[np.ndarray] = deque()
    cmd_fifo: deque[TorqueCommand] = deque()
    for k in range(n):
        t = k * control_dt_s
        xs = x.copy()  # one copy; the state's fields are views into it
        xrec[k] = xs
        if sensor_delay_ticks:
            sensor_fifo.append(xs)
            while len(sensor_fifo) <= sensor_delay_ticks:
                sensor_fifo.appendleft(sensor_fifo[0])
            xs = sensor_fifo.popleft()
        pos, vel = xs[0:3], xs[3:6]
        state = VehicleState(t, pos, vel, xs[6:10], xs[10:13])
        ref = ref_at(t)
        cmd = update(state, ref, t)
        if active is not None:
            active[k] = angle_loop.constraint_active  # type: ignore[union-attr]
        if actuator_delay_ticks:
            cmd_fifo.append(cmd)
            while len(cmd_fifo) <= actuator_delay_ticks:
                cmd_fifo.appendleft(cmd_fifo[0])
            cmd = cmd_fifo.popleft()
        if wind_at is not None:
            wind_now = wind_at(t, pos, vel)
        if wrench is not None:
            f_ext, tau_ext = wrench(t)

        rec_ref[k] = ref.pos_ned
        ref_yaw[k] = ref.yaw_rad
        thrust[k] = cmd.thrust_n
        rec_tau[k] = cmd.tau_frd
        rec_wind[k] = wind_now
        if has_sp:
            att_sp = controller.attitude_sp  # type: ignore[attr-defined]
            if att_sp is not None:
                rec_qsp[k] = att_sp.q_ned_frd
            rate_sp = controller.rate_sp  # type: ignore[attr-defined]
            if rate_sp is not None:
                rec_wsp[k] = rate_sp.omega_frd
        if infos is not None:
            for name, info in infos().items():
                col = solve_t.get(name)
                if col is None:
                    col = solve_t[name] = np.zeros(n)
                    solve_ok[name] = np.ones(n, bool)
                col[k] = info.solve_time_s
                solve_ok[name][k] = info.ok

        step(cmd.thrust_n, cmd.tau_frd, plant_dt_s, n_sub, wind_now, f_ext, tau_ext)
        if progress is not None and k % 250 == 0:
            progress(t)
