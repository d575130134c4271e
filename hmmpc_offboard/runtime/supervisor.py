"""What both flight backends share: the supervision around the pure controller.

Owns `FlightSupervisor`, the base of the pymavlink `runner.Runner` and the MAVSDK
`mavsdk_flight.MavsdkFlight` (and re-exports the run's vocabulary, `Phase`, `LOG_COLUMNS`,
`RunResult`, from `phases` and `record`):

- state set-up: estimator, tick grid, thrust map, controller and fallback, event list;
- **the tick** (`_plan_tick` -> the backend sends -> `_tick_sent`, `_end_tick`): the
  controller on the reference, its health (-> the fallback controller, then a failsafe) and
  the failsafe watchers (`runtime.watchers`: tilt, body rate, geofence, unanswered rates);
- what is tracked (`track.Track`: take-off, mission, hold) and the phase schedule on
  autopilot time (take-off -> mission -> mission complete), the pre-flight geofence check;
- executing the pure `sequence.FlightSequence`'s actions;
- bookkeeping: phase entry, events, the `RunResult`, progress reports and log rows
  (`runtime.record`).

The backends keep what differs: link I/O, and how a mode change, arming, landing and a
failsafe are requested and confirmed. They plug in as one object, ``self.hooks``
(`hooks.BackendHooks`), which reads the backend's own view of the autopilot (HEARTBEAT for
pymavlink, MAVSDK telemetry); the tick's setpoint is returned to the backend, which sends it.

Units SI; positions NED (``*_ned``), attitudes NED -> FRD (``q_ned_frd``); flight time is
autopilot time, watchdog time is scaled wall time (`runtime.clock`).
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np

from hmmpc_offboard.control.cascade import Cascade
from hmmpc_offboard.control.factory import build_controller
from hmmpc_offboard.errors import ConfigError
from hmmpc_offboard.estimation import StateEstimator, TelemetrySample
from hmmpc_offboard.frames import euler_from_quat
from hmmpc_offboard.mavlink.decode import IN_AIR, ON_GROUND
from hmmpc_offboard.mavlink.encode import (
    AttitudeTarget,
    climb_rate_thrust,
    encode_setpoint,
    level_hover_target,
)
from hmmpc_offboard.mavlink.profiles import MASK_ATTITUDE_THRUST, MASK_RATES_THRUST
from hmmpc_offboard.mavlink.thrust import HoverThrustEstimator, HoverThrustMap
from hmmpc_offboard.model import NominalModel
from hmmpc_offboard.runtime.clock import RunnerClock, TickGrid
from hmmpc_offboard.runtime.config import RunnerConfig, runner_spec
from hmmpc_offboard.runtime.flightlog import FlightLog
from hmmpc_offboard.runtime.hooks import BackendHooks
from hmmpc_offboard.runtime.missions import Mission
from hmmpc_offboard.runtime.phases import FLYING, Phase
from hmmpc_offboard.runtime.record import (
    LOG_COLUMNS,
    RunResult,
    log_row,
    result_record,
    result_stats,
)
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
    Say,
    SetMode,
    StartMission,
    Stream,
    schedule_step,
)
from hmmpc_offboard.runtime.track import Track
from hmmpc_offboard.runtime.watchers import ControllerHealth, TickView, Watcher, build_watchers
from hmmpc_offboard.runtime.watchers.geofence import mission_leaves_fence
from hmmpc_offboard.types import RateSetpoint, Reference, VehicleState

__all__ = ["FLYING", "LOG_COLUMNS", "FlightSupervisor", "Phase", "RunResult"]

# Before the mode switch: zero body rates, zero thrust (proof of life, nothing flies).
IDLE_TARGET = AttitudeTarget(MASK_RATES_THRUST, (1.0, 0.0, 0.0, 0.0), 0.0, 0.0, 0.0, 0.0)


def climb_rate_command(
    state: VehicleState, ref: Reference, up_m_s: float, down_m_s: float
) -> float:
    """ArduCopter climb-rate mode's thrust: its own altitude controller closes the loop, fed
    the reference climb rate plus a proportional altitude correction."""
    climb = -float(ref.vel_ned[2]) + 1.0 * float(state.pos_ned[2] - ref.pos_ned[2])
    return climb_rate_thrust(climb, up_m_s, down_m_s)


@dataclass
class TickPlan:
    """One tick's work before the send: the state, reference and setpoint it computed."""

    state: VehicleState | None
    ref: Reference | None = None
    target: AttitudeTarget | None = None
    infos: dict[str, Any] = field(default_factory=dict)
    ctrl_s: float = math.nan


class FlightSupervisor:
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

    The backend sets ``hooks`` (a `hooks.BackendHooks`) in its constructor: every request
    to and view of the autopilot goes through it.
    """

    hooks: BackendHooks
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
        if mission.excitation is not None and self.cfg.output != "rate":
            raise ConfigError(
                f"mission {mission.name!r} has an [excitation]: it needs body-rate setpoints "
                f"([runner] output = 'rate'), not output = {self.cfg.output!r}"
            )
        self._factory = controller_factory or self._default_controller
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
        # An attitude output's type_mask: 7 (no feed-forward; MAVSDK's API sends only that),
        # or the profile's, which carries the feed-forward (pymavlink, `profiles`).
        self.attitude_mask = MASK_ATTITUDE_THRUST
        self._speed_up_m_s, self._speed_dn_m_s = 2.5, 1.5  # its WPNAV_SPEED_UP / _DN, m/s
        self.ctrl: Cascade | None = None
        self.fallback: Cascade | None = None
        self.using_fallback = False
        self.ctrl_health = ControllerHealth(self.cfg.failsafe.solver_failures)
        self.watchers: list[Watcher] = build_watchers(self.cfg)  # judged on each flying tick
        self.streaming = False
        self._stream_kind = "idle"  # idle | control | level
        self._phase_w = 0.0
        self._phase_t: float | None = None
        self.interrupts = 0
        self.interrupt_cause = "Ctrl-C"  # what the newest interrupt was (SIGTERM, ...)
        self.track = Track(mission, self.cfg.takeoff_speed_m_s, self.cfg.settle_s)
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

    def _default_controller(self, name: str) -> Cascade:
        """`build_controller` for the spec of ``self.cfg`` as it is when called (a link probe
        may have changed the rates or the output level since the constructor)."""
        return build_controller(
            runner_spec(self.cfg, name),
            self.model,
            output=self.cfg.output,  # type: ignore[arg-type]
            inner_hz=self.cfg.rate_hz,
        )

    # -- for the backends -------------------------------------------------------------------------
    def interrupt_named(self, text: str) -> str:
        """``text`` with "Ctrl-C" replaced by the newest interrupt's real cause (SIGTERM,
        ...): the sequence says "Ctrl-C" for every interrupt."""
        if self.interrupts and self.interrupt_cause != "Ctrl-C":
            return text.replace("Ctrl-C", self.interrupt_cause)
        return text

    # -- checks before flight -------------------------------------------------------------------
    def _check_mission_in_fence(self) -> None:
        why = mission_leaves_fence(self.mission, self.cfg.geofence)
        if why is not None:
            raise ConfigError(why)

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

    def stale_now(self) -> str | None:
        """While streaming: why the telemetry is stale (a source older than its max age, or
        no valid attitude for ``telemetry_timeout_s`` of watchdog time), else None."""
        if not self.streaming:
            return None
        age_w = (self.wall() - self.hooks.attitude_rx_wall()) * self.clock.time_scale
        if not (self.est.stale_sources() or age_w > self.cfg.failsafe.telemetry_timeout_s):
            return None
        ages = self.est.ages()
        why = f"; {self.est.last_rejection}" if self.est.last_rejection else ""
        return (
            f"attitude {ages['attitude']:.2f} s, position {ages['position']:.2f} s old "
            f"(last valid attitude {age_w:.2f} s ago){why}"
        )

    # -- the tick: state -> setpoint (one for both backends) --------------------------------
    def _plan_tick(self, t: float) -> TickPlan:
        """This tick's setpoint, without sending it: the backend sends ``plan.target`` (if
        not None), then calls `_tick_sent` on success and `_end_tick` always. Before the
        mode switch an idle setpoint; in flight the controller's, judged by the controller
        health and the watchers; a level hover whenever that is what streams (or the output
        is unfit). ``target`` is None when nothing may be sent (not streaming, the run over)."""
        state = self.est.state()
        if self._phase_t is None:  # a phase that began without autopilot time (take-off)
            self._phase_t = t
        self._last_state = state
        plan = TickPlan(state)
        ph = self.phase
        if ph in (Phase.PRESTREAM, Phase.SET_MODE, Phase.ARM):
            plan.target = IDLE_TARGET
            if ph == Phase.PRESTREAM:
                self._apply(self.seq.on_tick(self.hooks.observe()))
        elif self.streaming and self._stream_kind == "control" and state is not None:
            plan.ref, ctrl, out, plan.infos, plan.ctrl_s = self._run_controller(t, state)
            override = (
                climb_rate_command(state, plan.ref, self._speed_up_m_s, self._speed_dn_m_s)
                if self.climb_rate_mode
                else None
            )
            plan.target = encode_setpoint(
                out, self.thrust_map, thrust_override=override, attitude_mask=self.attitude_mask
            )
            if self.phase in FLYING:
                self._judge_tick(ctrl, plan.infos, state, plan.target)
            if self._stream_kind == "level":  # a check above just judged the output unfit
                plan.target = self._level_target(state)
        elif self.streaming:
            plan.target = self._level_target(state)
        self._score(state, plan.ref)
        if plan.target is None or not self.streaming or self.result is not None:
            plan.target = None
        elif not plan.target.finite():
            plan.target = self._level_target(state)
        return plan

    def _tick_sent(self, t: float, target: AttitudeTarget) -> None:
        """The tick's setpoint went out: what depends on it having been sent."""
        if self.hte is not None:
            self.hte.command(target.thrust, t)
        self.latencies_s.append(self.wall() - self.hooks.attitude_rx_wall())

    def _end_tick(self, t: float, plan: TickPlan, sent: AttitudeTarget | None) -> None:
        """After the send (or none): the schedule on autopilot time, then the log row."""
        self._schedule(t)
        self._last_ref = plan.ref
        if self.log is not None:
            self.log.append(log_row(self, t, plan.state, plan.ref, sent, plan.infos, plan.ctrl_s))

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
        due = getattr(ctrl, "preview_due", None)  # sampled on the position loop's ticks only
        preview = due(t) if due is not None else getattr(ctrl, "preview_request", None)
        ref = self.track.reference(t, state, self.phase == Phase.MISSION, self._phase_t, preview)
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
            or self.track.hold_ref is not None
            or self.track.t_mission0 is None
            or not isinstance(out, RateSetpoint)
        ):
            return out
        out, self._excite_axis = exc.apply(out, t - self.track.t_mission0)
        return out

    def _score(self, state: VehicleState | None, ref: Reference | None) -> None:
        """Accumulate the mission's tracking error (estimate vs reference)."""
        if self.phase == Phase.MISSION and ref is not None and state is not None:
            e = state.pos_ned - ref.pos_ned
            self._sq_err += e * e
            self._n_err += 1

    def _level_target(self, state: VehicleState | None) -> AttitudeTarget:
        s = state if state is not None else self._last_state
        yaw = float(euler_from_quat(s.q_ned_frd)[2]) if s is not None else 0.0
        # Climb-rate mode reads thrust 0.5 as "hold altitude", whatever the hover thrust.
        hover = 0.5 if self.climb_rate_mode else self.thrust_map.hover_norm
        return level_hover_target(yaw, hover)

    def _schedule(self, t: float) -> None:
        """Phase changes that follow autopilot time (`sequence.schedule_step`)."""
        tr = self.track
        due = schedule_step(
            self.phase,
            t - self._phase_t if self._phase_t is not None else -math.inf,
            tr.takeoff_end_s(),
            tr.mission_s(t),
            self.mission.duration_s,
        )
        if due == "mission":
            self._apply(self.seq.on_schedule("mission", self.hooks.observe()))
        elif due == "complete":
            self._apply(self.seq.mission_complete(self.hooks.observe()))

    def _on_ground(self, t: float, state: VehicleState) -> bool:
        """Take-off: still on the ground (`Track.lift_off`)?"""
        if self.phase != Phase.TAKEOFF or self.track.t_air is not None or self._phase_t is None:
            return False
        in_air = self.hooks.landed_state() == IN_AIR
        said = self.track.lift_off(t - self._phase_t, state, in_air)
        if said is not None:
            self._event(said)
        return self.track.t_air is None

    def _begin_takeoff(self) -> None:
        s = self.est.state() or self._last_state
        assert s is not None and self.ctrl is not None
        self.track.begin_takeoff(s)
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
                self.hooks.send_mode(a.mode, a.tracked)
            elif isinstance(a, Arm):
                self.hooks.send_arm(a.arm)
            elif isinstance(a, MarkTexts):
                self.hooks.mark_texts()
            elif isinstance(a, Hold):
                if self._last_state is not None:
                    self.track.hold_at(self._last_state)
            elif isinstance(a, BeginTakeoff):
                self._begin_takeoff()
            elif isinstance(a, StartMission):
                self.track.t_mission0 = a.t_s
                self._phase_t = a.t_s
            elif isinstance(a, DisarmIfGrounded):
                self._disarm_if_grounded(self.clock.watchdog_s(), self.hooks.landed_state())
            elif isinstance(a, CancelCommands):
                self.hooks.cancel_commands()
            elif isinstance(a, Finish):
                reason = self.hooks.finish_reason(a.reason)
                chosen = a.chosen_by or (CHOSEN_BY_US if a.safe and a.confirmed else "")
                self._finish(
                    a.outcome, reason, safe=a.safe, confirmed=a.confirmed, chosen_by=chosen
                )

    def _failsafe(self, reason: str, stream: str) -> None:
        """A health or limit check failed in flight; ``stream``: level | control until the
        safe mode is confirmed."""
        self._apply(self.seq.failsafe(self.hooks.observe(), reason, stream))

    # -- health and limits ----------------------------------------------------------------------
    def _judge_tick(
        self, ctrl: Cascade, infos: dict[str, Any], s: VehicleState, tgt: AttitudeTarget
    ) -> None:
        """A flying tick: the controller's health (-> the fallback, then a failsafe), then the
        watchers in order (`runtime.watchers`); the first failsafe ends the checks (it leaves
        the flying phase)."""
        if self.ctrl_health.failing(ctrl, infos, tgt):
            if not self.using_fallback and self.fallback is not None:
                self._event(
                    f"controller {self.cfg.controller} failing: switching to {self.cfg.fallback}"
                )
                self.fallback.reset()
                self.using_fallback = True
                self.ctrl_health.follow(self.fallback)
            else:
                self._failsafe("controller failing (non-finite output or solver failures)", "level")
        view = TickView(s.t_s, s, tgt, s.pos_ned - self.track.origin)
        for w in self.watchers:
            if self.phase not in FLYING or self.result is not None:
                return
            v = w.check(view)
            if v is not None:
                if v.hold:
                    self.track.hold_at(s)
                self._failsafe(v.reason, v.stream)

    def _disarm_if_grounded(self, now: float, landed_state: int) -> None:
        """Landing: disarm once the autopilot has reported on-ground for 5 s and is still
        armed (its own auto-disarm may be off)."""
        if landed_state == ON_GROUND:
            if self._ground_since is None:
                self._ground_since = now
            elif now - self._ground_since > 5.0 and not self._disarm_sent:
                self._event("on the ground but armed: disarming")
                self.hooks.disarm()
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
        final = self.hooks.mode_name()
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
            stats=result_stats(self, lat),
            truth_rmse_m=self.hooks.truth_rmse_m(),
            mode_chosen_by=chosen_by,
        )
        self._event(f"end: {outcome}: {reason}")
        self.phase = Phase.DONE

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
        result = None if self.result is None else result_record(self.result, self._result_has_truth)
        log.update_meta(events=self.events, result=result, **extra)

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
                "t_mission_s": self.track.mission_s(t),
                "mission_s": self.mission.duration_s,
                "err_m": err,
                "alt_m": -float(s.pos_ned[2] - self.track.origin[2]) if s is not None else None,
                "mode": self.hooks.mode_name(),
                "armed": self.hooks.armed(),
                "hover": self.thrust_map.hover_norm,
            }
        )
