"""FlightLog: numeric CSV, sidecar metadata, and at most 0.5 s lost to a SIGKILL."""

from __future__ import annotations

import json
import math
import os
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
