"""FlightLog: numeric CSV, sidecar metadata, and at most 0.5 s lost to a SIGKILL."""

from __future__ import annotations

import errno
import io
import json
import math
import os
import shutil
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from hmmpc_offboard.runtime.flightlog import FlightLog, read_log

ROOT = Path(__file__).resolve().parents[4]


class FakeWall:
    def __init__(self):
        self.t = 0.0

    def __call__(self):
        return self.t


def test_rows_are_numeric_and_flushed_within_the_interval(tmp_path):
    wall = FakeWall()
    path = tmp_path / "log.csv"
    log = FlightLog(path, ["t_s", "x", "flag"], meta={"controller": "hmmpc"}, wall=wall).open()
    log.append({"t_s": 0.0, "x": 1.5, "flag": True})
    assert path.read_text() == "t_s,x,flag\n"  # buffered
    wall.t = 0.26
    log.append({"t_s": 0.26, "x": math.nan})
    text = path.read_text().splitlines()
    assert text == ["t_s,x,flag", "0,1.5,1", "0.26,,"]
    log.close()
    cols = read_log(path)
    assert cols["x"][0] == 1.5 and math.isnan(cols["x"][1])
    meta = json.loads((tmp_path / "log.csv.meta.json").read_text())
    assert meta["controller"] == "hmmpc"


def test_unknown_column_is_an_error(tmp_path):
    log = FlightLog(tmp_path / "l.csv", ["a"]).open()
    with pytest.raises(KeyError):
        log.append({"b": 1})
    log.close()


def test_flush_interval_above_half_a_second_is_refused(tmp_path):
    with pytest.raises(ValueError, match="allowed"):
        FlightLog(tmp_path / "l.csv", ["a"], flush_interval_s=0.6)


WRITER = textwrap.dedent(
    """
    import sys, time
    from hmmpc_offboard.runtime.flightlog import FlightLog
    log = FlightLog(sys.argv[1], ["wall_s", "k"], flush_interval_s=0.25).open()
    k = 0
    print("ready", flush=True)
    while True:
        log.append({"wall_s": time.time(), "k": k})
        k += 1
        time.sleep(0.002)
    """
)


def test_sigkill_mid_flight_loses_at_most_half_a_second(tmp_path):
    path = tmp_path / "killed.csv"
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    proc = subprocess.Popen(
        [sys.executable, "-c", WRITER, str(path)], stdout=subprocess.PIPE, env=env
    )
    try:
        assert proc.stdout is not None and proc.stdout.readline().strip() == b"ready"
        time.sleep(1.3)
        t_kill = time.time()
        proc.send_signal(signal.SIGKILL)
        proc.wait(5)
    finally:
        if proc.poll() is None:
            proc.kill()
    cols = read_log(path)
    assert len(cols["k"]) > 100
    lost_s = t_kill - float(cols["wall_s"][-1])
    assert lost_s <= 0.5, f"lost {lost_s:.3f} s of log"


# -- I/O errors stop the log, never the flight ------------------------------------------------
class FullDisk:
    """A log file object on a disk that has just filled up: every write and flush raises
    ENOSPC, as a small tmpfs does once it is full."""

    def __init__(self, real, path):
        self.real, self.path, self.calls = real, path, 0

    def _enospc(self):
        self.calls += 1
        raise OSError(errno.ENOSPC, "No space left on device", str(self.path))

    def write(self, _text):
        self._enospc()

    def flush(self):
        self._enospc()

    def fileno(self):
        return self.real.fileno()

    def close(self):
        self.real.close()


def test_a_write_failing_with_enospc_disables_the_log_records_it_and_never_raises(tmp_path):
    # Before: the OSError went up through append() into the flight loop: `hmmpc fly` exited
    # with "No space left on device" (rc 2) mid-air, nothing requested.
    wall = FakeWall()
    path = tmp_path / "full.csv"
    log = FlightLog(path, ["t_s", "x"], meta={"controller": "px4"}, wall=wall).open()
    told = []
    log.on_error = told.append
    log.append({"t_s": 0.0, "x": 1.0})
    wall.t = 0.3
    log.append({"t_s": 0.3, "x": 2.0})  # flushed: on disk
    log._fh = FullDisk(log._fh, path)
    for k in range(1, 50):
        wall.t = 0.3 + 0.1 * k
        log.append({"t_s": wall.t, "x": 3.0})  # no exception, whatever the disk says
        log.tick()
    log.close()
    assert log.disabled and log.error is not None
    assert log.error["errno"] == "ENOSPC" and log.error["path"] == str(path)
    assert told == [log.error_text] and "ENOSPC" in told[0] and str(path) in told[0]
    assert log.rows_written == 2 and log.rows_dropped > 40
    # What reached the disk before the error is still a readable log.
    assert read_log(path)["x"].tolist() == [1.0, 2.0]
    # The sidecar (another file: here it still fits) says what happened.
    assert log.update_meta(result={"outcome": "completed"})
    meta = json.loads((tmp_path / "full.csv.meta.json").read_text())
    assert meta["log_error"]["errno"] == "ENOSPC" and meta["result"]["outcome"] == "completed"


def test_a_failing_meta_write_leaves_no_temp_file_keeps_the_old_sidecar_and_never_raises(
    tmp_path, monkeypatch, capsys
):
    # Before: the disk filled while the sidecar was rewritten: the OSError went up through
    # close, and a 0-byte temporary file was left beside the log.
    path = tmp_path / "f.csv"
    log = FlightLog(path, ["t_s"], meta={"controller": "px4"}).open()
    meta_path = tmp_path / "f.csv.meta.json"
    before = meta_path.read_text()
    real_open = io.open

    class Full:
        def __init__(self, fh):
            self.fh = fh

        def write(self, _text):
            raise OSError(errno.ENOSPC, "No space left on device")

        def __getattr__(self, name):
            return getattr(self.fh, name)

        def __enter__(self):
            return self

        def __exit__(self, *exc):
            self.fh.close()

    def full_for_temp_files(file, mode="r", *args, **kwargs):
        fh = real_open(file, mode, *args, **kwargs)  # the file is created, as on a full disk
        return Full(fh) if str(file).endswith(".tmp") and "w" in mode else fh

    monkeypatch.setattr(io, "open", full_for_temp_files)
    assert log.update_meta(events=[(1.0, "x")], result={"outcome": "completed"}) is False
    log.close()
    monkeypatch.undo()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["f.csv", "f.csv.meta.json"]
    assert meta_path.read_text() == before  # the old sidecar, whole
    assert "ENOSPC" in log.meta_error
    err = capsys.readouterr().err
    assert "f.csv.meta.json not written" in err and "ENOSPC" in err


def test_a_log_folder_removed_mid_flight_stops_the_log_and_close_never_raises(tmp_path, capsys):
    # Before: rows went on into the removed file unnoticed, and close raised
    # FileNotFoundError (the sidecar's folder was gone) after the flight.
    wall = FakeWall()
    folder = tmp_path / "logs"
    log = FlightLog(folder / "f.csv", ["t_s"], wall=wall).open()
    log.append({"t_s": 0.0})
    shutil.rmtree(folder)
    for k in range(1, 10):
        wall.t = 0.3 * k
        log.append({"t_s": wall.t})
    assert log.disabled and log.error["errno"] == "ENOENT", log.error
    log.close()
    assert log.update_meta(result={"outcome": "completed"}) is False
    assert "f.csv.meta.json not written" in capsys.readouterr().err
    assert not folder.exists()  # nothing recreated behind the user's back
