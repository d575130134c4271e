"""The pymavlink link: transports, own heartbeat, discovery, commands, params, signing.

Owns one MAVLink 2 conversation with one autopilot:

- a `Transport` moves bytes: `MavutilTransport` (pymavlink's UDP / TCP / serial files, from
  a `ConnectionSpec`) or `MemoryTransport` (an in-process byte queue pair: the "simulated
  MAVLink link" the socket-free tests use). The `ClientLink` owns its own pymavlink ``MAVLink``
  object for framing, parsing and signing on top of either, so both behave identically;
- our HEARTBEAT at 1 Hz (GCS type by default, so PX4 with NAV_DLL_ACT > 0 still arms),
  sent only once the transport has a peer (on udpin the autopilot speaks first);
- discovery: the first HEARTBEAT from component 1 of an autopilot (``autopilot`` not
  INVALID, type not GCS), optionally only from ``target_system``; every other sender heard
  is recorded (`sources.SourcesHeard`), and byte-identical repeats of a recent frame are
  dropped (`RecentFrames`);
- COMMAND_LONG with ACK matching on the command id, ACKs addressed to us (or broadcast),
  retries (``confirmation`` incremented) and timeouts, IN_PROGRESS extending the wait, and
  duplicate ACKs (PX4 v1.17 ACKs DO_SET_MODE twice) counted and dropped (the book-keeping:
  `commands.CommandBook`; encoding and sending here);
- the PARAM protocol (read by name: PARAM_VALUE is matched on ``param_id``, since unsolicited
  ones arrive; values decoded per autopilot) and SET_MESSAGE_INTERVAL;
- MAVLink 2 signing: outgoing signed, incoming unsigned messages rejected except PX4's
  allow-list (HEARTBEAT, RADIO_STATUS, ADSB_VEHICLE, COLLISION).

STATUSTEXT chunks are joined (`StatusTextAssembler`); PX4's EVENT (410), which no pymavlink
dialect has, is decoded from the raw frame into a `Px4Event`; other undecodable messages
(PX4's 8, 380, 411, 436 ...) are counted by id, never raised. Time: a wall clock (``wall``,
injectable) for transport timeouts; ``time_scale`` (the SITL's speed-up) shortens the
heartbeat period so the autopilot sees 1 Hz in its own time.
"""

from __future__ import annotations

import collections
import math
import os
import select
import time
from collections import Counter, deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

os.environ["MAVLINK20"] = "1"  # pymavlink picks the wire version at import time

from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink

from hmmpc_common.signing import parse_signing_key
from hmmpc_offboard.errors import ConfigError, LinkError
from hmmpc_offboard.mavlink.commands import CommandBook, PendingCommand
from hmmpc_offboard.mavlink.connection import ConnectionSpec
from hmmpc_offboard.mavlink.decode import (
    Ack,
    Heartbeat,
    ParamValue,
    Px4Event,
    StatusText,
    StatusTextAssembler,
    decode,
    decode_px4_event,
)
from hmmpc_offboard.mavlink.encode import AttitudeTarget
from hmmpc_offboard.mavlink.linkhealth import RateMeter, TimesyncEstimator
from hmmpc_offboard.mavlink.profiles import AutopilotProfile, make_profile
from hmmpc_offboard.mavlink.sources import (
    CONTROL_MESSAGES,
    MAV_AUTOPILOT_INVALID,
    MAV_TYPE_GCS,
    ForeignControl,
    HeartbeatRateWatch,
    SourceSeen,
    SourcesHeard,
    is_autopilot,
)

__all__ = [
    "ClientLink",
    "MavutilTransport",
    "MemoryTransport",
    "PendingCommand",
    "load_signing_key",
    "memory_pair",
    "open_link",
]

MAV_TYPE_ONBOARD_CONTROLLER = 18
MAV_STATE_ACTIVE = 4
_UNSIGNED_OK = frozenset({0, 109, 246, 247})  # HEARTBEAT, RADIO_STATUS, ADSB_VEHICLE, COLLISION


class Transport(Protocol):
    def write(self, data: bytes) -> None: ...
    def read(self) -> bytes: ...
    def wait(self, timeout_s: float) -> None: ...
    @property
    def has_peer(self) -> bool: ...
    def close(self) -> None: ...


class MemoryTransport:
    """One end of an in-memory byte pipe (see `memory_pair`). ``drop_rx`` / ``drop_tx``
    cut one direction (tests of link loss). ``on_wait(timeout_s)``, if set, is what
    `wait` does: a lockstep test advances the peer (and its fake wall clock) there."""

    def __init__(self, rx: deque[bytes], tx: deque[bytes]) -> None:
        self._rx, self._tx = rx, tx
        self.drop_rx = False
        self.drop_tx = False
        self.on_wait: Callable[[float], None] | None = None

    def write(self, data: bytes) -> None:
        if not self.drop_tx:
            self._tx.append(bytes(data))

    def read(self) -> bytes:
        if not self._rx:
            return b""
        chunks = []
        while self._rx:
            chunks.append(self._rx.popleft())
        return b"" if self.drop_rx else b"".join(chunks)

    def wait(self, timeout_s: float) -> None:
        if self.on_wait is not None:
            self.on_wait(timeout_s)

    @property
    def has_peer(self) -> bool:
        return True

    def close(self) -> None:
        self._rx.clear()


def memory_pair() -> tuple[MemoryTransport, MemoryTransport]:
    """Two connected in-memory transports (a <-> b)."""
    ab: deque[bytes] = collections.deque()
    ba: deque[bytes] = collections.deque()
    return MemoryTransport(ba, ab), MemoryTransport(ab, ba)


class MavutilTransport:
    """Bytes over a pymavlink ``mavfile`` (udpin / udpout / tcp / tcpin / serial)."""

    def __init__(self, spec: ConnectionSpec) -> None:
        self.spec = spec
        try:
            if spec.kind == "serial":
                self.f = mavutil.mavlink_connection(spec.device, baud=spec.baud)
            else:
                self.f = mavutil.mavlink_connection(spec.to_pymavlink())
        except OSError as exc:
            raise LinkError(f"cannot open {spec}: {exc}") from exc
        except ImportError as exc:  # pyserial, imported by pymavlink only for serial links
            raise LinkError(f"cannot open {spec}: {exc} (pip install pyserial)") from exc

    def write(self, data: bytes) -> None:
        try:
            self.f.write(data)
        except OSError:
            pass  # a dead peer shows up as missing heartbeats, not as an exception here

    def read(self) -> bytes:
        out = []
        # Drain everything queued (a long stall must not leave old heartbeats behind newer
        # telemetry), bounded so a flood cannot starve the caller.
        for _ in range(20000):
            try:
                d = self.f.recv(65536)
            except OSError:
                break
            if not d:
                break
            out.append(d if isinstance(d, bytes | bytearray) else d.encode("latin-1"))
        return b"".join(out)

    def wait(self, timeout_s: float) -> None:
        fd = getattr(self.f, "fd", None)
        if fd is None or timeout_s <= 0:
            if timeout_s > 0:
                time.sleep(timeout_s)
            return
        try:
            select.select([fd], [], [], timeout_s)
        except (OSError, ValueError):
            time.sleep(timeout_s)

    @property
    def has_peer(self) -> bool:
        f = self.f
        if isinstance(f, mavutil.mavudp) and f.udp_server:
            # pymavlink >= 2.4.4x keeps a udpin server's peers in ``clients`` (it used to
            # be ``last_address``). Checking only the old attribute meant no HEARTBEAT ever
            # left a udpin link: PX4 with NAV_DLL_ACT > 0 then refuses to arm ("No
            # connection to the ground control station") and sends us no STATUSTEXT.
            return bool(getattr(f, "clients", None)) or getattr(f, "last_address", None) is not None
        return True

    def close(self) -> None:
        self.f.close()


def load_signing_key(text: str) -> bytes:
    """The 32-byte signing key for ``--signing-key``: the bridge's parser, so one text or
    file means the same key on both ends (`hmmpc_common.signing`)."""
    return parse_signing_key(text)


def _signing_timestamp(wall_unix_s: float) -> int:
    return int(max(wall_unix_s - 1420070400.0, 0.0) * 1e5)  # 10 us units since 2015-01-01


@dataclass
class LinkStats:
    rx: Counter[str] = field(default_factory=Counter)
    tx: Counter[str] = field(default_factory=Counter)
    bad_data: int = 0
    undecodable: Counter[int] = field(default_factory=Counter)
    duplicate_acks: int = 0
    foreign: int = 0
    signed_rx: int = 0  # signed frames from the autopilot (counted while we do not sign)
    signed_ok: int = 0  # frames whose signature verified with our key
    rx_bytes: int = 0
    duplicate_frames: int = 0  # byte-identical repeats of a recent frame, dropped
    cancelled_commands: int = 0  # pending commands dropped by `cancel_pending`


class RecentFrames:
    """The last ``n`` frames received, to drop byte-identical repeats (a radio or relay
    duplicating): same sequence number, same payload, same CRC. Dropped, so neither a
    duplicated heartbeat nor a duplicated ACK counts twice."""

    def __init__(self, n: int) -> None:
        self._frames: deque[bytes] = collections.deque(maxlen=n)
        self._set: set[bytes] = set()

    def repeat(self, buf: bytes | bytearray | None) -> bool:
        """Whether the frame ``buf`` is one of the last ``n``; if not, it is remembered."""
        key = bytes(buf) if buf is not None else b""
        if not key:
            return False
        if key in self._set:
            return True
        if len(self._frames) == self._frames.maxlen:
            self._set.discard(self._frames[0])
        self._frames.append(key)
        self._set.add(key)
        return False


class ClientLink:
    """One MAVLink 2 conversation with one autopilot over a `Transport`.

    Call `poll` often (it returns the decoded messages from the target autopilot) and
    `service` every loop (heartbeat, command retries). Blocking helpers (`wait_heartbeat`,
    `command`, `read_param`) are for setup, before setpoints stream.
    """

    def __init__(
        self,
        transport: Transport,
        *,
        source_system: int = 245,
        source_component: int = 190,
        target_system: int | None = None,
        heartbeat_type: str = "gcs",
        signing_key: bytes | None = None,
        wall: Callable[[], float] = time.monotonic,
        unix_time: Callable[[], float] = time.time,
        time_scale: float = 1.0,
    ) -> None:
        if heartbeat_type not in ("gcs", "onboard"):
            raise ConfigError(f"heartbeat_type = {heartbeat_type!r}: allowed gcs, onboard")
        if not (time_scale > 0 and math.isfinite(time_scale)):
            raise ConfigError(f"time_scale = {time_scale!r}: must be > 0")
        self.transport = transport
        self.wall = wall
        self.time_scale = time_scale
        self.mav = mavlink.MAVLink(self, srcSystem=source_system, srcComponent=source_component)
        self.mav.robust_parsing = True
        self.source_system, self.source_component = source_system, source_component
        self._want_target = target_system
        self.target_system: int | None = None
        self.target_component = 1
        self.profile: AutopilotProfile | None = None
        self.heartbeat: Heartbeat | None = None
        self.heartbeat_wall: float | None = None
        self.last_rx_wall: float | None = None  # any bytes at all
        # Any frame of the target autopilot that decoded (liveness: not heartbeats alone;
        # at 20 % loss two heartbeats in a row go missing every ~25 s of flight).
        self.last_valid_rx_wall: float | None = None
        self._heard = SourcesHeard()
        self.sources: dict[tuple[int, int], SourceSeen] = self._heard.sources
        self.foreign_control: dict[tuple[int, int, str], ForeignControl] = (
            self._heard.foreign_control
        )
        self.duplicate_source = ""  # why we think two sources share the target's ids
        self._hb_rate = HeartbeatRateWatch(time_scale)
        self._recent = RecentFrames(48)
        # What the link carries (autopilot-time seconds: wall x time_scale) and how late.
        self.timesync = TimesyncEstimator()
        self.meter = RateMeter(window_s=2.0)
        self.rtt_recent: deque[float] = collections.deque(maxlen=4)
        self._hb_type = MAV_TYPE_GCS if heartbeat_type == "gcs" else MAV_TYPE_ONBOARD_CONTROLLER
        self._next_hb = -math.inf
        self._params: dict[str, ParamValue] = {}
        self._backlog: list[Any] = []
        self.status_texts: deque[StatusText] = collections.deque(maxlen=50)
        self.px4_events: deque[Px4Event] = collections.deque(maxlen=50)
        self._texts = StatusTextAssembler()
        self.stats = LinkStats()
        self._commands = CommandBook(self.stats)
        self._pending = self._commands.pending  # the same dict (tests read it by command id)
        self.signing = signing_key is not None
        if signing_key is not None:
            if len(signing_key) != 32:
                raise ConfigError("signing key must be 32 bytes")
            s = self.mav.signing
            s.secret_key = signing_key
            s.sign_outgoing = True
            s.link_id = 0
            s.timestamp = _signing_timestamp(unix_time())
            s.allow_unsigned_callback = lambda _mav, msgid: msgid in _UNSIGNED_OK

    # pymavlink's MAVLink object writes through this
    def write(self, data: bytes) -> None:
        self.transport.write(data)

    def close(self) -> None:
        self.transport.close()

    # -- receive ------------------------------------------------------------------------------
    def poll(self, timeout_s: float = 0.0) -> list[Any]:
        """Read what has arrived (waiting up to ``timeout_s`` for something) and return the
        decoded messages from the target autopilot, oldest first."""
        out, self._backlog = self._backlog, []
        data = self.transport.read()
        if not data and timeout_s > 0 and not out:
            self.transport.wait(timeout_s)
            data = self.transport.read()
        if not data:
            return out
        self.stats.rx_bytes += len(data)
        now = self.wall()
        self.last_rx_wall = now
        try:
            msgs = self.mav.parse_buffer(data) or []
        except Exception:  # robust_parsing turns most errors into BAD_DATA; be safe anyway
            self.stats.bad_data += 1
            msgs = []
        for m in msgs:
            d = self._handle(m, now)
            if isinstance(d, list):
                out.extend(d)
            elif d is not None:
                out.append(d)
        for st in self._texts.flush(now):
            self.status_texts.append(st)
            out.append(st)
        return out

    def _handle(self, m: Any, now: float) -> Any:
        t = m.get_type()
        if t == "BAD_DATA":
            self.stats.bad_data += 1
            return None
        if self._recent.repeat(m.get_msgbuf()):
            self.stats.duplicate_frames += 1
            return None
        if t.startswith("UNKNOWN_"):
            mid = int(t[8:])
            ev = decode_px4_event(m.data) if mid == 410 else None
            if ev is None:
                self.stats.undecodable[mid] += 1
                return None
            self.stats.rx["EVENT"] += 1
            # pymavlink's MAVLink_unknown carries no header: the source is in the frame.
            if self.target_system is None or m.data[5] != self.target_system:
                self.stats.foreign += 1
                return None
            self.px4_events.append(ev)
            return ev
        self.stats.rx[t] += 1
        src = m.get_srcSystem()
        if not self.signing and m._header.incompat_flags & 1:
            self.stats.signed_rx += 1
        elif self.signing and getattr(m, "_signed", False):
            self.stats.signed_ok += 1
        if t == "HEARTBEAT":
            hb = decode(m)
            assert isinstance(hb, Heartbeat)
            self._heard.heartbeat(hb, now)
            if self.target_system is None and is_autopilot(hb):
                if self._want_target is None or hb.sysid == self._want_target:
                    self.target_system = hb.sysid
                    self.target_component = hb.compid
                    self.profile = make_profile(hb.autopilot)
            if src == self.target_system and hb.compid == self.target_component:
                self.heartbeat, self.heartbeat_wall = hb, now
                self._alive(m, t, now)
                if self._hb_rate.observe(now) and not self.duplicate_source:
                    self.duplicate_source = (
                        f"heartbeats of system {hb.sysid} component {hb.compid} arrive at "
                        f"{self._hb_rate.rate_hz():.1f} Hz, one autopilot sends 1 Hz: two "
                        "sources share these ids"
                    )
                return hb
            return None
        if self.target_system is None or src != self.target_system:
            self.stats.foreign += 1
            if t in CONTROL_MESSAGES and self.target_system is not None:
                if getattr(m, "target_system", None) in (self.target_system, 0):
                    self._heard.control(src, m.get_srcComponent(), t, now)
            return None
        d = decode(m)
        if m.get_srcComponent() != self.target_component and not isinstance(d, StatusText):
            # Another component of the vehicle (a camera, a companion, a rogue script) is
            # not the autopilot: its attitude, position or ACKs must never be fused or
            # believed. Its texts are still logged.
            self.stats.foreign += 1
            return None
        self._alive(m, t, now)
        if t == "TIMESYNC":
            res = self.timesync.on_timesync(int(m.tc1), int(m.ts1), self.now_ns(now))
            if res is not None and math.isfinite(res.rtt_s):
                self.rtt_recent.append(res.rtt_s)
            return None
        if isinstance(d, Ack):
            if d.target_system not in (0, self.source_system):
                return None
            self._commands.on_ack(d, now)
        elif isinstance(d, ParamValue):
            self._params[d.name] = d
        elif isinstance(d, StatusText):
            done = self._texts.feed((src, m.get_srcComponent()), d, now)
            self.status_texts.extend(done)
            return done
        return d

    def _alive(self, m: Any, name: str, now: float) -> None:
        self.last_valid_rx_wall = now
        buf = m.get_msgbuf()
        self.meter.add(
            name,
            now * self.time_scale,
            len(buf) if buf is not None else None,
            seq=m.get_seq(),
            src=(m.get_srcSystem(), m.get_srcComponent()),
        )

    def now_ns(self, wall_s: float | None = None) -> int:
        """Our clock for TIMESYNC: wall x time_scale, so round trips are autopilot time."""
        return int((self.wall() if wall_s is None else wall_s) * self.time_scale * 1e9)

    def send_timesync(self) -> None:
        """One TIMESYNC request (tc1 = 0); its reply feeds `timesync` and `rtt_recent`."""
        if self.target_system is None:
            return
        self.send(self.mav.timesync_encode(0, self.timesync.request(self.now_ns())))

    def autopilots_seen(self) -> list[SourceSeen]:
        """Every autopilot heard on the link (component 1, not a GCS), oldest first."""
        return self._heard.autopilots()

    def other_autopilots(self, within_s: float = math.inf) -> list[SourceSeen]:
        """Autopilots other than the target heard within ``within_s`` of wall time."""
        now = self.wall()
        return [
            s
            for s in self.autopilots_seen()
            if (s.sysid, s.compid) != (self.target_system, self.target_component)
            and now - s.last_wall <= within_s
        ]

    @property
    def target_requested(self) -> int | None:
        """The system id asked for (``target_system``), or None: the first autopilot."""
        return self._want_target

    def valid_rx_age_s(self) -> float:
        """Wall seconds since the last frame of the target autopilot that decoded."""
        if self.last_valid_rx_wall is None:
            return math.inf
        return self.wall() - self.last_valid_rx_wall

    def cancel_pending(self) -> int:
        """Forget every command still waiting for its ACK: no retry of it leaves after this
        (a mode request retried into a link that just came back fights whatever the
        autopilot chose meanwhile). Returns how many were cancelled."""
        return self._commands.cancel()

    # -- transmit -----------------------------------------------------------------------------
    def send(self, msg: Any) -> None:
        self.mav.send(msg)
        self.stats.tx[msg.get_type()] += 1

    def service(self) -> None:
        """Own heartbeat when due, command retries / timeouts."""
        now = self.wall()
        if now >= self._next_hb and self.transport.has_peer:
            self._next_hb = now + 1.0 / self.time_scale
            self.send(
                self.mav.heartbeat_encode(
                    self._hb_type, MAV_AUTOPILOT_INVALID, 0, 0, MAV_STATE_ACTIVE
                )
            )
        for p in self._commands.due(now):
            self._send_command(p, now)

    def _send_command(self, p: PendingCommand, now: float) -> None:
        assert self.target_system is not None
        pr = list(p.params) + [0.0] * (7 - len(p.params))
        self.send(
            self.mav.command_long_encode(
                self.target_system, self.target_component, p.command, p.attempt, *pr
            )
        )
        p.sent_at = now

    def command_long(
        self, command: int, *params: float, retries: int = 2, timeout_s: float = 0.5
    ) -> PendingCommand:
        """Send a command (non-blocking); watch the returned `PendingCommand`."""
        if self.target_system is None:
            raise LinkError("no autopilot discovered yet")
        p = self._commands.start(command, tuple(float(x) for x in params), retries, timeout_s)
        self._send_command(p, self.wall())
        return p

    def send_attitude_target(self, sp: AttitudeTarget, time_boot_ms: int) -> None:
        assert self.target_system is not None
        self.send(
            self.mav.set_attitude_target_encode(
                int(time_boot_ms) & 0xFFFFFFFF,
                self.target_system,
                self.target_component,
                sp.type_mask,
                list(sp.q),
                sp.body_roll_rate,
                sp.body_pitch_rate,
                sp.body_yaw_rate,
                sp.thrust,
            )
        )

    def set_message_interval(self, msg_id: int, rate_hz: float) -> PendingCommand:
        interval = -1.0 if rate_hz <= 0 else 1e6 / rate_hz
        return self.command_long(511, float(msg_id), interval)

    def set_mode(self, mode: str) -> PendingCommand:
        assert self.profile is not None
        return self.command_long(176, *self.profile.set_mode_params(mode))

    def arm(self, arm: bool = True, force: bool = False) -> PendingCommand:
        assert self.profile is not None
        return self.command_long(
            400, 1.0 if arm else 0.0, self.profile.force_arm_magic if force else 0.0
        )

    # -- blocking helpers (setup only) ------------------------------------------------------
    def _spin(self, until: Callable[[], bool], timeout_s: float) -> bool:
        t_end = self.wall() + timeout_s
        # What arrives meanwhile is kept for the next `poll` (in order). The backlog is set
        # aside while spinning: a non-empty one would make each poll return at once instead
        # of waiting (a lockstep transport advances its peer only in that wait).
        kept, self._backlog = self._backlog, []
        try:
            while True:
                self.service()
                kept.extend(self.poll(0.005))
                if until():
                    return True
                if self.wall() >= t_end:
                    return False
        finally:
            self._backlog = kept + self._backlog

    def wait_heartbeat(self, timeout_s: float = 30.0) -> Heartbeat:
        """Block until the target autopilot's heartbeat arrives."""
        if not self._spin(lambda: self.heartbeat is not None, timeout_s):
            who = f"system {self._want_target}" if self._want_target else "any autopilot"
            raise LinkError(
                f"no HEARTBEAT from {who} within {timeout_s:g} s (check the connection string, "
                f"that the autopilot sends to this port, and the firewall){self.heard_hint()}"
                f"{self.signing_hint()}"
            )
        assert self.heartbeat is not None
        return self.heartbeat

    def command(self, command: int, *params: float, timeout_s: float = 3.0) -> PendingCommand:
        p = self.command_long(command, *params)
        self._spin(lambda: p.done, timeout_s)
        if not p.done:
            p.state = "timeout"
        return p

    def read_param(self, name: str, timeout_s: float = 3.0, retries: int = 3) -> float | None:
        """A parameter's value (decoded per autopilot), or None if it never arrives."""
        assert self.target_system is not None and self.profile is not None
        self._params.pop(name, None)
        for _ in range(retries):
            self.send(
                self.mav.param_request_read_encode(
                    self.target_system, self.target_component, name.encode(), -1
                )
            )
            if self._spin(lambda: name in self._params, timeout_s / retries):
                pv = self._params[name]
                return self.profile.decode_param(pv.value, pv.param_type)
        return None

    def heard_hint(self) -> str:
        """ "; heard instead: ..." naming every other source heard, with the flag that picks
        one, else "". For a silent target (a wrong ``--target-system``, a re-flashed id)."""
        others = [
            s
            for s in self.sources.values()
            if (s.sysid, s.compid) != (self.target_system, self.target_component)
        ]
        if not others:
            return ""
        listed = ", ".join(s.describe() for s in others)
        aps = [s for s in others if s in self.autopilots_seen()]
        hint = f" (choose one with --target-system {aps[0].sysid})" if aps else ""
        return f"; heard instead: {listed}{hint}"

    def signing_hint(self) -> str:
        """ "; <why>" when signing explains missing answers (a key mismatch, one side not
        signing), else "". Appended to refusals and timeouts, which otherwise say only
        "ACK: none" or "no HEARTBEAT"."""
        s = self.mav.signing
        if self.signing:
            if s.badsig_count:
                return (
                    f"; {s.badsig_count} frames failed signature verification with our key: "
                    "the autopilot has a different signing key (--signing-key)"
                )
            if s.unsigned_count:
                return (
                    f"; {s.unsigned_count} unsigned frames were dropped: the autopilot does "
                    "not sign (is signing set up on it?)"
                )
        elif self.stats.signed_rx:
            return (
                "; the autopilot signs its messages and this link does not: it ignores our "
                "unsigned commands (give --signing-key)"
            )
        return ""

    # -- health -------------------------------------------------------------------------------
    def heartbeat_age_s(self) -> float:
        if self.heartbeat_wall is None:
            return math.inf
        return self.wall() - self.heartbeat_wall


def open_link(spec: ConnectionSpec, **kwargs: Any) -> ClientLink:
    """A `ClientLink` over pymavlink's transport for ``spec``."""
    return ClientLink(MavutilTransport(spec), **kwargs)
