"""What both flight backends share: the supervision around the pure controller.

Owns the run's vocabulary (`Phase`, `LOG_COLUMNS`, `RunResult`) and `FlightSupervisor`, the
base of the pymavlink `runner.Runner` and the MAVSDK `mavsdk_flight.MavsdkFlight`:

- state set-up: estimator, tick grid, thrust map, controller and fallback, event list;
- controller health (non-finite output, solver failures, rejected input -> the fallback
  controller, then a failsafe) and the flight limits (tilt, body rate, geofence), plus the
  pre-flight check that a take-off-relative mission stays inside the geofence;
- the reference (hold, mission, take-off transition, hover) and the phase schedule on
  autopilot time (take-off -> mission -> mission complete);
- bookkeeping: phase entry, events, the `RunResult`, progress reports and log rows.

The backends keep what differs: link I/O, and how a mode change, arming, landing and a
failsafe are requested and confirmed. They plug in through the hooks below (``_failsafe``,
``_mission_complete``, ``_disarm``, ``_mode_name``, ...), which read the backend's own view
of the autopilot (HEARTBEAT for pymavlink, MAVSDK telemetry).

Units SI; positions NED (``*_ned``), attitudes NED -> FRD (``q_ned_frd``); flight time is
autopilot time, watchdog time is scaled wall time (`runtime.clock`).
"""

from __future__ import annotations

import math
import sys
import time
from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np

from hmmpc_offboard.control.cascade import Cascade
from hmmpc_offboard.errors import ConfigError
from hmmpc_offboard.estimation import StateEstimator, TelemetrySample
from hmmpc_offboard.frames import euler_from_quat
from hmmpc_offboard.mavlink.decode import IN_AIR, ON_GROUND
from hmmpc_offboard.mavlink.encode import AttitudeTarget, level_hover_target
from hmmpc_offboard.mavlink.profiles import MASK_RATES_THRUST
from hmmpc_offboard.mavlink.thrust import HoverThrustEstimator, HoverThrustMap
from hmmpc_offboard.model import NominalModel
from hmmpc_offboard.runtime.clock import RunnerClock, TickGrid
from hmmpc_offboard.runtime.config import RunnerConfig
from hmmpc_offboard.runtime.flightlog import FlightLog
from hmmpc_offboard.runtime.missions import Mission, PlacedMission, Takeoff
from hmmpc_offboard.runtime.phases import FLYING, Phase
from hmmpc_offboard.runtime.response import RotationWatch
from hmmpc_offboard.runtime.sequence import (
    CHOSEN_BY_US,
    Action,
    Arm,
    BeginTakeoff,
    CancelCommands,
    DisarmIfGrounded,
    Enter,
    Finish,
    FlightSequence,
    Hold,
    MarkTexts,
    Observation,
    Say,
    SetMode,
    StartMission,
    Stream,
    schedule_step,
)
from hmmpc_offboard.trajectory import Hover
from hmmpc_offboard.types import RateSetpoint, Reference, VehicleState

__all__ = ["FLYING", "LOG_COLUMNS", "FlightSupervisor", "Phase", "RunResult"]

LIFTOFF_CLIMB_M = 0.3  # climb above the take-off point that counts as airborne


LOG_COLUMNS = [
    "t_s", "wall_s", "phase", "custom_mode", "armed", "landed_state",
    "pos_n_m", "pos_e_m", "pos_d_m", "vel_n_m_s", "vel_e_m_s", "vel_d_m_s",
    "q_w", "q_x", "q_y", "q_z", "omega_x_rad_s", "omega_y_rad_s", "omega_z_rad_s",
    "roll_rad", "pitch_rad", "yaw_rad",
    "ref_n_m", "ref_e_m", "ref_d_m", "ref_yaw_rad", "err_m",
    "sp_type_mask", "sp_q_w", "sp_q_x", "sp_q_y", "sp_q_z",
    "sp_rate_x_rad_s", "sp_rate_y_rad_s", "sp_rate_z_rad_s", "sp_thrust", "sp_thrust_n",
    "hover_thrust", "controller_fallback", "solve_position_ok", "solve_position_s",
    "solve_attitude_ok", "solve_attitude_s", "ctrl_s", "latency_s", "tick_interval_s",
    "missed_ticks", "rx_bytes", "setpoints_sent", "att_age_s", "pos_age_s",
    "truth_pos_n_m", "truth_pos_e_m", "truth_pos_d_m",
    "truth_vel_n_m_s", "truth_vel_e_m_s", "truth_vel_d_m_s", "truth_err_m",
    "truth_roll_rad", "truth_pitch_rad", "truth_yaw_rad",
    "truth_omega_x_rad_s", "truth_omega_y_rad_s", "truth_omega_z_rad_s",
    "excite_axis", "rtt_s", "telemetry_age_s",
]  # fmt: skip


@dataclass
class RunResult:
    """How a run ended. ``outcome``: completed, failsafe, link_lost, pilot,
    autopilot_failsafe, rebooted, refused, interrupted, aborted."""

    outcome: str
    reason: str
    phase: str
    safe_mode: str | None = None
    confirmed: bool = False
    final_mode: str = ""
    mission_rmse_m: list[float] | None = None
    stats: dict[str, Any] = field(default_factory=dict)
    # Ground truth (SITL): the true trajectory's RMSE vs the reference (N, E, D), or None.
    truth_rmse_m: list[float] | None = None
    # Who chose the final mode, from what the wire showed (`sequence.CHOSEN_BY_*`): hmmpc,
    # the autopilot's failsafe, the pilot or a GCS, unknown, a reboot; "" where none was.
    mode_chosen_by: str = ""

    @property
    def ok(self) -> bool:
        return self.outcome == "completed"


class FlightSupervisor(ABC):
    """The backend-independent part of a flight (see the module doc). Each backend opens and
    owns its own link.

    Parameters
    ----------
    model : the controller's nominal vehicle model.
    mission : what to fly after take-off.
    config : controller, rates, limits, failsafes, geofence.
    log : an unopened `FlightLog` with `LOG_COLUMNS` (or None).
    controller_factory : ``name -> Cascade``; default `build_controller` with the configured
        output level. Tests inject misbehaving controllers here.
    time_scale : the SITL's real-time factor (1 on a vehicle).
    wall : the wall clock (tests inject simulated time).
    progress : called about once per second of watchdog time with a status dict.
    connect_timeout_s : how long the set-up waits for the autopilot's first heartbeat.
    """

    # Written into the result stats and the log's metadata when set.
    backend_name: ClassVar[str | None] = None
    # The log's result record carries ``truth_rmse_m`` (only the pymavlink backend has
    # ground truth; the MAVSDK log never had the key).
    _result_has_truth: ClassVar[bool] = True

    def __init__(
        self,
        model: NominalModel,
        mission: Mission,
        config: RunnerConfig | None = None,
        *,
        log: FlightLog | None = None,
        controller_factory: Callable[[str], Cascade] | None = None,
        time_scale: float = 1.0,
        wall: Callable[[], float] = time.monotonic,
        progress: Callable[[dict[str, Any]], None] | None = None,
        connect_timeout_s: float = 30.0,
    ) -> None:
        self.model = model
        self.mission = mission
        self.cfg = config or RunnerConfig()
        self.log = log
        if log is not None:
            log.on_error = self._on_log_error  # an I/O error stops the log, not the flight
        if controller_factory is None:
            from hmmpc_offboard.control.factory import build_controller

            def controller_factory(name: str) -> Cascade:
                return build_controller(
                    name,
                    model,
                    output=self._controller_output(),  # type: ignore[arg-type]
                    inner_hz=self.cfg.rate_hz,
                    angle=self.cfg.angle.angle_config(self.cfg.rate_hz),
                    position=self.cfg.position.mpc_config(),
                )

        if mission.excitation is not None and self.cfg.output != "rate":
            raise ConfigError(
                f"mission {mission.name!r} has an [excitation]: it needs body-rate setpoints "
                f"([runner] output = 'rate'), not output = {self.cfg.output!r}"
            )
        self._factory = controller_factory
        self._excite_axis = -1  # the axis the mission's excitation drives this tick (-1: none)
        self.clock = RunnerClock(wall, time_scale)
        self.wall = wall
        self.progress = progress
        self.connect_timeout_s = connect_timeout_s
        fs = self.cfg.failsafe
        self.est = StateEstimator(
            self.cfg.position.estimator_config(
                attitude_max_age_s=fs.attitude_max_age_s,
                position_max_age_s=fs.position_max_age_s,
            )
        )
        self.grid = TickGrid(self.cfg.rate_hz)
        self.phase = Phase.SETUP
        self.seq = FlightSequence(self.cfg)  # the phases and mode decisions (pure)
        self.result: RunResult | None = None
        self.events: list[tuple[float, str]] = []
        # Clipped in newtons too: whatever the hover estimate, never beyond the max thrust.
        # Normalised thrust 1 is the autopilot's full thrust: capping it at the position
        # loop's thrust_max_frac bounds the real newtons whatever the hover estimate says
        # (an estimate 24 % high sent 1.0 on a 20-50 ms link: 1.1x the bound).
        self.thrust_map = HoverThrustMap(
            model.hover_thrust_n,
            0.5,
            norm_max=self.cfg.position.mpc_config().thrust_max_frac,
            max_thrust_n=model.max_thrust_n,
        )
        self.hte: HoverThrustEstimator | None = None
        self.climb_rate_mode = False  # ArduCopter's climb-rate thrust (pymavlink only)
        self.ctrl: Cascade | None = None
        self.fallback: Cascade | None = None
        self.using_fallback = False
        self._bad_ticks = 0
        self._nonfinite_seen = 0
        self._rejected_seen = 0
        fs = self.cfg.failsafe
        self._rotation = RotationWatch(fs.unresponsive_rate_rad_s, fs.unresponsive_s)
        self.streaming = False
        self._stream_kind = "idle"  # idle | control | level
        self._hold_ref: Hover | None = None
        self._phase_w = 0.0
        self._phase_t: float | None = None
        self.interrupts = 0
        self.interrupt_cause = "Ctrl-C"  # what the newest interrupt was (SIGTERM, ...)
        self._origin = np.zeros(3)
        self._takeoff: Takeoff | None = None
        self._t_air: float | None = None  # lift-off, seconds into the take-off (None: not yet)
        self._placed: PlacedMission | None = None
        self._t_mission0: float | None = None
        self._sq_err = np.zeros(3)
        self._n_err = 0
        self._last_progress = -math.inf
        self.latencies_s: list[float] = []
        self._disarm_sent = False
        self._ground_since: float | None = None
        self._last_state: VehicleState | None = None
        self._last_ref: Reference | None = None

    def interrupt(self, cause: str = "Ctrl-C") -> None:
        """Ctrl-C: first -> land; second -> hold and exit. Safe from a signal handler.
        ``cause`` names it when it is not a Ctrl-C (SIGTERM, SIGHUP, a failed log with
        ``failsafe.log_error = "land"``): said in the events and in the run's reason."""
        self.interrupts += 1
        self.interrupt_cause = cause
        if cause != "Ctrl-C":
            self._event(f"{cause}: handled as Ctrl-C number {self.interrupts}")

    # -- backend hooks --------------------------------------------------------------------------
    def _controller_output(self) -> str:
        """The output level the default controller factory builds."""
        return self.cfg.output

    @abstractmethod
    def _observe(self) -> Observation:
        """What the sequence needs to know now (`sequence.Observation`)."""

    @abstractmethod
    def _send_mode(self, mode: str, tracked: bool) -> None:
        """Request ``mode``; ``tracked``: its result is the next observations' ``mode_ack``."""

    @abstractmethod
    def _send_arm(self, arm: bool) -> None:
        """Send ARM (its result: ``arm_ack``) or DISARM."""

    def _cancel_commands(self) -> None:  # noqa: B027 (a backend without retries has none)
        """Forget the commands waiting for an ACK, retries included (link outage)."""

    @abstractmethod
    def _mark_texts(self) -> None:
        """From now on the observations' ``texts`` collect the autopilot's texts."""

    @abstractmethod
    def _landed_state(self) -> int:
        """MAV_LANDED_STATE as the autopilot last reported it (0: unknown)."""

    def _finish_reason(self, reason: str) -> str:
        """The reason a `sequence.Finish` reports (a backend may add what it knows). The
        sequence says "Ctrl-C" for every interrupt: the real cause (SIGTERM, ...) replaces it."""
        return self._interrupt_named(reason)

    def _interrupt_named(self, text: str) -> str:
        if self.interrupts and self.interrupt_cause != "Ctrl-C":
            return text.replace("Ctrl-C", self.interrupt_cause)
        return text

    @abstractmethod
    def _disarm(self) -> None:
        """Send a disarm command without waiting for it."""

    @abstractmethod
    def _attitude_rx_wall(self) -> float:
        """Wall time the newest attitude sample arrived (-inf before the first)."""

    @abstractmethod
    def _mode_name(self) -> str:
        """The autopilot's current mode name ("" while unknown, where the backend has none)."""

    @abstractmethod
    def _armed(self) -> bool:
        """The autopilot reports armed (False while unknown)."""

    @abstractmethod
    def _status_row(self) -> dict[str, Any]:
        """The log row's autopilot cells: custom_mode, armed, landed_state (and link cells)."""

    @abstractmethod
    def _setpoints_total(self) -> int:
        """Setpoints sent so far."""

    def _send_stats(self) -> dict[str, Any]:
        """Result stats beside ``setpoints_sent``."""
        return {}

    def _link_stats(self) -> dict[str, Any]:
        """Result stats about the link, beside ``fallback_used``."""
        return {}

    def _truth_stats(self) -> dict[str, Any]:
        """Result stats about ground truth, last."""
        return {}

    def _truth_rmse_m(self) -> list[float] | None:
        return None

    def _truth_cells(self, row: dict[str, Any], t: float, ref: Reference | None) -> None:
        """Add ground-truth cells to a log row (where the backend has ground truth)."""
        return

    # -- checks before flight -------------------------------------------------------------------
    def _check_mission_in_fence(self) -> None:
        # Only take-off-relative missions can be checked before the origin is known.
        fence = self.cfg.geofence
        m = self.mission
        if m.origin != "takeoff":
            return
        for t in np.arange(0.0, m.duration_s + 1e-9, 0.1):
            why = fence.breach(m.reference.at(float(t)).pos_ned)
            if why is not None:
                raise ConfigError(f"mission {m.name!r} leaves the geofence at t = {t:.1f} s: {why}")

    # -- telemetry --------------------------------------------------------------------------------
    def _feed_hover_estimator(
        self, s: TelemetrySample, phase_age_s: float, landed_state: int
    ) -> None:
        """One IMU sample into the hover-thrust estimator (learning only while airborne)."""
        assert self.hte is not None and s.accel_frd is not None
        airborne = (
            self.phase == Phase.MISSION or (self.phase == Phase.TAKEOFF and phase_age_s > 3.0)
        ) and landed_state in (IN_AIR, 0)  # 0: no landed state reported
        if self.hte.update(-float(s.accel_frd[2]), s.t_s, airborne=airborne):
            self.thrust_map.set_hover_norm(self.hte.h)

    def _telemetry_stale(self) -> bool:
        if self.est.stale_sources():
            return True
        age_w = (self.wall() - self._attitude_rx_wall()) * self.clock.time_scale
        return age_w > self.cfg.failsafe.telemetry_timeout_s

    def _stale_text(self) -> str:
        ages = self.est.ages()
        age_w = (self.wall() - self._attitude_rx_wall()) * self.clock.time_scale
        why = f"; {self.est.last_rejection}" if self.est.last_rejection else ""
        return (
            f"attitude {ages['attitude']:.2f} s, position {ages['position']:.2f} s old "
            f"(last valid attitude {age_w:.2f} s ago){why}"
        )

    # -- the tick: state -> setpoint ------------------------------------------------------------
    def _tick_state(self, t: float) -> VehicleState | None:
        """This tick's state estimate (None: not healthy); the first tick of a phase whose
        start had no autopilot time yet (take-off) starts its clock."""
        state = self.est.state()
        if self._phase_t is None:
            self._phase_t = t
        self._last_state = state
        return state

    def _run_controller(
        self, t: float, state: VehicleState
    ) -> tuple[Reference, Cascade, Any, dict[str, Any], float]:
        """The active controller (fallback once switched) on this tick's reference.
        Returns (reference, controller, output, solve infos, compute time in s)."""
        ctrl = self.fallback if self.using_fallback else self.ctrl
        assert ctrl is not None
        # Nothing integrates while the vehicle cannot move: on the ground an observer reads
        # "commanded, not achieved" as a disturbance and winds up to its limit.
        ctrl.set_grounded(self._on_ground(t, state))
        ref = self._reference(t, state)
        c0 = time.perf_counter()
        out = ctrl.update(state, ref, t)
        ctrl_s = time.perf_counter() - c0
        out = self._excite(out, t)
        return ref, ctrl, out, ctrl.solve_infos(), ctrl_s

    def _excite(self, out: Any, t: float) -> Any:
        """The mission's identification excitation on the controller's rate setpoint: only
        while the mission flies on the primary controller (never in a fallback or hold)."""
        exc = self.mission.excitation
        self._excite_axis = -1
        if (
            exc is None
            or self.phase != Phase.MISSION
            or self.using_fallback
            or self._hold_ref is not None
            or self._t_mission0 is None
            or not isinstance(out, RateSetpoint)
        ):
            return out
        out, self._excite_axis = exc.apply(out, t - self._t_mission0)
        return out

    def _score(self, state: VehicleState | None, ref: Reference | None) -> None:
        """Accumulate the mission's tracking error (estimate vs reference)."""
        if self.phase == Phase.MISSION and ref is not None and state is not None:
            e = state.pos_ned - ref.pos_ned
            self._sq_err += e * e
            self._n_err += 1

    def _reference(self, t: float, state: VehicleState) -> Reference:
        if self._hold_ref is not None:
            return self._hold_ref.at(t)
        if self.phase == Phase.MISSION and self._placed is not None:
            assert self._t_mission0 is not None
            return self._placed.at(t - self._t_mission0)
        if self._takeoff is not None and self._phase_t is not None:
            return self._takeoff.at(t - self._phase_t, self._t_air)
        return Hover(tuple(state.pos_ned)).at(t)  # type: ignore[arg-type]

    def _hold_at(self, s: VehicleState) -> None:
        """From now on the reference is a hover where ``s`` is."""
        self._hold_ref = Hover(tuple(float(x) for x in s.pos_ned))  # type: ignore[arg-type]

    def _level_target(self, state: VehicleState | None) -> AttitudeTarget:
        s = state if state is not None else self._last_state
        yaw = float(euler_from_quat(s.q_ned_frd)[2]) if s is not None else 0.0
        # Climb-rate mode reads thrust 0.5 as "hold altitude", whatever the hover thrust.
        hover = 0.5 if self.climb_rate_mode else self.thrust_map.hover_norm
        return level_hover_target(yaw, hover)

    def _schedule(self, t: float) -> None:
        """Phase changes that follow autopilot time (`sequence.schedule_step`)."""
        due = schedule_step(
            self.phase,
            t - self._phase_t if self._phase_t is not None else -math.inf,
            self._takeoff_end_s(),
            t - self._t_mission0 if self._t_mission0 is not None else None,
            self.mission.duration_s,
        )
        if due == "mission":
            self._start_mission(t)
        elif due == "complete":
            self._mission_complete()

    def _on_ground(self, t: float, state: VehicleState) -> bool:
        """Take-off: still on the ground? Lift-off is the autopilot's IN_AIR or 0.3 m of
        climb, whichever comes first; latched. A climb that ends without either counts as
        airborne (said in the events), so a silent land detector cannot stall the flight."""
        if self.phase != Phase.TAKEOFF or self._t_air is not None or self._phase_t is None:
            return False
        tt = t - self._phase_t
        climbed = float(self._origin[2] - state.pos_ned[2])
        if self._landed_state() == IN_AIR or climbed > LIFTOFF_CLIMB_M:
            self._t_air = tt
            self._event(f"lift-off {tt:.2f} s into the take-off ({climbed:.2f} m up)")
        elif self._takeoff is not None and tt > self._takeoff.T:
            self._t_air = tt
            self._event("no lift-off seen by the end of the climb: flying on as airborne")
        return self._t_air is None

    def _takeoff_end_s(self) -> float | None:
        """When the take-off (climb, turn and settle) is flown (None: not yet known)."""
        if self._takeoff is None:
            return None
        end = self._takeoff.end_s(self._t_air)
        return None if end is None else end + self.cfg.settle_s

    def _start_mission(self, t: float) -> None:
        self._apply(self.seq.on_schedule("mission", self._observe()))

    def _begin_takeoff(self) -> None:
        s = self.est.state() or self._last_state
        assert s is not None and self.ctrl is not None
        self._origin = s.pos_ned.copy()
        self._placed = self.mission.placed(self._origin)
        start = self._placed.at(0.0)
        yaw0 = float(euler_from_quat(s.q_ned_frd)[2])
        self._takeoff = Takeoff(
            s.pos_ned, start.pos_ned, yaw0, start.yaw_rad, self.cfg.takeoff_speed_m_s
        )
        self._t_air = None
        self.ctrl.reset()
        self._stream_kind = "control"
        self._enter(Phase.TAKEOFF)
        self._phase_t = None  # set by the next tick (autopilot time)

    # -- executing the sequence ----------------------------------------------------------------
    def _apply(self, actions: list[Action]) -> None:
        """Execute the sequence's actions, in order: the link's through the backend hooks."""
        for a in actions:
            if isinstance(a, Say):
                self._event(a.text)
            elif isinstance(a, Enter):
                self._enter(a.phase)
            elif isinstance(a, Stream):
                self.streaming = a.kind is not None
                if a.kind is not None:
                    self._stream_kind = a.kind
                if a.reset_ticks:
                    self.grid.reset()
            elif isinstance(a, SetMode):
                self._send_mode(a.mode, a.tracked)
            elif isinstance(a, Arm):
                self._send_arm(a.arm)
            elif isinstance(a, MarkTexts):
                self._mark_texts()
            elif isinstance(a, Hold):
                if self._last_state is not None:
                    self._hold_at(self._last_state)
            elif isinstance(a, BeginTakeoff):
                self._begin_takeoff()
            elif isinstance(a, StartMission):
                self._t_mission0 = a.t_s
                self._phase_t = a.t_s
            elif isinstance(a, DisarmIfGrounded):
                self._disarm_if_grounded(self.clock.watchdog_s(), self._landed_state())
            elif isinstance(a, CancelCommands):
                self._cancel_commands()
            elif isinstance(a, Finish):
                reason = self._finish_reason(a.reason)
                chosen = a.chosen_by or (CHOSEN_BY_US if a.safe and a.confirmed else "")
                self._finish(
                    a.outcome, reason, safe=a.safe, confirmed=a.confirmed, chosen_by=chosen
                )

    def _failsafe(self, reason: str, stream: str) -> None:
        """A health or limit check failed in flight; ``stream``: level | control until the
        safe mode is confirmed."""
        self._apply(self.seq.failsafe(self._observe(), reason, stream))

    def _mission_complete(self) -> None:
        """The mission's duration has elapsed (called from the tick, on autopilot time)."""
        self._apply(self.seq.mission_complete(self._observe()))

    # -- health and limits ----------------------------------------------------------------------
    def _controller_health(self, ctrl: Cascade, infos: dict[str, Any], tgt: AttitudeTarget) -> None:
        bad = not all(getattr(i, "ok", True) for i in infos.values())
        if ctrl.non_finite_count > self._nonfinite_seen:
            self._nonfinite_seen = ctrl.non_finite_count
            bad = True
        if ctrl.rejected_input_count > self._rejected_seen:
            self._rejected_seen = ctrl.rejected_input_count
            bad = True
        if not tgt.finite():
            bad = True
        self._bad_ticks = self._bad_ticks + 1 if bad else 0
        if self._bad_ticks < self.cfg.failsafe.solver_failures:
            return
        self._bad_ticks = 0
        if not self.using_fallback and self.fallback is not None:
            self._event(
                f"controller {self.cfg.controller} failing: switching to {self.cfg.fallback}"
            )
            self.fallback.reset()
            self.using_fallback = True
            self._nonfinite_seen = self.fallback.non_finite_count
            self._rejected_seen = self.fallback.rejected_input_count
            return
        self._failsafe("controller failing (non-finite output or solver failures)", "level")

    def _response_check(self, s: VehicleState, tgt: AttitudeTarget) -> None:
        """Body-rate setpoints the vehicle does not follow (`RotationWatch`); only while the
        controller's output is what is streamed (not after a check above ended the run or
        switched to holding level)."""
        if self.result is not None or self._stream_kind != "control":
            return
        if tgt.type_mask != MASK_RATES_THRUST:
            self._rotation.reset()
            return
        cmd = (tgt.body_roll_rate, tgt.body_pitch_rate, tgt.body_yaw_rate)
        why = self._rotation.update(s.t_s, cmd, s.omega_frd)
        if why is not None:
            self._failsafe(why, "level")

    def _flight_checks(self, s: VehicleState) -> None:
        lim = self.cfg.limits
        q = s.q_ned_frd
        tilt = math.acos(min(1.0, max(-1.0, 1.0 - 2.0 * (q[1] * q[1] + q[2] * q[2]))))
        if tilt > math.radians(lim.max_tilt_deg):
            self._failsafe(
                f"tilt {math.degrees(tilt):.0f} deg beyond {lim.max_tilt_deg:g}", "level"
            )
            return
        rate = float(np.max(np.abs(s.omega_frd)))
        if rate > lim.max_rate_rad_s:
            self._failsafe(f"body rate {rate:.1f} rad/s beyond {lim.max_rate_rad_s:g}", "level")
            return
        why = self.cfg.geofence.breach(s.pos_ned - self._origin)
        if why is not None:
            # The attitude is fine, only the position is not: keep the controller, holding.
            self._hold_at(s)
            self._failsafe(f"geofence: {why}", "control")

    def _disarm_if_grounded(self, now: float, landed_state: int) -> None:
        """Landing: disarm once the autopilot has reported on-ground for 5 s and is still
        armed (its own auto-disarm may be off)."""
        if landed_state == ON_GROUND:
            if self._ground_since is None:
                self._ground_since = now
            elif now - self._ground_since > 5.0 and not self._disarm_sent:
                self._event("on the ground but armed: disarming")
                self._disarm()
                self._disarm_sent = True

    # -- bookkeeping ----------------------------------------------------------------------------
    def _enter(self, ph: Phase) -> None:
        self.phase = ph
        self._phase_w = self.clock.watchdog_s()
        if ph != Phase.TAKEOFF:
            t = self.est.t_newest_s
            self._phase_t = t if math.isfinite(t) else None
        self._event(f"phase {ph.name}")

    def _event(self, text: str) -> None:
        t = self.est.t_newest_s
        self.events.append((t if math.isfinite(t) else 0.0, text))

    def _finish(
        self,
        outcome: str,
        reason: str,
        *,
        safe: str | None = None,
        confirmed: bool = False,
        chosen_by: str = "",
    ) -> None:
        if self.result is not None:
            return
        final = self._mode_name()
        rmse = np.sqrt(self._sq_err / self._n_err).tolist() if self._n_err else None
        lat = np.array(self.latencies_s) if self.latencies_s else np.array([np.nan])
        self.result = RunResult(
            outcome=outcome,
            reason=reason,
            phase=self.phase.name,
            safe_mode=safe,
            confirmed=confirmed,
            final_mode=final,
            mission_rmse_m=rmse,
            stats=self._stats(lat),
            truth_rmse_m=self._truth_rmse_m(),
            mode_chosen_by=chosen_by,
        )
        self._event(f"end: {outcome}: {reason}")
        self.phase = Phase.DONE

    def _stats(self, lat: np.ndarray) -> dict[str, Any]:
        # Key order is the logs' (the meta JSON keeps it): backend keys slot in between.
        return {
            **({"backend": self.backend_name} if self.backend_name else {}),
            "ticks": self.grid.ticks,
            "missed_ticks": self.grid.missed,
            "max_tick_interval_s": self.grid.max_interval_s,
            "setpoints_sent": self._setpoints_total(),
            **self._send_stats(),
            "latency_median_s": float(np.median(lat)),
            "latency_p99_s": float(np.percentile(lat, 99)),
            "hover_thrust": self.thrust_map.hover_norm,
            "fallback_used": self.using_fallback,
            **self._link_stats(),
            "mission_samples": self._n_err,
            "mission_start_s": self._t_mission0,
            **self._truth_stats(),
        }

    def _result_dict(self) -> dict[str, Any] | None:
        r = self.result
        if r is None:
            return None
        d: dict[str, Any] = {
            "outcome": r.outcome, "reason": r.reason, "phase": r.phase,
            "safe_mode": r.safe_mode, "confirmed": r.confirmed, "final_mode": r.final_mode,
            "mode_chosen_by": r.mode_chosen_by,
            "mission_rmse_m": r.mission_rmse_m,
        }  # fmt: skip
        if self._result_has_truth:
            d["truth_rmse_m"] = r.truth_rmse_m
        d["stats"] = r.stats
        return d

    def _close_log(self) -> None:
        """Close the CSV, then the events and result into the log's metadata (written
        atomically), on every exit path: a run that is ending by an exception gets an
        "aborted" result naming it. Never raises (`FlightLog`); a log that never opened
        (its `ConfigError` is on its way out) is left alone."""
        log = self.log
        if log is None or not log.opened:
            return
        if self.result is None:
            exc = sys.exc_info()[1]
            why = f"{type(exc).__name__}: {exc}" if exc is not None else "no result"
            try:
                self._finish("aborted", f"the run ended without a result ({why})")
            except Exception as fin_exc:  # the meta must still be written
                self._event(f"end: aborted ({why}); no result: {fin_exc!r}")
        log.close()
        extra = {"backend": self.backend_name} if self.backend_name else {}
        if log.error is not None:
            extra["log_rows_dropped"] = log.rows_dropped
        log.update_meta(events=self.events, result=self._result_dict(), **extra)

    def _on_log_error(self, what: str) -> None:
        """The flight log stopped after an I/O error (`FlightLog.on_error`): said once, and
        the flight goes on; with ``failsafe.log_error = "land"`` it is handled as a first
        Ctrl-C (land, confirmed), unless the run is already ending or on its way to a safe
        mode."""
        then = "flight continues"
        if self.cfg.failsafe.log_error == "land":
            ending = (Phase.LAND, Phase.FAILSAFE, Phase.LINK_LOST, Phase.DISARM, Phase.DONE)
            if self.interrupts or self.result is not None or self.phase in ending:
                then = "the flight is already ending or on its way to a safe mode"
            else:
                then = "landing (failsafe.log_error = land)"
        text = f"log write failed: {what}: logging stopped, {then}"
        self._event(text)
        if self.progress is not None:
            self.progress({"note": f"WARNING: {text}"})
        if then.startswith("landing"):
            errno = self.log.error["errno"] if self.log and self.log.error else "I/O error"
            self.interrupt(f"log write failed ({errno})")

    def _report_progress(self, now: float) -> None:
        if self.progress is None or now - self._last_progress < 1.0:
            return
        self._last_progress = now
        s, r = self._last_state, self._last_ref
        err = float(np.linalg.norm(s.pos_ned - r.pos_ned)) if (s is not None and r) else None
        t = self.est.t_newest_s
        self.progress(
            {
                "phase": self.phase.name,
                "t_s": t if math.isfinite(t) else 0.0,  # no telemetry yet: not "t -inf s"
                "t_mission_s": (t - self._t_mission0) if self._t_mission0 is not None else None,
                "mission_s": self.mission.duration_s,
                "err_m": err,
                "alt_m": -float(s.pos_ned[2] - self._origin[2]) if s is not None else None,
                "mode": self._mode_name(),
                "armed": self._armed(),
                "hover": self.thrust_map.hover_norm,
            }
        )

    def _log_row(
        self,
        t: float,
        s: VehicleState | None,
        ref: Reference | None,
        tgt: AttitudeTarget | None,
        infos: dict[str, Any],
        ctrl_s: float,
    ) -> None:
        self._last_ref = ref
        if self.log is None:
            return
        ages = self.est.ages()
        row: dict[str, Any] = {
            "t_s": t,
            "wall_s": self.wall(),
            "phase": int(self.phase),
            **self._status_row(),
            "hover_thrust": self.thrust_map.hover_norm,
            "controller_fallback": self.using_fallback,
            "ctrl_s": ctrl_s,
            "latency_s": self.wall() - self._attitude_rx_wall() if tgt is not None else None,
            "tick_interval_s": self.grid.max_interval_s,
            "missed_ticks": self.grid.missed,
            "setpoints_sent": self._setpoints_total(),
            "att_age_s": ages["attitude"],
            "pos_age_s": ages["position"],
            "excite_axis": self._excite_axis,
        }
        if s is not None:
            rpy = euler_from_quat(s.q_ned_frd)
            for k, v in zip(("pos_n_m", "pos_e_m", "pos_d_m"), s.pos_ned, strict=True):
                row[k] = v
            for k, v in zip(("vel_n_m_s", "vel_e_m_s", "vel_d_m_s"), s.vel_ned, strict=True):
                row[k] = v
            for k, v in zip(("q_w", "q_x", "q_y", "q_z"), s.q_ned_frd, strict=True):
                row[k] = v
            for k, v in zip(
                ("omega_x_rad_s", "omega_y_rad_s", "omega_z_rad_s"), s.omega_frd, strict=True
            ):
                row[k] = v
            row["roll_rad"], row["pitch_rad"], row["yaw_rad"] = (float(x) for x in rpy)
        if ref is not None:
            row["ref_n_m"], row["ref_e_m"], row["ref_d_m"] = (float(x) for x in ref.pos_ned)
            row["ref_yaw_rad"] = ref.yaw_rad
            if s is not None:
                row["err_m"] = float(np.linalg.norm(s.pos_ned - ref.pos_ned))
        self._truth_cells(row, t, ref)
        if tgt is not None:
            row["sp_type_mask"] = tgt.type_mask
            row["sp_q_w"], row["sp_q_x"], row["sp_q_y"], row["sp_q_z"] = tgt.q
            row["sp_rate_x_rad_s"] = tgt.body_roll_rate
            row["sp_rate_y_rad_s"] = tgt.body_pitch_rate
            row["sp_rate_z_rad_s"] = tgt.body_yaw_rate
            row["sp_thrust"] = tgt.thrust
            # Climb-rate mode's thrust is a climb-rate command, not a force.
            if not self.climb_rate_mode:
                row["sp_thrust_n"] = self.thrust_map.to_newtons(tgt.thrust)
        for key in ("position", "attitude"):
            info = infos.get(key)
            if info is not None:
                row[f"solve_{key}_ok"] = bool(info.ok)
                row[f"solve_{key}_s"] = info.solve_time_s
        self.log.append(row)
