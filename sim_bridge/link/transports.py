"""Transports of the bridge: the byte pipes an `Endpoint` link reads and writes.

`BridgeTransport` is the interface (`recv` returns (chunk, is_datagram) pairs, `send` never
raises); `UdpTransport`, `TcpServerTransport`, `TcpClientTransport` and `SerialTransport`
implement it non-blocking, polled from the bridge loop, and `open_transport` opens the one a
`BridgeLinkSpec` names. The default layout is PX4 SITL's: the onboard/API link listens on
UDP 14580 and speaks first to 127.0.0.1:14540; the GCS link 18570 -> 14550. A UDP transport
latches onto the first peer that sends to it (PX4's behaviour). Nothing here parses bytes:
framing is `sim_bridge.link.framing`'s.
"""

from __future__ import annotations

import errno
import os
import socket
import time

from hmmpc_common.errors import ConfigError
from sim_bridge.link.connection import BridgeLinkSpec

__all__ = [
    "BridgeTransport",
    "SerialTransport",
    "TcpClientTransport",
    "TcpServerTransport",
    "UdpTransport",
    "is_addr_in_use",
    "open_transport",
]

_MAX_FRAMES_PER_POLL = 2000  # per link and tick: a flood cannot starve the physics


class BridgeTransport:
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


class UdpTransport(BridgeTransport):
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


class _StreamTransport(BridgeTransport):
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


class TcpServerTransport(_StreamTransport):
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


class TcpClientTransport(_StreamTransport):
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


class SerialTransport(BridgeTransport):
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


def open_transport(spec: BridgeLinkSpec, *, name: str, profile: str = "onboard") -> BridgeTransport:
    """Create the bridge-side transport for a connection string's `BridgeLinkSpec`.

    From the autopilot's side ``udpin`` listens (learns its peer), ``udpout`` speaks first
    to host:port from an ephemeral port, ``tcpin`` serves, ``tcpout`` connects.
    """
    if spec.kind == "udpin":
        return UdpTransport((spec.host, spec.port), None, name=name, profile=profile)
    if spec.kind == "udpout":
        return UdpTransport(("127.0.0.1", 0), (spec.host, spec.port), name=name, profile=profile)
    if spec.kind == "tcpin":
        return TcpServerTransport((spec.host, spec.port), name=name, profile=profile)
    if spec.kind == "tcpout":
        return TcpClientTransport((spec.host, spec.port), name=name, profile=profile)
    return SerialTransport(spec.device, spec.baud, name=name, profile=profile)


def is_addr_in_use(exc: OSError) -> bool:
    """True when ``exc`` is a bind refused because the port is taken."""
    return exc.errno == errno.EADDRINUSE
