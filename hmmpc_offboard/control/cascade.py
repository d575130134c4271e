"""Multi-rate composition of the control loops: position -> attitude -> rate -> torques.

Owns the scheduling (each loop at its own rate, outer outputs held between ticks), the
output level (torques for the in-process simulator or a torque-level autopilot, body rates
or attitude for MAVLink), and the last-resort output guard: a non-finite output never leaves
the cascade (the previous finite output is held and the event counted).

Conventions: NED/FRD, SI; ``t`` is the caller's clock in seconds. Pure: no clocks, no I/O.
"""

from __future__ import annotations

import math
from typing import Any, Literal, Protocol

import numpy as np

from hmmpc_offboard.types import (
    AttitudeSetpoint,
    RateSetpoint,
    Reference,
    SolveInfo,
    TorqueCommand,
    VehicleState,
)

__all__ = ["AttitudeLoop", "Cascade", "PositionLoop", "RateLoop"]

OutputLevel = Literal["torque", "rate", "attitude"]


class PositionLoop(Protocol):
    def update(self, state: VehicleState, ref: Reference, t: float) -> AttitudeSetpoint: ...
    def reset(self) -> None: ...


class AttitudeLoop(Protocol):
    """Angle loop: attitude setpoint -> body-rate setpoint (or directly torques, as ADRC)."""

    def update(
        self, state: VehicleState, sp: AttitudeSetpoint, t: float
    ) -> RateSetpoint | TorqueCommand: ...
    def reset(self) -> None: ...


class RateLoop(Protocol):
    def update(self, state: VehicleState, sp: RateSetpoint, t: float) -> TorqueCommand: ...
    def reset(self) -> None: ...


def _sum_sq(a: np.ndarray) -> float:
    # The guards below run on every tick. On 3- and 4-vectors ``a @ a`` costs ~1.5 us of
    # numpy dispatch; tolist + float arithmetic ~0.2 us. Same left-to-right sum as BLAS's
    # ddot at these lengths, though only the finiteness / size of the result matters here.
    # The unrolled 3- and 4-term sums are the loop's sum exactly: 0.0 + v * v == v * v
    # (a square is +0, positive, inf or nan).
    vals = a.tolist()
    if len(vals) == 3:
        x, y, z = vals
        return x * x + y * y + z * z
    if len(vals) == 4:
        w, x, y, z = vals
        return w * w + x * x + y * y + z * z
    s = 0.0
    for v in vals:
        s += v * v
    return s


_VECTOR_OF = {TorqueCommand: "tau_frd", RateSetpoint: "omega_frd", AttitudeSetpoint: "q_ned_frd"}


def _finite(cmd: Any) -> bool:
    # One float sum: non-finite iff some term is (inf - inf is nan; a square that overflows
    # is garbage too). Runs on every output.
    name = _VECTOR_OF.get(type(cmd))
    if name is None:
        return False
    extra = 0.0
    if name == "q_ned_frd":
        extra = cmd.yaw_rate_ff_rad_s
        if cmd.rate_ff_frd is not None:
            extra += _sum_sq(cmd.rate_ff_frd)
    return math.isfinite(_sum_sq(getattr(cmd, name)) + cmd.thrust_n + extra)


# Physically implausible magnitudes are treated like NaN: finite garbage (1e308) would
# overflow inside the loops just the same.
_POS_MAX_M, _VEL_MAX_M_S, _OMEGA_MAX_RAD_S = 1e6, 500.0, 100.0
_POS_MAX_SQ, _VEL_MAX_SQ, _OMEGA_MAX_SQ = _POS_MAX_M**2, _VEL_MAX_M_S**2, _OMEGA_MAX_RAD_S**2


def _state_finite(s: VehicleState) -> bool:
    # Squared norms, and "not (nan < x)" rejects NaN and inf.
    return (
        math.isfinite(s.t_s)
        and _sum_sq(s.pos_ned) < _POS_MAX_SQ
        and _sum_sq(s.vel_ned) < _VEL_MAX_SQ
        and _sum_sq(s.omega_frd) < _OMEGA_MAX_SQ
        and abs(_sum_sq(s.q_ned_frd) - 1.0) < 0.1
    )


def _ref_finite(r: Reference) -> bool:
    return math.isfinite(
        _sum_sq(r.pos_ned) + _sum_sq(r.vel_ned) + _sum_sq(r.acc_ned) + r.yaw_rad + r.yaw_rate_rad_s
    )


def _inputs_finite(s: VehicleState, r: Reference) -> bool:
    """``_state_finite(s) and _ref_finite(r)``, with the squared norms written out for the
    usual 3- and 4-vectors (the same sums, so the same decision); anything else goes the
    general way."""
    try:
        px, py, pz = s.pos_ned.tolist()
        vx, vy, vz = s.vel_ned.tolist()
        wx, wy, wz = s.omega_frd.tolist()
        qw, qx, qy, qz = s.q_ned_frd.tolist()
        ax, ay, az = r.pos_ned.tolist()
        bx, by, bz = r.vel_ned.tolist()
        cx, cy, cz = r.acc_ned.tolist()
        return (
            math.isfinite(s.t_s)
            and px * px + py * py + pz * pz < _POS_MAX_SQ
            and vx * vx + vy * vy + vz * vz < _VEL_MAX_SQ
            and wx * wx + wy * wy + wz * wz < _OMEGA_MAX_SQ
            and abs(qw * qw + qx * qx + qy * qy + qz * qz - 1.0) < 0.1
            and math.isfinite(
                (ax * ax + ay * ay + az * az)
                + (bx * bx + by * by + bz * bz)
                + (cx * cx + cy * cy + cz * cz)
                + r.yaw_rad
                + r.yaw_rate_rad_s
            )
        )
    except (ValueError, TypeError):  # other lengths or shapes
        return _state_finite(s) and _ref_finite(r)


def _output_finite(cmd: Any) -> bool:
    """`_finite` with the 3- and 4-vector sums written out for the three output types."""
    tp = type(cmd)
    if tp is TorqueCommand or tp is RateSetpoint:
        vals = (cmd.tau_frd if tp is TorqueCommand else cmd.omega_frd).tolist()
        if len(vals) == 3:
            x, y, z = vals
            return math.isfinite(x * x + y * y + z * z + cmd.thrust_n)
    elif tp is AttitudeSetpoint:
        vals = cmd.q_ned_frd.tolist()
        if len(vals) == 4:
            w, x, y, z = vals
            ff = cmd.rate_ff_frd
            return math.isfinite(
                w * w + x * x + y * y + z * z + cmd.thrust_n + cmd.yaw_rate_ff_rad_s
            ) and (ff is None or math.isfinite(_sum_sq(ff)))
    return _finite(cmd)


class Cascade:
    """Runs position, attitude and rate loops at their own rates.

    Call `update` at (at least) the fastest loop's rate. A loop runs when its tick is due;
    between ticks its last output is held, as on an autopilot.

    Parameters
    ----------
    position, attitude, rate
        Loop objects; ``rate`` may be None when ``attitude`` outputs torques (ADRC) or when
        the output level is "rate"/"attitude".
    position_hz, attitude_hz, rate_hz
        Loop rates.
    output
        "torque" (default), "rate" or "attitude": the level `update` returns.
    """

    def __init__(
        self,
        position: PositionLoop,
        attitude: AttitudeLoop | None,
        rate: RateLoop | None = None,
        *,
        position_hz: float = 50.0,
        attitude_hz: float = 250.0,
        rate_hz: float = 250.0,
        output: OutputLevel = "torque",
        name: str = "cascade",
        hover_thrust_n: float = 0.0,
    ) -> None:
        if output not in ("torque", "rate", "attitude"):
            raise ValueError(f"output = {output!r}: allowed 'torque', 'rate', 'attitude'")
        if output != "attitude" and attitude is None:
            raise ValueError(f"output = {output!r} needs an attitude loop")
        for key, hz in (
            ("position_hz", position_hz),
            ("attitude_hz", attitude_hz),
            ("rate_hz", rate_hz),
        ):
            if not (0.0 < hz <= 10_000.0):
                raise ValueError(f"{key} = {hz!r}: allowed (0, 10000] Hz")
        self.position, self.attitude, self.rate = position, attitude, rate
        # What the loops adapted at design time (e.g. a thrust floor lowered under hover).
        self.design_notes: tuple[str, ...] = tuple(
            n for loop in (position, attitude, rate) for n in getattr(loop, "design_notes", ())
        )
        self.periods = (1.0 / position_hz, 1.0 / attitude_hz, 1.0 / rate_hz)
        self.output: OutputLevel = output
        self.name = name
        self._reporting = tuple(
            (key, loop)
            for key, loop in (("position", position), ("attitude", attitude), ("rate", rate))
            if hasattr(loop, "last_info")
        )
        # What a loop's output falls back to if it has never produced a finite value:
        # level, no rotation, hover thrust (the least surprising thing for an airborne vehicle).
        self._safe_att = AttitudeSetpoint(np.array([1.0, 0.0, 0.0, 0.0]), hover_thrust_n)
        self._safe_rate = RateSetpoint(np.zeros(3), hover_thrust_n)
        self._safe_torque = TorqueCommand(np.zeros(3), hover_thrust_n)
        self.reset()

    def reset(self) -> None:
        for loop in (self.position, self.attitude, self.rate):
            if loop is not None:
                loop.reset()
        self._next = [-np.inf, -np.inf, -np.inf]
        self.attitude_sp: AttitudeSetpoint | None = None
        self.rate_sp: RateSetpoint | None = None
        self.torque: TorqueCommand | None = None
        self.non_finite_count = 0
        self.rejected_input_count = 0

    def set_grounded(self, grounded: bool) -> None:
        """While the vehicle is on the ground (before lift-off) every loop that integrates
        (a disturbance observer, an integrator) holds its state: it cannot learn anything
        from a vehicle that cannot move, only wind up. Loops without such state ignore it."""
        for loop in (self.position, self.attitude, self.rate):
            hold = getattr(loop, "set_grounded", None)
            if hold is not None:
                hold(grounded)

    def _held(self) -> TorqueCommand | RateSetpoint | AttitudeSetpoint:
        if self.output == "attitude":
            return self.attitude_sp or self._safe_att
        if self.output == "rate":
            return self.rate_sp or self._safe_rate
        return self.torque or self._safe_torque

    def _due(self, i: int, t: float) -> bool:
        if t + 1e-9 < self._next[i]:
            return False
        # Keep the grid when on time; re-anchor after a stall so we never burst.
        nxt = self._next[i] + self.periods[i]
        self._next[i] = nxt if nxt > t else t + self.periods[i]
        return True

    def _guard(self, new: Any, old: Any, safe: Any) -> Any:
        if _finite(new):
            return new
        self.non_finite_count += 1
        return old if old is not None else safe

    def update(
        self, state: VehicleState, ref: Reference, t: float
    ) -> TorqueCommand | RateSetpoint | AttitudeSetpoint:
        """Advance the loops that are due at ``t`` and return the configured output level.

        Never returns a non-finite value. A non-finite state or reference never reaches the
        loops (their observers and warm starts would stay poisoned): the previous output is
        held and `rejected_input_count` counted. A loop whose output is not finite
        (numerical failure) is replaced by its previous output, or a level/hover default.
        """
        # Runs every control tick: the guards are one combined float check (`_inputs_finite`,
        # `_output_finite`) and `_due` is written out, with the same decisions as the
        # helper functions above.
        if not _inputs_finite(state, ref):
            self.rejected_input_count += 1
            return self._held()
        nxt, periods = self._next, self.periods
        output = self.output
        att_sp = self.attitude_sp
        if not t + 1e-9 < nxt[0]:
            n0 = nxt[0] + periods[0]
            nxt[0] = n0 if n0 > t else t + periods[0]
            due = True
        else:
            due = att_sp is None
        if due:
            sp = self.position.update(state, ref, t)
            if _output_finite(sp):
                att_sp = sp
            else:
                self.non_finite_count += 1
                att_sp = att_sp if att_sp is not None else self._safe_att
            self.attitude_sp = att_sp
        if output == "attitude":
            return att_sp  # type: ignore[return-value]
        attitude = self.attitude
        assert attitude is not None
        rate_sp = self.rate_sp
        if not t + 1e-9 < nxt[1]:
            n1 = nxt[1] + periods[1]
            nxt[1] = n1 if n1 > t else t + periods[1]
            due = True
        else:
            due = rate_sp is None and self.torque is None
        if due:
            out = attitude.update(state, att_sp, t)  # type: ignore[arg-type]
            if isinstance(out, TorqueCommand):
                if output == "rate":
                    raise ValueError("this angle loop outputs torques; it cannot serve 'rate'")
                self.torque = self._guard(out, self.torque, self._safe_torque)
                rate_sp = self.rate_sp = None
            elif _output_finite(out):
                rate_sp = self.rate_sp = out
            else:
                self.non_finite_count += 1
                if rate_sp is None:
                    rate_sp = self._safe_rate
                self.rate_sp = rate_sp
        if rate_sp is not None:
            if output == "rate":
                return rate_sp
            return self._rate_update(state, rate_sp, t)
        assert self.torque is not None
        return self.torque

    def _rate_update(self, state: VehicleState, rate_sp: RateSetpoint, t: float) -> TorqueCommand:
        """`update`'s rate loop: run it when due on ``rate_sp`` and return the held torque
        (its previous output, or the hover default, when it is not finite)."""
        if self.rate is None:
            raise ValueError("output 'torque' with a rate-setpoint angle loop needs a rate loop")
        nxt, periods = self._next, self.periods
        torque = self.torque
        if not t + 1e-9 < nxt[2]:
            n2 = nxt[2] + periods[2]
            nxt[2] = n2 if n2 > t else t + periods[2]
            due = True
        else:
            due = torque is None
        if due:
            out_t = self.rate.update(state, rate_sp, t)
            if _output_finite(out_t):
                torque = out_t
            else:
                self.non_finite_count += 1
                if torque is None:
                    torque = self._safe_torque
            self.torque = torque
        assert torque is not None
        return torque

    @property
    def preview_request(self) -> tuple[float, int] | None:
        """The reference preview the position loop optimises over, ``(dt_s, n)``: attach
        ``Reference.preview`` sampled at ``t + k dt_s``, k = 0..n-1, to every reference.
        None: this stack does not look ahead (a preview would be ignored)."""
        return getattr(self.position, "preview_request", None)

    def preview_due(self, t: float) -> tuple[float, int] | None:
        """`preview_request` on the ticks the position loop runs at ``t`` (the same test as
        `update`'s), None on the others: a caller samples the preview only when it is read
        (50 of the 250 ticks a second in-process)."""
        req = self.preview_request
        if req is None or (t + 1e-9 < self._next[0] and self.attitude_sp is not None):
            return None
        return req

    @property
    def reporting_loops(self) -> tuple[tuple[str, Any], ...]:
        """(name, loop) of every loop with a ``last_info``, in `solve_infos` order: a
        recorder can read ``loop.last_info`` itself instead of building the dict per tick."""
        return self._reporting

    def solve_infos(self) -> dict[str, SolveInfo]:
        """The latest `SolveInfo` of every loop that reports one (MPC loops do)."""
        out: dict[str, SolveInfo] = {}
        for key, loop in self._reporting:
            info = loop.last_info
            if isinstance(info, SolveInfo):
                out[key] = info
        return out
