"""The MAVSDK backend's adapter: MAVSDK-Python 4.x telemetry in, offboard / action calls out.

Owns the boundary between MAVSDK's types and the package's (``docs/protocol.md#mavsdk``),
so nothing else imports ``mavsdk``:

- `TelemetryAdapter` (pure, no MAVSDK import): MAVSDK telemetry objects -> the same
  `TelemetrySample` the pymavlink decoder produces, for the same `StateEstimator`.
  ``attitude_quaternion`` (w, x, y, z, NED -> FRD) carries the autopilot time
  (``timestamp_us`` = ATTITUDE_QUATERNION.time_boot_ms) and is paired with the newest
  ``attitude_angular_velocity_body`` (rad/s; MAVSDK delivers it from the same message just
  before the quaternion). ``position_velocity_ned`` (m, m/s) and ``imu`` carry no time in
  MAVSDK's API, so they are stamped with the newest attitude time at arrival: within one
  attitude period of the truth, and a position stream that stops still ages (it is then
  older than the attitude) and makes the estimate stale, exactly as on the pymavlink path.
  Flight mode, armed, landed state, health and status texts are kept as plain values; the
  flight mode as the PX4 mode names of `profiles` (HOLD -> ``AUTO.LOITER``, ...).
- `mavsdk_command`: an `AttitudeTarget` (what `encode_setpoint` makes for both backends)
  -> the MAVSDK call's arguments. **Degrees exist only here**: ``AttitudeRate`` takes
  deg/s, ``Attitude`` takes deg (ZYX Euler); thrust stays normalised 0..1.
- `MavsdkLink`: one ``Mavsdk`` instance, its first autopilot and the telemetry, action,
  offboard and param plugins; telemetry reaches the adapter on the event loop in arrival
  order across all streams (one ``call_soon_threadsafe`` FIFO; the asyncio plugin's
  ``subscribe_*`` generators keep one queue per stream, which reorders after a pause). Every
  MAVSDK error (``OffboardError``, ``ActionError``, ``ParamError``, connection errors)
  becomes a `MavsdkCommandError` (a `LinkError`) whose message names the call, MAVSDK's
  result and what it usually means, plus the autopilot's latest status texts.

What MAVSDK does by itself (and the flight around this adapter must know): it resends the
last offboard setpoint at 20 Hz until ``Offboard.stop()``; it stops that stream on its own
once a heartbeat shows a mode other than OFFBOARD (from 3 s after ``start()``); it sends its
own HEARTBEAT at 1 Hz of wall time (not scaled with a faster-than-real-time SITL); it has
no MAVLink signing; ``Offboard.stop()`` also requests PX4's Hold mode (and ends the resend
even when its ACK never arrives). `MavsdkLink.stop_from_thread` is the stall guard's way
out: it blocks further setpoints and calls the blocking ``Offboard.stop()`` from any
thread, so it works while the event loop (and the controller in it) is stuck. MAVSDK's own
log lines are captured (warnings and errors kept in `MavsdkLink.log_lines`), not printed.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import threading
import time
from collections import deque
from collections.abc import Awaitable, Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from hmmpc_offboard.errors import LinkError
from hmmpc_offboard.estimation import TelemetrySample
from hmmpc_offboard.frames import deg_from_rad, euler_from_quat
from hmmpc_offboard.mavlink.encode import AttitudeTarget
from hmmpc_offboard.mavlink.profiles import (
    MASK_ATTITUDE_THRUST,
    MASK_RATES_THRUST,
    make_profile,
)

__all__ = [
    "FLIGHT_MODE_PX4",
    "AttitudeCommand",
    "MavsdkCommandError",
    "MavsdkLink",
    "RateCommand",
    "TelemetryAdapter",
    "describe_result",
    "mavsdk_command",
    "px4_custom_mode",
    "px4_mode_name",
]

PX4 = make_profile("px4")

# MAVSDK telemetry.FlightMode member names -> the PX4 mode names `profiles.PX4` uses.
FLIGHT_MODE_PX4 = {
    "UNKNOWN": "UNKNOWN",
    "READY": "AUTO.READY",
    "TAKEOFF": "AUTO.TAKEOFF",
    "HOLD": "AUTO.LOITER",
    "MISSION": "AUTO.MISSION",
    "RETURN_TO_LAUNCH": "AUTO.RTL",
    "LAND": "AUTO.LAND",
    "OFFBOARD": "OFFBOARD",
    "FOLLOW_ME": "AUTO.FOLLOW_TARGET",
    "MANUAL": "MANUAL",
    "ALTCTL": "ALTCTL",
    "POSCTL": "POSCTL",
    "ACRO": "ACRO",
    "STABILIZED": "STABILIZED",
    "RATTITUDE": "RATTITUDE",
}


def px4_mode_name(flight_mode: Any) -> str:
    """A MAVSDK ``FlightMode`` (or its name) -> the PX4 mode name (``AUTO.LOITER``, ...)."""
    name = getattr(flight_mode, "name", str(flight_mode))
    return FLIGHT_MODE_PX4.get(name, name)


def px4_custom_mode(mode_name: str) -> int | None:
    """PX4 HEARTBEAT custom_mode of a mode name, for the flight log (None if unknown)."""
    for name, cm in PX4.modes:
        if name == mode_name:
            return cm
    return None


# -- setpoints: radians -> MAVSDK's degrees -----------------------------------------------------


@dataclass(frozen=True, slots=True)
class RateCommand:
    """``Offboard.set_attitude_rate`` arguments: body rates in deg/s (FRD), thrust 0..1."""

    roll_deg_s: float
    pitch_deg_s: float
    yaw_deg_s: float
    thrust: float


@dataclass(frozen=True, slots=True)
class AttitudeCommand:
    """``Offboard.set_attitude`` arguments: ZYX Euler angles in deg (NED -> FRD), thrust."""

    roll_deg: float
    pitch_deg: float
    yaw_deg: float
    thrust: float


def _thrust(u: float) -> float:
    return min(max(float(u), 0.0), 1.0) if math.isfinite(u) else 0.0


def mavsdk_command(tgt: AttitudeTarget) -> RateCommand | AttitudeCommand:
    """SET_ATTITUDE_TARGET fields (rad, rad/s) -> the MAVSDK call (deg, deg/s).

    Mask 128 (rates + thrust) -> `RateCommand`; mask 7 (attitude + thrust) ->
    `AttitudeCommand`. MAVSDK builds SET_ATTITUDE_TARGET from these itself (rates: mask 128,
    as ours).
    """
    if tgt.type_mask == MASK_RATES_THRUST:
        return RateCommand(
            deg_from_rad(tgt.body_roll_rate),
            deg_from_rad(tgt.body_pitch_rate),
            deg_from_rad(tgt.body_yaw_rate),
            _thrust(tgt.thrust),
        )
    if tgt.type_mask == MASK_ATTITUDE_THRUST:
        r, p, y = euler_from_quat(np.asarray(tgt.q, float))
        return AttitudeCommand(
            deg_from_rad(r), deg_from_rad(p), deg_from_rad(y), _thrust(tgt.thrust)
        )
    raise ValueError(
        f"type_mask {tgt.type_mask}: MAVSDK's offboard API takes rates + thrust (128) or "
        "attitude + thrust (7)"
    )


# -- telemetry: MAVSDK objects -> TelemetrySample ----------------------------------------------


class TelemetryAdapter:
    """MAVSDK telemetry values -> `TelemetrySample` plus the vehicle's status.

    Call the ``on_*`` methods in arrival order on one thread (the event loop). Each
    ``on_*`` that yields a sample returns it (None: nothing to fuse yet).
    """

    def __init__(self, wall: Callable[[], float] = time.monotonic) -> None:
        self.wall = wall
        self.omega_frd: np.ndarray | None = None
        self.t_att_s = -math.inf
        self.att_rx_wall = -math.inf
        self.flight_mode = "UNKNOWN"
        self.flight_mode_wall = -math.inf
        self.armed: bool | None = None
        self.landed_state = 0  # MAVSDK LandedState numbers = MAV_LANDED_STATE's
        self.health: Any = None
        self.connected: bool | None = None
        self.connected_wall = -math.inf  # when `connected` last changed
        self.status_wall = -math.inf  # when the armed state (a HEARTBEAT field) last arrived
        self.texts: deque[str] = deque(maxlen=20)
        self.texts_total = 0  # texts ever received (a mark for `texts_since`)
        self.counts: dict[str, int] = {}
        self.rejected = 0

    def _count(self, key: str) -> None:
        self.counts[key] = self.counts.get(key, 0) + 1

    @property
    def has_time(self) -> bool:
        return math.isfinite(self.t_att_s)

    def on_angular_velocity(self, av: Any) -> None:
        w = np.array([av.roll_rad_s, av.pitch_rad_s, av.yaw_rad_s], float)
        self._count("angular_velocity")
        if np.all(np.isfinite(w)):
            self.omega_frd = w

    def on_attitude(self, q: Any) -> TelemetrySample | None:
        self._count("attitude")
        quat = np.array([q.w, q.x, q.y, q.z], float)
        t = float(q.timestamp_us) * 1e-6
        if self.omega_frd is None or not (np.all(np.isfinite(quat)) and t > 0):
            self.rejected += 1
            return None
        self.t_att_s = t
        self.att_rx_wall = self.wall()
        return TelemetrySample("attitude", t, q_ned_frd=quat, omega_frd=self.omega_frd)

    def on_position_velocity(self, pv: Any) -> TelemetrySample | None:
        self._count("position")
        p, v = pv.position, pv.velocity
        pos = np.array([p.north_m, p.east_m, p.down_m], float)
        vel = np.array([v.north_m_s, v.east_m_s, v.down_m_s], float)
        if not self.has_time or not (np.all(np.isfinite(pos)) and np.all(np.isfinite(vel))):
            self.rejected += 1
            return None
        return TelemetrySample("position", self.t_att_s, pos_ned=pos, vel_ned=vel)

    def on_imu(self, imu: Any) -> TelemetrySample | None:
        self._count("imu")
        a = imu.acceleration_frd
        acc = np.array([a.forward_m_s2, a.right_m_s2, a.down_m_s2], float)
        if not self.has_time or not np.all(np.isfinite(acc)):
            return None
        return TelemetrySample("imu", self.t_att_s, accel_frd=acc)

    def on_flight_mode(self, fm: Any) -> str:
        name = px4_mode_name(fm)
        if name != self.flight_mode:
            self.flight_mode_wall = self.wall()
        self.flight_mode = name
        return name

    def on_armed(self, armed: bool) -> None:
        self.armed = bool(armed)
        self.status_wall = self.wall()
        self._count("armed")

    def on_landed_state(self, ls: Any) -> None:
        self.landed_state = int(ls)

    def on_health(self, h: Any) -> None:
        self.health = h

    def on_status_text(self, st: Any) -> str:
        kind = getattr(getattr(st, "type", None), "name", "")
        text = f"{kind.lower()}: {st.text}" if kind else str(st.text)
        self.texts.append(text)
        self.texts_total += 1
        return text

    def texts_since(self, mark: int) -> list[str]:
        """Status texts received after ``texts_total`` was ``mark`` (at most the last 20)."""
        n = min(self.texts_total - mark, len(self.texts))
        return list(self.texts)[len(self.texts) - n :] if n > 0 else []

    def on_connected(self, ok: bool) -> None:
        if self.connected != bool(ok):
            self.connected_wall = self.wall()
        self.connected = bool(ok)

    def health_missing(self) -> list[str]:
        """What keeps the vehicle from flying offboard: local position, armable."""
        h = self.health
        if h is None:
            return ["health (no SYS_STATUS yet)"]
        out = []
        if not h.is_local_position_ok:
            out.append("local position")
        if not h.is_armable:
            out.append("armable (pre-arm checks)")
        return out


# -- errors ------------------------------------------------------------------------------------

_HINTS = {
    "COMMAND_DENIED": "the autopilot refused it (ACK DENIED / TEMPORARILY_REJECTED)",
    "TIMEOUT": "no answer after MAVSDK's retries: link down or autopilot not responding",
    "NO_SYSTEM": "no autopilot connected",
    "CONNECTION_ERROR": "the connection failed",
    "BUSY": "the autopilot is busy with another command",
    "NO_SETPOINT_SET": "no setpoint was set before Offboard.start() (MAVSDK requires one)",
    "COMMAND_DENIED_NOT_LANDED": "refused: the vehicle is not landed",
    "COMMAND_DENIED_LANDED_STATE_UNKNOWN": "refused: the landed state is unknown",
    "UNSUPPORTED": "the autopilot does not support it",
    "FAILED": "the autopilot reported a failure",
    "DOES_NOT_EXIST": "no such parameter",
    "WRONG_TYPE": "the parameter has another type",
    "PARAMETER_ERROR": "a parameter of the command is invalid",
}


def describe_result(result: Any) -> str:
    """MAVSDK result enum -> ``NAME (what it usually means)``."""
    name = getattr(result, "name", str(result))
    hint = _HINTS.get(name)
    return f"{name} ({hint})" if hint else name


class MavsdkCommandError(LinkError):
    """A MAVSDK call failed. ``action``: what we asked; ``result``: MAVSDK's result name."""

    def __init__(self, action: str, result: str, detail: str, texts: list[str]) -> None:
        self.action, self.result = action, result
        tail = f"; autopilot said: {' | '.join(texts[-3:])}" if texts else ""
        super().__init__(f"{action} failed: {detail}{tail}")


# -- the link ----------------------------------------------------------------------------------


class MavsdkLink:
    """One MAVSDK connection to one autopilot (asyncio). Use from one event loop (except
    `stop_from_thread`).

    Parameters
    ----------
    heartbeat : "gcs" (MAVSDK GROUND_STATION, sysid 245 / compid 190) or "onboard"
        (COMPANION_COMPUTER).
    source_system, source_component : override MAVSDK's ids (None: MAVSDK's defaults).

    Callbacks (attributes, set before `start_telemetry`): ``on_sample`` gets each
    `TelemetrySample` (attitude, position, imu); ``on_mode`` the PX4 mode name whenever
    telemetry reports the flight mode; ``on_text`` each status text.
    """

    def __init__(
        self,
        *,
        heartbeat: str = "gcs",
        source_system: int | None = None,
        source_component: int | None = None,
        wall: Callable[[], float] = time.monotonic,
    ) -> None:
        self.heartbeat = heartbeat
        self.source_system = source_system
        self.source_component = source_component
        self.adapter = TelemetryAdapter(wall)
        self.on_sample: Callable[[TelemetrySample], None] = lambda s: None
        self.on_mode: Callable[[str], None] = lambda m: None
        self.on_text: Callable[[str], None] = lambda t: None
        self.log_lines: deque[str] = deque(maxlen=200)
        self.autopilot_name = ""
        self.setpoints_sent = 0
        self.send_errors = 0
        self._tlock = threading.Lock()
        self.blocked_reason: str | None = None
        self._mavsdk: Any = None
        self._system: Any = None
        self._tasks: list[asyncio.Task[None]] = []
        self._subs: list[tuple[Callable[[Any], None], Any]] = []
        self.telemetry: Any = None
        self.action: Any = None
        self.offboard: Any = None
        self.param: Any = None
        self._rate_cls: Any = None
        self._att_cls: Any = None

    # -- connection ---------------------------------------------------------------------------
    def _capture_log(self) -> None:
        from mavsdk.logging import LogLevel, log_subscribe

        lines = self.log_lines

        def on_log(level: Any, message: str, _file: Any, _line: int) -> bool:
            if level >= LogLevel.WARN:
                lines.append(f"mavsdk {level.name.lower()}: {message}")
            return True  # never print: the flight reports what matters

        log_subscribe(on_log)

    async def connect(self, url: str, timeout_s: float) -> str:
        """Add the connection and wait for the first autopilot. Returns its type
        (``px4``, ``ardupilot``, ``generic``, ``unknown``). Raises `LinkError`."""
        try:
            from mavsdk.asyncio import Configuration, Mavsdk
            from mavsdk.asyncio.plugins.action import ActionAsync
            from mavsdk.asyncio.plugins.offboard import OffboardAsync
            from mavsdk.asyncio.plugins.param import ParamAsync
            from mavsdk.asyncio.plugins.telemetry import TelemetryAsync
            from mavsdk.component_type import ComponentType
            from mavsdk.exceptions import MavsdkError
            from mavsdk.plugins.offboard import Attitude, AttitudeRate
        except ImportError as exc:  # pragma: no cover - depends on the install
            raise LinkError(
                "--backend mavsdk needs MAVSDK-Python 4.x (pip install 'mavsdk>=4.1'; the "
                f"gRPC 3.x API is not supported): {exc}"
            ) from exc
        self._rate_cls, self._att_cls = AttitudeRate, Attitude
        self._capture_log()
        kind = (
            ComponentType.COMPANION_COMPUTER
            if self.heartbeat == "onboard"
            else ComponentType.GROUND_STATION
        )
        config = Configuration.create_with_component_type(kind)
        if self.source_system is not None:
            config.system_id = self.source_system
        if self.source_component is not None:
            config.component_id = self.source_component
        self._mavsdk = Mavsdk(config)
        try:
            await self._mavsdk.add_any_connection(url)
        except MavsdkError as exc:
            raise LinkError(f"MAVSDK could not open {url!r}: {exc}") from exc
        system = await self._mavsdk.first_autopilot(timeout_s)
        if system is None:
            raise LinkError(
                f"no autopilot heartbeat on {url} within {timeout_s:g} s (MAVSDK listens on "
                "udpin and learns the peer from the autopilot's first packet)"
            )
        self._system = system
        self.telemetry = TelemetryAsync(system)
        self.action = ActionAsync(system)
        self.offboard = OffboardAsync(system)
        self.param = ParamAsync(system)
        ap = await system.autopilot_type()
        self.autopilot_name = getattr(ap, "name", str(ap)).lower()
        return self.autopilot_name

    async def start_telemetry(self, rates_hz: dict[str, float]) -> list[str]:
        """Request stream rates (``attitude_quaternion``, ``position_velocity_ned``, ``imu``
        ...) and start the subscriptions. Returns the rate requests that failed."""
        failed = []
        for name, hz in rates_hz.items():
            try:
                await getattr(self.telemetry, f"set_rate_{name}")(float(hz))
            except Exception as exc:
                failed.append(f"set_rate_{name}({hz:g} Hz): {exc}")
        ad = self.adapter
        tel = self.telemetry

        def sample(fn: Callable[[Any], TelemetrySample | None]) -> Callable[[Any], None]:
            def on(x: Any) -> None:
                s = fn(x)
                if s is not None:
                    self.on_sample(s)

            return on

        def mode(x: Any) -> None:
            self.on_mode(ad.on_flight_mode(x))

        def text(x: Any) -> None:
            self.on_text(ad.on_status_text(x))

        subs: list[tuple[str, Callable[[Any], None]]] = [
            ("attitude_angular_velocity_body", ad.on_angular_velocity),
            ("attitude_quaternion", sample(ad.on_attitude)),
            ("position_velocity_ned", sample(ad.on_position_velocity)),
            ("imu", sample(ad.on_imu)),
            ("flight_mode", mode),
            ("armed", ad.on_armed),
            ("landed_state", ad.on_landed_state),
            ("health", ad.on_health),
            ("status_text", text),
        ]
        sync = getattr(tel, "_plugin", None)
        if sync is not None:
            # One FIFO for every stream: MAVSDK's threads hand each value to the loop with
            # call_soon_threadsafe, so the loop sees them in arrival order (the async
            # generators have one queue per stream, and after any pause the loop would drain
            # a whole attitude backlog before the position that arrived in between).
            loop = asyncio.get_running_loop()
            for name, fn in subs:

                def cb(data: Any, _user: Any, fn: Callable[[Any], None] = fn) -> None:
                    loop.call_soon_threadsafe(fn, data)

                handle = getattr(sync, f"subscribe_{name}")(cb)
                self._subs.append((getattr(sync, f"unsubscribe_{name}"), handle))
        else:  # pragma: no cover - a MAVSDK without the blocking plugin underneath
            for name, fn in subs:
                gen = getattr(tel, f"subscribe_{name}")
                self._tasks.append(asyncio.create_task(self._pump(gen, fn)))
        self._tasks.append(
            asyncio.create_task(self._pump(self._system.is_connected_state, ad.on_connected))
        )
        return failed

    @staticmethod
    async def _pump(gen: Callable[[], Any], fn: Callable[[Any], None]) -> None:
        async for x in gen():
            fn(x)

    async def close(self) -> None:
        for unsubscribe, handle in self._subs:
            with contextlib.suppress(Exception):
                unsubscribe(handle)
        self._subs.clear()
        for t in self._tasks:
            t.cancel()
        for t in self._tasks:
            try:
                await t
            except (asyncio.CancelledError, Exception):
                pass
        self._tasks.clear()
        if self._mavsdk is not None:
            self._mavsdk.destroy()
            self._mavsdk = None
        try:
            from mavsdk.logging import log_unsubscribe

            log_unsubscribe()
        except ImportError:  # pragma: no cover
            pass

    # -- calls ----------------------------------------------------------------------------------
    async def _call(self, action: str, aw: Awaitable[Any]) -> Any:
        from mavsdk.exceptions import MavsdkError

        mark = self.adapter.texts_total
        try:
            return await aw
        except MavsdkError as exc:
            result = getattr(exc, "result", None)
            name = getattr(result, "name", type(exc).__name__)
            detail = describe_result(result) if result is not None else str(exc)
            texts = self.adapter.texts_since(mark)
            raise MavsdkCommandError(action, name, detail, texts) from exc

    async def read_param_float(self, name: str) -> float:
        return float(await self._call(f"param {name}", self.param.get_param_float(name)))

    def _value(self, cmd: RateCommand | AttitudeCommand) -> Any:
        if isinstance(cmd, RateCommand):
            return self._rate_cls(cmd.roll_deg_s, cmd.pitch_deg_s, cmd.yaw_deg_s, cmd.thrust)
        return self._att_cls(cmd.roll_deg, cmd.pitch_deg, cmd.yaw_deg, cmd.thrust)

    def _sync_offboard(self) -> Any:
        # The blocking Offboard plugin under OffboardAsync (what its methods run in the
        # executor). Used so a setpoint and the stall guard's stop() are serialised by one
        # lock across threads; None if a MAVSDK version hides it (no stall guard then).
        return getattr(self.offboard, "_plugin", None)

    def _send_blocking(self, cmd: RateCommand | AttitudeCommand) -> None:
        plugin = self._sync_offboard()
        with self._tlock:
            if self.blocked_reason is not None:
                raise MavsdkCommandError(
                    "offboard setpoint", "BLOCKED", f"refused: {self.blocked_reason}", []
                )
            if isinstance(cmd, RateCommand):
                plugin.set_attitude_rate(self._value(cmd))
            else:
                plugin.set_attitude(self._value(cmd))

    async def send(self, tgt: AttitudeTarget) -> None:
        """Send one setpoint (MAVSDK then resends it at 20 Hz until the next or stop())."""
        cmd = mavsdk_command(tgt)
        if self._sync_offboard() is not None:
            loop = asyncio.get_running_loop()
            aw: Awaitable[Any] = loop.run_in_executor(None, self._send_blocking, cmd)
        elif isinstance(cmd, RateCommand):
            aw = self.offboard.set_attitude_rate(self._value(cmd))
        else:
            aw = self.offboard.set_attitude(self._value(cmd))
        try:
            await self._call("offboard setpoint", aw)
        except MavsdkCommandError:
            self.send_errors += 1
            raise
        self.setpoints_sent += 1

    @property
    def can_stop_from_any_thread(self) -> bool:
        return self._sync_offboard() is not None

    def stop_from_thread(self, reason: str) -> None:
        """Block every further setpoint, then Offboard.stop() (blocking; any thread, also
        while the event loop is stalled). Raises `MavsdkCommandError`."""
        from mavsdk.exceptions import MavsdkError

        with self._tlock:
            self.blocked_reason = reason
        try:
            self._sync_offboard().stop()
        except MavsdkError as exc:
            result = getattr(exc, "result", None)
            name = getattr(result, "name", type(exc).__name__)
            raise MavsdkCommandError(
                "Offboard.stop (stall guard)", name, describe_result(result), []
            ) from exc

    async def start_offboard(self) -> None:
        await self._call("Offboard.start (OFFBOARD mode)", self.offboard.start())

    async def stop_offboard(self) -> None:
        await self._call("Offboard.stop (stop the stream, Hold)", self.offboard.stop())

    async def arm(self) -> None:
        await self._call("Action.arm", self.action.arm())

    async def disarm(self) -> None:
        await self._call("Action.disarm", self.action.disarm())

    async def land(self) -> None:
        await self._call("Action.land", self.action.land())

    async def hold(self) -> None:
        await self._call("Action.hold", self.action.hold())

    async def return_to_launch(self) -> None:
        await self._call("Action.return_to_launch", self.action.return_to_launch())
