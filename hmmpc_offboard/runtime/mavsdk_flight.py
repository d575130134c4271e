"""``hmmpc fly --backend mavsdk``: the same controller, mission and log, flown through MAVSDK.

Owns the MAVSDK side of a flight, written the way MAVSDK's own offboard examples are (one
asyncio program): the set-up (connect, telemetry, health, hover thrust), then the same
pure `sequence.FlightSequence` the pymavlink `Runner` executes, its actions carried out with
MAVSDK calls (a mode request for OFFBOARD is Offboard.start(); any other mode is
Offboard.stop() first, then Action.land / return_to_launch / hold; commands run one at a
time as tasks, their results fed back as the sequence's ACKs), around the same pieces the
pymavlink `Runner` uses: `StateEstimator`, the
`Cascade` from `build_controller`, `encode_setpoint` + `HoverThrustMap` +
`HoverThrustEstimator`, `Mission` / `Transition`, `TickGrid`, `FlightLog` with the runner's
`LOG_COLUMNS` and `Phase` codes, and `RunResult`; what does not depend on the link
(controller health, limits, references, schedule, result, log rows) is the base class
`supervisor.FlightSupervisor`, shared with the `Runner`::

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
- Ctrl-C (or SIGTERM / SIGHUP) -> land; a second -> Hold requested and exit without
  confirmation. A flight log that fails (a full disk, EIO) stops logging and the flight goes
  on (``failsafe.log_error = "land"``: lands as a first Ctrl-C).

Limits (also in docs/flying.md): no MAVLink signing (MAVSDK has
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
import sys
import threading
from collections.abc import Awaitable, Callable
from typing import Any

from hmmpc_offboard.errors import ConfigError
from hmmpc_offboard.estimation import TelemetrySample
from hmmpc_offboard.mavlink.encode import AttitudeTarget
from hmmpc_offboard.mavlink.mavsdk_link import (
    PX4,
    MavsdkCommandError,
    MavsdkLink,
)
from hmmpc_offboard.mavlink.profiles import make_profile
from hmmpc_offboard.mavlink.thrust import HoverThrustEstimator
from hmmpc_offboard.model import NominalModel
from hmmpc_offboard.runtime.assembly import FlightParts, PreparedFlight, flight_log
from hmmpc_offboard.runtime.config import RunnerConfig
from hmmpc_offboard.runtime.hovercheck import check_vehicle_hover
from hmmpc_offboard.runtime.mavsdk_hooks import MavsdkHooks
from hmmpc_offboard.runtime.missions import Mission
from hmmpc_offboard.runtime.supervisor import (
    FlightSupervisor,
    Phase,
    RunResult,
)

__all__ = ["MavsdkFlight", "prepare_mavsdk"]

POLL_S = 0.002  # wall seconds between watchdog / wait polls
PROFILE = make_profile("px4")


class _Interrupted(Exception):
    """Ctrl-C during the set-up's waits (nothing streams yet)."""


class MavsdkFlight(FlightSupervisor):
    """Flies ``mission`` with ``config.controller`` through MAVSDK (see the module doc).

    Parameters as `Runner`'s; ``link`` defaults to a new `MavsdkLink` (tests may pass one
    configured differently). `run` blocks; `run_async` is the coroutine.
    """

    backend_name = "mavsdk"
    _result_has_truth = False

    def __init__(
        self,
        model: NominalModel,
        mission: Mission,
        config: RunnerConfig | None = None,
        *,
        link: MavsdkLink | None = None,
        **common: Any,
    ) -> None:
        cfg = config or RunnerConfig()
        if cfg.output != "rate":
            raise ConfigError(
                f"runner.output = {cfg.output!r}: the MAVSDK backend flies body-rate "
                "setpoints only (Offboard.set_attitude_rate); use output = 'rate' or "
                "--backend pymavlink"
            )
        super().__init__(model, mission, cfg, **common)
        self.link = link or MavsdkLink(wall=self.wall)
        self.tel = self.link.adapter
        self.hooks = MavsdkHooks(self)
        self._ready_seen = False  # the set-up saw the vehicle healthy and armable
        self._offboard_started = False
        self._stream_ended = False  # Offboard.stop() sent: nothing may be sent after it
        self._arm_sent = False
        self._mode_task: asyncio.Task[None] | None = None
        self._arm_task: asyncio.Task[None] | None = None
        self._last_command: asyncio.Task[None] | None = None
        self._guard_handled = False
        self._guard_wait_w: float | None = None
        self._att_event: asyncio.Event | None = None
        self._text_mark = 0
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

    async def run_async(self, url: str) -> RunResult:
        self._att_event = asyncio.Event()
        self._io_lock = asyncio.Lock()
        # Before anything is connected or armed: a log that cannot open is a ConfigError.
        if self.log is not None and not self.log.opened:
            self.log.open()
        tasks: list[asyncio.Task[None]] = []
        try:
            # Build (design, OSQP set-up) before talking: a stall on a live link reads as a loss.
            self.ctrl = self._factory(self.cfg.controller)
            for note in getattr(self.ctrl, "design_notes", ()):
                self._event(f"controller design: {note}")
                if self.progress is not None:
                    self.progress({"note": f"controller design: {note}"})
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
            # Every exit (a result, an exception, a cancelled loop) ends in the log's
            # metadata with events and a result, even if closing the link fails.
            try:
                self._guard_done.set()
                for t in tasks:
                    t.cancel()
                for t in tasks:
                    with contextlib.suppress(asyncio.CancelledError, Exception):
                        await t
                if self.result is None:
                    exc = sys.exc_info()[1]
                    why = f" ({type(exc).__name__}: {exc})" if exc is not None else ""
                    self._finish("aborted", f"the flight ended without a result{why}")
                for line in self.link.log_lines:
                    self._event(line)
                await self.link.close()
            finally:
                self._close_log()
        assert self.result is not None
        return self.result

    # -- the flow: setup, then the sequence ----------------------------------------------------
    async def _flow(self, url: str) -> None:
        try:
            if not await self._setup(url):
                return
        except _Interrupted:
            self._finish(
                "interrupted",
                f"{self.interrupt_cause} during {self.phase.name.lower()}: nothing flown",
            )
            return
        self._ready_seen = True
        self._apply(self.seq.connected(PROFILE, self.hooks.observe()))
        while self.result is None:
            if self._guard_pending():
                await asyncio.sleep(POLL_S)
                continue
            self._apply(self.seq.step(self.hooks.observe()))
            await asyncio.sleep(POLL_S)
        # A last request on the way out (a second Ctrl-C's Hold) still goes out.
        await self._drain_commands(5.0)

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
                f"{', '.join(self.est.stale_sources()) or 'attitude'}"
                + (f" ({self.est.last_rejection})" if self.est.last_rejection else ""),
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
        check_vehicle_hover(self, name, hover)  # a warning, not a refusal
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

    # -- the sequence: observations in, actions out -------------------------------------------
    async def _set_mode(self, mode: str) -> None:
        """A mode change the MAVSDK way: OFFBOARD is Offboard.start(); any other mode first
        ends our stream and MAVSDK's resend (Offboard.stop(), which requests Hold: a
        setpoint after it would restart the resend), then asks for Land / RTL."""
        if mode == PROFILE.offboard_mode:
            self._offboard_started = True  # (stall guard armed: the stream matters now)
            await self.link.start_offboard()
            return
        if self._stream_kind == "level" and self._offboard_started and not self._stream_ended:
            # Whatever MAVSDK may still resend is a level hover attitude from now on.
            await self._send(self._level_target(self._last_state), force=True)
        self._stream_ended = True
        if self._offboard_started and self.tel.flight_mode == PROFILE.offboard_mode:
            await self._stop_offboard()
        if mode == PROFILE.land_mode:
            await self.link.land()
        elif mode == PROFILE.safe_mode("rtl"):
            await self.link.return_to_launch()
        elif self.tel.flight_mode != mode:
            await self.link.hold()

    def _command(self, aw: Awaitable[None]) -> asyncio.Task[None]:
        """Run one MAVSDK command after the ones before it (they must not interleave)."""
        previous = self._last_command

        async def run() -> None:
            if previous is not None:
                with contextlib.suppress(BaseException):
                    await previous
            await aw

        task = asyncio.ensure_future(run())
        task.add_done_callback(self._command_done)
        self._last_command = task
        return task

    def _command_done(self, task: asyncio.Task[None]) -> None:
        if task.cancelled():
            return
        exc = task.exception()  # retrieved: no "never retrieved" warning
        if exc is not None:
            self._event(str(exc))

    async def _drain_commands(self, timeout_s: float) -> None:
        if self._last_command is not None and not self._last_command.done():
            with contextlib.suppress(BaseException):
                await asyncio.wait_for(asyncio.shield(self._last_command), timeout_s)

    # -- waiting (set-up only) -------------------------------------------------------------------
    async def _until(self, pred: Callable[[], bool], timeout_s: float) -> bool:
        """Wait (watchdog seconds) for ``pred``; raise `_Interrupted` on Ctrl-C."""
        t_end = self.clock.watchdog_s() + timeout_s
        while True:
            if self.interrupts:
                raise _Interrupted
            if pred():
                return True
            if self.clock.watchdog_s() >= t_end:
                return False
            await asyncio.sleep(POLL_S)

    # -- telemetry in ---------------------------------------------------------------------------
    def _ingest(self, s: TelemetrySample) -> None:
        if not self.est.update(s):
            return  # implausible: its source goes stale, the stale failsafe acts
        if s.kind == "attitude":
            assert self._att_event is not None
            self._att_event.set()
        elif s.kind == "imu" and self.hte is not None and s.accel_frd is not None:
            self._feed_hover_estimator(s, self._phase_age_t(), self.tel.landed_state)

    def _on_mode(self, mode: str) -> None:
        if self._guard_fired is not None:  # the Hold is the stall guard's, not a pilot's
            return
        # A mode we did not ask for: the sequence stops the stream before the next tick.
        if self.result is None and self._ready_seen:
            self._apply(self.seq.on_heartbeat(self.hooks.observe()))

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
        """One tick (`FlightSupervisor._plan_tick`): the setpoint goes out here, awaited."""
        plan = self._plan_tick(t)
        sent = None
        if plan.target is not None and await self._send(plan.target):
            sent = plan.target
            self._tick_sent(t, sent)
        self._end_tick(t, plan, sent)

    async def _send(self, target: AttitudeTarget, *, force: bool = False) -> bool:
        """One setpoint; dropped if streaming stopped meanwhile (unless ``force``)."""
        assert self._io_lock is not None
        try:
            async with self._io_lock:
                live = self.streaming and self.result is None and not self._stream_ended
                if not (force or live):
                    return False
                await self.link.send(target)
            self._last_send_wall = self.wall()
            return True
        except MavsdkCommandError as exc:
            if self.link.send_errors in (1, 10, 100):
                self._event(f"{exc} ({self.link.send_errors} so far)")
            return False

    def _guard_pending(self) -> bool:
        """The stall guard fired: its Hold is ours, not a pilot's. Hand the sequence a
        failsafe (before it sees the Hold) once the guard's Offboard.stop() has returned, so
        the result can say what it did (at most 3 s later)."""
        if self._guard_fired is None or self._guard_handled:
            return False
        if self._guard_result is None:
            if self._guard_wait_w is None:
                self._guard_wait_w = self.wall()
            if self.wall() - self._guard_wait_w < 3.0:
                return True
            self._guard_result = "stall guard still waiting"
        self._guard_handled = True
        self._failsafe(self._guard_fired, "level")
        return False

    # -- watchdog (wall time x time_scale) ------------------------------------------------------
    async def _watchdog(self) -> None:
        while self.result is None:
            await asyncio.sleep(POLL_S)
            if self.log is not None:
                self.log.tick()
            self._report_progress(self.clock.watchdog_s())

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
            self._stream_ended = True  # the guard's Offboard.stop(): nothing may follow it
            self._guard_fired = f"control loop stalled: no setpoint for {age_w * scale:.2f} s"
            try:
                self.link.stop_from_thread(self._guard_fired)
                self._guard_result = "stall guard stopped offboard (Hold requested)"
            except MavsdkCommandError as exc:
                self._guard_result = f"stall guard: {exc}"
            return

    # -- bookkeeping ----------------------------------------------------------------------------
    def _enter(self, ph: Phase) -> None:
        self._text_mark = self.tel.texts_total
        super()._enter(ph)

    def _texts(self) -> str:
        texts = self.tel.texts_since(self._text_mark)[-3:]
        return ("; autopilot said: " + " | ".join(texts)) if texts else ""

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
        self.streaming = False
        super()._finish(outcome, reason, safe=safe, confirmed=confirmed, chosen_by=chosen_by)
        if self._att_event is not None:
            self._att_event.set()  # let the control loop see the end


# -- what `hmmpc fly --backend mavsdk` calls -------------------------------------------------------


def prepare_mavsdk(parts: FlightParts) -> PreparedFlight:
    """`assembly.FlightParts` -> a MAVSDK flight (what `app._fly` runs for ``--backend
    mavsdk``). MAVSDK binds its port inside ``add_any_connection``, at ``run``: an autopilot
    started before is heard from its next packet on, as PX4 keeps sending to its port."""
    opts = parts.opts
    if opts.signing_key is not None:
        raise ConfigError(
            "--signing-key: MAVSDK has no MAVLink signing; use --backend pymavlink to fly "
            "a signed link"
        )
    if opts.target_system is not None:
        raise ConfigError(
            "--target-system: the MAVSDK backend flies MAVSDK's first autopilot; use "
            "--backend pymavlink to choose a system id"
        )
    url = parts.spec.to_mavsdk()
    log = flight_log(parts, url, backend=MavsdkFlight.backend_name)
    link = MavsdkLink(
        heartbeat=opts.heartbeat,
        source_system=opts.source_system,
        source_component=opts.source_component,
    )
    flight = MavsdkFlight(
        parts.model,
        parts.mission,
        parts.cfg,
        log=log,
        time_scale=opts.time_scale,
        progress=parts.progress,
        connect_timeout_s=opts.connect_timeout_s,
        link=link,
    )
    # run() closes the link itself (MAVSDK's server lives inside its event loop).
    return PreparedFlight(flight, url, lambda: flight.run(url), lambda: None, " (MAVSDK)")
