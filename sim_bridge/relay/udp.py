"""`UdpRelay`: the relay on loopback UDP sockets, its clock, `pump` and a thread runner.

Topology and time base: `sim_bridge.relay`. Binds and sends on 127.x only.
"""

from __future__ import annotations

import logging
import math
import select
import socket
import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from hmmpc_common.errors import ConfigError
from sim_bridge.relay.case import _FOREVER_S, DIRECTIONS, DOWN, UP, Injection, RelayConfig, Rewrite
from sim_bridge.relay.core import PacketEvent, RelayCore

log = logging.getLogger("sim_bridge.relay")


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
