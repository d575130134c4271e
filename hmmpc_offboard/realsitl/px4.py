"""A real PX4 SIH SITL (instance 0), started clean, and one flight on it.

Owns `Px4Sih`: parameters, dataman and eeprom deleted, ``PX4_SYS_AUTOSTART=10040`` quadx,
headless; started once its UDP ports are free, ready at its ``Ready for takeoff``, stopped
by the pid started here (`process.SitlProcess`). And `fly_px4_sih`: a clean start,
``settle_s`` after READY, one flight (`flights.run_flight`), PX4 stopped; the flight's record.
Only one PX4 may run at a time (its UDP ports are fixed).
"""

from __future__ import annotations

import math
import os
import shutil
import time
from pathlib import Path
from typing import Any

from hmmpc_offboard.realsitl.flights import fly_controller, run_flight
from hmmpc_offboard.realsitl.process import (
    SitlProcess,
    noteworthy_lines,
    udp_port_free,
    wait_ports,
)
from hmmpc_offboard.runtime.missions import load_mission

__all__ = ["CONNECT", "PX4_PORTS", "READY", "SETTLE_S", "Px4Sih", "clean_rootfs", "fly_px4_sih"]

CONNECT = "udpin://0.0.0.0:14540"
PX4_ENV = {
    "PX4_SYS_AUTOSTART": "10040",
    "PX4_SIMULATOR": "sihsim",
    "PX4_SIM_MODEL": "sihsim_quadx",
    "HEADLESS": "1",
}
# UDP ports an instance-0 PX4 SITL binds (its five MAVLink links) and our
# onboard-link listener; one taken means another PX4 or client is still there.
PX4_PORTS = (18570, 14580, 14280, 13030, 19450, 14540)
READY = "Ready for takeoff"
# Wait after READY before a controller starts: both then take off with an EKF of the same
# age (hmmpc's own start-up takes seconds more than the px4-own client's; PX4 still says
# "heading estimate not stable" around READY).
SETTLE_S = 5.0
# Console lines worth reporting (warnings, failsafes) after READY: the boot's own remarks
# (this build has no gyro_fft and no uXRCE-DDS client; no LED) are left out with it.
HARMLESS = ("IMU_GYRO_FFT_EN", "UXRCE_DDS", "uxrce_dds_client", "/dev/led0")
NOTEWORTHY = ("WARN", "ERROR", "fail", "Fail", "denied", "lost")


def clean_rootfs(build: Path) -> None:
    """Instance 0's parameters, dataman and eeprom deleted: PX4 starts as new."""
    root = build / "rootfs" / "0"
    for p in root.glob("parameters*.bson"):
        p.unlink()
    (root / "dataman").unlink(missing_ok=True)
    shutil.rmtree(root / "eeprom", ignore_errors=True)


class Px4Sih(SitlProcess):
    """One PX4 SIH instance 0, started clean from ``build_dir`` (see the module doc)."""

    BUSY = "UDP ports {busy} still taken: another PX4 or client runs"
    READY_TIMEOUT_S = 60.0

    def __init__(self, build_dir: str | Path, console_log: str | Path) -> None:
        super().__init__(console_log)
        self.build = Path(build_dir).resolve()
        self.ready_after_s = math.nan

    def clean(self) -> None:
        clean_rootfs(self.build)

    def env(self) -> dict[str, str]:
        """PX4's environment: this process's, with the SIH airframe."""
        return {**os.environ, **PX4_ENV}

    def start(self, ready_timeout_s: float | None = None, ports_timeout_s: float = 60.0) -> None:
        if not (self.build / "bin" / "px4").is_file():
            raise FileNotFoundError(f"{self.build}/bin/px4: no PX4 SITL build there")
        wait_ports(udp_port_free, PX4_PORTS, ports_timeout_s, self.BUSY)
        self.clean()
        self.ready_after_s = self._spawn(
            ["./bin/px4", "-d", "-i", "0"],
            self.build,
            READY,
            self.READY_TIMEOUT_S if ready_timeout_s is None else ready_timeout_s,
            self.env(),
        )

    def noteworthy_lines(self, limit: int = 40) -> list[str]:
        text = self.console_text()
        text = text[text.find(READY) :] if READY in text else text
        return noteworthy_lines(text, NOTEWORTHY, HARMLESS, limit)

    def newest_ulog(self) -> str | None:
        logs = sorted(
            (self.build / "rootfs" / "0" / "log").rglob("*.ulg"), key=lambda p: p.stat().st_mtime
        )
        if logs and logs[-1].stat().st_mtime >= time.time() - (time.monotonic() - self.t_start_w):
            return str(logs[-1])
        return None


def fly_px4_sih(
    px4_build: Path,
    mission: Path,
    controller: str,
    name: str,
    out_dir: Path,
    vehicle: Path,
    settle_s: float = SETTLE_S,
    hmmpc_controller: Path | None = None,
) -> dict[str, Any]:
    """One clean PX4 start, ``settle_s`` after its READY, one flight, PX4 stopped; the
    flight's record."""
    csv = out_dir / f"{name}.csv"
    rec: dict[str, Any] = {
        "name": name, "mission": mission.stem, "controller": controller, "csv": str(csv),
    }  # fmt: skip
    duration = load_mission(mission).duration_s
    px4 = Px4Sih(px4_build, out_dir / f"{name}.px4.log")

    def start() -> dict[str, Any]:
        px4.start()
        time.sleep(settle_s)
        return {"px4_ready_after_s": round(px4.ready_after_s, 2)}

    def fly() -> dict[str, Any]:
        hmmpc = {"vehicle": vehicle, "timeout_s": duration + 240, "controller": hmmpc_controller}
        return fly_controller(controller, mission, csv, out_dir / f"{name}.out", hmmpc, CONNECT)

    def stop() -> dict[str, Any]:
        px4.stop()
        return {"px4_noteworthy": px4.noteworthy_lines(), "ulog": px4.newest_ulog()}

    return run_flight(rec, csv, start, fly, stop)
