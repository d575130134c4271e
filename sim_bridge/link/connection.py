"""Connection strings of the bridge side, in both grammars, parsed into a `BridgeLinkSpec`.

pymavlink's ``udpin:0.0.0.0:14540`` / ``udpout:...`` / ``tcp:...`` / ``tcpin:...`` /
``/dev/ttyUSB0,57600`` and MAVSDK's ``udpin://`` / ``udpout://`` / ``tcpin://`` /
``tcpout://`` / ``serial:///dev/ttyACM0:57600`` / legacy ``udp://:14540``, as
``sim-bridge run --link`` takes them. The kinds are the bridge's view (``udpin`` listens,
``udpout`` speaks first; `sim_bridge.link.transports.open_transport` opens them). The
client has its own grammar (`hmmpc_offboard.mavlink.connection.parse_connection`).
"""

from __future__ import annotations

from dataclasses import dataclass

from hmmpc_common.errors import ConfigError

__all__ = ["BridgeLinkSpec", "parse_bridge_connection"]


@dataclass(frozen=True)
class BridgeLinkSpec:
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


def parse_bridge_connection(conn: str, default_host: str = "127.0.0.1") -> BridgeLinkSpec:
    """Parse a pymavlink or MAVSDK connection string (both grammars, see module doc)."""
    s = conn.strip()
    if "://" in s:
        scheme, rest = s.split("://", 1)
        scheme = scheme.lower()
        if scheme == "serial":
            dev, _, baud = rest.rpartition(":")
            if not dev or not baud.isdigit():
                raise ConfigError(f"connection {conn!r}: serial needs serial:///dev/X:BAUD")
            return BridgeLinkSpec("serial", device=dev, baud=int(baud))
        legacy = {"udp": "udpin", "tcp": "tcpout"}
        kind = legacy.get(scheme, scheme)
        if kind not in ("udpin", "udpout", "tcpin", "tcpout"):
            raise ConfigError(f"connection {conn!r}: unknown scheme {scheme!r}")
        host, _, port = rest.rpartition(":")
        if not port:
            raise ConfigError(f"connection {conn!r}: missing port")
        return BridgeLinkSpec(kind, host or default_host, _port(port, conn))
    if s.startswith("/") or s.upper().startswith("COM"):
        dev, _, baud = s.replace(":", ",").partition(",")
        baud = baud.replace("baud=", "")
        return BridgeLinkSpec("serial", device=dev, baud=int(baud) if baud.isdigit() else 57600)
    parts = s.split(":")
    if len(parts) == 3:
        kind = {"udp": "udpin", "tcp": "tcpout"}.get(parts[0].lower(), parts[0].lower())
        if kind not in ("udpin", "udpout", "tcpin", "tcpout"):
            raise ConfigError(f"connection {conn!r}: unknown kind {parts[0]!r}")
        return BridgeLinkSpec(kind, parts[1] or default_host, _port(parts[2], conn))
    raise ConfigError(
        f"connection {conn!r}: expected e.g. udpin:127.0.0.1:14540, udpin://:14540, "
        "tcpin:127.0.0.1:5760 or serial:///dev/ttyACM0:57600"
    )
