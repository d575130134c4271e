"""MAVLink endpoint of the bundled SITL: links, framing, signing, dispatch and telemetry.

Owns everything that touches bytes and sockets:

- connection strings in both grammars (pymavlink ``udpin:0.0.0.0:14540`` /
  ``tcpin:...`` / ``/dev/ttyUSB0,57600`` and MAVSDK ``udpin://`` / ``udpout://`` /
  ``tcpin://`` / ``tcpout://`` / ``serial:///dev/ttyACM0:57600`` / legacy ``udp://:14540``),
  parsed by `parse_connection` into a `LinkSpec`;
- links (`UdpLink`, `TcpServerLink`, `TcpClientLink`, `SerialLink`), non-blocking, polled
  from the bridge loop. The default layout is PX4 SITL's: the onboard/API link listens on
  UDP 14580 and speaks first to 127.0.0.1:14540; the GCS link 18570 -> 14550. A UDP link
  latches onto the first peer that sends to it (PX4's behaviour);
- a strict frame parser: bytes that are not a valid frame are dropped and *counted* by
  reason (`Endpoint.drops`: bad_prefix, truncated, bad_incompat_flags, unknown_id, bad_crc,
  malformed, unsigned, bad_signature, replay, wrong_target, invalid_field). Nothing a peer
  sends can raise out of `Endpoint.poll` or change state unless it is a valid, addressed,
  authenticated, in-range message;
- MAVLink 2 signing (`set_signing_key`): once a key is set, unsigned messages other than the
  personality's allow-list (PX4: HEARTBEAT, RADIO_STATUS, ADSB_VEHICLE, COLLISION) are
  rejected, signatures are checked before timestamps are trusted (a forged packet cannot
  poison the replay window), and timestamps must increase per (link id, sysid, compid);
- the protocol services: HEARTBEAT at 1 Hz, telemetry streams at PX4's onboard rates (per
  link, changeable with SET_MESSAGE_INTERVAL; each message leaves at its own due time when
  the loop is paced, see `Endpoint.service`), PX4 SITL's ground-truth stream
  (HIL_STATE_QUATERNION, off until requested), commands with COMMAND_ACK addressed to the
  requester (PX4's duplicate DO_SET_MODE ACK included), REQUEST_MESSAGE, PING, TIMESYNC,
  the PARAM protocol, an empty mission, autopilot reports as STATUSTEXT (chunked as PX4 /
  ArduPilot chunk them; PX4 only to links with a GCS or onboard-controller heartbeat) and,
  for PX4, EVENT / CURRENT_EVENT_SEQUENCE (`sim_bridge.px4events`).

pymavlink's common dialect predates SET_ATTITUDE_TARGET.thrust_body (no dialect shipped with
pymavlink 2.4.50 has it). The extension is read from the raw payload (bytes 39..50, zero
filled when MAVLink 2 truncation removed them) and `encode_set_attitude_target` builds a
frame with it for clients.

Conventions: times on the wire are simulated time (``time_boot_ms``, ``time_usec`` since
bridge boot; SYSTEM_TIME's unix time is the bridge's start epoch plus simulated time).
NED / FRD, quaternion [w, x, y, z] as MAVLink.
"""

from __future__ import annotations

import errno
import hashlib
import logging
import math
import os
import socket
import struct
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

os.environ["MAVLINK20"] = "1"  # must precede any pymavlink import, or it speaks MAVLink 1

from pymavlink.dialects.v20 import ardupilotmega as _apm
from pymavlink.dialects.v20 import common as _common
from pymavlink.generator.mavcrc import x25crc

from hmmpc_common.errors import ConfigError
from hmmpc_common.quat import euler_from_quat, rot_from_quat, yaw_from_quat
from hmmpc_common.signing import parse_signing_key
from sim_bridge import autopilot as ap_mod
from sim_bridge.autopilot import Autopilot, SetpointVerdict
from sim_bridge.px4events import (
    CurrentEventSequenceMessage,
    EventMessage,
    px4_event_id,
    statustext_chunks,
)

__all__ = [
    "DEFAULT_RATES_HZ",
    "Endpoint",
    "LinkSpec",
    "TelemetrySource",
    "encode_set_attitude_target",
    "parse_connection",
]

log = logging.getLogger("sim_bridge")

SYSID = 1
COMPID = 1

# Message ids
HEARTBEAT, SYS_STATUS, SYSTEM_TIME, PING = 0, 1, 2, 4
PARAM_REQUEST_READ, PARAM_REQUEST_LIST, PARAM_VALUE, PARAM_SET = 20, 21, 22, 23
GPS_RAW_INT, ATTITUDE, ATTITUDE_QUATERNION, LOCAL_POSITION_NED = 24, 30, 31, 32
GLOBAL_POSITION_INT = 33
MISSION_REQUEST_LIST, MISSION_COUNT, MISSION_CLEAR_ALL, MISSION_ACK = 43, 44, 45, 47
COMMAND_INT, COMMAND_LONG, COMMAND_ACK = 75, 76, 77
SET_ATTITUDE_TARGET, ATTITUDE_TARGET = 82, 83
SET_POSITION_TARGET_LOCAL_NED = 84
HIGHRES_IMU, TIMESYNC = 105, 111
HIL_STATE_QUATERNION = 115
RADIO_STATUS = 109
AUTOPILOT_VERSION = 148
BATTERY_STATUS = 147
ALTITUDE = 141
EXTENDED_SYS_STATE = 245
ADSB_VEHICLE, COLLISION = 246, 247
HOME_POSITION = 242
MESSAGE_INTERVAL = 244
STATUSTEXT = 253
SETUP_SIGNING = 256
ODOMETRY = 331
RADIO = 166

CMD_GET_MESSAGE_INTERVAL = 510
CMD_SET_MESSAGE_INTERVAL = 511
CMD_REQUEST_MESSAGE = 512
CMD_REQUEST_AUTOPILOT_CAPABILITIES = 520

MAV_TYPE_GCS = 6
MAV_TYPE_ONBOARD_CONTROLLER = 18
# PX4's mavlink module sends STATUSTEXT on a link only while a GCS or an onboard controller
# heartbeats on it (is_gcs_connected / is_onboard_controller_connected); this bounds "while".
_PEER_HEARTBEAT_TIMEOUT_S = 5.0
# events::initial_event_sequence: PX4 starts high so the 16-bit sequence wraps early.
_PX4_FIRST_EVENT_SEQUENCE = 65535 - 10

# PX4's onboard-link defaults (MAVLINK.md), Hz. GPS_RAW_INT and SYSTEM_TIME are not in the
# table; PX4's onboard mode streams them at a low rate.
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
# Streams that exist but are off until a client asks (SET_MESSAGE_INTERVAL / REQUEST_MESSAGE),
# per personality, with the rate a "default" (param2 = 0) interval request selects (None:
# stays off). PX4 SITL's GROUND_TRUTH stream: HIL_STATE_QUATERNION with the simulator's
# true state. ArduPilot SITL has no such stream (its truth is SIMSTATE): not emulated.
OPTIONAL_STREAMS_HZ: dict[str, dict[int, float | None]] = {
    "px4": {HIL_STATE_QUATERNION: None},
    "ardupilot": {},
}
_G0 = 9.80665  # standard gravity, m/s^2 (1 m/s^2 = 1000 / g0 mG)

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

# Unsigned messages accepted once signing is on.
_UNSIGNED_ALLOW = {
    "px4": frozenset({HEARTBEAT, RADIO_STATUS, ADSB_VEHICLE, COLLISION}),
    "ardupilot": frozenset({RADIO_STATUS, RADIO}),
}
_SIGNING_EPOCH = 1420070400  # 2015-01-01T00:00:00Z
_SIGNING_NEW_STREAM_MAX_AGE = 60 * 100_000  # 1 min in 10 us units

# SITL home (PX4 default: Zurich).
HOME_LAT_DEG = 47.397742
HOME_LON_DEG = 8.545594
HOME_ALT_M = 488.0
_R_EARTH = 6378137.0

_MAX_FRAMES_PER_POLL = 2000  # per link and tick: a flood cannot starve the physics


# --------------------------------------------------------------------------------------------
# connection strings
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class LinkSpec:
    """A parsed connection: ``kind`` in udpin | udpout | tcpin | tcpout | serial."""

    kind: str
    host: str = ""
    port: int = 0
    device: str = ""
    baud: int = 0

    def as_pymavlink(self) -> str:
        if self.kind == "serial":
            return f"{self.device},{self.baud}"
        if self.kind == "tcpout":
            return f"tcp:{self.host}:{self.port}"
        return f"{self.kind}:{self.host}:{self.port}"

    def as_mavsdk(self) -> str:
        if self.kind == "serial":
            return f"serial://{self.device}:{self.baud}"
        return f"{self.kind}://{self.host}:{self.port}"


def _port(text: str, conn: str) -> int:
    try:
        port = int(text)
    except ValueError:
        raise ConfigError(f"connection {conn!r}: port {text!r} is not an integer") from None
    if not 0 < port < 65536:
        raise ConfigError(f"connection {conn!r}: port {port} out of range 1..65535")
    return port


def parse_connection(conn: str, default_host: str = "127.0.0.1") -> LinkSpec:
    """Parse a pymavlink or MAVSDK connection string (both grammars, see module doc)."""
    s = conn.strip()
    if "://" in s:
        scheme, rest = s.split("://", 1)
        scheme = scheme.lower()
        if scheme == "serial":
            dev, _, baud = rest.rpartition(":")
            if not dev or not baud.isdigit():
                raise ConfigError(f"connection {conn!r}: serial needs serial:///dev/X:BAUD")
            return LinkSpec("serial", device=dev, baud=int(baud))
        legacy = {"udp": "udpin", "tcp": "tcpout"}
        kind = legacy.get(scheme, scheme)
        if kind not in ("udpin", "udpout", "tcpin", "tcpout"):
            raise ConfigError(f"connection {conn!r}: unknown scheme {scheme!r}")
        host, _, port = rest.rpartition(":")
        if not port:
            raise ConfigError(f"connection {conn!r}: missing port")
        return LinkSpec(kind, host or default_host, _port(port, conn))
    if s.startswith("/") or s.upper().startswith("COM"):
        dev, _, baud = s.replace(":", ",").partition(",")
        baud = baud.replace("baud=", "")
        return LinkSpec("serial", device=dev, baud=int(baud) if baud.isdigit() else 57600)
    parts = s.split(":")
    if len(parts) == 3:
        kind = {"udp": "udpin", "tcp": "tcpout"}.get(parts[0].lower(), parts[0].lower())
        if kind not in ("udpin", "udpout", "tcpin", "tcpout"):
            raise ConfigError(f"connection {conn!r}: unknown kind {parts[0]!r}")
        return LinkSpec(kind, parts[1] or default_host, _port(parts[2], conn))
    raise ConfigError(
        f"connection {conn!r}: expected e.g. udpin:127.0.0.1:14540, udpin://:14540, "
        "tcpin:127.0.0.1:5760 or serial:///dev/ttyACM0:57600"
    )


# --------------------------------------------------------------------------------------------
# links
# --------------------------------------------------------------------------------------------


class Link:
    """A transport. `recv` returns (chunk, is_datagram) pairs; `send` never raises."""

    name: str = "link"
    profile: str = "onboard"  # which default stream table applies

    def fileno(self) -> int:
        raise NotImplementedError

    def recv(self) -> list[tuple[bytes, bool]]:
        raise NotImplementedError

    def send(self, data: bytes) -> None:
        raise NotImplementedError

    @property
    def connected(self) -> bool:
        return True

    def close(self) -> None:
        raise NotImplementedError


class UdpLink(Link):
    """UDP socket bound to ``bind``; sends to ``remote`` until a peer latches it.

    ``latch="first"``: the first peer that sends becomes the destination for good (PX4);
    ``"last"``: follow the latest sender.
    """

    def __init__(
        self,
        bind: tuple[str, int],
        remote: tuple[str, int] | None,
        *,
        name: str = "udp",
        profile: str = "onboard",
        latch: str = "first",
    ) -> None:
        self.name = name
        self.profile = profile
        self.latch = latch
        self.remote = remote
        self._latched = False
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        # No SO_REUSEADDR: on UDP it lets a second bridge bind the same port silently (the
        # kernel then splits the client's datagrams between them). A busy port must fail.
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 21)
        self.sock.bind(bind)
        self.sock.setblocking(False)
        self.local = self.sock.getsockname()
        self.send_errors = 0

    def fileno(self) -> int:
        return self.sock.fileno()

    def recv(self) -> list[tuple[bytes, bool]]:
        out: list[tuple[bytes, bool]] = []
        for _ in range(_MAX_FRAMES_PER_POLL):
            try:
                data, addr = self.sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                # ICMP port unreachable from an earlier sendto surfaces here on Linux.
                continue
            if self.latch == "last" or not self._latched:
                self.remote = (addr[0], addr[1])
                self._latched = True
            out.append((data, True))
        return out

    def send(self, data: bytes) -> None:
        if self.remote is None:
            return
        try:
            self.sock.sendto(data, self.remote)
        except OSError:
            self.send_errors += 1

    @property
    def connected(self) -> bool:
        return self.remote is not None

    def close(self) -> None:
        self.sock.close()


class _StreamSock(Link):
    def __init__(self) -> None:
        self.conn: socket.socket | None = None
        self.send_errors = 0
        self._out = bytearray()

    def _recv_conn(self) -> list[tuple[bytes, bool]]:
        out: list[tuple[bytes, bool]] = []
        if self.conn is None:
            return out
        self.flush()
        for _ in range(64):
            try:
                data = self.conn.recv(65536)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                self._drop_conn()
                break
            if not data:
                self._drop_conn()
                break
            out.append((data, False))
        return out

    def _drop_conn(self) -> None:
        self._out.clear()
        if self.conn is not None:
            try:
                self.conn.close()
            except OSError:
                pass
        self.conn = None

    _OUT_CAP = 1 << 20

    def send(self, data: bytes) -> None:
        if self.conn is None:
            return
        if len(self._out) + len(data) > self._OUT_CAP:
            # Slow reader: drop whole frames (never partial ones) rather than block physics.
            self.send_errors += 1
        else:
            self._out.extend(data)
        self.flush()

    def flush(self) -> None:
        if self.conn is None or not self._out:
            return
        try:
            n = self.conn.send(self._out)
        except BlockingIOError:
            return
        except OSError:
            self._drop_conn()
            return
        del self._out[:n]

    @property
    def connected(self) -> bool:
        return self.conn is not None


class TcpServerLink(_StreamSock):
    """TCP server (ArduPilot SITL's 5760). One client at a time; a new one replaces it."""

    def __init__(self, bind: tuple[str, int], *, name: str = "tcp", profile: str = "onboard"):
        super().__init__()
        self.name = name
        self.profile = profile
        self.server = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.server.bind(bind)
        self.server.listen(2)
        self.server.setblocking(False)
        self.local = self.server.getsockname()
        self.new_connection = False

    def fileno(self) -> int:
        return self.server.fileno()

    def recv(self) -> list[tuple[bytes, bool]]:
        try:
            conn, _ = self.server.accept()
        except (BlockingIOError, InterruptedError):
            pass
        except OSError:
            pass
        else:
            self._drop_conn()
            conn.setblocking(False)
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            self.conn = conn
            self.new_connection = True
        return self._recv_conn()

    def close(self) -> None:
        self._drop_conn()
        self.server.close()


class TcpClientLink(_StreamSock):
    """TCP client (``tcpout``): connects, reconnects every second when refused."""

    def __init__(self, remote: tuple[str, int], *, name: str = "tcpout", profile: str = "onboard"):
        super().__init__()
        self.name = name
        self.profile = profile
        self.remote = remote
        self._next_try = 0.0

    def fileno(self) -> int:
        return self.conn.fileno() if self.conn else -1

    def recv(self) -> list[tuple[bytes, bool]]:
        if self.conn is None and time.monotonic() >= self._next_try:
            self._next_try = time.monotonic() + 1.0
            try:
                c = socket.create_connection(self.remote, timeout=0.2)
                c.setblocking(False)
                self.conn = c
            except OSError:
                return []
        return self._recv_conn()

    def close(self) -> None:
        self._drop_conn()


class SerialLink(Link):
    """Serial device (termios raw mode), for a real radio or a pty in tests."""

    def __init__(self, device: str, baud: int, *, name: str = "serial", profile: str = "onboard"):
        import termios
        import tty

        self.name = name
        self.profile = profile
        self.fd = os.open(device, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        tty.setraw(self.fd)
        attrs = termios.tcgetattr(self.fd)
        speed = getattr(termios, f"B{baud}", None)
        if speed is None:
            os.close(self.fd)
            raise ConfigError(f"serial baud {baud}: not a standard rate")
        attrs[4] = attrs[5] = speed
        termios.tcsetattr(self.fd, termios.TCSANOW, attrs)

    def fileno(self) -> int:
        return self.fd

    def recv(self) -> list[tuple[bytes, bool]]:
        out: list[tuple[bytes, bool]] = []
        for _ in range(64):
            try:
                data = os.read(self.fd, 4096)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                break
            if not data:
                break
            out.append((data, False))
        return out

    def send(self, data: bytes) -> None:
        try:
            os.write(self.fd, data)
        except OSError:
            pass

    def close(self) -> None:
        os.close(self.fd)


def open_link(spec: LinkSpec, *, name: str, profile: str = "onboard") -> Link:
    """Create the bridge-side link for a connection string's `LinkSpec`.

    From the autopilot's side ``udpin`` listens (learns its peer), ``udpout`` speaks first
    to host:port from an ephemeral port, ``tcpin`` serves, ``tcpout`` connects.
    """
    if spec.kind == "udpin":
        return UdpLink((spec.host, spec.port), None, name=name, profile=profile)
    if spec.kind == "udpout":
        return UdpLink(("127.0.0.1", 0), (spec.host, spec.port), name=name, profile=profile)
    if spec.kind == "tcpin":
        return TcpServerLink((spec.host, spec.port), name=name, profile=profile)
    if spec.kind == "tcpout":
        return TcpClientLink((spec.host, spec.port), name=name, profile=profile)
    return SerialLink(spec.device, spec.baud, name=name, profile=profile)


# --------------------------------------------------------------------------------------------
# framing
# --------------------------------------------------------------------------------------------


class _Framer:
    """Splits a byte stream / datagram into candidate frames; counts what is not one."""

    def __init__(self, crc_extras: dict[int, int], drops: Counter[str]) -> None:
        self.crc_extras = crc_extras
        self.drops = drops
        self.buf = bytearray()

    def feed(self, data: bytes, datagram: bool) -> list[bytes]:
        if datagram:
            buf = bytearray(data)
        else:
            self.buf.extend(data)
            buf = self.buf
        frames: list[bytes] = []
        i = 0
        n = len(buf)
        in_garbage = False
        while i < n:
            b = buf[i]
            if b != 0xFD and b != 0xFE:
                if not in_garbage:
                    self.drops["bad_prefix"] += 1
                    in_garbage = True
                i += 1
                continue
            in_garbage = False
            if b == 0xFD:
                if n - i < 10:
                    break
                plen = buf[i + 1]
                incompat = buf[i + 2]
                if incompat & ~0x01:
                    self.drops["bad_incompat_flags"] += 1
                    i += 1
                    continue
                total = 12 + plen + (13 if incompat & 0x01 else 0)
                msgid = buf[i + 7] | (buf[i + 8] << 8) | (buf[i + 9] << 16)
                hdr = 10
            else:
                if n - i < 6:
                    break
                plen = buf[i + 1]
                total = 8 + plen
                msgid = buf[i + 5]
                hdr = 6
            if n - i < total:
                break
            extra = self.crc_extras.get(msgid)
            if extra is None:
                # Cannot verify the CRC of an id we do not know: skip the claimed frame.
                self.drops["unknown_id"] += 1
                i += total
                continue
            crc = x25crc(buf[i + 1 : i + hdr + plen])
            crc.accumulate(bytes((extra,)))
            got = buf[i + hdr + plen] | (buf[i + hdr + plen + 1] << 8)
            if crc.crc != got:
                self.drops["bad_crc"] += 1
                i += 1  # resync on the next marker byte
                continue
            frames.append(bytes(buf[i : i + total]))
            i += total
        if datagram:
            if i < n:
                self.drops["truncated"] += 1
        else:
            del self.buf[:i]
            if len(self.buf) > 1 << 16:
                # A peer that never completes a frame must not grow memory without bound.
                self.drops["truncated"] += 1
                self.buf.clear()
        return frames


def _frame_src(frame: bytes) -> tuple[int, int]:
    if frame[0] == 0xFD:
        return frame[5], frame[6]
    return frame[3], frame[4]


def _payload(frame: bytes) -> bytes:
    if frame[0] == 0xFD:
        signed = frame[2] & 0x01
        return frame[10 : len(frame) - 2 - (13 if signed else 0)]
    return frame[6:-2]


def load_signing_key(text: str) -> bytes:
    """The key for ``sim-bridge run --signing-key`` (`hmmpc_common.signing`: the same parser
    as ``hmmpc fly``'s)."""
    return parse_signing_key(text)


def signing_timestamp_now(wall: float | None = None) -> int:
    """MAVLink signing timestamp (10 us units since 2015-01-01) for the wall clock."""
    return int(((time.time() if wall is None else wall) - _SIGNING_EPOCH) * 100_000)


def encode_set_attitude_target(
    mav: Any,
    time_boot_ms: int,
    target_system: int,
    target_component: int,
    type_mask: int,
    q: tuple[float, float, float, float],
    body_rates: tuple[float, float, float],
    thrust: float,
    thrust_body: tuple[float, float, float] | None = None,
) -> bytes:
    """A SET_ATTITUDE_TARGET frame, with the thrust_body extension pymavlink lacks.

    ``mav`` is a pymavlink MAVLink object (its sysid, compid, seq and signing are used).
    """
    payload = struct.pack(
        "<IffffffffBBB",
        time_boot_ms,
        *q,
        *body_rates,
        thrust,
        target_system,
        target_component,
        type_mask,
    )
    if thrust_body is not None:
        payload += struct.pack("<fff", *thrust_body)
    plen = len(payload)
    while plen > 1 and payload[plen - 1] == 0:
        plen -= 1
    payload = payload[:plen]
    signing = mav.signing.sign_outgoing and mav.signing.secret_key is not None
    hdr = struct.pack(
        "<BBBBBBBHB",
        0xFD,
        plen,
        0x01 if signing else 0,
        0,
        mav.seq,
        mav.srcSystem,
        mav.srcComponent,
        SET_ATTITUDE_TARGET & 0xFFFF,
        SET_ATTITUDE_TARGET >> 16,
    )
    mav.seq = (mav.seq + 1) % 256
    body = hdr + payload
    crc = x25crc(body[1:])
    crc.accumulate(bytes((_common.MAVLink_set_attitude_target_message.crc_extra,)))
    frame = body + struct.pack("<H", crc.crc)
    if signing:
        frame += struct.pack("<BQ", mav.signing.link_id, mav.signing.timestamp)[:7]
        sig = hashlib.sha256(mav.signing.secret_key + frame).digest()[:6]
        frame += sig
        mav.signing.timestamp += 1
    return frame


# --------------------------------------------------------------------------------------------
# telemetry source
# --------------------------------------------------------------------------------------------


class TelemetrySource:
    """What the endpoint reads to build telemetry (implemented by the bridge's sim core)."""

    def now_s(self) -> float:
        raise NotImplementedError

    def estimate(self) -> Any:
        raise NotImplementedError

    def imu(self) -> Any:
        raise NotImplementedError

    def truth(self) -> Any:
        """The true state (`sim_bridge.sensors.GroundTruth`), or None if not simulated."""
        return None


@dataclass
class _LinkState:
    link: Link
    mav: Any
    framer: _Framer
    intervals: dict[int, float] = field(default_factory=dict)  # msg id -> interval s
    next_due: dict[int, float] = field(default_factory=dict)
    next_heartbeat: float = 0.0
    index: int = 0
    statustext_id: int = 0
    peer_heartbeat_t: float = -math.inf  # last GCS / onboard-controller HEARTBEAT (sim s)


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
        links: list[Link],
        *,
        signing_key: bytes | None = None,
        wall: Callable[[], float] = time.time,
        start_epoch_s: float | None = None,
    ) -> None:
        self.ap = autopilot
        self.source = source
        self.ml = _apm if autopilot.personality == "ardupilot" else _common
        self.crc_extras = {mid: cls.crc_extra for mid, cls in self.ml.mavlink_map.items()}
        self.drops: Counter[str] = Counter()
        self.invalid_reasons: Counter[str] = Counter()
        self.stats: Counter[str] = Counter()
        self.wall = wall
        self.start_epoch_s = time.time() if start_epoch_s is None else start_epoch_s
        self.links: list[_LinkState] = []
        self._decoder = self.ml.MAVLink(None, srcSystem=SYSID, srcComponent=COMPID)
        self._signing_key: bytes | None = None
        self._sign_streams: dict[tuple[int, int, int], int] = {}
        self._sign_ts = 0
        self._unsigned_allow = _UNSIGNED_ALLOW.get(autopilot.personality, frozenset())
        self._optional = OPTIONAL_STREAMS_HZ.get(autopilot.personality, {})
        for i, link in enumerate(links):
            self.add_link(link, index=i)
        if signing_key is not None:
            self.set_signing_key(signing_key)
        self._tick_cache: dict[int, Any] = {}
        self._tick_t = -1.0
        self._px4 = autopilot.personality == "px4"
        self._event_seq = _PX4_FIRST_EVENT_SEQUENCE - 1  # last sequence sent
        self._handlers: dict[int, Callable[[_LinkState, Any, bytes], None]] = {
            HEARTBEAT: self._on_heartbeat,
            COMMAND_LONG: self._on_command_long,
            COMMAND_INT: self._on_command_int,
            SET_ATTITUDE_TARGET: self._on_set_attitude_target,
            SET_POSITION_TARGET_LOCAL_NED: self._on_set_position_target,
            PARAM_REQUEST_LIST: self._on_param_request_list,
            PARAM_REQUEST_READ: self._on_param_request_read,
            PARAM_SET: self._on_param_set,
            MISSION_REQUEST_LIST: self._on_mission_request_list,
            MISSION_CLEAR_ALL: self._on_mission_clear_all,
            MISSION_COUNT: self._on_mission_count,
            PING: self._on_ping,
            TIMESYNC: self._on_timesync,
            SETUP_SIGNING: self._on_setup_signing,
        }

    # -- links -------------------------------------------------------------------------------
    def add_link(self, link: Link, index: int | None = None) -> None:
        mav = self.ml.MAVLink(None, srcSystem=SYSID, srcComponent=COMPID)
        st = _LinkState(link, mav, _Framer(self.crc_extras, self.drops))
        st.index = len(self.links) if index is None else index
        mav.signing.link_id = st.index & 0xFF
        table = GCS_RATES_HZ if link.profile == "gcs" else DEFAULT_RATES_HZ
        st.intervals = {mid: 1.0 / hz for mid, hz in table.items()}
        if self._signing_key is not None:
            self._apply_signing(st)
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
        if key is not None and len(key) != 32:
            raise ConfigError(f"signing key: expected 32 bytes, got {len(key)}")
        if key is not None and not any(key):
            key = None
        self._signing_key = key
        self._sign_streams.clear()
        self._sign_ts = signing_timestamp_now(self.wall())
        for st in self.links:
            self._apply_signing(st)

    @property
    def signing_enabled(self) -> bool:
        return self._signing_key is not None

    def _apply_signing(self, st: _LinkState) -> None:
        sg = st.mav.signing
        sg.secret_key = self._signing_key
        sg.sign_outgoing = self._signing_key is not None
        sg.timestamp = max(sg.timestamp, self._sign_ts)

    def _check_signature(self, frame: bytes, msgid: int) -> str | None:
        """None if acceptable, else the drop reason."""
        key = self._signing_key
        assert key is not None
        signed = frame[0] == 0xFD and frame[2] & 0x01
        if not signed:
            return None if msgid in self._unsigned_allow else "unsigned"
        sig = frame[-6:]
        if hashlib.sha256(key + frame[:-6]).digest()[:6] != sig:
            return "bad_signature"
        link_id = frame[-13]
        ts = int.from_bytes(frame[-12:-6], "little")
        sysid, compid = _frame_src(frame)
        stream = (link_id, sysid, compid)
        last = self._sign_streams.get(stream)
        now_ts = max(self._sign_ts, signing_timestamp_now(self.wall()))
        if last is None:
            if ts + _SIGNING_NEW_STREAM_MAX_AGE < now_ts:
                return "replay"
        elif ts <= last:
            return "replay"
        self._sign_streams[stream] = ts
        self._sign_ts = max(self._sign_ts, ts)
        return None

    # -- sending -----------------------------------------------------------------------------
    def _pack(self, st: _LinkState, msg: Any) -> bytes:
        mav = st.mav
        if mav.signing.sign_outgoing:
            # Keep outgoing timestamps near the wall clock: a new peer rejects streams
            # more than a minute behind its own clock.
            mav.signing.timestamp = max(mav.signing.timestamp, signing_timestamp_now(self.wall()))
        buf = msg.pack(mav)
        mav.seq = (mav.seq + 1) % 256
        return buf

    def send(self, st: _LinkState, msg: Any) -> None:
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

    def _handle_frame(self, st: _LinkState, frame: bytes, t_s: float) -> bool:
        msgid = (frame[7] | (frame[8] << 8) | (frame[9] << 16)) if frame[0] == 0xFD else frame[5]
        if self._signing_key is not None:
            why = self._check_signature(frame, msgid)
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

    def _on_heartbeat(self, st: _LinkState, msg: Any, frame: bytes) -> None:
        if msg.type == MAV_TYPE_GCS:
            self.ap.gcs_heartbeat(self._now())
        if msg.type in (MAV_TYPE_GCS, MAV_TYPE_ONBOARD_CONTROLLER):
            st.peer_heartbeat_t = self._now()

    def _ack(self, st: _LinkState, msg: Any, command: int, result: int) -> None:
        ack = self.ml.MAVLink_command_ack_message(
            command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()
        )
        self.send(st, ack)

    def _on_command_long(self, st: _LinkState, msg: Any, frame: bytes) -> None:
        p = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
        self._command(st, msg, msg.command, p)

    def _on_command_int(self, st: _LinkState, msg: Any, frame: bytes) -> None:
        p = (msg.param1, msg.param2, msg.param3, msg.param4, msg.x * 1e-7, msg.y * 1e-7, msg.z)
        self._command(st, msg, msg.command, p)

    def _command(self, st: _LinkState, msg: Any, command: int, p: tuple[float, ...]) -> None:
        t = self._now()
        self.stats[f"cmd_{command}"] += 1
        res = self.ap.command(t, command, p)
        if res is not None:
            if res.invalid:
                self.drops["invalid_field"] += 1
                self.invalid_reasons[f"command {command}"] += 1
            self._ack(st, msg, command, res.result)
            if res.duplicate_ack and res.result == ap_mod.MAV_RESULT_ACCEPTED:
                self._ack(st, msg, command, res.result)
            if res.text:
                log.info("command %d -> %d: %s", command, res.result, res.text)
            self._flush_events()
            return
        if command == CMD_SET_MESSAGE_INTERVAL:
            self._ack(st, msg, command, self._set_interval(st, p[0], p[1]))
        elif command == CMD_GET_MESSAGE_INTERVAL:
            if not math.isfinite(p[0]):
                self.drops["invalid_field"] += 1
                self._ack(st, msg, command, ap_mod.MAV_RESULT_DENIED)
                return
            mid = int(p[0])
            self._ack(st, msg, command, ap_mod.MAV_RESULT_ACCEPTED)
            iv = st.intervals.get(mid)
            us = -1 if iv is None else int(iv * 1e6)
            self.send(st, self.ml.MAVLink_message_interval_message(mid, us))
        elif command in (CMD_REQUEST_MESSAGE, CMD_REQUEST_AUTOPILOT_CAPABILITIES):
            mid = AUTOPILOT_VERSION if command == CMD_REQUEST_AUTOPILOT_CAPABILITIES else p[0]
            if not (isinstance(mid, int) or math.isfinite(mid)) or not 0 <= mid < 1 << 24:
                self.drops["invalid_field"] += 1
                self._ack(st, msg, command, ap_mod.MAV_RESULT_DENIED)
                return
            mid = int(mid)
            out = self._build_requested(mid, t)
            if out is None:
                # A message we can send but have no data for yet (home not set, no position
                # estimate): FAILED; one we never send: UNSUPPORTED.
                known = mid in DEFAULT_RATES_HZ or mid in self._optional
                result = ap_mod.MAV_RESULT_FAILED if known else ap_mod.MAV_RESULT_UNSUPPORTED
                self._ack(st, msg, command, result)
                return
            self._ack(st, msg, command, ap_mod.MAV_RESULT_ACCEPTED)
            for m in out:
                self.send(st, m)
        else:
            # Unknown commands get an answer, never silence.
            self._ack(st, msg, command, ap_mod.MAV_RESULT_UNSUPPORTED)

    def _set_interval(self, st: _LinkState, p1: float, p2: float) -> int:
        if not (math.isfinite(p1) and math.isfinite(p2)) or not 0 <= p1 < 1 << 24:
            self.drops["invalid_field"] += 1
            return ap_mod.MAV_RESULT_DENIED
        mid = int(p1)
        if mid not in DEFAULT_RATES_HZ and mid != HEARTBEAT and mid not in self._optional:
            return ap_mod.MAV_RESULT_DENIED
        if mid == HEARTBEAT:
            return ap_mod.MAV_RESULT_ACCEPTED  # PX4 keeps the heartbeat at 1 Hz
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
            return ap_mod.MAV_RESULT_DENIED
        return ap_mod.MAV_RESULT_ACCEPTED

    def _on_set_attitude_target(self, st: _LinkState, msg: Any, frame: bytes) -> None:
        payload = _payload(frame)
        thrust_body = None
        if len(payload) > 39:
            ext = (payload[39:51] + bytes(12))[:12]
            thrust_body = struct.unpack("<fff", ext)
        elif msg.type_mask & ap_mod.ATT_THRUST_BODY_SET:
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

    def _on_set_position_target(self, st: _LinkState, msg: Any, frame: bytes) -> None:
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

    def _param_value(self, name: str) -> Any:
        store = self.ap.params
        return self.ml.MAVLink_param_value_message(
            name.encode(),
            store.encode(name),
            store.wire_type(name),
            len(store),
            store.names.index(name),
        )

    def _on_param_request_list(self, st: _LinkState, msg: Any, frame: bytes) -> None:
        for name in self.ap.params.names:
            self.send(st, self._param_value(name))

    @staticmethod
    def _param_id(msg: Any) -> str:
        pid = msg.param_id
        if isinstance(pid, bytes):
            pid = pid.decode("ascii", "replace")
        return pid.rstrip("\x00")

    def _on_param_request_read(self, st: _LinkState, msg: Any, frame: bytes) -> None:
        store = self.ap.params
        if msg.param_index >= 0:
            if msg.param_index >= len(store):
                self.stats["unknown_param"] += 1
                return
            name = store.names[msg.param_index]
        else:
            name = self._param_id(msg)
            if name not in store:
                self.stats["unknown_param"] += 1
                return
        self.send(st, self._param_value(name))

    def _on_param_set(self, st: _LinkState, msg: Any, frame: bytes) -> None:
        store = self.ap.params
        name = self._param_id(msg)
        if name not in store:
            self.stats["unknown_param"] += 1
            return
        value = store.decode(name, msg.param_value, msg.param_type)
        if not math.isfinite(value):
            self.drops["invalid_field"] += 1
            self.invalid_reasons["PARAM_SET: non-finite"] += 1
            return
        if store.set(name, value):
            log.info("param %s = %g", name, value)
        else:
            self.stats["param_set_rejected"] += 1
        # Both autopilots answer PARAM_SET with PARAM_VALUE (the current value), no ACK.
        self.broadcast(self._param_value(name))

    def _on_mission_request_list(self, st: _LinkState, msg: Any, frame: bytes) -> None:
        self.send(
            st,
            self.ml.MAVLink_mission_count_message(
                msg.get_srcSystem(), msg.get_srcComponent(), 0, getattr(msg, "mission_type", 0)
            ),
        )

    def _on_mission_clear_all(self, st: _LinkState, msg: Any, frame: bytes) -> None:
        self.send(
            st,
            self.ml.MAVLink_mission_ack_message(
                msg.get_srcSystem(), msg.get_srcComponent(), 0, getattr(msg, "mission_type", 0)
            ),
        )

    def _on_mission_count(self, st: _LinkState, msg: Any, frame: bytes) -> None:
        # Mission upload is not emulated: refuse it explicitly so the GCS does not hang.
        self.send(
            st,
            self.ml.MAVLink_mission_ack_message(
                msg.get_srcSystem(), msg.get_srcComponent(), 3, getattr(msg, "mission_type", 0)
            ),
        )

    def _on_ping(self, st: _LinkState, msg: Any, frame: bytes) -> None:
        if msg.target_system == 0 and msg.target_component == 0:
            self.send(
                st,
                self.ml.MAVLink_ping_message(
                    msg.time_usec, msg.seq, msg.get_srcSystem(), msg.get_srcComponent()
                ),
            )

    def _on_timesync(self, st: _LinkState, msg: Any, frame: bytes) -> None:
        if msg.tc1 == 0:
            now_ns = int(self._now() * 1e9)
            self.send(st, self.ml.MAVLink_timesync_message(now_ns, msg.ts1))

    def _on_setup_signing(self, st: _LinkState, msg: Any, frame: bytes) -> None:
        if self.ap.armed:
            self.stats["setup_signing_refused_armed"] += 1
            return
        key = bytes(msg.secret_key)
        self.set_signing_key(key if any(key) else None)
        log.warning("signing key %s via SETUP_SIGNING", "set" if any(key) else "cleared")

    # -- telemetry -----------------------------------------------------------------------------
    def _flush_events(self) -> None:
        now = self._now()
        for ev in self.ap.drain_events():
            level = logging.WARNING if ev.severity <= ap_mod.SEV_WARNING else logging.INFO
            log.log(level, "[t=%.2f] %s", ev.t_s, ev.text)
            if self._px4 and ev.event is not None:
                self._event_seq = (self._event_seq + 1) & 0xFFFF
                self.broadcast(
                    EventMessage(
                        0,
                        0,
                        px4_event_id(ev.event),
                        round(ev.t_s * 1000),
                        self._event_seq,
                        ev.log_levels,
                    )
                )
            if not ev.statustext:
                continue
            for st in self.links:
                if not st.link.connected:
                    continue
                if self._px4 and now - st.peer_heartbeat_t > _PEER_HEARTBEAT_TIMEOUT_S:
                    continue
                self._send_statustext(st, ev.severity, ev.text)

    def _send_statustext(self, st: _LinkState, severity: int, text: str) -> None:
        # PX4 numbers every message (first id 0); ArduPilot marks only chunked ones (id 0 =
        # a single, complete message) and skips 0 when numbering.
        if self._px4:
            cid, st.statustext_id = st.statustext_id, (st.statustext_id + 1) & 0xFFFF
        elif len(text.encode("utf-8", "replace")) <= 50:
            cid = 0
        else:
            st.statustext_id = st.statustext_id % 0xFFFF + 1
            cid = st.statustext_id
        for cid_, seq, raw in statustext_chunks(text, cid):
            self.send(st, self.ml.MAVLink_statustext_message(severity, raw, cid_, seq))

    def _heartbeat(self, t: float) -> Any:
        typ, autopilot, base, custom, status = self.ap.heartbeat(t)
        return self.ml.MAVLink_heartbeat_message(typ, autopilot, base, custom, status, 3)

    def service(self, t_s: float, wait_until: Callable[[float], None] | None = None) -> None:
        """Send what is due at ``t_s``: events, heartbeats, streams.

        ``wait_until(t_due)``, when given, blocks until a message's own due time (simulated
        seconds, at most one control step before ``t_s``) has come on the wall clock: the
        real-time loop steps the simulation on its grid (250 Hz) but each stream leaves at
        its nominal spacing (a 100 Hz stream every 10 ms, not 8 / 12 ms), carrying the newest
        estimate, as PX4's stream scheduler sends the latest sample when a stream is due.
        """
        self._flush_events()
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
                self.send(st, self._heartbeat(t_s))
                if self._px4:
                    self.send(st, CurrentEventSequenceMessage(self._event_seq))
                st.next_heartbeat = max(st.next_heartbeat + 1.0, t_s - 0.5)
                continue
            iv = st.intervals[mid]
            msg = self._tick_cache.get(mid)
            if msg is None:
                msg = self._build(mid, t_s)
                if msg is None:
                    st.next_due[mid] = t_s + iv
                    continue
                self._tick_cache[mid] = msg
            self.send(st, msg)
            # Keep the phase (no drift) but never queue a burst after a stall.
            nd = due + iv
            st.next_due[mid] = nd if nd > t_s else t_s + iv

    def _build_requested(self, mid: int, t: float) -> list[Any] | None:
        if mid == AUTOPILOT_VERSION:
            return [self._autopilot_version()]
        if mid == HEARTBEAT:
            return [self._heartbeat(t)]
        if mid == PROTOCOL_VERSION:
            return [self.ml.MAVLink_protocol_version_message(200, 100, 200, bytes(8), bytes(8))]
        if mid in DEFAULT_RATES_HZ or mid in self._optional:
            m = self._build(mid, t)
            return None if m is None else [m]
        return None

    def _autopilot_version(self) -> Any:
        caps = (
            _common.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT
            | _common.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
            | _common.MAV_PROTOCOL_CAPABILITY_MISSION_INT
            | _common.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
            | _common.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
            | _common.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
            | 8192  # MAV_PROTOCOL_CAPABILITY_MAVLINK2
        )
        if self.ap.params.encoding == "bytewise":
            caps |= _common.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
        else:
            caps |= _common.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
        if self.ap.personality == "px4":
            version = (1 << 24) | (17 << 16) | (0 << 8) | 255  # v1.17.0 official
        else:
            version = (4 << 24) | (7 << 16) | (0 << 8) | 255  # ArduCopter 4.7.0
        return self.ml.MAVLink_autopilot_version_message(
            caps, version, 0, 0, 0, bytes(8), bytes(8), bytes(8), 0, 0, 0x5349_4D42_5249_4447
        )

    def _build(self, mid: int, t: float) -> Any:
        ml = self.ml
        est = self.source.estimate()
        ms = int(t * 1000) & 0xFFFFFFFF
        us = int(t * 1e6)
        if mid == ATTITUDE:
            r, p, y = euler_from_quat(est.q_ned_frd)
            w = est.omega_frd
            return ml.MAVLink_attitude_message(ms, r, p, y, w[0], w[1], w[2])
        if mid == ATTITUDE_QUATERNION:
            q = est.q_ned_frd
            w = est.omega_frd
            return ml.MAVLink_attitude_quaternion_message(
                ms, q[0], q[1], q[2], q[3], w[0], w[1], w[2], (0.0, 0.0, 0.0, 0.0)
            )
        if mid in (LOCAL_POSITION_NED, ODOMETRY) and not self.ap.local_position_valid(t):
            return None  # ArduPilot sends no local position before the EKF origin is set
        if mid == LOCAL_POSITION_NED:
            p, v = est.pos_ned, est.vel_ned
            return ml.MAVLink_local_position_ned_message(ms, p[0], p[1], p[2], v[0], v[1], v[2])
        if mid == ODOMETRY:
            p, q, w = est.pos_ned, est.q_ned_frd, est.omega_frd
            # PX4 reports ODOMETRY velocity in the child frame (body FRD).
            v = rot_from_quat(q).T @ est.vel_ned
            nan21 = [math.nan] + [0.0] * 20
            return ml.MAVLink_odometry_message(
                us,
                1,
                12,
                p[0],
                p[1],
                p[2],
                tuple(q),
                v[0],
                v[1],
                v[2],
                w[0],
                w[1],
                w[2],
                nan21,
                nan21,
                0,
                1,
                100,
            )
        if mid == GLOBAL_POSITION_INT:
            lat, lon, alt = _ned_to_geo(est.pos_ned)
            rel = -(est.pos_ned[2] - self.ap.home_ned[2])
            v = est.vel_ned
            hdg = int((math.degrees(yaw_from_quat(est.q_ned_frd)) % 360.0) * 100) % 36000
            return ml.MAVLink_global_position_int_message(
                ms,
                lat,
                lon,
                int(alt * 1000),
                int(rel * 1000),
                _i16(v[0] * 100),
                _i16(v[1] * 100),
                _i16(v[2] * 100),
                hdg,
            )
        if mid == GPS_RAW_INT:
            lat, lon, alt = _ned_to_geo(est.pos_ned)
            v = est.vel_ned
            gs = math.hypot(v[0], v[1])
            cog = int((math.degrees(math.atan2(v[1], v[0])) % 360.0) * 100) % 36000
            fix = 3 if self.ap.booted(t) else 0
            return ml.MAVLink_gps_raw_int_message(
                us, fix, lat, lon, int(alt * 1000), 70, 110, int(gs * 100), cog, 12
            )
        if mid == HIGHRES_IMU:
            imu = self.source.imu()
            a, g, m = imu.accel_frd_m_s2, imu.gyro_frd_rad_s, imu.mag_frd_gauss
            alt = HOME_ALT_M - est.pos_ned[2]
            press = 1013.25 * (1.0 - 2.25577e-5 * alt) ** 5.25588
            return ml.MAVLink_highres_imu_message(
                us,
                a[0],
                a[1],
                a[2],
                g[0],
                g[1],
                g[2],
                m[0],
                m[1],
                m[2],
                press,
                0.0,
                alt,
                25.0,
                0x1FFF,
                0,
            )
        if mid == ALTITUDE:
            amsl = HOME_ALT_M - est.pos_ned[2]
            rel = -(est.pos_ned[2] - self.ap.home_ned[2])
            return ml.MAVLink_altitude_message(
                us, amsl, amsl, -est.pos_ned[2], rel, math.nan, -est.pos_ned[2]
            )
        if mid == SYS_STATUS:
            present, enabled, health = self.ap.sys_status_sensors(t)
            drop_rate = min(10000, int(sum(self.drops.values())))
            return ml.MAVLink_sys_status_message(
                present, enabled, health, 250, 16200, 1000, 95, 0, drop_rate, 0, 0, 0, 0
            )
        if mid == EXTENDED_SYS_STATE:
            return ml.MAVLink_extended_sys_state_message(0, self.ap.landed_state())
        if mid == BATTERY_STATUS:
            cells = [4050] * 4 + [65535] * 6
            return ml.MAVLink_battery_status_message(0, 1, 1, 2500, cells, 1000, 50, -1, 95, 0, 1)
        if mid == HOME_POSITION:
            if not self.ap.home_valid:
                return None
            h = self.ap.home_ned
            lat, lon, alt = _ned_to_geo(h)
            return ml.MAVLink_home_position_message(
                lat,
                lon,
                int(alt * 1000),
                h[0],
                h[1],
                h[2],
                (1.0, 0.0, 0.0, 0.0),
                0.0,
                0.0,
                0.0,
                us,
            )
        if mid == ATTITUDE_TARGET:
            mask, q, rates, thrust = self.ap.attitude_target()
            return ml.MAVLink_attitude_target_message(
                ms, mask, tuple(q), rates[0], rates[1], rates[2], thrust
            )
        if mid == TIMESYNC:
            return ml.MAVLink_timesync_message(0, int(t * 1e9))
        if mid == SYSTEM_TIME:
            return ml.MAVLink_system_time_message(int((self.start_epoch_s + t) * 1e6), ms)
        if mid == HIL_STATE_QUATERNION:
            return self._hil_state_quaternion(us)
        return None

    def _hil_state_quaternion(self, us: int) -> Any:
        """HIL_STATE_QUATERNION from the simulator's truth, in common.xml's units: lat / lon
        degE7 and alt mm (AMSL) around the SITL home, velocity cm/s (NED), airspeeds cm/s
        (indicated = true x sqrt(rho / rho0), ISA), acceleration mG (kinematic, NED, as
        PX4's stream takes it from the local position; PX4 leaves the airspeeds 0)."""
        tr = self.source.truth()
        if tr is None:
            return None
        lat, lon, alt = _ned_to_geo(tr.pos_ned)
        v, a = tr.vel_ned, tr.accel_ned
        tas = tr.airspeed_m_s
        ias = tas * math.sqrt(max(0.0, 1.0 - 2.25577e-5 * alt) ** 4.25588)
        k = 1000.0 / _G0
        return self.ml.MAVLink_hil_state_quaternion_message(
            us,
            tuple(float(x) for x in tr.q_ned_frd),
            float(tr.omega_frd[0]),
            float(tr.omega_frd[1]),
            float(tr.omega_frd[2]),
            lat,
            lon,
            round(alt * 1000.0),
            _i16(round(v[0] * 100.0)),
            _i16(round(v[1] * 100.0)),
            _i16(round(v[2] * 100.0)),
            _u16(round(ias * 100.0)),
            _u16(round(tas * 100.0)),
            _i16(round(a[0] * k)),
            _i16(round(a[1] * k)),
            _i16(round(a[2] * k)),
        )


PROTOCOL_VERSION = 300


def _i16(v: float) -> int:
    return int(max(-32768, min(32767, v)))


def _u16(v: float) -> int:
    return int(max(0, min(65535, v)))


def _ned_to_geo(pos_ned: Any) -> tuple[int, int, float]:
    """Flat-earth NED -> (lat 1e7 deg, lon 1e7 deg, alt AMSL m) around the SITL home."""
    lat = HOME_LAT_DEG + math.degrees(pos_ned[0] / _R_EARTH)
    lon = HOME_LON_DEG + math.degrees(
        pos_ned[1] / (_R_EARTH * math.cos(math.radians(HOME_LAT_DEG)))
    )
    return round(lat * 1e7), round(lon * 1e7), HOME_ALT_M - float(pos_ned[2])


def is_addr_in_use(exc: OSError) -> bool:
    return exc.errno == errno.EADDRINUSE
