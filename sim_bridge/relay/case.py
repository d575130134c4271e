"""A relay case as data: what each direction does to datagrams and what is scripted.

Owns the link directions (`UP`: client -> autopilot, `DOWN`: autopilot -> client) and the
frozen specs of a case: `Faults` (one direction's loss, burst, delay, jitter, reorder,
duplication, filter, cut and serial-radio throttle), `Window` (faults over a time span),
`Injection` (a scripted extra source), `Rewrite` (the autopilot changing under the client)
and `RelayConfig` (the whole case with its bounds). Reading one from TOML:
`sim_bridge.relay.config`; the semantics: `sim_bridge.relay`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field

from hmmpc_common.configschema import param
from hmmpc_common.errors import ConfigError

UP = "up"  # client -> autopilot
DOWN = "down"  # autopilot -> client
DIRECTIONS = (UP, DOWN)
_FOREVER_S = 1e12  # an open-ended window / injection


@dataclass(frozen=True, kw_only=True)
class Faults:
    """What one direction of the link does to each datagram (see the module doc)."""

    loss: float = param(0.0, lo=0.0, hi=1.0, doc="independent loss probability")
    burst_enter: float = param(0.0, lo=0.0, hi=1.0, doc="P(good -> bad) per datagram")
    burst_exit: float = param(0.25, lo=0.0, hi=1.0, doc="P(bad -> good) per datagram")
    burst_loss: float = param(1.0, lo=0.0, hi=1.0, doc="loss probability in the bad state")
    delay_ms: float = param(
        0.0,
        lo=0.0,
        hi=60_000.0,
        unit="ms",
        doc="fixed delay added to every datagram (after the throttle)",
    )
    jitter_ms: float = param(0.0, lo=0.0, hi=60_000.0, unit="ms", doc="std or half-width")
    jitter_dist: str = param(
        "normal",
        choices=("normal", "uniform"),
        doc="jitter_ms as a normal's std or a uniform's half-width; a negative total delay counts "
        "as 0",
    )
    fifo: bool = param(False, doc="keep the order despite jitter (a serial link)")
    reorder: float = param(0.0, lo=0.0, hi=1.0, doc="P(a datagram is held back)")
    reorder_ms: float = param(0.0, lo=0.0, hi=60_000.0, unit="ms", doc="how long")
    duplicate: float = param(0.0, lo=0.0, hi=1.0, doc="P(a second copy is sent)")
    duplicate_gap_ms: float = param(
        0.0, lo=0.0, hi=60_000.0, unit="ms", doc="the second copy's extra delay"
    )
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

    kind: str = param(
        choices=("heartbeat", "set_attitude_target", "garbage", "raw"),
        doc="heartbeat, set_attitude_target, garbage (size random bytes) or raw (hex)",
    )
    direction: str = param(
        DOWN,
        choices=(UP, DOWN, "both"),
        doc="down: the client hears it; up: the autopilots do; both",
    )
    start_s: float = param(0.0, lo=0.0, hi=_FOREVER_S, unit="s", doc="first datagram, model time")
    end_s: float = param(
        _FOREVER_S, lo=0.0, hi=_FOREVER_S, unit="s", doc="none from this time on, model time"
    )
    rate_hz: float = param(
        1.0, lo=0.0, hi=10_000.0, lo_open=True, unit="Hz", doc="datagrams per second"
    )
    through_faults: bool = param(
        True,
        doc="true: it shares the direction's faults (a source on the same radio); false: it "
        "arrives unharmed",
    )
    sysid: int = param(1, lo=0, hi=255, doc="source system id of the frames it sends")
    compid: int = param(1, lo=0, hi=255, doc="source component id of the frames it sends")
    # heartbeat
    mav_type: int = param(2, lo=0, hi=255, doc="MAV_TYPE (2: quadrotor)")
    autopilot: int = param(12, lo=0, hi=255, doc="MAV_AUTOPILOT (12: PX4, 3: ArduPilot)")
    # PX4's disarmed HOLD heartbeat: custom mode | auto | guided | stabilize (1 + 4 + 8 + 16).
    base_mode: int = param(0x1D, lo=0, hi=255)
    custom_mode: int = param(
        (4 << 16) | (3 << 24),
        lo=0,
        hi=(1 << 32) - 1,
        doc="PX4 main mode << 16 | sub mode << 24 (default: AUTO.LOITER, HOLD)",
    )
    system_status: int = param(3, lo=0, hi=255, doc="MAV_STATE (3: standby)")
    # set_attitude_target
    target_system: int = param(1, lo=0, hi=255, doc="system addressed")
    target_component: int = param(1, lo=0, hi=255, doc="component addressed")
    type_mask: int = param(7, lo=0, hi=255, doc="7: attitude + thrust, rates ignored")
    q: tuple[float, ...] = param(
        (1.0, 0.0, 0.0, 0.0), lo=-1.0, hi=1.0, length=4, doc="attitude quaternion [w, x, y, z]"
    )
    body_rates: tuple[float, ...] = param(
        (0.0, 0.0, 0.0),
        lo=-50.0,
        hi=50.0,
        length=3,
        doc="roll, pitch, yaw rates (ignored under the default type_mask 7)",
    )
    thrust: float = param(0.5, lo=0.0, hi=1.0, doc="normalised collective thrust")
    # garbage / raw
    size: int = param(32, lo=1, hi=65_000, unit="B", doc="garbage: the datagram's length")
    hex: str = param("", doc="raw: the datagram's bytes in hex")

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

    kind: str = param(
        choices=("time_reset", "time_jump", "sysid"),
        doc="time_reset: its boot clock restarts at 0; time_jump: jumps by jump_s; sysid: "
        "old_sysid becomes new_sysid",
    )
    at_s: float = param(
        0.0, lo=0.0, hi=_FOREVER_S, unit="s", doc="when the change happens, model time"
    )
    jump_s: float = param(
        0.0,
        lo=-1e7,
        hi=1e7,
        unit="s",
        doc="time_jump: added to every time since boot the autopilot sends",
    )
    old_sysid: int = param(1, lo=1, hi=255, doc="sysid: the autopilot's id before at_s")
    new_sysid: int = param(2, lo=1, hi=255, doc="sysid: its id from at_s on")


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
