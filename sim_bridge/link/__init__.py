"""MAVLink side of the bundled SITL: everything that touches bytes and sockets.

One module per concern, composed by the `Endpoint`:

- `sim_bridge.link.connection`: connection strings in both grammars (pymavlink
  ``udpin:0.0.0.0:14540`` / ``tcpin:...`` / ``/dev/ttyUSB0,57600`` and MAVSDK ``udpin://``
  / ``udpout://`` / ``tcpin://`` / ``tcpout://`` / ``serial:///dev/ttyACM0:57600`` /
  legacy ``udp://:14540``), parsed by `parse_bridge_connection` into a `BridgeLinkSpec`;
- `sim_bridge.link.transports`: the byte pipes (`BridgeTransport`; `UdpTransport`,
  `TcpServerTransport`, `TcpClientTransport`, `SerialTransport`, opened from a spec by
  `open_transport`), non-blocking, polled from the bridge loop;
- `sim_bridge.link.framing`: the strict frame parser (`Framer`) whose drops are counted by
  reason, frame field readers, and `encode_set_attitude_target` (the thrust_body extension
  pymavlink lacks);
- `sim_bridge.link.signing`: MAVLink 2 signing (`BridgeSigning`: key, unsigned allow-list,
  replay window; `load_signing_key`);
- `sim_bridge.link.outbound`: one builder per outbound telemetry message, in a table keyed
  by message id, and the `TelemetrySource` they read; the SITL home and `ned_to_geo`;
- `sim_bridge.link.endpoint`: the `Endpoint` (per-link state, inbound dispatch by message
  id, commands, streams and their rate tables, services), with its collaborators
  `sim_bridge.link.param_protocol` (PARAM_*), `sim_bridge.link.mission` (the empty
  mission) and `sim_bridge.link.reports` (STATUSTEXT, PX4's EVENT);
- `sim_bridge.link.ids`: the MAVLink message / command ids and the bridge's address.

Conventions: times on the wire are simulated time (``time_boot_ms``, ``time_usec`` since
bridge boot; SYSTEM_TIME's unix time is the bridge's start epoch plus simulated time).
NED / FRD, quaternion [w, x, y, z] as MAVLink. What differs by autopilot (dialect, signing
allow-list, optional streams, report habits, version) is read off the autopilot's
personality (`sim_bridge.personality`), never compared by name here.
"""

from __future__ import annotations

from sim_bridge.link.connection import BridgeLinkSpec, parse_bridge_connection
from sim_bridge.link.endpoint import DEFAULT_RATES_HZ, GCS_RATES_HZ, Endpoint
from sim_bridge.link.framing import Framer, encode_set_attitude_target
from sim_bridge.link.outbound import (
    HOME_ALT_M,
    HOME_LAT_DEG,
    HOME_LON_DEG,
    TelemetrySource,
    ned_to_geo,
)
from sim_bridge.link.signing import load_signing_key, signing_timestamp_now
from sim_bridge.link.transports import (
    BridgeTransport,
    SerialTransport,
    TcpClientTransport,
    TcpServerTransport,
    UdpTransport,
    is_addr_in_use,
    open_transport,
)

__all__ = [
    "DEFAULT_RATES_HZ",
    "GCS_RATES_HZ",
    "HOME_ALT_M",
    "HOME_LAT_DEG",
    "HOME_LON_DEG",
    "BridgeLinkSpec",
    "BridgeTransport",
    "Endpoint",
    "Framer",
    "SerialTransport",
    "TcpClientTransport",
    "TcpServerTransport",
    "TelemetrySource",
    "UdpTransport",
    "encode_set_attitude_target",
    "is_addr_in_use",
    "load_signing_key",
    "ned_to_geo",
    "open_transport",
    "parse_bridge_connection",
    "signing_timestamp_now",
]
