"""Every exit is safe: a flight log that fails mid-flight (a full disk, EIO) stops logging and
never the flight; the log's metadata gets the events and a result on every exit path.

Over the in-memory fake autopilot (tests/fakes/fake_autopilot.py), deterministic: the
runner's wall clock is the fake's simulated time. The signals themselves (SIGTERM, SIGHUP
to a real `hmmpc fly`) are tests/sitl/test_fly_signals.py.
"""

from __future__ import annotations

import errno
import gc
import json
import re
import shutil
import socket
from dataclasses import replace

import numpy as np
import pytest
from fakes.fake_autopilot import PX4_LAND, FakeAutopilot, Script

from hmmpc_offboard.cli import main
from hmmpc_offboard.errors import LinkError
from hmmpc_offboard.model import NominalModel
from hmmpc_offboard.runtime.config import FailsafeConfig, RunnerConfig
from hmmpc_offboard.runtime.flightlog import FlightLog, read_log
from hmmpc_offboard.runtime.missions import Mission
from hmmpc_offboard.runtime.runner import LOG_COLUMNS, Phase, Runner
from hmmpc_offboard.trajectory import Hover

MODEL = NominalModel(1.0, 9.80665, np.array([0.01, 0.01, 0.02]), 20.0, np.array([0.5, 0.5, 0.1]),
                     0.03)  # fmt: skip
CFG = RunnerConfig(controller="px4", fallback="none", settle_s=1.0)
HOVER = Mission("hover", Hover((0.0, 0.0, -3.0)), 4.0)


def free_port() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


class FailingDisk:
    """The log's file object once the disk is full (or the device gives EIO)."""

    def __init__(self, real, path, code):
        self.real, self.path, self.code = real, path, code

    def write(self, _text):
        raise OSError(self.code, "I/O failed", str(self.path))

    def flush(self):
        raise OSError(self.code, "I/O failed", str(self.path))

    def close(self):
        self.real.close()


def fly_with_a_failing_log(tmp_path, cfg=CFG, code=errno.ENOSPC, at=Phase.MISSION):
    ap = FakeAutopilot("px4", Script())
    log = FlightLog(tmp_path / "f.csv", LOG_COLUMNS, wall=ap.wall)
    notes = []

    def progress(d):
        if "note" in d:
            notes.append(d["note"])

    runner = Runner(ap.make_link(), MODEL, HOVER, cfg, wall=ap.wall, log=log, progress=progress)
    runner.setup()
    while runner.step(0.002):
        if runner.phase == at and not isinstance(log._fh, FailingDisk | None):
            log._fh = FailingDisk(log._fh, log.path, code)
        assert ap.t < 120.0, runner.events[-5:]
    runner.close()
    meta = json.loads((tmp_path / "f.csv.meta.json").read_text())
    return runner.result, runner, ap, meta, notes


@pytest.mark.slow
@pytest.mark.parametrize("code", [errno.ENOSPC, errno.EIO], ids=["ENOSPC", "EIO"])
def test_a_log_failing_mid_mission_stops_logging_and_the_mission_completes(tmp_path, code):
    # Before: the OSError left the flight loop: `hmmpc fly` exited mid-air with rc 2,
    # nothing requested, the vehicle left in OFFBOARD.
    res, runner, ap, meta, notes = fly_with_a_failing_log(tmp_path, code=code)
    name = errno.errorcode[code]
    assert res.outcome == "completed", res
    assert (res.safe_mode, res.confirmed) == ("AUTO.LAND", True)
    assert not ap.armed and ap.custom_mode == PX4_LAND
    said = [e for _, e in runner.events if e.startswith("log write failed")]
    assert len(said) == 1, runner.events
    assert name in said[0] and "logging stopped, flight continues" in said[0]
    assert str(tmp_path / "f.csv") in said[0]
    assert len(notes) == 1 and "log write failed" in notes[0]  # on the console too
    # The sidecar still has the run: events, result, and the log's error.
    assert meta["result"]["outcome"] == "completed"
    assert any(e.startswith("log write failed") for _, e in meta["events"])
    assert meta["log_error"]["errno"] == name and meta["log_rows_dropped"] > 100
    # What was written before the error is a readable log of the take-off.
    cols = read_log(tmp_path / "f.csv")
    assert 0 < len(cols["t_s"]) and np.nanmax(cols["phase"]) <= Phase.MISSION


@pytest.mark.slow
def test_the_log_folder_removed_mid_mission_stops_logging_and_the_mission_completes(
    tmp_path, capsys
):
    # Before: the rows went into the removed file unnoticed, then closing the log raised
    # FileNotFoundError out of the run (after the landing): rc 2, no summary.
    ap = FakeAutopilot("px4", Script())
    log = FlightLog(tmp_path / "logs" / "f.csv", LOG_COLUMNS, wall=ap.wall)
    runner = Runner(ap.make_link(), MODEL, HOVER, CFG, wall=ap.wall, log=log)
    runner.setup()
    while runner.step(0.002):
        if runner.phase == Phase.MISSION and (tmp_path / "logs").exists():
            shutil.rmtree(tmp_path / "logs")
        assert ap.t < 120.0
    runner.close()
    assert runner.result.outcome == "completed" and runner.result.confirmed, runner.result
    said = [e for _, e in runner.events if e.startswith("log write failed")]
    assert len(said) == 1 and "ENOENT" in said[0] and "flight continues" in said[0], said
    assert "metadata" in capsys.readouterr().err  # the sidecar had nowhere to go: said
    assert not (tmp_path / "logs").exists()


def test_log_error_land_lands_as_a_first_ctrl_c_and_confirms_it(tmp_path):
    cfg = replace(CFG, failsafe=FailsafeConfig(log_error="land"))
    res, runner, ap, meta, _notes = fly_with_a_failing_log(tmp_path, cfg=cfg)
    assert res.outcome == "interrupted", res
    assert (res.safe_mode, res.confirmed) == ("AUTO.LAND", True)
    assert "log write failed (ENOSPC)" in res.reason and "Ctrl-C" not in res.reason
    assert not ap.armed and ap.custom_mode == PX4_LAND
    said = [e for _, e in runner.events if e.startswith("log write failed")]
    assert "landing (failsafe.log_error = land)" in said[0]
    # It landed before the mission's end (the mission phase ended early).
    t_fail = next(t for t, e in runner.events if e.startswith("log write failed"))
    t_land = next(t for t, e in runner.events if e == "phase LAND")
    assert t_land - t_fail < 0.5
    assert runner.interrupts == 1  # a later Ctrl-C is the second: hold and exit
    assert meta["result"]["outcome"] == "interrupted"


def test_log_error_land_before_take_off_flies_nothing(tmp_path):
    cfg = replace(CFG, failsafe=FailsafeConfig(log_error="land"))
    res, _runner, ap, _meta, _notes = fly_with_a_failing_log(tmp_path, cfg=cfg, at=Phase.PRESTREAM)
    assert res.outcome == "interrupted" and "nothing flown" in res.reason, res
    # (the failure shows at the first row after the link probe that opens PRESTREAM)
    assert re.search(r"log write failed \(ENOSPC\) during (prestream|set_mode)", res.reason)
    assert not [cm for _, cm in ap.mode_log]  # no mode change
    assert not [c for c, _ in ap.acks_sent if c == 400] and not ap.armed  # no ARM sent


def test_a_second_interrupt_after_a_log_error_land_holds_and_exits(tmp_path):
    # Documented: log_error = "land" is a first Ctrl-C; the next one holds and exits.
    cfg = replace(CFG, failsafe=FailsafeConfig(log_error="land"))
    ap = FakeAutopilot("px4", Script())
    log = FlightLog(tmp_path / "f.csv", LOG_COLUMNS, wall=ap.wall)
    runner = Runner(ap.make_link(), MODEL, HOVER, cfg, wall=ap.wall, log=log)
    runner.setup()
    while runner.step(0.002):
        if runner.phase == Phase.MISSION and not isinstance(log._fh, FailingDisk | None):
            log._fh = FailingDisk(log._fh, log.path, errno.ENOSPC)
        if runner.phase == Phase.LAND and runner.interrupts == 1:
            runner.interrupt("SIGTERM")
        assert ap.t < 120.0
    runner.close()
    res = runner.result
    assert res.outcome == "interrupted" and res.safe_mode == "AUTO.LOITER", res
    assert "second SIGTERM" in res.reason


def test_sigterm_lands_and_the_reason_and_events_name_it(tmp_path):
    ap = FakeAutopilot("px4", Script())
    log = FlightLog(tmp_path / "f.csv", LOG_COLUMNS, wall=ap.wall)
    runner = Runner(ap.make_link(), MODEL, HOVER, CFG, wall=ap.wall, log=log)
    runner.setup()
    while runner.step(0.002):
        if runner.phase == Phase.MISSION and not runner.interrupts:
            runner.interrupt("SIGTERM")
        assert ap.t < 120.0
    runner.close()
    res = runner.result
    assert res.outcome == "interrupted" and res.reason == "SIGTERM", res
    assert (res.safe_mode, res.confirmed) == ("AUTO.LAND", True)
    assert not ap.armed
    assert "SIGTERM: handled as Ctrl-C number 1" in [e for _, e in runner.events]
    meta = json.loads((tmp_path / "f.csv.meta.json").read_text())
    assert meta["result"]["reason"] == "SIGTERM" and meta["events"]


class Boom(Exception):
    pass


@pytest.mark.parametrize("exc", [Boom("controller bug"), LinkError("serial port gone"),
                                 KeyboardInterrupt()], ids=["bug", "link", "keyboard"])  # fmt: skip
def test_a_run_that_raises_still_writes_events_and_a_result_to_the_meta(tmp_path, exc):
    # Before: the meta of a run that raised had neither a result nor (with the exception
    # from a full disk) events.
    ap = FakeAutopilot("px4", Script())
    log = FlightLog(tmp_path / "f.csv", LOG_COLUMNS, wall=ap.wall)
    runner = Runner(ap.make_link(), MODEL, HOVER, CFG, wall=ap.wall, log=log)
    tick = runner._tick

    def failing_tick(t):
        if runner.phase == Phase.MISSION:
            raise exc
        tick(t)

    runner._tick = failing_tick
    try:
        with pytest.raises(type(exc)):
            runner.run()
    finally:
        gc.unfreeze()
    meta = json.loads((tmp_path / "f.csv.meta.json").read_text())
    assert meta["result"]["outcome"] == "aborted", meta["result"]
    assert type(exc).__name__ in meta["result"]["reason"]
    assert any(e == "phase MISSION" for _, e in meta["events"])
    assert not list(tmp_path.glob("*.tmp"))


def test_fly_with_a_log_that_cannot_be_created_exits_2_naming_it_before_anything(tmp_path, capsys):
    # Before: the log's ConfigError was masked by the sidecar write in close, which failed
    # the same way: "f.csv.meta.tmp: Not a directory".
    blocker = tmp_path / "file"
    blocker.write_text("")
    log = blocker / "sub" / "f.csv"
    rc = main(["fly", "--connect", f"udpin://127.0.0.1:{free_port()}", "--controller", "px4",
               "--log", str(log), "--connect-timeout-s", "1"])  # fmt: skip
    err = capsys.readouterr().err
    assert rc == 2, err
    assert err.startswith(f"hmmpc fly: {blocker}") and "cannot write the flight log" in err
    assert "Traceback" not in err and ".tmp" not in err
