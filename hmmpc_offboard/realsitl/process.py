"""A real autopilot SITL as a process group of its own, and the port checks before a start.

Owns `SitlProcess` (start a command, wait until its console says a marker, stop it by the
pid started here, never by name; the one live instance stopped at exit) and the
free-port tests a start waits on: real SITLs bind fixed ports, so one runs at a time.
"""

from __future__ import annotations

import atexit
import contextlib
import math
import os
import signal
import socket
import subprocess
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

__all__ = [
    "SitlProcess",
    "noteworthy_lines",
    "on_sigterm",
    "tcp_port_free",
    "udp_port_free",
    "wait_ports",
]


def _bind_free(kind: int, host: str, port: int) -> bool:
    s = socket.socket(socket.AF_INET, kind)
    if kind == socket.SOCK_STREAM:
        # SO_REUSEADDR: a connection of the last flight in TIME_WAIT is not a running SITL.
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    try:
        s.bind((host, port))
        return True
    except OSError:
        return False
    finally:
        s.close()


def udp_port_free(port: int) -> bool:
    """Whether a UDP socket can bind ``port`` on every interface."""
    return _bind_free(socket.SOCK_DGRAM, "0.0.0.0", port)


def tcp_port_free(port: int) -> bool:
    """Whether a TCP socket can bind ``port`` on 127.0.0.1."""
    return _bind_free(socket.SOCK_STREAM, "127.0.0.1", port)


def wait_ports(
    free: Callable[[int], bool], ports: tuple[int, ...], timeout_s: float, busy_text: str
) -> None:
    """Until every port of ``ports`` is ``free``, polled each second; after ``timeout_s``
    a RuntimeError (``busy_text`` formatted with the list of taken ports as ``busy``)."""
    end = time.monotonic() + timeout_s
    while not all(free(p) for p in ports):
        if time.monotonic() > end:
            busy = [p for p in ports if not free(p)]
            raise RuntimeError(busy_text.format(busy=busy))
        time.sleep(1.0)


def noteworthy_lines(
    text: str, keys: tuple[str, ...], harmless: tuple[str, ...] = (), limit: int = 40
) -> list[str]:
    """The first ``limit`` distinct stripped console lines holding one of ``keys`` and none
    of ``harmless``, in order."""
    seen: list[str] = []
    for ln in text.splitlines():
        ln = ln.strip()
        if any(k in ln for k in keys) and not any(h in ln for h in harmless) and ln not in seen:
            seen.append(ln)
    return seen[:limit]


def on_sigterm(_sig: int, _frame: Any) -> None:
    """A benchmark's SIGTERM handler: exit through the finally blocks (the SITL stopped)."""
    raise SystemExit(143)


class SitlProcess:
    """A real autopilot SITL run as a process group of its own (setsid: a Ctrl-C here does
    not reach it, and `stop` ends its children with it), its console in ``console_log``.
    Only one runs at a time (fixed ports): `_live` is the one atexit / SIGTERM stop."""

    _live: SitlProcess | None = None

    def __init__(self, console_log: str | Path) -> None:
        self.console_log = Path(console_log)
        self.proc: subprocess.Popen[bytes] | None = None
        self.t_start_w = math.nan

    def _spawn(
        self, cmd: list[str], cwd: Path, marker: str, timeout_s: float, env: dict | None = None
    ) -> float:
        """Start ``cmd`` and wait until its console says ``marker``: seconds it took."""
        self.console_log.parent.mkdir(parents=True, exist_ok=True)
        out = self.console_log.open("wb")
        self.t_start_w = time.monotonic()
        self.proc = subprocess.Popen(
            cmd,
            cwd=cwd,
            env=env,
            stdin=subprocess.DEVNULL,
            stdout=out,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )
        out.close()
        SitlProcess._live = self
        while marker not in self.console_text():
            if self.proc.poll() is not None:
                raise RuntimeError(f"{cmd[0]} exited with {self.proc.returncode} before {marker!r}")
            if time.monotonic() - self.t_start_w > timeout_s:
                raise RuntimeError(f"{cmd[0]}: no {marker!r} within {timeout_s:g} s")
            time.sleep(0.1)
        return time.monotonic() - self.t_start_w

    def console_text(self) -> str:
        try:
            return self.console_log.read_text(errors="replace")
        except FileNotFoundError:
            return ""

    def stop(self) -> None:
        """SIGTERM to the process group started here, SIGKILL after 5 s."""
        p, self.proc = self.proc, None
        if SitlProcess._live is self:
            SitlProcess._live = None
        if p is None or p.poll() is not None:
            return
        for sig in (signal.SIGTERM, signal.SIGKILL):
            with contextlib.suppress(ProcessLookupError):
                os.killpg(p.pid, sig)
            try:
                p.wait(timeout=5.0)
                break
            except subprocess.TimeoutExpired:
                continue
        # Children (PX4's rcS shell and px4-* clients) may outlive the leader briefly.
        with contextlib.suppress(ProcessLookupError):
            os.killpg(p.pid, signal.SIGKILL)

    @staticmethod
    def stop_live() -> None:
        if SitlProcess._live is not None:
            SitlProcess._live.stop()


atexit.register(SitlProcess.stop_live)
