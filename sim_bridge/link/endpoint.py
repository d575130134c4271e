"""The bridge's MAVLink endpoint: per-link state, inbound dispatch, streams and services.

`Endpoint` is the autopilot's MAVLink face. Each loop tick the bridge calls `Endpoint.poll`
(read every transport, frame, authenticate, address-check and dispatch each message to its
handler by id) then `Endpoint.service` (send what is due). The pieces it composes live in
their own modules: transports (`sim_bridge.link.transports`), the strict frame parser and
its drop counters (`sim_bridge.link.framing`), signing (`sim_bridge.link.signing`) and the
outbound message builders (`sim_bridge.link.outbound`); the PARAM protocol, the empty
mission and the STATUSTEXT / EVENT reports are its collaborators
(`sim_bridge.link.param_protocol`, `.mission`, `.reports`). What differs by autopilot is
its personality's (`Endpoint.personality`, `sim_bridge.personality`). Nothing a peer sends
can raise out of `poll` or change state unless it is a valid, addressed, authenticated,
in-range message; what is refused is counted by reason in `Endpoint.drops`.

Services: HEARTBEAT at 1 Hz, telemetry streams at PX4's onboard rates (per link, changeable
with SET_MESSAGE_INTERVAL; each message leaves at its own due time when the loop is paced,
see `Endpoint.service`), PX4 SITL's ground-truth stream (HIL_STATE_QUATERNION, off until
requested), commands with COMMAND_ACK addressed to the requester (PX4's duplicate
DO_SET_MODE ACK included), REQUEST_MESSAGE, PING, TIMESYNC, the PARAM protocol, an empty
mission, autopilot reports as STATUSTEXT (chunked as PX4 / ArduPilot chunk them; PX4 only
to links with a GCS or onboard-controller heartbeat) and, for PX4, EVENT /
CURRENT_EVENT_SEQUENCE (`sim_bridge.px4events`).

Conventions: times are simulated seconds since bridge boot (``t_s``); rates in Hz,
intervals in s. NED / FRD, quaternion [w, x, y, z] as MAVLink.
"""

from __future__ import annotations

import importlib
import logging
import math
import os
import struct
import time
from collections import Counter
from collections.abc import Callable
from typing import Any

os.environ["MAVLINK20"] = "1"  # must precede any pymavlink import, or it speaks MAVLink 1

import sim_bridge.link.outbound as outbound
from sim_bridge.autopilot import (
    Autopilot,
    SetpointVerdict,
)
from sim_bridge.autopilot.constants import (
    ATT_THRUST_BODY_SET,
    MAV_RESULT_ACCEPTED,
    MAV_RESULT_DENIED,
    MAV_RESULT_FAILED,
    MAV_RESULT_UNSUPPORTED,
)
from sim_bridge.link.framing import Framer, frame_msgid, frame_payload
from sim_bridge.link.ids import (
    ALTITUDE,
    ATTITUDE,
    ATTITUDE_QUATERNION,
    ATTITUDE_TARGET,
    AUTOPILOT_VERSION,
    BATTERY_STATUS,
    CMD_GET_MESSAGE_INTERVAL,
    CMD_REQUEST_AUTOPILOT_CAPABILITIES,
    CMD_REQUEST_MESSAGE,
    CMD_SET_MESSAGE_INTERVAL,
    COMMAND_INT,
    COMMAND_LONG,
    COMPID,
    EXTENDED_SYS_STATE,
    GLOBAL_POSITION_INT,
    GPS_RAW_INT,
    HEARTBEAT,
    HIGHRES_IMU,
    HOME_POSITION,
    LOCAL_POSITION_NED,
    MAV_TYPE_GCS,
    MAV_TYPE_ONBOARD_CONTROLLER,
    ODOMETRY,
    PING,
    SET_ATTITUDE_TARGET,
    SET_POSITION_TARGET_LOCAL_NED,
    SETUP_SIGNING,
    SYS_STATUS,
    SYSID,
    SYSTEM_TIME,
    TIMESYNC,
)
from sim_bridge.link.linkstate import Handler, LinkState
from sim_bridge.link.mission import MissionStub
from sim_bridge.link.outbound import TelemetrySource
from sim_bridge.link.param_protocol import ParamProtocol
from sim_bridge.link.reports import Reports
from sim_bridge.link.signing import BridgeSigning
from sim_bridge.link.transports import BridgeTransport
from sim_bridge.personality import resolve as resolve_personality

__all__ = ["DEFAULT_RATES_HZ", "GCS_RATES_HZ", "Endpoint"]

log = logging.getLogger("sim_bridge")

# PX4's onboard-link defaults (docs/protocol.md#streams), Hz. GPS_RAW_INT and SYSTEM_TIME are
# not in the table; PX4's onboard mode streams them at a low rate.
DEFAULT_RATES_HZ: dict[int, float] = {
    ATTITUDE: 100.0,
    ATTITUDE_QUATERNION: 50.0,
    HIGHRES_IMU: 50.0,
    LOCAL_POSITION_NED: 30.0,
    ODOMETRY: 30.0,
    GLOBAL_POSITION_INT: 50.0,
    ALTITUDE: 10.0,
    SYS_STATUS: 5.0,
    EXTENDED_SYS_STATE: 5.0,
    TIMESYNC: 10.0,
    BATTERY_STATUS: 0.5,
    HOME_POSITION: 0.5,
    ATTITUDE_TARGET: 10.0,
    GPS_RAW_INT: 5.0,
    SYSTEM_TIME: 1.0,
}
# Streams that exist but are off until a client asks (SET_MESSAGE_INTERVAL / REQUEST_MESSAGE)
# are the personality's (`Personality.optional_streams_hz`: PX4 SITL's ground truth).

# PX4's "normal" (GCS) mode is much lighter.
GCS_RATES_HZ: dict[int, float] = {
    ATTITUDE: 20.0,
    GLOBAL_POSITION_INT: 5.0,
    LOCAL_POSITION_NED: 1.0,
    ALTITUDE: 1.0,
    SYS_STATUS: 1.0,
    EXTENDED_SYS_STATE: 1.0,
    BATTERY_STATUS: 0.5,
    HOME_POSITION: 0.5,
    GPS_RAW_INT: 1.0,
    ATTITUDE_TARGET: 2.0,
    SYSTEM_TIME: 1.0,
}


# Kept under its old name for readers of this module.
_LinkState = LinkState


class Endpoint:
    """The autopilot's MAVLink face. Call `poll(t)` then `service(t)` once per loop tick.

    Parameters
    ----------
    autopilot : the emulated autopilot the messages act on.
    source : telemetry source (simulated time, estimate, IMU).
    links : opened links; the first is the primary (API) link.
    signing_key : 32-byte MAVLink 2 secret key, or None.
    wall : wall clock for signing timestamps (injectable for tests).
    """

    def __init__(
        self,
        autopilot: Autopilot,
        source: TelemetrySource,
        links: list[BridgeTransport],
        *,
        signing_key: bytes | None = None,
        wall: Callable[[], float] = time.time,
        start_epoch_s: float | None = None,
    ) -> None:
        self.ap = autopilot
        self.source = source
        # What differs by autopilot on the wire (dialect, signing allow-list, optional
        # streams, reports, version): its personality, named by the autopilot.
        self.personality = resolve_personality(autopilot.personality)
        self.ml = importlib.import_module(f"pymavlink.dialects.v20.{self.personality.dialect}")
        self.crc_extras = {mid: cls.crc_extra for mid, cls in self.ml.mavlink_map.items()}
        self.drops: Counter[str] = Counter()
        self.invalid_reasons: Counter[str] = Counter()
        self.stats: Counter[str] = Counter()
        self.wall = wall
        self.start_epoch_s = time.time() if start_epoch_s is None else start_epoch_s
        self.links: list[LinkState] = []
        self._decoder = self.ml.MAVLink(None, srcSystem=SYSID, srcComponent=COMPID)
        self.signing = BridgeSigning(self.personality.unsigned_allow, wall)
        self._optional = self.personality.optional_streams_hz
        for i, link in enumerate(links):
            self.add_link(link, index=i)
        if signing_key is not None:
            self.set_signing_key(signing_key)
        self._tick_cache: dict[int, Any] = {}
        self._tick_t = -1.0
        self.reports = Reports(self)
        self.param_protocol = ParamProtocol(self)
        self.mission = MissionStub(self)
        self._handlers: dict[int, Handler] = {
            HEARTBEAT: self._on_heartbeat,
            COMMAND_LONG: self._on_command_long,
            COMMAND_INT: self._on_command_int,
            SET_ATTITUDE_TARGET: self._on_set_attitude_target,
            SET_POSITION_TARGET_LOCAL_NED: self._on_set_position_target,
            PING: self._on_ping,
            TIMESYNC: self._on_timesync,
            SETUP_SIGNING: self._on_setup_signing,
            **self.param_protocol.handlers(),
            **self.mission.handlers(),
        }

    # -- links -------------------------------------------------------------------------------
    def add_link(self, link: BridgeTransport, index: int | None = None) -> None:
        mav = self.ml.MAVLink(None, srcSystem=SYSID, srcComponent=COMPID)
        st = LinkState(link, mav, Framer(self.crc_extras, self.drops))
        st.index = len(self.links) if index is None else index
        mav.signing.link_id = st.index & 0xFF
        table = GCS_RATES_HZ if link.profile == "gcs" else DEFAULT_RATES_HZ
        st.intervals = {mid: 1.0 / hz for mid, hz in table.items()}
        if self.signing.enabled:
            self.signing.apply(st.mav)
        self.links.append(st)

    def close(self) -> None:
        for st in self.links:
            try:
                st.link.close()
            except OSError:
                pass

    # -- signing -----------------------------------------------------------------------------
    def set_signing_key(self, key: bytes | None) -> None:
        """Enable MAVLink 2 signing with a 32-byte key (None or all zeros disables it)."""
        self.signing.set_key(key)
        for st in self.links:
            self.signing.apply(st.mav)

    @property
    def signing_enabled(self) -> bool:
        return self.signing.enabled

    # -- sending -----------------------------------------------------------------------------
    def _pack(self, st: LinkState, msg: Any) -> bytes:
        mav = st.mav
        self.signing.stamp_outgoing(mav)
        buf = msg.pack(mav)
        mav.seq = (mav.seq + 1) % 256
        return buf

    def send(self, st: LinkState, msg: Any) -> None:
        st.link.send(self._pack(st, msg))
        self.stats[f"tx_{msg.get_type()}"] += 1

    def broadcast(self, msg: Any) -> None:
        for st in self.links:
            if st.link.connected:
                self.send(st, msg)

    # -- receive path ------------------------------------------------------------------------
    def poll(self, t_s: float) -> int:
        """Read every link, dispatch valid messages. Returns the number accepted."""
        accepted = 0
        for st in self.links:
            try:
                chunks = st.link.recv()
            except OSError:
                continue
            for data, datagram in chunks:
                for frame in st.framer.feed(data, datagram):
                    if self._handle_frame(st, frame, t_s):
                        accepted += 1
        return accepted

    def _handle_frame(self, st: LinkState, frame: bytes, t_s: float) -> bool:
        msgid = frame_msgid(frame)
        if self.signing.enabled:
            why = self.signing.check(frame, msgid)
            if why is not None:
                self.drops[why] += 1
                return False
        try:
            # A key-less decoder: signatures were checked above (pymavlink's own check would
            # update its replay window before verifying the hash).
            msg = self._decoder.decode(bytearray(frame))
        except Exception:  # pymavlink raises MAVError, struct.error, ValueError, ...
            self.drops["malformed"] += 1
            return False
        if msg is None or msg.get_type() in ("BAD_DATA", "UNKNOWN"):
            self.drops["unknown_id" if msg is not None else "malformed"] += 1
            return False
        ts = getattr(msg, "target_system", None)
        if ts is not None and ts not in (0, SYSID):
            self.drops["wrong_target"] += 1
            return False
        tc = getattr(msg, "target_component", None)
        if tc is not None and tc not in (0, COMPID):
            self.drops["wrong_target"] += 1
            return False
        handler = self._handlers.get(msgid)
        self.stats["rx_ok"] += 1
        if handler is None:
            self.stats["rx_unhandled"] += 1
            return True
        try:
            handler(st, msg, frame)
        except Exception:  # a handler bug must not take the bridge down; count it loudly
            self.drops["handler_error"] += 1
            log.exception("handler for %s failed", msg.get_type())
            return False
        return True

    # -- handlers ------------------------------------------------------------------------------
    def _now(self) -> float:
        return self.source.now_s()

    def _on_heartbeat(self, st: LinkState, msg: Any, frame: bytes) -> None:
        if msg.type == MAV_TYPE_GCS:
            self.ap.gcs_heartbeat(self._now())
        if msg.type in (MAV_TYPE_GCS, MAV_TYPE_ONBOARD_CONTROLLER):
            st.peer_heartbeat_t = self._now()

    def _ack(self, st: LinkState, msg: Any, command: int, result: int) -> None:
        ack = self.ml.MAVLink_command_ack_message(
            command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()
        )
        self.send(st, ack)

    def _on_command_long(self, st: LinkState, msg: Any, frame: bytes) -> None:
        p = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
        self._command(st, msg, msg.command, p)

    def _on_command_int(self, st: LinkState, msg: Any, frame: bytes) -> None:
        p = (msg.param1, msg.param2, msg.param3, msg.param4, msg.x * 1e-7, msg.y * 1e-7, msg.z)
        self._command(st, msg, msg.command, p)

    def _command(self, st: LinkState, msg: Any, command: int, p: tuple[float, ...]) -> None:
        t = self._now()
        self.stats[f"cmd_{command}"] += 1
        res = self.ap.command(t, command, p)
        if res is not None:
            if res.invalid:
                self.drops["invalid_field"] += 1
                self.invalid_reasons[f"command {command}"] += 1
            self._ack(st, msg, command, res.result)
            if res.duplicate_ack and res.result == MAV_RESULT_ACCEPTED:
                self._ack(st, msg, command, res.result)
            if res.text:
                log.info("command %d -> %d: %s", command, res.result, res.text)
            self.reports.flush()
            return
        if command == CMD_SET_MESSAGE_INTERVAL:
            self._ack(st, msg, command, self._set_interval(st, p[0], p[1]))
        elif command == CMD_GET_MESSAGE_INTERVAL:
            # MESSAGE_INTERVAL carries the id in 16 bits: anything else cannot be answered.
            if not (math.isfinite(p[0]) and 0 <= p[0] <= 0xFFFF):
                self.drops["invalid_field"] += 1
                self._ack(st, msg, command, MAV_RESULT_DENIED)
                return
            mid = int(p[0])
            self._ack(st, msg, command, MAV_RESULT_ACCEPTED)
            iv = st.intervals.get(mid)
            us = -1 if iv is None else int(iv * 1e6)
            self.send(st, self.ml.MAVLink_message_interval_message(mid, us))
        elif command in (CMD_REQUEST_MESSAGE, CMD_REQUEST_AUTOPILOT_CAPABILITIES):
            mid = AUTOPILOT_VERSION if command == CMD_REQUEST_AUTOPILOT_CAPABILITIES else p[0]
            if not (isinstance(mid, int) or math.isfinite(mid)) or not 0 <= mid < 1 << 24:
                self.drops["invalid_field"] += 1
                self._ack(st, msg, command, MAV_RESULT_DENIED)
                return
            mid = int(mid)
            out = self._build_requested(mid, t)
            if out is None:
                # A message we can send but have no data for yet (home not set, no position
                # estimate): FAILED; one we never send: UNSUPPORTED.
                known = mid in DEFAULT_RATES_HZ or mid in self._optional
                result = MAV_RESULT_FAILED if known else MAV_RESULT_UNSUPPORTED
                self._ack(st, msg, command, result)
                return
            self._ack(st, msg, command, MAV_RESULT_ACCEPTED)
            for m in out:
                self.send(st, m)
        else:
            # Unknown commands get an answer, never silence.
            self._ack(st, msg, command, MAV_RESULT_UNSUPPORTED)

    def _set_interval(self, st: LinkState, p1: float, p2: float) -> int:
        if not (math.isfinite(p1) and math.isfinite(p2)) or not 0 <= p1 < 1 << 24:
            self.drops["invalid_field"] += 1
            return MAV_RESULT_DENIED
        mid = int(p1)
        if mid not in DEFAULT_RATES_HZ and mid != HEARTBEAT and mid not in self._optional:
            return MAV_RESULT_DENIED
        if mid == HEARTBEAT:
            return MAV_RESULT_ACCEPTED  # PX4 keeps the heartbeat at 1 Hz
        if p2 == -1:
            st.intervals.pop(mid, None)
        elif p2 == 0:
            table = GCS_RATES_HZ if st.link.profile == "gcs" else DEFAULT_RATES_HZ
            hz = table.get(mid, self._optional.get(mid))
            if hz:
                st.intervals[mid] = 1.0 / hz
            else:
                st.intervals.pop(mid, None)
        elif p2 > 0:
            st.intervals[mid] = max(p2 * 1e-6, 0.001)
            st.next_due[mid] = self._now()
        else:
            self.drops["invalid_field"] += 1
            return MAV_RESULT_DENIED
        return MAV_RESULT_ACCEPTED

    def _on_set_attitude_target(self, st: LinkState, msg: Any, frame: bytes) -> None:
        payload = frame_payload(frame)
        thrust_body = None
        if len(payload) > 39:
            ext = (payload[39:51] + bytes(12))[:12]
            thrust_body = struct.unpack("<fff", ext)
        elif msg.type_mask & ATT_THRUST_BODY_SET:
            thrust_body = (0.0, 0.0, 0.0)
        verdict, why = self.ap.set_attitude_target(
            self._now(),
            msg.type_mask,
            tuple(msg.q),
            (msg.body_roll_rate, msg.body_pitch_rate, msg.body_yaw_rate),
            msg.thrust,
            thrust_body,
        )
        self._count_verdict(verdict, why, "SET_ATTITUDE_TARGET")

    def _on_set_position_target(self, st: LinkState, msg: Any, frame: bytes) -> None:
        verdict, why = self.ap.set_position_target_local_ned(
            self._now(),
            msg.type_mask,
            msg.coordinate_frame,
            (msg.x, msg.y, msg.z),
            (msg.vx, msg.vy, msg.vz),
            (msg.afx, msg.afy, msg.afz),
            msg.yaw,
            msg.yaw_rate,
        )
        self._count_verdict(verdict, why, "SET_POSITION_TARGET_LOCAL_NED")

    def _count_verdict(self, verdict: SetpointVerdict, why: str, kind: str) -> None:
        if verdict == SetpointVerdict.INVALID:
            self.drops["invalid_field"] += 1
            self.invalid_reasons[f"{kind}: {why}"] += 1
        elif verdict == SetpointVerdict.IGNORED:
            self.stats[f"ignored {kind}: {why}"] += 1
        else:
            self.stats[f"accepted {kind}"] += 1

    def _on_ping(self, st: LinkState, msg: Any, frame: bytes) -> None:
        if msg.target_system == 0 and msg.target_component == 0:
            self.send(
                st,
                self.ml.MAVLink_ping_message(
                    msg.time_usec, msg.seq, msg.get_srcSystem(), msg.get_srcComponent()
                ),
            )

    def _on_timesync(self, st: LinkState, msg: Any, frame: bytes) -> None:
        if msg.tc1 == 0:
            now_ns = int(self._now() * 1e9)
            self.send(st, self.ml.MAVLink_timesync_message(now_ns, msg.ts1))

    def _on_setup_signing(self, st: LinkState, msg: Any, frame: bytes) -> None:
        if self.ap.armed:
            self.stats["setup_signing_refused_armed"] += 1
            return
        key = bytes(msg.secret_key)
        self.set_signing_key(key if any(key) else None)
        log.warning("signing key %s via SETUP_SIGNING", "set" if any(key) else "cleared")

    # -- telemetry -----------------------------------------------------------------------------
    def service(self, t_s: float, wait_until: Callable[[float], None] | None = None) -> None:
        """Send what is due at ``t_s``: events, heartbeats, streams.

        ``wait_until(t_due)``, when given, blocks until a message's own due time (simulated
        seconds, at most one control step before ``t_s``) has come on the wall clock: the
        real-time loop steps the simulation on its grid (250 Hz) but each stream leaves at
        its nominal spacing (a 100 Hz stream every 10 ms, not 8 / 12 ms), carrying the newest
        estimate, as PX4's stream scheduler sends the latest sample when a stream is due.
        """
        self.reports.flush()
        self._tick_cache = {}
        due_now: list[tuple[float, int, int]] = []  # (due, link index, msg id; -1 heartbeat)
        for i, st in enumerate(self.links):
            if not st.link.connected:
                continue
            if t_s >= st.next_heartbeat:
                due_now.append((st.next_heartbeat, i, -1))
            for mid in st.intervals:
                due = st.next_due.get(mid, 0.0)
                if t_s + 1e-9 >= due:
                    due_now.append((due, i, mid))
        if not due_now:
            return
        if wait_until is not None and len(due_now) > 1:
            due_now.sort()
        for due, i, mid in due_now:
            st = self.links[i]
            if wait_until is not None:
                wait_until(due)
            if mid < 0:
                self.send(st, outbound.heartbeat(self, t_s))
                self.reports.after_heartbeat(st)
                st.next_heartbeat = max(st.next_heartbeat + 1.0, t_s - 0.5)
                continue
            iv = st.intervals[mid]
            msg = self._tick_cache.get(mid)
            if msg is None:
                msg = outbound.build_stream(self, mid, t_s)
                if msg is None:
                    st.next_due[mid] = t_s + iv
                    continue
                self._tick_cache[mid] = msg
            self.send(st, msg)
            # Keep the phase (no drift) but never queue a burst after a stall.
            nd = due + iv
            st.next_due[mid] = nd if nd > t_s else t_s + iv

    def build_stream(self, mid: int, t: float) -> Any:
        """The message stream ``mid`` would carry at ``t`` (None: none, or no data yet)."""
        return outbound.build_stream(self, mid, t)

    def _build_requested(self, mid: int, t: float) -> list[Any] | None:
        builder = outbound.REQUEST_ONLY_BUILDERS.get(mid)
        if builder is not None:
            m = builder(self, t)
            return None if m is None else [m]
        if mid in DEFAULT_RATES_HZ or mid in self._optional:
            m = outbound.build_stream(self, mid, t)
            return None if m is None else [m]
        return None
