"""A lossy-link relay for MAVLink over UDP on loopback: the links users fly, emulated.

Owns the fault model of a MAVLink link and a UDP relay that applies it between one client
(``hmmpc fly``, MAVSDK, a GCS) and one or more autopilots (the bundled bridge, PX4 SITL):

- `Faults`: what one direction of the link does to a datagram -- random loss, burst loss
  (a two-state Gilbert-Elliott channel), a fixed delay plus jitter (normal or uniform; the
  jitter reorders unless ``fifo``), explicit reordering (a packet held back), duplication,
  a message-id filter, a cut (nothing passes), and a throttle that emulates a serial radio:
  a byte rate (``baud / 10``: 8N1) feeding a finite queue in bytes that drops what does not
  fit. The queueing delay that throttle causes is the point of it: at 57600 baud with a
  2048-byte queue a full queue is 2048 / 5760 = 0.36 s old.
- `Window`: faults that replace a direction's base faults from ``start_s`` to ``end_s``
  (a cut is a window with ``cut = true``): the script of a case over time. Later windows win.
- `Injection`: a scripted extra source on the link (a second autopilot heartbeat with the
  same system id, a foreign system streaming SET_ATTITUDE_TARGET, garbage bytes, raw hex).
- `Rewrite`: the autopilot side changing under the client: its clock reset to 0 (what a
  reboot looks like on the wire) or jumped forward, its system id changed.
- `LinkModel` (one direction, pure: time in, delivery times out), `RelayCore` (both
  directions, injections, rewrites, delay lines, counters; no sockets, no clock) and
  `UdpRelay` (the sockets, the clock, `pump` for lockstep use and a thread runner).

Topology, as PX4's UDP onboard link: the autopilot sends to the relay's autopilot-side port
(the bridge's ``--onboard-remote``), the relay forwards to the client's address (its udpin
port, ``client_addr``) from its client-side socket; what the client sends back there goes
to every autopilot address packets came from (within ``peer_timeout_s``: two autopilots on
one link both hear the client, as on a shared radio network), plus ``autopilot_addr`` if
given (an autopilot that waits to be spoken to). ``client_addr = None`` learns the client
from what it sends (a udpout client).

Conventions: "up" is client -> autopilot, "down" is autopilot -> client. Model time ``t``
is seconds since the relay started, in the autopilot's time: ``(clock() - t0) *
time_scale``, so with a bridge running N x real time, delays, cuts, rates and windows are
written in the bridge's seconds. Fault parameters: probabilities in [0, 1] per datagram,
delays in ms, rates in bytes per second of model time. Every decision is drawn from one
seeded `numpy.random.Generator`: the same seed and arrival times give the same fate.
Bounded: `UdpRelay` stops by itself after ``max_duration_s`` of clock time or
``max_packets`` datagrams in. Binds 127.0.0.1 (any 127.x address) only. Never imports
`hmmpc_offboard`.
"""

from __future__ import annotations

import dataclasses
import heapq
import logging
import math
import os
import select
import socket
import struct
import threading
import time
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

os.environ.setdefault("MAVLINK20", "1")  # before pymavlink: injections speak MAVLink 2

from pymavlink.dialects.v20 import ardupilotmega as _dialect
from pymavlink.generator.mavcrc import x25crc

from hmmpc_common.configschema import from_table, load_toml, param
from hmmpc_common.errors import ConfigError
from sim_bridge.link.framing import encode_set_attitude_target

__all__ = [
    "DOWN",
    "UP",
    "DirectionCounters",
    "Faults",
    "Injection",
    "LinkModel",
    "PacketEvent",
    "RelayConfig",
    "RelayCore",
    "Rewrite",
    "UdpRelay",
    "Window",
    "frame_header",
    "load_relay_config",
    "read_field",
    "relay_config_from_table",
    "split_frames",
]

UP = "up"  # client -> autopilot
DOWN = "down"  # autopilot -> client
DIRECTIONS = (UP, DOWN)
_FOREVER_S = 1e12  # an open-ended window / injection

log = logging.getLogger("sim_bridge.relay")


# ------------------------------------------------------------------------------------------
# configuration
# ------------------------------------------------------------------------------------------


@dataclass(frozen=True, kw_only=True)
class Faults:
    """What one direction of the link does to each datagram (see the module doc)."""

    loss: float = param(0.0, lo=0.0, hi=1.0, doc="independent loss probability")
    burst_enter: float = param(0.0, lo=0.0, hi=1.0, doc="P(good -> bad) per datagram")
    burst_exit: float = param(0.25, lo=0.0, hi=1.0, doc="P(bad -> good) per datagram")
    burst_loss: float = param(1.0, lo=0.0, hi=1.0, doc="loss probability in the bad state")
    delay_ms: float = param(0.0, lo=0.0, hi=60_000.0, unit="ms")
    jitter_ms: float = param(0.0, lo=0.0, hi=60_000.0, unit="ms", doc="std or half-width")
    jitter_dist: str = param("normal", choices=("normal", "uniform"))
    fifo: bool = param(False, doc="keep the order despite jitter (a serial link)")
    reorder: float = param(0.0, lo=0.0, hi=1.0, doc="P(a datagram is held back)")
    reorder_ms: float = param(0.0, lo=0.0, hi=60_000.0, unit="ms", doc="how long")
    duplicate: float = param(0.0, lo=0.0, hi=1.0, doc="P(a second copy is sent)")
    duplicate_gap_ms: float = param(0.0, lo=0.0, hi=60_000.0, unit="ms")
    baud: float = param(0.0, lo=0.0, hi=1e8, unit="bit/s", doc="0: no throttle; 8N1")
    rate_bytes_s: float = param(0.0, lo=0.0, hi=1e9, unit="B/s", doc="> 0 overrides baud")
    queue_bytes: int = param(2048, lo=1, hi=1 << 30, unit="B", doc="throttle queue")
    drop_msgids: tuple[int, ...] = param((), lo=0, hi=(1 << 24) - 1, doc="frames removed")
    cut: bool = param(False, doc="nothing passes")

    @property
    def throttle_bytes_s(self) -> float:
        """The throttle's byte rate (0: none): ``rate_bytes_s``, else ``baud / 10``."""
        if self.rate_bytes_s > 0:
            return self.rate_bytes_s
        return self.baud / 10.0


@dataclass(frozen=True)
class Window:
    """``faults`` replace a direction's base faults for ``start_s <= t < end_s``."""

    start_s: float
    end_s: float
    faults: Faults

    def covers(self, t: float) -> bool:
        return self.start_s <= t < self.end_s


@dataclass(frozen=True, kw_only=True)
class Injection:
    """A scripted extra source, ``rate_hz`` from ``start_s`` to ``end_s`` (model time).

    ``kind``: ``heartbeat`` (from ``sysid`` / ``compid``, its own sequence numbers),
    ``set_attitude_target`` (to ``target_system`` / ``target_component``), ``garbage``
    (``size`` random bytes) or ``raw`` (``hex``). ``direction``: where it goes (``down``:
    the client hears it, ``up``: the autopilots do, ``both``). ``through_faults``: it
    shares the link's faults (a source on the same radio), else it arrives unharmed.
    """

    kind: str = param(choices=("heartbeat", "set_attitude_target", "garbage", "raw"))
    direction: str = param(DOWN, choices=(UP, DOWN, "both"))
    start_s: float = param(0.0, lo=0.0, hi=_FOREVER_S, unit="s")
    end_s: float = param(_FOREVER_S, lo=0.0, hi=_FOREVER_S, unit="s")
    rate_hz: float = param(1.0, lo=0.0, hi=10_000.0, lo_open=True, unit="Hz")
    through_faults: bool = param(True)
    sysid: int = param(1, lo=0, hi=255)
    compid: int = param(1, lo=0, hi=255)
    # heartbeat
    mav_type: int = param(2, lo=0, hi=255, doc="MAV_TYPE (2: quadrotor)")
    autopilot: int = param(12, lo=0, hi=255, doc="MAV_AUTOPILOT (12: PX4, 3: ArduPilot)")
    # PX4's disarmed HOLD heartbeat: custom mode | auto | guided | stabilize (1 + 4 + 8 + 16).
    base_mode: int = param(0x1D, lo=0, hi=255)
    custom_mode: int = param((4 << 16) | (3 << 24), lo=0, hi=(1 << 32) - 1)
    system_status: int = param(3, lo=0, hi=255, doc="MAV_STATE (3: standby)")
    # set_attitude_target
    target_system: int = param(1, lo=0, hi=255)
    target_component: int = param(1, lo=0, hi=255)
    type_mask: int = param(7, lo=0, hi=255, doc="7: attitude + thrust, rates ignored")
    q: tuple[float, ...] = param((1.0, 0.0, 0.0, 0.0), lo=-1.0, hi=1.0, length=4)
    body_rates: tuple[float, ...] = param((0.0, 0.0, 0.0), lo=-50.0, hi=50.0, length=3)
    thrust: float = param(0.5, lo=0.0, hi=1.0)
    # garbage / raw
    size: int = param(32, lo=1, hi=65_000, unit="B")
    hex: str = param("")

    def validate(self) -> None:
        if self.end_s <= self.start_s:
            raise ConfigError(f"injection end_s = {self.end_s!r}: must be > start_s")
        if self.kind == "raw":
            try:
                if not bytes.fromhex(self.hex):
                    raise ValueError
            except ValueError:
                raise ConfigError(f"injection hex = {self.hex!r}: expected hex bytes") from None


@dataclass(frozen=True, kw_only=True)
class Rewrite:
    """The autopilot changing under the client, from ``at_s`` (model time) on.

    ``time_reset``: every time since boot it sends (``time_boot_ms``, ``time_usec``,
    TIMESYNC's) restarts from 0 at ``at_s``, as after a reboot, while the vehicle keeps
    flying; ``time_jump``: the same clock jumps by ``jump_s``. ``sysid``: frames from
    ``old_sysid`` leave with ``new_sysid``; the client's frames addressed to ``new_sysid``
    reach the autopilot re-addressed to ``old_sysid``, and those still addressed to
    ``old_sysid`` are dropped (the renamed autopilot ignores them). A rewritten frame gets
    a new CRC; a signed one keeps a signature that no longer verifies.
    """

    kind: str = param(choices=("time_reset", "time_jump", "sysid"))
    at_s: float = param(0.0, lo=0.0, hi=_FOREVER_S, unit="s")
    jump_s: float = param(0.0, lo=-1e7, hi=1e7, unit="s")
    old_sysid: int = param(1, lo=1, hi=255)
    new_sysid: int = param(2, lo=1, hi=255)


@dataclass(frozen=True, kw_only=True)
class RelayConfig:
    """A whole case: base faults per direction, windows, injections, rewrites, bounds."""

    seed: int = 0
    time_scale: float = 1.0
    max_duration_s: float = 600.0  # clock seconds (wall time for a real clock)
    max_packets: int = 2_000_000  # datagrams in, both directions, injections included
    peer_timeout_s: float = 5.0  # an autopilot address is forgotten after this silence
    up: Faults = field(default_factory=Faults)
    down: Faults = field(default_factory=Faults)
    windows: Mapping[str, tuple[Window, ...]] = field(default_factory=lambda: {UP: (), DOWN: ()})
    injections: tuple[Injection, ...] = ()
    rewrites: tuple[Rewrite, ...] = ()

    def validate(self) -> None:
        for name, v, lo, hi in (
            ("time_scale", self.time_scale, 1e-6, 1e4),
            ("max_duration_s", self.max_duration_s, 1e-3, 1e7),
            ("peer_timeout_s", self.peer_timeout_s, 1e-3, 1e6),
        ):
            if not (math.isfinite(v) and lo <= v <= hi):
                raise ConfigError(f"{name} = {v!r}: out of range, allowed [{lo:g}, {hi:g}]")
        if not 1 <= self.max_packets <= 10**9:
            raise ConfigError(f"max_packets = {self.max_packets!r}: allowed [1, 1e9]")

    def faults(self, direction: str) -> Faults:
        return self.up if direction == UP else self.down


_FAULT_KEYS = {f.name for f in dataclasses.fields(Faults)}
_TOP_KEYS = {"seed", "time_scale", "max_duration_s", "max_packets", "peer_timeout_s"}


def _directions(value: Any, key: str) -> tuple[str, ...]:
    if value == "both":
        return DIRECTIONS
    if value in DIRECTIONS:
        return (value,)
    raise ConfigError(f"{key} = {value!r}: allowed 'up', 'down', 'both'")


def _faults(table: Mapping[str, Any], base: Faults | None, prefix: str) -> Faults:
    merged = dataclasses.asdict(base) if base is not None else {}
    merged.update(table)
    return from_table(Faults, merged, prefix=prefix)


def _cuts(value: Any, key: str) -> list[tuple[float, float]]:
    out = []
    if not isinstance(value, list | tuple):
        raise ConfigError(f"{key} = {value!r}: expected [[from_s, to_s], ...]")
    for i, w in enumerate(value):
        ok = isinstance(w, list | tuple) and len(w) == 2
        ok = ok and all(isinstance(x, int | float) and not isinstance(x, bool) for x in w)
        if not ok or not (0 <= w[0] < w[1] and math.isfinite(w[1])):
            raise ConfigError(f"{key}[{i}] = {w!r}: expected [from_s, to_s], 0 <= from < to")
        out.append((float(w[0]), float(w[1])))
    return out


def relay_config_from_table(table: Mapping[str, Any]) -> RelayConfig:
    """A `RelayConfig` from a TOML table (layout: ``docs/links.md``).

    Keys: the bounds (``seed``, ``time_scale``, ``max_duration_s``, ``max_packets``,
    ``peer_timeout_s``); ``[both]`` (faults for both directions), ``[up]`` / ``[down]``
    (per direction, over ``[both]``); ``cuts = [[from_s, to_s], ...]`` at the top (both
    directions) or in a direction table; ``[[windows]]`` (``start_s``, ``end_s``,
    ``direction``, and any fault key, applied over that direction's base faults);
    ``[[injections]]`` and ``[[rewrites]]`` (`Injection`, `Rewrite`).
    """
    table = dict(table)
    allowed = _TOP_KEYS | {"both", "up", "down", "cuts", "windows", "injections", "rewrites"}
    unknown = sorted(set(table) - allowed)
    if unknown:
        raise ConfigError(f"unknown key {unknown[0]!r}; allowed keys: {', '.join(sorted(allowed))}")
    both = dict(table.get("both", {}))
    both_cuts = _cuts(both.pop("cuts", []), "both.cuts") + _cuts(table.get("cuts", []), "cuts")
    _faults(both, None, prefix="both.")  # its errors name [both], not the first direction
    base: dict[str, Faults] = {}
    windows: dict[str, list[Window]] = {UP: [], DOWN: []}
    for d in DIRECTIONS:
        own = dict(table.get(d, {}))
        own_cuts = _cuts(own.pop("cuts", []), f"{d}.cuts")
        base[d] = _faults({**both, **own}, None, prefix=f"{d}.")
        for a, b in both_cuts + own_cuts:
            windows[d].append(Window(a, b, dataclasses.replace(base[d], cut=True)))
    for i, w in enumerate(table.get("windows", [])):
        key = f"windows[{i}]"
        if not isinstance(w, Mapping):
            raise ConfigError(f"{key}: expected a table")
        w = dict(w)
        bad = sorted(set(w) - _FAULT_KEYS - {"start_s", "end_s", "direction"})
        if bad:
            keys = ", ".join(sorted(_FAULT_KEYS))
            raise ConfigError(
                f"unknown key {key}.{bad[0]!r}; allowed: start_s, end_s, direction, {keys}"
            )
        start, end = w.pop("start_s", None), w.pop("end_s", _FOREVER_S)
        ok = all(isinstance(x, int | float) and not isinstance(x, bool) for x in (start, end))
        if not ok or not 0 <= start < end:  # type: ignore[operator]
            raise ConfigError(f"{key}: start_s = {start!r}, end_s = {end!r}: need 0 <= start < end")
        for d in _directions(w.pop("direction", "both"), f"{key}.direction"):
            windows[d].append(Window(float(start), float(end), _faults(w, base[d], f"{key}.")))  # type: ignore[arg-type]
    injections = tuple(
        from_table(Injection, dict(x), prefix=f"injections[{i}].")
        for i, x in enumerate(table.get("injections", []))
    )
    rewrites = tuple(
        from_table(Rewrite, dict(x), prefix=f"rewrites[{i}].")
        for i, x in enumerate(table.get("rewrites", []))
    )
    top: dict[str, Any] = {}
    for k in _TOP_KEYS & set(table):
        v = table[k]
        want_int = k in ("seed", "max_packets")
        if isinstance(v, bool) or not isinstance(v, int if want_int else int | float):
            raise ConfigError(f"{k} = {v!r}: expected {'an integer' if want_int else 'a number'}")
        top[k] = int(v) if want_int else float(v)
    if top.get("seed", 0) < 0:
        raise ConfigError(f"seed = {top['seed']!r}: must be >= 0")
    cfg = RelayConfig(
        **top,
        up=base[UP],
        down=base[DOWN],
        windows={d: tuple(windows[d]) for d in DIRECTIONS},
        injections=injections,
        rewrites=rewrites,
    )
    cfg.validate()
    return cfg


def load_relay_config(path: str | Path) -> RelayConfig:
    """`relay_config_from_table` of a TOML file; errors name the file."""
    table = load_toml(path)
    try:
        return relay_config_from_table(table)
    except ConfigError as exc:
        raise ConfigError(f"{path}: {exc}") from None


# ------------------------------------------------------------------------------------------
# frames
# ------------------------------------------------------------------------------------------


def split_frames(data: bytes) -> list[tuple[bool, bytes]]:
    """``(is_frame, chunk)`` in order: candidate MAVLink 1 / 2 frames by their header's
    length (no CRC check: the relay forwards what it cannot read as is) and the bytes
    between them."""
    out: list[tuple[bool, bytes]] = []
    i, n, junk = 0, len(data), 0
    while i < n:
        b = data[i]
        total = 0
        if b == 0xFD and n - i >= 10:
            total = 12 + data[i + 1] + (13 if data[i + 2] & 0x01 else 0)
        elif b == 0xFE and n - i >= 6:
            total = 8 + data[i + 1]
        if total and i + total <= n:
            if junk < i:
                out.append((False, data[junk:i]))
            out.append((True, data[i : i + total]))
            i += total
            junk = i
            continue
        i += 1
    if junk < n:
        out.append((False, data[junk:n]))
    return out


def frame_header(frame: bytes) -> tuple[int, int, int, int]:
    """(msgid, sysid, compid, seq) of a frame from `split_frames`."""
    if frame[0] == 0xFD:
        return frame[7] | (frame[8] << 8) | (frame[9] << 16), frame[5], frame[6], frame[4]
    return frame[5], frame[3], frame[4], frame[2]


def _payload_span(frame: bytes) -> tuple[int, int]:
    if frame[0] == 0xFD:
        return 10, 10 + frame[1]
    return 6, 6 + frame[1]


def _crc_ok(frame: bytes, crc_extra: int) -> bool:
    _, end = _payload_span(frame)
    crc = x25crc(frame[1:end])
    crc.accumulate(bytes((crc_extra,)))
    return struct.unpack_from("<H", frame, end)[0] == crc.crc


def _recrc(frame: bytearray, crc_extra: int) -> None:
    _, end = _payload_span(frame)
    crc = x25crc(bytes(frame[1:end]))
    crc.accumulate(bytes((crc_extra,)))
    struct.pack_into("<H", frame, end, crc.crc)


_LAYOUTS: dict[int, dict[str, tuple[int, str]]] = {}


def _layout(msgid: int) -> dict[str, tuple[int, str]] | None:
    """Field name -> (offset in the untruncated payload, struct code) of a known message."""
    if msgid in _LAYOUTS:
        return _LAYOUTS[msgid]
    cls = _dialect.mavlink_map.get(msgid)
    if cls is None:
        return None
    out: dict[str, tuple[int, str]] = {}
    off = 0
    codes = cls.native_format.decode()[1:]  # drop the "<"
    for name, code, alen in zip(cls.ordered_fieldnames, codes, cls.array_lengths, strict=True):
        size = struct.calcsize("<" + code) * max(1, alen)
        out[name] = (off, code if alen == 0 else "")
        off += size
    _LAYOUTS[msgid] = out
    return out


def _crc_extra(msgid: int) -> int | None:
    cls = _dialect.mavlink_map.get(msgid)
    return None if cls is None else int(cls.crc_extra)


def read_field(frame: bytes, name: str) -> int | float | None:
    """A scalar payload field (zero where MAVLink 2 truncated it); None if absent."""
    lay = _layout(frame_header(frame)[0])
    if lay is None or name not in lay or not lay[name][1]:
        return None
    off, code = lay[name]
    start, end = _payload_span(frame)
    raw = bytes(frame[start + off : min(end, start + off + struct.calcsize(code))])
    raw = raw + bytes(struct.calcsize(code) - len(raw))
    return struct.unpack("<" + code, raw)[0]


def _write_field(frame: bytearray, name: str, value: int) -> bool:
    """Overwrite a scalar field in place; a MAVLink 2 payload truncated before the field is
    zero-extended first (the untruncated form is as valid). False if there is no such field."""
    lay = _layout(frame_header(frame)[0])
    if lay is None or name not in lay or not lay[name][1]:
        return False
    off, code = lay[name]
    start, end = _payload_span(frame)
    need = start + off + struct.calcsize(code)
    if need > end:
        if frame[0] != 0xFD:
            return False
        frame[end:end] = bytes(need - end)
        frame[1] = need - start
    struct.pack_into("<" + code, frame, start + off, value)
    return True


_TIME_FIELDS = (("time_boot_ms", 1e3), ("time_usec", 1e6))
_TIMESYNC = 111


class _TimeShifter:
    """`Rewrite` ``time_reset`` / ``time_jump`` on the autopilot's frames."""

    def __init__(self, rw: Rewrite) -> None:
        self.rw = rw
        self.offset_s: float | None = None if rw.kind == "time_reset" else rw.jump_s

    def apply(self, t: float, frame: bytes) -> bytes | None:
        if t < self.rw.at_s:
            return frame
        msgid = frame_header(frame)[0]
        fields: list[tuple[str, float]] = []
        if msgid == _TIMESYNC:
            tc1 = read_field(frame, "tc1")
            fields = [("tc1", 1e9)] if tc1 else [("ts1", 1e9)]
        else:
            lay = _layout(msgid) or {}
            fields = [(n, s) for n, s in _TIME_FIELDS if n in lay]
        if not fields:
            return frame
        extra = _crc_extra(msgid)
        if extra is None or not _crc_ok(frame, extra):
            return frame
        out = bytearray(frame)
        changed = False
        for name, scale in fields:
            v = read_field(out, name)
            if v is None or v == 0:
                continue
            if self.offset_s is None:  # the first time seen after at_s becomes 0
                self.offset_s = -float(v) / scale
            new = max(0, round(float(v) + self.offset_s * scale))
            code = (_layout(msgid) or {})[name][1]
            new = min(new, (1 << (8 * struct.calcsize(code) - (code.islower()))) - 1)
            changed |= _write_field(out, name, int(new))
        if not changed:
            return frame
        _recrc(out, extra)
        return bytes(out)


class _SysidChanger:
    """`Rewrite` ``sysid``: the autopilot's id changes from ``at_s``."""

    def __init__(self, rw: Rewrite) -> None:
        self.rw = rw

    def down(self, t: float, frame: bytes) -> bytes | None:
        if t < self.rw.at_s:
            return frame
        msgid, sysid, _, _ = frame_header(frame)
        extra = _crc_extra(msgid)
        if sysid != self.rw.old_sysid or extra is None or not _crc_ok(frame, extra):
            return frame
        out = bytearray(frame)
        out[5 if frame[0] == 0xFD else 3] = self.rw.new_sysid
        _recrc(out, extra)
        return bytes(out)

    def up(self, t: float, frame: bytes) -> bytes | None:
        if t < self.rw.at_s:
            return frame
        target = read_field(frame, "target_system")
        if target is None:
            return frame
        if target == self.rw.old_sysid:
            return None  # the renamed autopilot ignores what is addressed to its old id
        if target != self.rw.new_sysid:
            return frame
        extra = _crc_extra(frame_header(frame)[0])
        if extra is None or not _crc_ok(frame, extra):
            return frame
        out = bytearray(frame)
        _write_field(out, "target_system", self.rw.old_sysid)
        _recrc(out, extra)
        return bytes(out)


# ------------------------------------------------------------------------------------------
# the fault model (pure)
# ------------------------------------------------------------------------------------------


@dataclass
class DirectionCounters:
    """What one direction did. Bytes are datagram bytes; a duplicate counts as passed."""

    packets_in: int = 0
    bytes_in: int = 0
    injected: int = 0
    passed: int = 0
    bytes_out: int = 0
    duplicated: int = 0
    dropped_loss: int = 0
    dropped_burst: int = 0
    dropped_cut: int = 0
    dropped_queue: int = 0
    dropped_filter: int = 0
    dropped_rewrite: int = 0
    dropped_no_peer: int = 0
    frames_filtered: int = 0
    frames_rewritten: int = 0
    reordered: int = 0
    delayed_bytes: int = 0
    delay_sum_s: float = 0.0
    delay_max_s: float = 0.0
    queue_max_bytes: float = 0.0
    send_errors: int = 0

    @property
    def dropped(self) -> int:
        return (
            self.dropped_loss
            + self.dropped_burst
            + self.dropped_cut
            + self.dropped_queue
            + self.dropped_filter
            + self.dropped_rewrite
            + self.dropped_no_peer
        )

    def as_dict(self) -> dict[str, float | int]:
        d: dict[str, float | int] = dataclasses.asdict(self)
        d["dropped"] = self.dropped
        d["delay_mean_s"] = self.delay_sum_s / self.passed if self.passed else 0.0
        return d


class LinkModel:
    """One direction's fault model: `admit` a datagram at model time ``t``, get the model
    times at which its copies arrive (empty: dropped, the reason counted). Pure: no
    sockets, no clock; every random draw from ``rng``."""

    def __init__(
        self,
        faults: Faults,
        rng: np.random.Generator,
        windows: Iterable[Window] = (),
        counters: DirectionCounters | None = None,
    ) -> None:
        self.base = faults
        self.windows: list[Window] = list(windows)
        self.rng = rng
        self.c = counters if counters is not None else DirectionCounters()
        self._bad = False  # Gilbert-Elliott state
        self._free_at = -math.inf  # when the throttle has sent its queue
        self._last_delivery = -math.inf  # fifo
        self._last_admitted_delivery = -math.inf  # reorder counting

    def faults_at(self, t: float) -> Faults:
        for w in reversed(self.windows):  # the latest window wins
            if w.covers(t):
                return w.faults
        return self.base

    def backlog_bytes(self, t: float) -> float:
        """Bytes in the throttle's queue at ``t`` (the one being sent included)."""
        rate = self.faults_at(t).throttle_bytes_s
        if rate <= 0 or self._free_at <= t:
            return 0.0
        return (self._free_at - t) * rate

    def admit(self, t: float, size: int) -> list[float]:
        f = self.faults_at(t)
        c = self.c
        if f.cut:
            c.dropped_cut += 1
            return []
        rng = self.rng
        # Burst loss: the channel's state moves once per datagram, then decides.
        if f.burst_enter > 0 or self._bad:
            if self._bad:
                self._bad = rng.random() >= f.burst_exit
            else:
                self._bad = rng.random() < f.burst_enter
            if self._bad and rng.random() < f.burst_loss:
                c.dropped_burst += 1
                return []
        if f.loss > 0 and rng.random() < f.loss:
            c.dropped_loss += 1
            return []
        copies = 2 if f.duplicate > 0 and rng.random() < f.duplicate else 1
        out: list[float] = []
        for k in range(copies):
            done = t
            rate = f.throttle_bytes_s
            if rate > 0:
                backlog = max(0.0, self._free_at - t) * rate
                if backlog + size > f.queue_bytes:
                    c.dropped_queue += 1
                    continue
                start = max(t, self._free_at)
                done = start + size / rate
                self._free_at = done
                c.queue_max_bytes = max(c.queue_max_bytes, backlog + size)
            d = f.delay_ms
            if f.jitter_ms > 0:
                if f.jitter_dist == "uniform":
                    d += rng.uniform(-f.jitter_ms, f.jitter_ms)
                else:
                    d += rng.normal(0.0, f.jitter_ms)
            if f.reorder > 0 and rng.random() < f.reorder:
                d += f.reorder_ms
            if k == 1:
                d += f.duplicate_gap_ms
            at = done + max(0.0, d) * 1e-3
            if f.fifo:
                at = max(at, self._last_delivery)
            self._last_delivery = max(self._last_delivery, at)
            if at < self._last_admitted_delivery - 1e-9:  # a tie is not a reordering
                c.reordered += 1
            self._last_admitted_delivery = max(self._last_admitted_delivery, at)
            out.append(at)
        if len(out) == 2:
            c.duplicated += 1
        return out


@dataclass(frozen=True)
class PacketEvent:
    """What happened to one datagram at its arrival (model time ``t``, wall ``wall_s``):
    ``fate`` is ``pass`` or ``drop:<reason>``; ``deliveries`` the model times of its copies
    (a copy may still be cut on delivery). ``data`` is the datagram after rewrites and the
    message-id filter."""

    t: float
    wall_s: float
    direction: str
    data: bytes
    fate: str
    deliveries: tuple[float, ...]
    injected: bool = False
    source: tuple[str, int] | None = None


class _Injector:
    def __init__(self, spec: Injection, rng: np.random.Generator) -> None:
        self.spec = spec
        self.rng = rng
        self.next_t = spec.start_s
        self.mav = _dialect.MAVLink(None, srcSystem=spec.sysid, srcComponent=spec.compid)
        self.sent = 0

    def build(self, t: float) -> bytes:
        s = self.spec
        if s.kind == "heartbeat":
            msg = self.mav.heartbeat_encode(
                s.mav_type, s.autopilot, s.base_mode, s.custom_mode, s.system_status
            )
            out = bytes(msg.pack(self.mav))
            self.mav.seq = (self.mav.seq + 1) % 256  # pack() leaves that to send()
            return out
        if s.kind == "set_attitude_target":
            return encode_set_attitude_target(
                self.mav,
                int(t * 1000) & 0xFFFFFFFF,
                s.target_system,
                s.target_component,
                s.type_mask,
                tuple(s.q),  # type: ignore[arg-type]
                tuple(s.body_rates),  # type: ignore[arg-type]
                s.thrust,
            )
        if s.kind == "garbage":
            return self.rng.integers(0, 256, s.size, dtype=np.uint8).tobytes()
        return bytes.fromhex(s.hex)


class RelayCore:
    """Both directions of the link: rewrites, the message-id filter, the fault model, the
    delay lines and the injections. No sockets, no clock: `ingress` at model time ``t``,
    `step(t)` returns what is due to leave (direction, datagram). ``observer`` sees a
    `PacketEvent` per datagram in (called synchronously: keep it cheap)."""

    def __init__(
        self,
        config: RelayConfig | None = None,
        rng: np.random.Generator | None = None,
        observer: Callable[[PacketEvent], None] | None = None,
        wall: Callable[[], float] = time.time,
    ) -> None:
        self.config = config = config or RelayConfig()
        self.rng = rng if rng is not None else np.random.default_rng(config.seed)
        self.observer = observer
        self.wall = wall
        self.counters = {d: DirectionCounters() for d in DIRECTIONS}
        self.models = {
            d: LinkModel(config.faults(d), self.rng, config.windows.get(d, ()), self.counters[d])
            for d in DIRECTIONS
        }
        # Delay lines: (delivery t, arrival order, datagram, arrival t).
        self._lines: dict[str, list[tuple[float, int, bytes, float]]] = {UP: [], DOWN: []}
        self._seq = 0
        self._injectors: list[_Injector] = []
        self._time_shifters: list[_TimeShifter] = []
        self._sysid: list[_SysidChanger] = []
        for inj in config.injections:
            self.add_injection(inj)
        for rw in config.rewrites:
            self.add_rewrite(rw)

    # -- scripting at run time ------------------------------------------------------------------
    def add_window(
        self, direction: str, start_s: float, end_s: float = _FOREVER_S, **overrides: Any
    ) -> None:
        """Faults ``overrides`` (any `Faults` key) over the direction's base faults from
        ``start_s`` to ``end_s``; ``direction`` may be ``both``."""
        if not 0 <= start_s < end_s:
            raise ConfigError(
                f"window start_s = {start_s!r}, end_s = {end_s!r}: need 0 <= start < end"
            )
        for d in _directions(direction, "direction"):
            m = self.models[d]
            m.windows.append(Window(start_s, end_s, _faults(overrides, m.base, "window.")))

    def add_cut(self, direction: str, start_s: float, end_s: float) -> None:
        self.add_window(direction, start_s, end_s, cut=True)

    def add_injection(self, spec: Injection) -> None:
        self._injectors.append(_Injector(spec, self.rng))

    def add_rewrite(self, rw: Rewrite) -> None:
        if rw.kind == "sysid":
            self._sysid.append(_SysidChanger(rw))
        else:
            self._time_shifters.append(_TimeShifter(rw))

    # -- traffic ----------------------------------------------------------------------------------
    def _transform(self, t: float, direction: str, data: bytes) -> tuple[bytes | None, str]:
        """Rewrites, then the message-id filter. (None, reason) when nothing is left."""
        drop_ids = self.models[direction].faults_at(t).drop_msgids
        if not (drop_ids or self._sysid or (direction == DOWN and self._time_shifters)):
            return data, ""
        c = self.counters[direction]
        parts: list[bytes] = []
        rewritten_away = filtered = 0
        for is_frame, chunk in split_frames(data):
            if not is_frame:
                parts.append(chunk)
                continue
            frame: bytes | None = chunk
            for sc in self._sysid:
                if frame is not None:
                    frame = sc.down(t, frame) if direction == DOWN else sc.up(t, frame)
            if direction == DOWN:
                for ts in self._time_shifters:
                    if frame is not None:
                        frame = ts.apply(t, frame)
            if frame is None:
                rewritten_away += 1
                continue
            if frame is not chunk:
                c.frames_rewritten += 1
            if drop_ids and frame_header(frame)[0] in drop_ids:
                filtered += 1
                continue
            parts.append(frame)
        c.frames_filtered += filtered
        if not parts:
            if rewritten_away:
                c.dropped_rewrite += 1
                return None, "rewrite"
            c.dropped_filter += 1
            return None, "filter"
        return b"".join(parts), ""

    def ingress(
        self,
        t: float,
        direction: str,
        data: bytes,
        *,
        source: tuple[str, int] | None = None,
        injected: bool = False,
        through_faults: bool = True,
    ) -> tuple[float, ...]:
        """A datagram arriving at model time ``t``: the model times its copies leave."""
        c = self.counters[direction]
        c.packets_in += 1
        c.bytes_in += len(data)
        if injected:
            c.injected += 1
        out, why = self._transform(t, direction, data)
        deliveries: tuple[float, ...] = ()
        if out is not None:
            if through_faults:
                before = [getattr(c, f"dropped_{r}") for r in _MODEL_DROPS]
                deliveries = tuple(self.models[direction].admit(t, len(out)))
                if not deliveries:
                    after = [getattr(c, f"dropped_{r}") for r in _MODEL_DROPS]
                    why = next(r for r, a, b in zip(_MODEL_DROPS, after, before, strict=True)
                               if a > b)  # fmt: skip
            else:
                deliveries = (t,)
            for at in deliveries:
                self._seq += 1
                heapq.heappush(self._lines[direction], (at, self._seq, out, t))
        if self.observer is not None:
            fate = "pass" if deliveries else f"drop:{why}"
            self.observer(
                PacketEvent(
                    t, self.wall(), direction, out or data, fate, deliveries, injected, source
                )
            )
        return deliveries

    def _inject_due(self, t: float) -> None:
        for inj in self._injectors:
            s = inj.spec
            while inj.next_t <= t and inj.next_t < s.end_s:
                at = inj.next_t
                data = inj.build(at)
                for d in _directions(s.direction, "injection.direction"):
                    self.ingress(at, d, data, injected=True, through_faults=s.through_faults)
                inj.sent += 1
                period = 1.0 / s.rate_hz
                # Keep the phase but never burst after a long pause of the caller.
                inj.next_t = at + period if at + period > t - period else t + period

    def step(self, t: float) -> list[tuple[str, bytes, float]]:
        """Inject what is due, then release every copy due at or before ``t`` (a copy due
        inside a cut is dropped), in delivery order per direction: (direction, datagram,
        its arrival time)."""
        self._inject_due(t)
        out: list[tuple[str, bytes, float]] = []
        for d in DIRECTIONS:
            line = self._lines[d]
            c = self.counters[d]
            m = self.models[d]
            while line and line[0][0] <= t:
                at, _, data, arrived = heapq.heappop(line)
                if m.faults_at(at).cut:
                    c.dropped_cut += 1
                    continue
                out.append((d, data, arrived))
        return out

    def record_sent(self, direction: str, data: bytes, arrived_t: float, left_t: float) -> None:
        c = self.counters[direction]
        c.passed += 1
        c.bytes_out += len(data)
        delay = max(0.0, left_t - arrived_t)
        c.delay_sum_s += delay
        c.delay_max_s = max(c.delay_max_s, delay)
        if delay > 0:
            c.delayed_bytes += len(data)

    def next_time(self) -> float | None:
        """The earliest model time at which `step` has something to do (None: nothing)."""
        times = [line[0][0] for line in self._lines.values() if line]
        times += [i.next_t for i in self._injectors if i.next_t < i.spec.end_s]
        return min(times) if times else None

    def pending(self) -> int:
        return sum(len(line) for line in self._lines.values())


# The reasons `LinkModel.admit` counts (exactly one for a datagram that leaves no copy).
_MODEL_DROPS = ("cut", "burst", "loss", "queue")


# ------------------------------------------------------------------------------------------
# sockets
# ------------------------------------------------------------------------------------------


def _loopback(host: str) -> str:
    try:
        addr = "127.0.0.1" if host == "localhost" else host
        ok = socket.inet_aton(addr)[0] == 127
    except OSError:
        ok = False
    if not ok:
        raise ConfigError(f"host {host!r}: the relay binds and sends on 127.0.0.1 only")
    return addr


class UdpRelay:
    """The relay on loopback UDP sockets (see the module doc for the topology).

    Parameters
    ----------
    config : the case (faults, windows, injections, rewrites, bounds).
    client_addr : where the client listens (its udpin port); None: learn it from the
        first datagram the client sends to ``client_port``.
    autopilot_addr : an autopilot to send to even before it spoke (optional).
    autopilot_port, client_port : local ports of the two sockets (0: a free one).
    clock : the time base (seconds); lockstep tests pass the simulation's clock.
    time_scale : autopilot seconds per clock second (default: the config's).
    rng : the fault model's generator (default: seeded with ``config.seed``).
    observer : called with a `PacketEvent` per datagram in (from the pumping thread).
    """

    def __init__(
        self,
        config: RelayConfig | None = None,
        *,
        client_addr: tuple[str, int] | None,
        autopilot_addr: tuple[str, int] | None = None,
        autopilot_port: int = 0,
        client_port: int = 0,
        host: str = "127.0.0.1",
        clock: Callable[[], float] = time.monotonic,
        time_scale: float | None = None,
        rng: np.random.Generator | None = None,
        observer: Callable[[PacketEvent], None] | None = None,
    ) -> None:
        self.config = config = config or RelayConfig()
        self.host = _loopback(host)
        for addr in (client_addr, autopilot_addr):
            if addr is not None:
                _loopback(addr[0])
        self.client_addr = client_addr
        self.autopilot_addr = autopilot_addr
        self.clock = clock
        self.time_scale = config.time_scale if time_scale is None else time_scale
        if not (math.isfinite(self.time_scale) and self.time_scale > 0):
            raise ConfigError(f"time_scale = {self.time_scale!r}: must be > 0")
        self.core = RelayCore(config, rng, observer)
        self._lock = threading.RLock()
        self.ap_sock = self._bind(autopilot_port)
        try:
            self.cl_sock = self._bind(client_port)
        except BaseException:
            self.ap_sock.close()
            raise
        self._peers: dict[tuple[str, int], float] = {}
        self._learned_client: tuple[str, int] | None = None
        self._t0: float | None = None
        self.done = False
        self.stop_reason = ""
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def _bind(self, port: int) -> socket.socket:
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
            s.bind((self.host, port))
        except OSError as exc:
            s.close()
            raise ConfigError(f"relay: cannot bind {self.host}:{port}: {exc.strerror}") from exc
        s.setblocking(False)
        return s

    @property
    def autopilot_port(self) -> int:
        """Where autopilots send (the bridge's ``--onboard-remote`` port)."""
        return int(self.ap_sock.getsockname()[1])

    @property
    def client_port(self) -> int:
        """Where the client's datagrams come in (and the client hears us from)."""
        return int(self.cl_sock.getsockname()[1])

    # -- time ------------------------------------------------------------------------------------
    def model_time(self, now: float | None = None) -> float:
        """Model seconds since the first pump (autopilot time: clock x ``time_scale``)."""
        now = self.clock() if now is None else now
        if self._t0 is None:
            self._t0 = now
        return (now - self._t0) * self.time_scale

    # -- scripting (thread-safe) -------------------------------------------------------------------
    def add_window(
        self, direction: str, start_s: float, end_s: float = _FOREVER_S, **kw: Any
    ) -> None:
        with self._lock:
            self.core.add_window(direction, start_s, end_s, **kw)

    def add_cut(self, direction: str, start_s: float, end_s: float) -> None:
        with self._lock:
            self.core.add_cut(direction, start_s, end_s)

    def add_injection(self, spec: Injection) -> None:
        with self._lock:
            self.core.add_injection(spec)

    def add_rewrite(self, rw: Rewrite) -> None:
        with self._lock:
            self.core.add_rewrite(rw)

    # -- the step ----------------------------------------------------------------------------------
    def _read(self, sock: socket.socket, direction: str, t: float) -> int:
        n = 0
        while True:
            try:
                data, addr = sock.recvfrom(65536)
            except BlockingIOError:
                return n
            except OSError:  # ICMP port unreachable from an earlier send: not data
                self.core.counters[direction].send_errors += 1
                continue
            n += 1
            if direction == DOWN:
                self._peers[addr] = t
            else:
                self._learned_client = addr
            self.core.ingress(t, direction, data, source=addr)

    def _send(self, direction: str, data: bytes, arrived: float, t: float) -> None:
        c = self.core.counters[direction]
        if direction == UP:
            horizon = t - self.config.peer_timeout_s
            dests = [a for a, seen in self._peers.items() if seen >= horizon]
            if self.autopilot_addr is not None and self.autopilot_addr not in dests:
                dests.append(self.autopilot_addr)
            sock = self.ap_sock
        else:
            dest = self.client_addr or self._learned_client
            dests = [dest] if dest is not None else []
            sock = self.cl_sock
        if not dests:
            c.dropped_no_peer += 1
            return
        for dest in dests:
            try:
                sock.sendto(data, dest)
            except OSError:  # nobody listening yet (a client that starts later)
                c.send_errors += 1
        self.core.record_sent(direction, data, arrived, t)

    def pump(self, now: float | None = None) -> bool:
        """Read both sockets, inject, forward what is due at ``now`` (a clock reading;
        default ``clock()``). Returns False once the relay has stopped (a bound reached,
        `stop` called); it then forwards nothing more."""
        with self._lock:
            if self.done:
                return False
            t = self.model_time(now)
            self._read(self.ap_sock, DOWN, t)
            self._read(self.cl_sock, UP, t)
            for direction, data, arrived in self.core.step(t):
                self._send(direction, data, arrived, t)
            self._check_bounds(now)
            return not self.done

    def _check_bounds(self, now: float | None) -> None:
        now = self.clock() if now is None else now
        c = self.core.counters
        n = c[UP].packets_in + c[DOWN].packets_in
        if self._t0 is not None and now - self._t0 >= self.config.max_duration_s:
            self._finish(f"max_duration_s = {self.config.max_duration_s:g} reached")
        elif n >= self.config.max_packets:
            self._finish(f"max_packets = {self.config.max_packets} reached")
        elif self._stop.is_set():
            self._finish("stopped")

    def _finish(self, why: str) -> None:
        if not self.done:
            self.done = True
            self.stop_reason = why
            log.info("relay stopped: %s", why)

    # -- the thread runner -----------------------------------------------------------------------
    def run(self) -> None:
        """Pump until a bound or `stop`, sleeping in ``select`` until the next datagram or
        the next due delivery. For a real clock (a fake one would spin)."""
        socks = [self.ap_sock, self.cl_sock]
        while self.pump():
            with self._lock:
                nxt = self.core.next_time()
                t = self.model_time()
            wait = 0.05 if nxt is None else (nxt - t) / self.time_scale
            if wait > 0:
                select.select(socks, [], [], min(wait, 0.05))

    def start(self) -> UdpRelay:
        """Run `run` on a daemon thread."""
        self._stop.clear()
        self._thread = threading.Thread(target=self.run, name="sim-bridge-relay", daemon=True)
        self._thread.start()
        return self

    def stop(self, timeout_s: float = 2.0) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout_s)
            self._thread = None
        with self._lock:
            self._finish("stopped")

    def close(self) -> None:
        self.stop()
        self.ap_sock.close()
        self.cl_sock.close()

    def __enter__(self) -> UdpRelay:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def counters(self) -> dict[str, Any]:
        """Everything it did, per direction, plus the autopilot peers seen and why it
        stopped (JSON-serialisable)."""
        with self._lock:
            out: dict[str, Any] = {d: self.core.counters[d].as_dict() for d in DIRECTIONS}
            out["autopilot_peers"] = [f"{a}:{p}" for a, p in self._peers]
            out["pending"] = self.core.pending()
            out["stop_reason"] = self.stop_reason
            return out


# ------------------------------------------------------------------------------------------
# `sim-bridge relay` (the parser lives in sim_bridge.cli; this is the handler's body)
# ------------------------------------------------------------------------------------------

# Flag name -> Faults key, for the fault flags of `sim-bridge relay`.
CLI_FAULT_FLAGS = (
    "loss",
    "burst_enter",
    "burst_exit",
    "burst_loss",
    "delay_ms",
    "jitter_ms",
    "jitter_dist",
    "fifo",
    "reorder",
    "reorder_ms",
    "duplicate",
    "duplicate_gap_ms",
    "baud",
    "rate_bytes_s",
    "queue_bytes",
    "drop_msgids",
)


def _addr(text: str, what: str) -> tuple[str, int]:
    host, _, port = text.rpartition(":")
    try:
        p = int(port)
    except ValueError:
        raise ConfigError(f"{what} {text!r}: expected HOST:PORT") from None
    if not 0 < p < 65536:
        raise ConfigError(f"{what} {text!r}: port out of range")
    return _loopback(host or "127.0.0.1"), p


def config_from_args(args: Any) -> RelayConfig:
    """The case of ``sim-bridge relay``: the ``--config`` file (if any), then the fault
    flags over its ``[both]`` table (or ``[up]`` / ``[down]`` with ``--only``)."""
    table: dict[str, Any] = dict(load_toml(args.config)) if args.config else {}
    section = args.only or "both"
    flags = {k: getattr(args, k) for k in CLI_FAULT_FLAGS if getattr(args, k) is not None}
    if "drop_msgids" in flags:
        flags["drop_msgids"] = [int(x) for x in flags["drop_msgids"]]
    if args.cut:
        flags["cuts"] = [list(c) for c in args.cut]
    if flags:
        sect = dict(table.get(section, {}))
        if "cuts" in flags and "cuts" in sect:
            flags["cuts"] = list(sect["cuts"]) + flags["cuts"]
        sect.update(flags)
        table[section] = sect
    for key in ("seed", "time_scale", "max_duration_s", "max_packets"):
        v = getattr(args, key)
        if v is not None:
            table[key] = v
    try:
        return relay_config_from_table(table)
    except ConfigError as exc:
        where = f"{args.config} + flags" if args.config else "flags"
        raise ConfigError(f"{where}: {exc}") from None


class _TraceWriter:
    """One JSON line per datagram in: model time, wall time, direction, size, fate, the
    frames' (msgid, sysid, compid, seq), the copies' delivery times."""

    def __init__(self, path: str) -> None:
        try:
            self.fh = open(path, "w", encoding="utf-8")  # closed by close()
        except OSError as exc:
            raise ConfigError(f"--trace {path}: {exc.strerror}") from None

    def __call__(self, ev: PacketEvent) -> None:
        import json

        frames = [list(frame_header(c)) for ok, c in split_frames(ev.data) if ok]
        rec = {
            "t": round(ev.t, 6),
            "wall": round(ev.wall_s, 6),
            "dir": ev.direction,
            "len": len(ev.data),
            "fate": ev.fate,
            "frames": frames,
            "deliveries": [round(x, 6) for x in ev.deliveries],
        }
        if ev.injected:
            rec["injected"] = True
        self.fh.write(json.dumps(rec) + "\n")

    def close(self) -> None:
        self.fh.close()


def run_from_args(args: Any) -> int:
    """Handler of ``sim-bridge relay``: run the relay in the foreground until a bound,
    Ctrl-C or SIGTERM; print the counters as JSON on stdout at the end."""
    import json
    import signal
    import sys

    logging.basicConfig(
        stream=sys.stderr,
        level=logging.DEBUG if args.verbose else logging.INFO,
        format="%(asctime)s %(name)s %(levelname)s %(message)s",
    )
    cfg = config_from_args(args)
    client = _addr(args.client, "--client")
    autopilot = _addr(args.autopilot, "--autopilot") if args.autopilot else None
    trace = _TraceWriter(args.trace) if args.trace else None
    relay = UdpRelay(
        cfg,
        client_addr=client,
        autopilot_addr=autopilot,
        autopilot_port=args.listen,
        client_port=args.client_port,
        host=args.host,
        observer=trace,
    )

    def _on_signal(signum: int, frame: Any) -> None:
        relay._stop.set()

    signal.signal(signal.SIGINT, _on_signal)
    signal.signal(signal.SIGTERM, _on_signal)
    log.info(
        "relay ready: autopilots send to %s:%d; client %s:%d hears us from %s:%d; "
        "bounded by %g s / %d datagrams",
        relay.host,
        relay.autopilot_port,
        client[0],
        client[1],
        relay.host,
        relay.client_port,
        cfg.max_duration_s,
        cfg.max_packets,
    )
    try:
        relay.run()
    finally:
        relay.close()
        if trace is not None:
            trace.close()
    print(json.dumps(relay.counters(), indent=2))
    return 0
