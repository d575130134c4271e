"""The px4-sim lockstep protocol, checked against a recorded exchange with real PX4.

`tests/data/px4_hil_exchange.bin` is what crossed the TCP 4560 socket between the bridge and
PX4 v1.17 SITL (airframe 10016): its boot and its first second of armed flight
(`tools/hil_exchange_extract.py`; tests/data/README.md). Two kinds of test:

- what real PX4 did, read off the recording: the model `sim_bridge.px4sim` is built on
  (its first messages, one HIL_ACTUATOR_CONTROLS per HIL_SENSOR carrying that sensor's
  time, the lockstep flag, the armed bit);
- a replay: a fake PX4 that answers the bridge with the recorded PX4 frames, so CI checks
  the bridge's side (lockstep waits, clock steps, stream rates, bad bytes dropped and
  counted) without PX4.
"""

from __future__ import annotations

import socket
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink2

from hmmpc_common.vehicle import load_vehicle
from sim_bridge.hil import HilCore
from sim_bridge.px4sim import EXCHANGE_FROM_BRIDGE, EXCHANGE_FROM_PX4, Px4Sim, read_exchange

ROOT = Path(__file__).resolve().parents[2]
FIXTURE = ROOT / "tests/data/px4_hil_exchange.bin"


def _parse(chunks, direction):
    mav = mavlink2.MAVLink(None)
    mav.robust_parsing = True
    out = []
    for d, data in chunks:
        if d == direction:
            out += mav.parse_buffer(data) or []
    return out


@pytest.fixture(scope="module")
def exchange():
    return read_exchange(FIXTURE)


def test_the_recording_is_real_px4_talking_lockstep(exchange):
    px4 = _parse(exchange, EXCHANGE_FROM_PX4)
    assert not [m for m in px4 if m.get_type() == "BAD_DATA"]
    # Its first words: a request for ground truth at 200 Hz (its receiving thread), then a
    # heartbeat (its sending thread).
    assert [m.get_type() for m in px4[:2]] == ["COMMAND_LONG", "HEARTBEAT"]
    assert px4[1].autopilot == 12
    cmd = px4[0]
    assert (cmd.command, cmd.param1, cmd.param2) == (511, 115, 5000)
    controls = [m for m in px4 if m.get_type() == "HIL_ACTUATOR_CONTROLS"]
    assert len(controls) > 400
    assert all(m.flags & 1 for m in controls)  # PX4 built with its lockstep scheduler
    armed = [m for m in controls if m.mode & 128]
    assert armed and max(max(m.controls[:4]) for m in armed) > 0.2
    assert all(max(m.controls) == 0 for m in controls if not m.mode & 128)


def test_px4_answers_each_sensor_once_with_its_time(exchange):
    """The heart of lockstep: every HIL_ACTUATOR_CONTROLS carries the time of the
    HIL_SENSOR PX4 acted on, and no sensor time is answered twice."""
    sensor_t, answered = [], []
    mav = mavlink2.MAVLink(None)
    for d, data in exchange:
        for m in mav.parse_buffer(data) or []:
            if d == EXCHANGE_FROM_BRIDGE and m.get_type() == "HIL_SENSOR":
                sensor_t.append(m.time_usec)
            elif d == EXCHANGE_FROM_PX4 and m.get_type() == "HIL_ACTUATOR_CONTROLS":
                answered.append((m.time_usec, sensor_t[-1]))
    assert len(answered) > 400
    assert all(t == s for t, s in answered)
    times = [t for t, _ in answered]
    assert len(set(times)) == len(times)
    assert np.all(np.diff(sensor_t) > 0)


class _FakePx4:
    """Connects to a Px4Sim and answers each HIL_SENSOR with the next recorded PX4 frame."""

    def __init__(self, port, exchange, garbage_after=50):
        px4 = _parse(exchange, EXCHANGE_FROM_PX4)
        self.hello = [m for m in px4 if m.get_type() != "HIL_ACTUATOR_CONTROLS"][:2]
        self.answers = [m for m in px4 if m.get_type() == "HIL_ACTUATOR_CONTROLS"]
        self.port = port
        self.garbage_after = garbage_after
        self.received: list[tuple[float, object]] = []
        self.sent_after_sensor_ok = True
        self.linger_s = 0.0
        self.violation: tuple[int, int, int] | None = None
        self.error: BaseException | None = None

    def run(self):
        try:
            self._run()
        except BaseException as exc:  # reported by the test
            self.error = exc

    def _run(self):
        mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
        rx = mavlink2.MAVLink(None)
        s = socket.create_connection(("127.0.0.1", self.port), timeout=10)
        s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        for m in self.hello:
            s.sendall(m.pack(mav))
        i = 0
        pending_sensor = None
        while i < len(self.answers):
            data = s.recv(65536)
            if not data:
                return
            for m in rx.parse_buffer(data) or []:
                self.received.append((time.monotonic(), m))
                if m.get_type() != "HIL_SENSOR":
                    continue
                if pending_sensor is not None and i > 0:
                    # A second sensor before our answer, once lockstep is on (before the
                    # first answer the bridge streams at real time: PX4 is booting).
                    self.sent_after_sensor_ok = False
                    self.violation = (i, pending_sensor.time_usec, m.time_usec)
                pending_sensor = m
            if pending_sensor is not None:
                a = self.answers[i]
                a.time_usec = pending_sensor.time_usec
                buf = a.pack(mav)
                if i == self.garbage_after:
                    buf = b"garbage, not mavlink" + buf  # no magic byte: eats no frame
                s.sendall(buf)
                pending_sensor = None
                i += 1
        time.sleep(self.linger_s)  # silent but connected, as a stalled PX4
        s.close()


def test_the_bridge_keeps_lockstep_with_a_replayed_px4(exchange):
    core = HilCore(load_vehicle(ROOT / "configs/vehicles/x500.toml"), seed=3)
    sim = Px4Sim(core, port=0, speed=0, lockstep_timeout_s=2.0)
    port = sim.listen()
    fake = _FakePx4(port, exchange)
    th = threading.Thread(target=fake.run, daemon=True)
    th.start()
    sim.accept(10.0)
    stats = sim.run()  # ends when the fake PX4 hangs up
    sim.close()
    th.join(10)
    assert fake.error is None, fake.error
    n = len(fake.answers)
    # Lockstep: one sensor, then wait for PX4's answer.
    assert fake.sent_after_sensor_ok, (fake.violation, stats)
    assert stats.lockstep_timeouts == 0
    assert stats.controls_received == n
    assert stats.bad_packets >= 1  # the garbage was dropped and counted, the run went on
    msgs = [m for _, m in fake.received]
    sensors = [m for m in msgs if m.get_type() == "HIL_SENSOR"]
    t = np.array([m.time_usec for m in sensors])
    assert t[0] > 0 and np.all(np.diff(t) == 4000)  # the clock PX4 follows: 250 Hz steps
    gps = [m for m in msgs if m.get_type() == "HIL_GPS"]
    truth = [m for m in msgs if m.get_type() == "HIL_STATE_QUATERNION"]
    span_s = (t[-1] - t[0]) * 1e-6
    assert abs(len(gps) / span_s - 10.0) < 1.0
    assert abs(len(truth) / span_s - 125.0) < 5.0  # PX4 asked 200 Hz: every 2nd 4 ms step
    assert all(m.fix_type == 3 for m in gps)
    # The recorded armed outputs spun the rotors of the plant.
    assert core.armed and float(np.max(core.rotor_cmd)) > 0


def test_a_px4_that_stops_answering_costs_timeouts_not_the_run(exchange):
    """Lockstep waits for each answer only so long: a silent PX4 (stalled, or a frame lost
    on the wire) is counted and the plant goes on; PX4 hanging up ends the run cleanly."""
    core = HilCore(load_vehicle(ROOT / "configs/vehicles/x500.toml"), seed=3)
    sim = Px4Sim(core, port=0, speed=0, lockstep_timeout_s=0.2, max_sim_s=1.0)
    port = sim.listen()
    fake = _FakePx4(port, exchange, garbage_after=-1)
    fake.answers = fake.answers[:20]  # answers 20 sensors, then says nothing for 1 s
    fake.linger_s = 1.0

    def run():
        fake.run()

    th = threading.Thread(target=run, daemon=True)
    th.start()
    sim.accept(10.0)
    stats = sim.run()
    sim.close()
    th.join(10)
    assert stats.controls_received == 20
    assert 2 <= stats.lockstep_timeouts <= 6  # 0.2 s each over the 1 s of silence
    assert stats.sim_s > 0.08 + 0.008  # the plant went on past the silence
