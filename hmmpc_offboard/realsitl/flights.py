"""One flight against a real SITL: the controller flown, the SITL started and stopped around
it, the log scored.

Owns `run_hmmpc` (``python -m hmmpc_offboard.cli fly`` as a subprocess of its own process
group, its result from the log's ``.meta.json``; Ctrl-C, i.e. land, on a timeout),
`fly_controller` (hmmpc, or the autopilot's own position controller of `own_flight`) and
`run_flight` (start, fly, stop whatever happened, `metrics.flight_metrics` of the log: the
flight's record; a failure is recorded in it, outcome "error"). Shared by PX4 SIH
(`realsitl.px4`), ArduCopter SITL (`realsitl.ardupilot`) and the HIL flights
(`evaluation.hil_flight`). Units SI; times s.
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from hmmpc_offboard.realsitl.metrics import MISSION_PHASE, flight_metrics
from hmmpc_offboard.realsitl.own_flight import fly_px4_own
from hmmpc_offboard.runtime.flightlog import read_log

__all__ = ["ROOT", "fly_controller", "run_flight", "run_hmmpc", "truth_samples"]

ROOT = Path(__file__).resolve().parents[2]  # the checkout hmmpc flies from (cwd of its runs)


def run_hmmpc(
    mission: Path,
    csv: Path,
    stdout_path: Path,
    *,
    vehicle: Path,
    timeout_s: float,
    connect: str,
    controller: Path | None = None,
    extra_args: Sequence[str] = (),
) -> dict[str, Any]:
    """``hmmpc fly`` as a subprocess (``extra_args`` appended to its command line); its
    result from the log's metadata."""
    cmd = [
        sys.executable, "-m", "hmmpc_offboard.cli", "fly", "--connect", connect,
        "--vehicle", str(vehicle), "--mission", str(mission), "--log", str(csv),
    ]  # fmt: skip
    if controller is not None:
        cmd += ["--controller", str(controller)]
    cmd += list(extra_args)
    with stdout_path.open("wb") as out:
        p = subprocess.Popen(
            cmd, cwd=ROOT, stdout=out, stderr=subprocess.STDOUT, start_new_session=True
        )
        try:
            rc = p.wait(timeout=timeout_s)
            timed_out = False
        except subprocess.TimeoutExpired:
            timed_out = True
            os.killpg(p.pid, signal.SIGINT)  # hmmpc's Ctrl-C: land
            try:
                rc = p.wait(timeout=90.0)
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)
                rc = p.wait()
        finally:
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait()
    meta_path = csv.with_name(csv.name + ".meta.json")
    meta = json.loads(meta_path.read_text()) if meta_path.is_file() else {}
    res = dict(meta.get("result") or {})
    if not res:
        tail = stdout_path.read_text(errors="replace").strip().splitlines()[-3:]
        res = {"outcome": "crashed", "reason": " | ".join(tail) or f"exit code {rc}"}
    if timed_out:
        res["outcome"], res["reason"] = "timeout", f"no end within {timeout_s:g} s"
    res["returncode"] = rc
    res["events"] = meta.get("events", [])
    res["command"] = " ".join(cmd)
    return res


def truth_samples(csv: Path) -> int | None:
    """MISSION rows of the log with a finite ``truth_pos_n_m`` (None: no truth column)."""
    try:
        cols = read_log(csv)
    except Exception:
        return None
    if "truth_pos_n_m" not in cols:
        return None
    m = cols["phase"] == MISSION_PHASE
    return int(sum(1 for v in cols["truth_pos_n_m"][m] if math.isfinite(v)))


def fly_controller(
    controller: str,
    mission: Path,
    csv: Path,
    stdout_path: Path,
    hmmpc: dict[str, Any],
    connect: str,
    own: tuple[str, Callable[..., dict[str, Any]]] = ("px4-own", fly_px4_own),
) -> dict[str, Any]:
    """One flight by ``controller``: hmmpc (``hmmpc``: `run_hmmpc`'s keywords) or the
    autopilot's own position controller (``own``: its name and its flight function)."""
    if controller == "hmmpc":
        return run_hmmpc(mission, csv, stdout_path, connect=connect, **hmmpc)
    if controller == own[0]:
        return own[1](mission, csv, connect=connect)
    raise ValueError(f"controller {controller!r}: allowed hmmpc, {own[0]}")


def run_flight(
    rec: dict[str, Any],
    csv: Path,
    start: Callable[[], dict[str, Any]],
    fly: Callable[[], dict[str, Any]],
    stop: Callable[[], dict[str, Any]],
) -> dict[str, Any]:
    """Start the SITL, fly, stop it whatever happened, score the log: the flight's record.
    A failure is recorded in it (outcome "error"); the benchmark goes on."""
    w0 = time.monotonic()
    try:
        rec.update(start())
        w1 = time.monotonic()
        res = fly()
        rec["flight_wall_s"] = round(time.monotonic() - w1, 1)
        rec.update(res)
    except Exception as exc:
        rec["outcome"], rec["reason"] = "error", f"{type(exc).__name__}: {exc}"
    finally:
        rec.update(stop())
        rec["wall_s"] = round(time.monotonic() - w0, 1)
    if csv.is_file():
        try:
            rec["metrics"] = flight_metrics(csv)
        except Exception as exc:
            rec["metrics_error"] = f"{type(exc).__name__}: {exc}"
        rec["truth_samples"] = truth_samples(csv)
    return rec
