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

One thing per module: `case` (the specs above and the directions), `config` (a case from
TOML), `frames` (MAVLink frames in a datagram, read and patched), `rewrites`, `injections`,
`counters` (the stats), `link_model`, `core`, `udp`, and `command` (the body of
``sim-bridge relay``). This package re-exports their public names, so
``from sim_bridge.relay import X`` keeps working.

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

from sim_bridge.relay.case import DIRECTIONS as DIRECTIONS
from sim_bridge.relay.case import DOWN, UP, Faults, Injection, RelayConfig, Rewrite, Window
from sim_bridge.relay.command import CLI_FAULT_FLAGS as CLI_FAULT_FLAGS
from sim_bridge.relay.command import config_from_args as config_from_args
from sim_bridge.relay.command import run_from_args as run_from_args
from sim_bridge.relay.config import load_relay_config, relay_config_from_table
from sim_bridge.relay.core import PacketEvent, RelayCore
from sim_bridge.relay.counters import DirectionCounters
from sim_bridge.relay.frames import frame_header, read_field, split_frames
from sim_bridge.relay.link_model import LinkModel
from sim_bridge.relay.udp import UdpRelay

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
