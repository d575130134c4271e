"""``hmmpc fly --backend mavsdk``: the same controller, mission and log, flown through MAVSDK.

Owns the MAVSDK user flow, written the way MAVSDK's own offboard examples are (one asyncio
program), around the same pieces the pymavlink `Runner` uses: `StateEstimator`, the
`Cascade` from `build_controller`, `encode_setpoint` + `ThrustMap` +
`HoverThrustEstimator`, `Mission` / `Transition`, `TickGrid`, `FlightLog` with the runner's
`LOG_COLUMNS` and `Phase` codes, and `RunResult`::

    connect (first autopilot) -> telemetry rates + subscriptions
      -> health: is_local_position_ok and is_armable, vehicle disarmed
      -> hover thrust: MPC_THR_HOVER through the param plugin (else the vehicle model's
         hover / max thrust)
      -> PRESTREAM: idle rate setpoints (zero rates, zero thrust) for ``prestream_s``
      -> SET_MODE: Offboard.start(), confirmed by telemetry flight_mode == OFFBOARD
      -> ARM: Action.arm(), confirmed by telemetry armed
      -> TAKEOFF: the runner's quintic to the mission start, ``settle_s`` hover
      -> MISSION: ``set_attitude_rate`` at ``rate_hz`` from the controller's RateSetpoint
      -> LAND: Offboard.stop() (PX4 Hold), Action.land(), wait until disarmed.

Ticks are driven by telemetry: each attitude sample (autopilot time) that reaches the next
point of the ``rate_hz`` grid runs the controller once and sends one setpoint. One row per
tick goes to the flight log, with the same columns as the pymavlink runner (``rx_bytes`` is
empty: MAVSDK does not expose it; ``custom_mode`` is PX4's for the mode MAVSDK reports).

Failsafes, within what MAVSDK allows:

- telemetry stale (a source older than its max age in autopilot time, or no attitude for
  ``telemetry_timeout_s`` of watchdog time) while streaming -> a level hover attitude is
  set (so anything MAVSDK still resends is level), then Offboard.stop() (stops MAVSDK's
  resend and requests Hold), then Land / RTL if ``safe_mode`` says so; the mode is
  confirmed from telemetry. If MAVSDK lost the autopilot, the commands time out and PX4's
  own offboard-loss failsafe (COM_OBL_RC_ACT) takes over, since the stream has stopped.
- the control loop stalls (no setpoint for 2 x ``telemetry_timeout_s`` while streaming in
  offboard, e.g. a controller stuck inside ``update``): MAVSDK would keep resending the last
  setpoint and PX4 would never see a loss, so a stall-guard *thread* (outside the event
  loop, which is stuck too) blocks further setpoints and calls the blocking
  Offboard.stop() (Hold); the loop, once back, confirms the mode as below.
- controller non-finite or failing ``solver_failures`` ticks in a row -> the fallback
  controller (H-infinity by default), and if that fails too -> level, then as above.
- tilt / rate limits and the geofence -> as above.
- the pilot or a GCS changes the mode (telemetry flight_mode is not OFFBOARD during arm,
  take-off or mission) -> our loop stops sending at once and never calls anything that
  changes the mode (Offboard.stop() would request Hold: that would fight the pilot).
  MAVSDK's own watchdog stops its 20 Hz resend once it sees the new mode in a heartbeat.
- Ctrl-C -> land; a second Ctrl-C -> Hold requested and exit without confirmation.

Limits (also in README, "Flying a real PX4 or ArduPilot"): no MAVLink signing (MAVSDK has
none); MAVSDK resends the last setpoint at 20 Hz by itself, so a stalled controller does
not trigger PX4's offboard-loss failsafe: only our own watchdogs (this module's) catch it,
and a process hung with the GIL held (the stall guard is a Python thread) is caught by
nobody until the process dies; degrees at the
API (converted in `mavlink.mavsdk_link` only); PX4 only (ArduPilot's GUIDED attitude
semantics, GUID_OPTIONS, are not covered: an ArduPilot autopilot is refused); body-rate
output only (``output = "rate"``); modes are confirmed from MAVSDK's flight_mode (PX4's
mode names), not from the raw heartbeat, and MAVSDK's heartbeat runs at 1 Hz of wall time.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import signal
import sys
import threading
import time
from collections.abc import Awaitable, Callable
from dataclasses import dataclass
from typing import Any, TextIO

import numpy as np

from hmmpc_offboard.control.cascade import Cascade
from hmmpc_offboard.errors import ConfigError, LinkError
from hmmpc_offboard.estimation import EstimatorConfig, StateEstimator, TelemetrySample
from hmmpc_offboard.frames import euler_from_quat
from hmmpc_offboard.mavlink.encode import AttitudeTarget, encode_setpoint, level_hover_target
from hmmpc_offboard.mavlink.mavsdk_link import (
    PX4,
    MavsdkCommandError,
    MavsdkLink,
    px4_custom_mode,
)
from hmmpc_offboard.mavlink.profiles import MASK_RATES_THRUST
from hmmpc_offboard.mavlink.thrust import HoverThrustEstimator, ThrustMap
from hmmpc_offboard.model import NominalModel
from hmmpc_offboard.runtime.clock import RunnerClock, TickGrid
from hmmpc_offboard.runtime.config import RunnerConfig
from hmmpc_offboard.runtime.flightlog import FlightLog
from hmmpc_offboard.runtime.missions import Mission, PlacedMission, Transition
from hmmpc_offboard.runtime.runner import LOG_COLUMNS, Phase, RunResult
from hmmpc_offboard.trajectory import Hover
from hmmpc_offboard.types import Reference, VehicleState

__all__ = ["MavsdkFlight", "fly_mavsdk"]

FLYING = (Phase.TAKEOFF, Phase.MISSION)
IN_AIR = 2
ON_GROUND = 1
POLL_S = 0.002  # wall seconds between watchdog / wait polls
IDLE = AttitudeTarget(MASK_RATES_THRUST, (1.0, 0.0, 0.0, 0.0), 0.0, 0.0, 0.0, 0.0)


@dataclass
class _Stop:
    kind: str  # failsafe | pilot | interrupt | interrupt2 | disarmed | aborted
    reason: str
    stream: str = "level"  # failsafe: what to stream until the safe mode (level | control)


class _Stopped(Exception):
    """Raised inside the flow's waits when the watchdog or the tick decided to stop."""


class MavsdkFlight:
    """Flies ``mission`` with ``config.controller`` through MAVSDK (see the module doc).

    Parameters as `Runner`'s; ``link`` defaults to a new `MavsdkLink` (tests may pass one
    configured differently). `run` blocks; `run_async` is the coroutine.
    """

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
        link: MavsdkLink | None = None,
    ) -> None:
        self.model = model
        self.mission = mission
        self.cfg = config or RunnerConfig()
        if self.cfg.output != "rate":
            raise ConfigError(
                f"runner.output = {self.cfg.output!r}: the MAVSDK backend flies body-rate "
                "setpoints only (Offboard.set_attitude_rate); use output = 'rate' or "
                "--backend pymavlink"
            )
        self.log = log
        if controller_factory is None:
            from hmmpc_offboard.controllers import build_controller

            def controller_factory(name: str) -> Cascade:
                return build_controller(
                    name,
                    model,
                    output="rate",
                    inner_hz=self.cfg.rate_hz,
                    angle=self.cfg.angle.angle_config(self.cfg.rate_hz),
                )

        self._factory = controller_factory
        self.clock = RunnerClock(wall, time_scale)
        self.wall = wall
        self.progress = progress
        self.connect_timeout_s = connect_timeout_s
        self.link = link or MavsdkLink(wall=wall)
        self.tel = self.link.adapter
        fs = self.cfg.failsafe
        self.est = StateEstimator(
            EstimatorConfig(
                attitude_max_age_s=fs.attitude_max_age_s,
                position_max_age_s=fs.position_max_age_s,
            )
        )
        self.grid = TickGrid(self.cfg.rate_hz)
        self.phase = Phase.SETUP
        self.result: RunResult | None = None
        self.events: list[tuple[float, str]] = []
        self.thrust_map = ThrustMap(model.hover_thrust_n, 0.5)
        self.hte: HoverThrustEstimator | None = None
        self.ctrl: Cascade | None = None
        self.fallback: Cascade | None = None
        self.using_fallback = False
        self._bad_ticks = 0
        self._nonfinite_seen = 0
        self._rejected_seen = 0
        self.streaming = False
        self._stream_kind = "idle"  # idle | control | level
        self._hold_ref: Hover | None = None
        self._phase_w = 0.0
        self._phase_t: float | None = None
        self._origin = np.zeros(3)
        self._takeoff: Transition | None = None
        self._placed: PlacedMission | None = None
        self._t_mission0: float | None = None
        self._mission_done = False
        self._sq_err = np.zeros(3)
        self._n_err = 0
        self.latencies_s: list[float] = []
        self._last_state: VehicleState | None = None
        self._last_ref: Reference | None = None
        self._last_progress = -math.inf
        self._offboard_started = False
        self.interrupts = 0
        self._stop: _Stop | None = None
        self._handling: _Stop | None = None
        self._stop_event: asyncio.Event | None = None
        self._att_event: asyncio.Event | None = None
        self._ground_since: float | None = None
        self._disarm_sent = False
        self._text_mark = 0
        self._bg: set[asyncio.Future[None]] = set()
        # Serialises setpoints and Offboard.stop(): MAVSDK calls run on executor threads, and
        # a setpoint landing after stop() would restart MAVSDK's 20 Hz resend.
        self._io_lock: asyncio.Lock | None = None
        # Stall guard (a thread): the event loop runs the controller, so a stuck controller
        # also stops the loop's own watchdog while MAVSDK keeps resending the last setpoint.
        self._last_send_wall = -math.inf
        self._guard_fired: str | None = None  # why the stall guard fired (set first)
        self._guard_result: str | None = None  # what its Offboard.stop() did
        self._guard_done = threading.Event()

    # -- public ---------------------------------------------------------------------------------
    def run(self, url: str) -> RunResult:
        """Fly (blocking). ``url``: a MAVSDK connection string (`ConnectionSpec.to_mavsdk`)."""
        return asyncio.run(self.run_async(url))

    def interrupt(self) -> None:
        """Ctrl-C: first -> land; second -> hold and exit. Safe from a signal handler."""
        self.interrupts += 1

    async def run_async(self, url: str) -> RunResult:
        self._stop_event = asyncio.Event()
        self._att_event = asyncio.Event()
        self._io_lock = asyncio.Lock()
        if self.log is not None and self.log._fh is None:
            self.log.open()
        tasks: list[asyncio.Task[None]] = []
        try:
            # Build (design, OSQP set-up) before talking: a stall on a live link reads as a loss.
            self.ctrl = self._factory(self.cfg.controller)
            if self.cfg.fallback not in ("none", self.cfg.controller):
                self.fallback = self._factory(self.cfg.fallback)
            self._check_mission_in_fence()
            self.link.on_sample = self._ingest
            self.link.on_mode = self._on_mode
            self.link.on_text = lambda text: self._event(f"autopilot: {text}")
            tasks = [
                asyncio.create_task(self._control_loop()),
                asyncio.create_task(self._watchdog()),
            ]
            guard = threading.Thread(target=self._stall_guard, name="stall-guard", daemon=True)
            guard.start()
            await self._flow(url)
        finally:
            self._guard_done.set()
            for t in tasks:
                t.cancel()
            for t in tasks:
                with contextlib.suppress(asyncio.CancelledError, Exception):
                    await t
            if self.result is None:
                self._finish("aborted", "the flight ended without a result")
            for line in self.link.log_lines:
                self._event(line)
            await self.link.close()
            self._close_log()
        assert self.result is not None
        return self.result

    # -- the flow -------------------------------------------------------------------------------
    async def _flow(self, url: str) -> None:
        try:
            if await self._setup(url):
                await self._preflight()
                await self._until(lambda: self._mission_done, math.inf)
                await self._land("completed", "mission complete")
        except _Stopped:
            await self._handle_stops()

    async def _setup(self, url: str) -> bool:
        link = self.link
        ap = await link.connect(url, self.connect_timeout_s)
        self._event(f"connected: {url}, autopilot {ap}")
        if ap == "ardupilot":
            self._finish(
                "refused",
                "the MAVSDK backend is PX4-only (ArduPilot's GUIDED attitude semantics and "
                "GUID_OPTIONS are not covered): use --backend pymavlink for ArduPilot",
            )
            return False
        if ap != "px4":
            self._event(f"autopilot type {ap!r}: flying with PX4 semantics")
        if getattr(self.cfg, "ground_truth", False):
            self._event("ground_truth: not available through MAVSDK (pymavlink backend only)")
        for line in await link.start_telemetry(
            {
                "attitude_quaternion": self.cfg.rate_hz,
                "position_velocity_ned": self.cfg.position_rate_hz,
                "imu": 50.0,
                "landed_state": 5.0,
            }
        ):
            self._event(f"telemetry rate not set: {line}")
        self._enter(Phase.WAIT_ESTIMATE)
        wait_s = self.cfg.failsafe.prearm_timeout_s
        if not await self._until(self._ready, wait_s):
            self._finish(
                "refused",
                f"vehicle not ready within {wait_s:g} s: "
                f"{', '.join(self.tel.health_missing()) or 'armed state unknown'} not ok"
                f"{self._texts()}",
            )
            return False
        if self.tel.armed:
            self._finish("aborted", "the vehicle is already armed: start on the ground, disarmed")
            return False
        hover = await self._hover_thrust()
        self.thrust_map.set_hover_norm(hover)
        if self.cfg.hover_estimator:
            self.hte = HoverThrustEstimator(hover, gravity_m_s2=self.model.gravity_m_s2)
        if not await self._until(lambda: self.est.state() is not None, 30.0):
            self._finish(
                "aborted",
                "no healthy estimate within 30 s: stale "
                f"{', '.join(self.est.stale_sources()) or 'attitude'}",
            )
            return False
        return True

    def _ready(self) -> bool:
        """MAVSDK health: local position ok and armable. PX4 left in OFFBOARD without a
        stream reports not armable until setpoints flow: that case goes ahead (the arm
        step decides, with bounded attempts)."""
        missing = self.tel.health_missing()
        if self.tel.flight_mode == "OFFBOARD":
            missing = [m for m in missing if not m.startswith("armable")]
        return not missing and self.tel.armed is not None

    async def _hover_thrust(self) -> float:
        name = PX4.hover_param
        try:
            hover = await self.link.read_param_float(name)
        except MavsdkCommandError as exc:
            hover = None
            self._event(f"{exc}")
        if hover is not None and 0.05 <= hover <= 0.95:
            self._event(f"hover thrust {hover:.3f} from {name} (param plugin)")
            return hover
        est = self.model.hover_thrust_n / self.model.max_thrust_n
        est = min(max(est, 0.05), 0.95)
        self._event(
            f"{name} = {hover!r} unusable: hover thrust {est:.3f} from the vehicle model "
            "(hover / max thrust); the online estimator refines it"
        )
        return est

    async def _preflight(self) -> None:
        # Proof of life before the mode switch (PX4: > COM_OF_LOSS_T of setpoints).
        self.grid.reset()
        self._stream_kind, self.streaming = "idle", True
        self._enter(Phase.PRESTREAM)
        await self._until(lambda: self._phase_age_t() >= self.cfg.prestream_s, math.inf)
        if not await self._until(lambda: self.link.setpoints_sent > 0, 5.0):
            raise LinkError("no setpoint could be sent through MAVSDK")
        fs = self.cfg.failsafe
        self._enter(Phase.SET_MODE)
        why = ""
        for attempt in range(1, fs.mode_attempts + 1):
            try:
                self._event(f"Offboard.start, attempt {attempt}")
                self._offboard_started = True  # (stall guard armed: the stream matters now)
                await self._cmd(self.link.start_offboard())
            except MavsdkCommandError as exc:
                why = str(exc)
                self._event(why)
                await self._until(lambda: False, 1.0)
                continue
            if await self._until(lambda: self.tel.flight_mode == "OFFBOARD", fs.mode_confirm_s):
                break
            why = f"OFFBOARD accepted but telemetry shows {self.tel.flight_mode}"
        else:
            await self._abort_preflight("refused", f"autopilot refused OFFBOARD: {why}")
            return
        self._event("OFFBOARD confirmed by telemetry")
        self._enter(Phase.ARM)
        for attempt in range(1, fs.arm_attempts + 1):
            try:
                self._event(f"Action.arm, attempt {attempt}")
                await self._cmd(self.link.arm())
            except MavsdkCommandError as exc:
                why = str(exc)
                self._event(why)
                await self._until(lambda: False, 1.0)
                continue
            if await self._until(lambda: bool(self.tel.armed), fs.mode_confirm_s):
                break
            why = "arm accepted but telemetry never showed armed"
        else:
            await self._abort_preflight(
                "refused", f"arming refused after {fs.arm_attempts} attempts: {why}"
            )
            return
        self._event("armed (telemetry)")
        self._begin_takeoff()

    async def _abort_preflight(self, outcome: str, why: str) -> None:
        self.streaming = False
        if self._offboard_started:
            await self._stop_offboard()
        if self.tel.armed:
            with contextlib.suppress(MavsdkCommandError):
                await self.link.disarm()
        self._finish(outcome, why)
        raise _Stopped  # ends the flow; nothing left to handle

    def _begin_takeoff(self) -> None:
        s = self.est.state() or self._last_state
        assert s is not None and self.ctrl is not None
        self._origin = s.pos_ned.copy()
        self._placed = self.mission.placed(self._origin)
        start = self._placed.at(0.0)
        yaw0 = float(euler_from_quat(s.q_ned_frd)[2])
        self._takeoff = Transition.for_speed(
            s.pos_ned, start.pos_ned, yaw0, start.yaw_rad, self.cfg.takeoff_speed_m_s
        )
        self.ctrl.reset()
        self._stream_kind = "control"
        self._enter(Phase.TAKEOFF)
        self._phase_t = None  # set by the next tick (autopilot time)

    async def _land(self, outcome: str, why: str) -> None:
        s = self._last_state
        if s is not None and self._hold_ref is None:
            self._hold_ref = Hover(tuple(float(x) for x in s.pos_ned))  # type: ignore[arg-type]
        if self.phase != Phase.LAND:
            self._enter(Phase.LAND)
        fs = self.cfg.failsafe
        # Stop our stream before Offboard.stop(): a setpoint after it would restart MAVSDK's
        # resend. The gap until Hold is one command round trip (PX4 waits COM_OF_LOSS_T).
        self.streaming = False
        await self._stop_offboard()
        landing = False
        for attempt in range(1, fs.mode_attempts + 1):
            try:
                self._event(f"Action.land, attempt {attempt}")
                await self._cmd(self.link.land())
            except MavsdkCommandError as exc:
                self._event(str(exc))
                await self._until(lambda: False, 1.0)
                continue
            if await self._until(
                lambda: self.tel.flight_mode == "AUTO.LAND" or not self.tel.armed,
                fs.mode_confirm_s,
            ):
                landing = True
                break
        if not landing:
            self._finish(
                "failsafe",
                f"{why}; AUTO.LAND not confirmed after {fs.mode_attempts} attempts "
                f"(mode {self.tel.flight_mode}){self._texts()}",
                safe=self.tel.flight_mode,
                confirmed=False,
            )
            return
        self._event("AUTO.LAND confirmed by telemetry")
        self._phase_w = self.clock.watchdog_s()
        disarmed = await self._until(
            lambda: self._landed_and_disarmed() or self._left_land(), self.cfg.land_timeout_s
        )
        if self.tel.armed and self._left_land():
            mode = self.tel.flight_mode
            self._event(f"mode changed to {mode} while landing: accepted")
            self._finish(
                "pilot",
                f"{why}; mode changed to {mode} while landing by the pilot, a GCS or the "
                "autopilot's failsafe: control handed over",
                safe=mode,
                confirmed=True,
            )
            return
        self._finish(
            outcome,
            why
            if disarmed
            else f"{why}; still armed {self.cfg.land_timeout_s:g} s after AUTO.LAND",
            safe="AUTO.LAND",
            confirmed=True,
        )

    def _left_land(self) -> bool:
        return bool(self.tel.armed) and self.tel.flight_mode != "AUTO.LAND"

    def _landed_and_disarmed(self) -> bool:
        if not self.tel.armed:
            self._event("disarmed: landed")
            return True
        now = self.clock.watchdog_s()
        if self.tel.landed_state == ON_GROUND:
            if self._ground_since is None:
                self._ground_since = now
            elif now - self._ground_since > 5.0 and not self._disarm_sent:
                self._disarm_sent = True
                self._event("on the ground but armed: disarming")
                self._bg.add(asyncio.ensure_future(self._quiet(self.link.disarm())))
        return False

    async def _quiet(self, aw: Awaitable[Any]) -> None:
        try:
            await aw
        except MavsdkCommandError as exc:
            self._event(str(exc))

    async def _stop_offboard(self) -> bool:
        assert self._io_lock is not None
        try:
            async with self._io_lock:
                self.streaming = False
                await self.link.stop_offboard()
            self._event("Offboard.stop: stream stopped, Hold requested")
            return True
        except MavsdkCommandError as exc:
            self._event(str(exc))
            return False

    # -- stops (failsafes, pilot, Ctrl-C) -------------------------------------------------------
    def _request_stop(self, stop: _Stop) -> None:
        if self.result is not None:
            return
        if self._stop is None or (stop.kind == "interrupt2" and self._stop.kind != "interrupt2"):
            self._stop = stop
            if stop.kind == "pilot":
                self.streaming = False  # before the next tick can send anything
            assert self._stop_event is not None
            self._stop_event.set()

    async def _handle_stops(self) -> None:
        while self.result is None and self._stop is not None and self._stop is not self._handling:
            stop = self._handling = self._stop
            try:
                await self._handle(stop)
            except _Stopped:
                continue  # a second Ctrl-C arrived while handling: handle that instead

    async def _handle(self, stop: _Stop) -> None:
        if stop.kind == "pilot":
            self.streaming = False
            self._event(f"{stop.reason}: stopped streaming")
            self._finish(
                "pilot",
                f"{stop.reason} by the pilot, a GCS or the autopilot's failsafe: control "
                "handed over (MAVSDK's watchdog ends its own resend)",
                safe=self.tel.flight_mode,
                confirmed=True,
            )
        elif stop.kind == "interrupt2":
            self.streaming = False
            if self._offboard_started and self.phase != Phase.LAND:
                await self._stop_offboard()
            else:
                await self._quiet(self.link.hold())
            self._finish(
                "interrupted",
                "second Ctrl-C: AUTO.LOITER requested, exiting without confirmation",
                safe="AUTO.LOITER",
                confirmed=False,
            )
        elif stop.kind == "interrupt":
            if self.phase in FLYING:
                self._event("Ctrl-C: landing (Ctrl-C again: hold and exit)")
                await self._land("interrupted", "Ctrl-C")
            else:
                await self._abort_quiet(
                    "interrupted", f"Ctrl-C during {self.phase.name.lower()}: nothing flown"
                )
        elif stop.kind == "disarmed":
            self.streaming = False
            self._finish("aborted", stop.reason)
        elif stop.kind == "aborted":
            await self._abort_quiet("aborted", stop.reason)
        else:
            await self._safe_mode(stop)

    async def _abort_quiet(self, outcome: str, why: str) -> None:
        with contextlib.suppress(_Stopped):
            await self._abort_preflight(outcome, why)

    async def _safe_mode(self, stop: _Stop) -> None:
        fs = self.cfg.failsafe
        self._event(f"FAILSAFE: {stop.reason}")
        self._stream_kind = stop.stream
        self._enter(Phase.FAILSAFE)
        if stop.stream == "level":
            # Whatever MAVSDK may still resend is a level hover attitude from now on.
            await self._send(self._level_target(self._last_state), force=True)
        self.streaming = False
        kind = fs.safe_mode
        want = PX4.safe_mode(kind)  # type: ignore[arg-type]
        others = ("OFFBOARD", want, "AUTO.LOITER")
        confirmed = False
        for attempt in range(1, fs.mode_attempts + 1):
            self._event(f"request {want} (safe), attempt {attempt}")
            await self._stop_offboard()
            if kind == "land":
                await self._quiet(self.link.land())
            elif kind == "rtl":
                await self._quiet(self.link.return_to_launch())
            confirmed = await self._until(
                lambda: self.tel.flight_mode == want or self.tel.flight_mode not in others,
                fs.mode_confirm_s,
            )
            if confirmed:
                break
        mode = self.tel.flight_mode
        outcome = "link_lost" if self.tel.connected is False else "failsafe"
        if self._guard_fired is not None and stop.reason == self._guard_fired:
            await self._until(lambda: self._guard_result is not None, 3.0)
            stop.reason = f"{stop.reason}; {self._guard_result or 'stall guard still waiting'}"
        if confirmed and mode != want:
            self._event(f"autopilot now in {mode} (not requested by us): accepted")
        if not confirmed:
            self._finish(
                outcome,
                f"{stop.reason}; safe mode {want} not confirmed after {fs.mode_attempts} "
                "attempts (MAVSDK's stream is stopped, so PX4's offboard-loss failsafe "
                f"COM_OBL_RC_ACT applies){self._texts()}",
                safe=want,
                confirmed=False,
            )
            return
        self._finish(outcome, stop.reason, safe=mode, confirmed=True)

    # -- waiting --------------------------------------------------------------------------------
    def _check_stop(self) -> None:
        if self._stop is not None and self._stop is not self._handling:
            raise _Stopped

    async def _until(self, pred: Callable[[], bool], timeout_s: float) -> bool:
        """Wait (watchdog seconds) for ``pred``; raise `_Stopped` on a new stop."""
        t_end = self.clock.watchdog_s() + timeout_s
        while True:
            self._check_stop()
            if pred():
                return True
            if self.clock.watchdog_s() >= t_end:
                return False
            await asyncio.sleep(POLL_S)

    async def _cmd(self, aw: Awaitable[Any]) -> Any:
        """Await a MAVSDK call, but give up waiting (it runs on) when a stop arrives."""
        assert self._stop_event is not None
        self._check_stop()
        task = asyncio.ensure_future(aw)
        stop = asyncio.ensure_future(self._stop_event.wait())
        try:
            done, _ = await asyncio.wait({task, stop}, return_when=asyncio.FIRST_COMPLETED)
        finally:
            stop.cancel()
        if task in done:
            return task.result()
        task.add_done_callback(lambda t: t.exception())  # retrieved: no warning
        self._check_stop()
        return await task

    # -- telemetry in ---------------------------------------------------------------------------
    def _ingest(self, s: TelemetrySample) -> None:
        self.est.update(s)
        if s.kind == "attitude":
            assert self._att_event is not None
            self._att_event.set()
        elif s.kind == "imu" and self.hte is not None and s.accel_frd is not None:
            airborne = (
                self.phase == Phase.MISSION
                or (self.phase == Phase.TAKEOFF and self._phase_age_t() > 3.0)
            ) and self.tel.landed_state in (IN_AIR, 0)
            if self.hte.update(-float(s.accel_frd[2]), s.t_s, airborne=airborne):
                self.thrust_map.set_hover_norm(self.hte.h)

    def _on_mode(self, mode: str) -> None:
        if self._guard_fired is not None:  # the Hold is the stall guard's, not a pilot's
            self._request_stop(_Stop("failsafe", self._guard_fired))
            return
        if self.phase in (Phase.ARM, *FLYING) and self._handling is None and mode != "OFFBOARD":
            self._request_stop(
                _Stop("pilot", f"mode changed to {mode} during {self.phase.name.lower()}")
            )

    # -- the tick: state -> setpoint ------------------------------------------------------------
    async def _control_loop(self) -> None:
        assert self._att_event is not None
        while self.result is None:
            await self._att_event.wait()
            self._att_event.clear()
            t = self.est.t_newest_s
            if self.grid.due(t):
                await self._tick(t)

    def _phase_age_t(self) -> float:
        t = self.est.t_newest_s
        return 0.0 if self._phase_t is None or not math.isfinite(t) else t - self._phase_t

    async def _tick(self, t: float) -> None:
        state = self.est.state()
        if self._phase_t is None:
            self._phase_t = t
        self._last_state = state
        target: AttitudeTarget | None = None
        ref: Reference | None = None
        ctrl_s = math.nan
        infos: dict[str, Any] = {}
        if self.phase in (Phase.PRESTREAM, Phase.SET_MODE, Phase.ARM):
            target = IDLE
        elif self.streaming and self._stream_kind == "control" and state is not None:
            ref = self._reference(t, state)
            c0 = time.perf_counter()
            ctrl = self.fallback if self.using_fallback else self.ctrl
            assert ctrl is not None
            out = ctrl.update(state, ref, t)
            ctrl_s = time.perf_counter() - c0
            infos = ctrl.solve_infos()
            target = encode_setpoint(out, self.thrust_map)
            if self.phase in FLYING:
                self._controller_health(ctrl, infos, target)
                self._flight_checks(state)
        elif self.streaming:
            target = self._level_target(state)
        if self.phase == Phase.MISSION and ref is not None and state is not None:
            e = state.pos_ned - ref.pos_ned
            self._sq_err += e * e
            self._n_err += 1
        sent = None
        if target is not None and self.streaming and self.result is None:
            if not target.finite():
                target = self._level_target(state)
            if await self._send(target):
                sent = target
                self.latencies_s.append(self.wall() - self.tel.att_rx_wall)
                if self.hte is not None:
                    self.hte.command(target.thrust, t)
        self._schedule(t)
        self._log_row(t, state, ref, sent, infos, ctrl_s)

    async def _send(self, target: AttitudeTarget, *, force: bool = False) -> bool:
        """One setpoint; dropped if streaming stopped meanwhile (unless ``force``)."""
        assert self._io_lock is not None
        try:
            async with self._io_lock:
                if not (force or (self.streaming and self.result is None)):
                    return False
                await self.link.send(target)
            self._last_send_wall = self.wall()
            return True
        except MavsdkCommandError as exc:
            if self.link.send_errors in (1, 10, 100):
                self._event(f"{exc} ({self.link.send_errors} so far)")
            return False

    def _reference(self, t: float, state: VehicleState) -> Reference:
        if self._hold_ref is not None:
            return self._hold_ref.at(t)
        if self.phase == Phase.MISSION and self._placed is not None:
            assert self._t_mission0 is not None
            return self._placed.at(t - self._t_mission0)
        if self._takeoff is not None and self._phase_t is not None:
            return self._takeoff.at(t - self._phase_t)
        return Hover(tuple(state.pos_ned)).at(t)  # type: ignore[arg-type]

    def _level_target(self, state: VehicleState | None) -> AttitudeTarget:
        s = state or self._last_state
        yaw = float(euler_from_quat(s.q_ned_frd)[2]) if s is not None else 0.0
        return level_hover_target(yaw, self.thrust_map.hover_norm)

    def _schedule(self, t: float) -> None:
        if self.phase == Phase.TAKEOFF and self._takeoff is not None and self._phase_t is not None:
            if t - self._phase_t >= self._takeoff.T + self.cfg.settle_s:
                self._t_mission0 = t
                self._enter(Phase.MISSION)
                self._phase_t = t
        elif self.phase == Phase.MISSION and self._t_mission0 is not None:
            if t - self._t_mission0 >= self.mission.duration_s and not self._mission_done:
                self._event("mission complete")
                s = self._last_state
                if s is not None:
                    self._hold_ref = Hover(tuple(float(x) for x in s.pos_ned))  # type: ignore[arg-type]
                self._mission_done = True
                self._enter(Phase.LAND)

    # -- health and limits (as the runner's) ----------------------------------------------------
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
        self._stream_kind = "level"
        self._request_stop(
            _Stop("failsafe", "controller failing (non-finite output or solver failures)")
        )

    def _flight_checks(self, s: VehicleState) -> None:
        lim = self.cfg.limits
        q = s.q_ned_frd
        tilt = math.acos(min(1.0, max(-1.0, 1.0 - 2.0 * (q[1] * q[1] + q[2] * q[2]))))
        if tilt > math.radians(lim.max_tilt_deg):
            self._stream_kind = "level"
            self._request_stop(
                _Stop("failsafe", f"tilt {math.degrees(tilt):.0f} deg beyond {lim.max_tilt_deg:g}")
            )
            return
        rate = float(np.max(np.abs(s.omega_frd)))
        if rate > lim.max_rate_rad_s:
            self._stream_kind = "level"
            self._request_stop(
                _Stop("failsafe", f"body rate {rate:.1f} rad/s beyond {lim.max_rate_rad_s:g}")
            )
            return
        why = self.cfg.geofence.breach(s.pos_ned - self._origin)
        if why is not None:
            self._hold_ref = Hover(tuple(float(x) for x in s.pos_ned))  # type: ignore[arg-type]
            self._request_stop(_Stop("failsafe", f"geofence: {why}", stream="control"))

    def _check_mission_in_fence(self) -> None:
        fence = self.cfg.geofence
        m = self.mission
        if m.origin != "takeoff":
            return
        for t in np.arange(0.0, m.duration_s + 1e-9, 0.1):
            why = fence.breach(m.reference.at(float(t)).pos_ned)
            if why is not None:
                raise ConfigError(f"mission {m.name!r} leaves the geofence at t = {t:.1f} s: {why}")

    # -- watchdog (wall time x time_scale) ------------------------------------------------------
    async def _watchdog(self) -> None:
        while self.result is None:
            await asyncio.sleep(POLL_S)
            if self._guard_fired is not None:  # before "stale": the loop itself was stuck
                self._request_stop(_Stop("failsafe", self._guard_fired))
            if self.interrupts:
                kind = "interrupt2" if self.interrupts >= 2 else "interrupt"
                self._request_stop(_Stop(kind, "Ctrl-C"))
            ph = self.phase
            if self.streaming and ph in (Phase.PRESTREAM, Phase.SET_MODE, Phase.ARM, *FLYING):
                if self._telemetry_stale():
                    why = f"telemetry stale: {self._stale_text()}"
                    if ph in FLYING:
                        self._request_stop(_Stop("failsafe", why))
                    else:
                        self._request_stop(_Stop("aborted", f"{why} before take-off"))
            if ph in FLYING and self._handling is None and self.tel.armed is False:
                self._request_stop(
                    _Stop("disarmed", "the autopilot disarmed the vehicle in flight")
                )
            if self.log is not None:
                self.log.tick()
            self._report_progress()

    def _stall_guard(self) -> None:
        """Thread: no setpoint for 2 x ``telemetry_timeout_s`` (autopilot seconds) while
        streaming in offboard -> block setpoints and Offboard.stop() from here. Telemetry
        loss stops the stream earlier through the loop's watchdog; this catches the loop
        itself stalling (a controller stuck inside ``update``)."""
        scale = self.clock.time_scale
        limit_w = 2.0 * self.cfg.failsafe.telemetry_timeout_s / scale
        while not self._guard_done.wait(min(0.05, limit_w / 4)):
            if not (self._offboard_started and self.streaming and self.result is None):
                continue
            if not self.link.can_stop_from_any_thread:
                self._event("stall guard unavailable with this MAVSDK version")
                return
            age_w = self.wall() - self._last_send_wall
            if self._last_send_wall == -math.inf or age_w <= limit_w:
                continue
            self._guard_fired = f"control loop stalled: no setpoint for {age_w * scale:.2f} s"
            try:
                self.link.stop_from_thread(self._guard_fired)
                self._guard_result = "stall guard stopped offboard (Hold requested)"
            except MavsdkCommandError as exc:
                self._guard_result = f"stall guard: {exc}"
            return

    def _telemetry_stale(self) -> bool:
        if self.est.stale_sources():
            return True
        age = (self.wall() - self.tel.att_rx_wall) * self.clock.time_scale
        return age > self.cfg.failsafe.telemetry_timeout_s

    def _stale_text(self) -> str:
        ages = self.est.ages()
        age = (self.wall() - self.tel.att_rx_wall) * self.clock.time_scale
        return (
            f"attitude {ages['attitude']:.2f} s, position {ages['position']:.2f} s old "
            f"(last attitude {age:.2f} s ago)"
        )

    # -- bookkeeping ----------------------------------------------------------------------------
    def _enter(self, ph: Phase) -> None:
        self.phase = ph
        self._phase_w = self.clock.watchdog_s()
        if ph != Phase.TAKEOFF:
            t = self.est.t_newest_s
            self._phase_t = t if math.isfinite(t) else None
        self._text_mark = self.tel.texts_total
        self._event(f"phase {ph.name}")

    def _event(self, text: str) -> None:
        t = self.est.t_newest_s
        self.events.append((t if math.isfinite(t) else 0.0, text))

    def _texts(self) -> str:
        texts = self.tel.texts_since(self._text_mark)[-3:]
        return ("; autopilot said: " + " | ".join(texts)) if texts else ""

    def _finish(
        self, outcome: str, reason: str, *, safe: str | None = None, confirmed: bool = False
    ) -> None:
        if self.result is not None:
            return
        self.streaming = False
        rmse = np.sqrt(self._sq_err / self._n_err).tolist() if self._n_err else None
        lat = np.array(self.latencies_s) if self.latencies_s else np.array([np.nan])
        self.result = RunResult(
            outcome=outcome,
            reason=reason,
            phase=self.phase.name,
            safe_mode=safe,
            confirmed=confirmed,
            final_mode=self.tel.flight_mode,
            mission_rmse_m=rmse,
            stats={
                "backend": "mavsdk",
                "ticks": self.grid.ticks,
                "missed_ticks": self.grid.missed,
                "max_tick_interval_s": self.grid.max_interval_s,
                "setpoints_sent": self.link.setpoints_sent,
                "send_errors": self.link.send_errors,
                "latency_median_s": float(np.median(lat)),
                "latency_p99_s": float(np.percentile(lat, 99)),
                "hover_thrust": self.thrust_map.hover_norm,
                "fallback_used": self.using_fallback,
                "telemetry_counts": dict(self.tel.counts),
                "mission_samples": self._n_err,
                "mission_start_s": self._t_mission0,
            },
        )
        self._event(f"end: {outcome}: {reason}")
        self.phase = Phase.DONE
        if self._att_event is not None:
            self._att_event.set()  # let the control loop see the end

    def _close_log(self) -> None:
        if self.log is None:
            return
        r = self.result
        res = None
        if r is not None:
            res = {
                "outcome": r.outcome, "reason": r.reason, "phase": r.phase,
                "safe_mode": r.safe_mode, "confirmed": r.confirmed, "final_mode": r.final_mode,
                "mission_rmse_m": r.mission_rmse_m, "stats": r.stats,
            }  # fmt: skip
        self.log.update_meta(events=self.events, result=res, backend="mavsdk")
        self.log.close()

    def _report_progress(self) -> None:
        now = self.clock.watchdog_s()
        if self.progress is None or now - self._last_progress < 1.0:
            return
        self._last_progress = now
        s, r = self._last_state, self._last_ref
        err = float(np.linalg.norm(s.pos_ned - r.pos_ned)) if (s is not None and r) else None
        t = self.est.t_newest_s
        self.progress(
            {
                "phase": self.phase.name,
                "t_s": t if math.isfinite(t) else 0.0,
                "t_mission_s": (t - self._t_mission0) if self._t_mission0 is not None else None,
                "mission_s": self.mission.duration_s,
                "err_m": err,
                "alt_m": -float(s.pos_ned[2] - self._origin[2]) if s is not None else None,
                "mode": self.tel.flight_mode,
                "armed": bool(self.tel.armed),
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
            "custom_mode": px4_custom_mode(self.tel.flight_mode),
            "armed": self.tel.armed,
            "landed_state": self.tel.landed_state,
            "hover_thrust": self.thrust_map.hover_norm,
            "controller_fallback": self.using_fallback,
            "ctrl_s": ctrl_s,
            "latency_s": self.wall() - self.tel.att_rx_wall if tgt is not None else None,
            "tick_interval_s": self.grid.max_interval_s,
            "missed_ticks": self.grid.missed,
            "setpoints_sent": self.link.setpoints_sent,
            "att_age_s": ages["attitude"],
            "pos_age_s": ages["position"],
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
        if tgt is not None:
            row["sp_type_mask"] = tgt.type_mask
            row["sp_q_w"], row["sp_q_x"], row["sp_q_y"], row["sp_q_z"] = tgt.q
            row["sp_rate_x_rad_s"] = tgt.body_roll_rate
            row["sp_rate_y_rad_s"] = tgt.body_pitch_rate
            row["sp_rate_z_rad_s"] = tgt.body_yaw_rate
            row["sp_thrust"] = tgt.thrust
            row["sp_thrust_n"] = self.thrust_map.to_newtons(tgt.thrust)
        for key in ("position", "attitude"):
            info = infos.get(key)
            if info is not None:
                row[f"solve_{key}_ok"] = bool(info.ok)
                row[f"solve_{key}_s"] = info.solve_time_s
        self.log.append(row)


# -- what `hmmpc fly --backend mavsdk` calls -------------------------------------------------------


def fly_mavsdk(
    opts: Any,
    mission: Mission,
    stream: TextIO = sys.stdout,
    on_open: Callable[[], None] | None = None,
    latencies_out: list[float] | None = None,
) -> RunResult:
    """`app.FlyOptions` + mission -> a MAVSDK flight (log, Ctrl-C, progress as `app._fly`).

    ``on_open`` runs just before MAVSDK opens the connection (MAVSDK binds its port inside
    ``add_any_connection``; an autopilot started from the hook is heard from its next
    packet on, as PX4 keeps sending to its configured remote port)."""
    from hmmpc_offboard.mavlink.connection import parse_connection
    from hmmpc_offboard.runtime.app import ProgressPrinter, _runner_config
    from sim_bridge.params import load_vehicle

    if opts.signing_key:
        raise ConfigError(
            "--signing-key: MAVSDK has no MAVLink signing; use --backend pymavlink to fly "
            "a signed link"
        )
    if opts.target_system is not None:
        raise ConfigError(
            "--target-system: the MAVSDK backend flies MAVSDK's first autopilot; use "
            "--backend pymavlink to choose a system id"
        )
    spec = parse_connection(opts.connect, baud=opts.baud)
    url = spec.to_mavsdk()
    params = load_vehicle(opts.vehicle)
    model = NominalModel.from_params(params)
    cfg = _runner_config(opts.controller)
    log = None
    if opts.log is not None:
        meta = {
            "backend": "mavsdk",
            "connect": url,
            "vehicle": str(opts.vehicle),
            "controller": cfg.controller,
            "runner_config": repr(cfg),
            "mission": mission.name,
            "mission_duration_s": mission.duration_s,
            "time_scale": opts.time_scale,
            "started_unix_s": time.time(),
            "phase_codes": {p.name: int(p) for p in Phase},
        }
        log = FlightLog(opts.log, LOG_COLUMNS, meta=meta)
    link = MavsdkLink(
        heartbeat=opts.heartbeat,
        source_system=opts.source_system,
        source_component=opts.source_component,
    )
    flight = MavsdkFlight(
        model,
        mission,
        cfg,
        log=log,
        time_scale=opts.time_scale,
        progress=None if opts.quiet else ProgressPrinter(stream),
        connect_timeout_s=opts.connect_timeout_s,
        link=link,
    )
    previous = signal.getsignal(signal.SIGINT)

    def on_sigint(_sig: int, _frame: Any) -> None:
        flight.interrupt()
        stream.write(
            "\n  Ctrl-C: landing (again: hold and exit)\n"
            if flight.interrupts == 1
            else "\n  Ctrl-C: hold and exit\n"
        )

    in_main = _is_main_thread()
    if in_main:
        signal.signal(signal.SIGINT, on_sigint)
    try:
        if not opts.quiet:
            stream.write(
                f"hmmpc fly (MAVSDK): {cfg.controller} -> {url} ({mission.name}, "
                f"{mission.duration_s:g} s)\n"
            )
        if on_open is not None:
            on_open()
        return flight.run(url)
    finally:
        if in_main:
            signal.signal(signal.SIGINT, previous)
        if latencies_out is not None:
            latencies_out.extend(flight.latencies_s)


def _is_main_thread() -> bool:
    import threading

    return threading.current_thread() is threading.main_thread()
