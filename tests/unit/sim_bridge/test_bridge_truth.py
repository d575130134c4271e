"""PX4 SITL's GROUND_TRUTH stream in the bridge: HIL_STATE_QUATERNION (115), off by default.

GIVEN the bundled SITL with realistic estimator errors, WHEN a client requests id 115 (with
SET_MESSAGE_INTERVAL or REQUEST_MESSAGE), THEN it gets the plant's true state in
common.xml's units (degE7, mm, cm/s, mG), which differs from the estimate the other streams
carry; without a request it never appears; the ArduPilot personality does not offer it.
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np
import pytest

os.environ["MAVLINK20"] = "1"
from pymavlink.dialects.v20 import common as ml

from hmmpc_common.vehicle import load_vehicle
from sim_bridge.bridge import BridgeConfig, SimCore
from sim_bridge.link import HOME_ALT_M, HOME_LAT_DEG, HOME_LON_DEG, BridgeTransport, Endpoint
from sim_bridge.sensors import SensorConfig

ROOT = Path(__file__).resolve().parents[3]
X500 = load_vehicle(ROOT / "configs/vehicles/x500.toml")
HIL = 115


class MemLink(BridgeTransport):
    name = "mem"

    def __init__(self) -> None:
        self.rx: list[bytes] = []
        self.tx: list[bytes] = []

    def fileno(self) -> int:
        return -1

    def recv(self) -> list[tuple[bytes, bool]]:
        out, self.rx = [(b, True) for b in self.rx], []
        return out

    def send(self, data: bytes) -> None:
        self.tx.append(data)

    def close(self) -> None:
        pass


class Rig:
    def __init__(self, personality: str = "px4", sensors: SensorConfig | None = None) -> None:
        cfg = BridgeConfig(personality=personality, seed=4, sensors=sensors or SensorConfig())
        self.core = SimCore(X500, config=cfg)
        self.core.reset()
        self.link = MemLink()
        self.ep = Endpoint(self.core.autopilot, self.core, [self.link], start_epoch_s=1.7e9)
        self.client = ml.MAVLink(None, srcSystem=255, srcComponent=190)
        self.parser = ml.MAVLink(None)

    def command(self, cmd: int, *p: float) -> None:
        pr = list(p) + [0.0] * (7 - len(p))
        self.link.rx.append(self.client.command_long_encode(1, 1, cmd, 0, *pr).pack(self.client))

    def run(self, seconds: float) -> list:
        for _ in range(round(seconds / self.core.dt_s)):
            self.ep.poll(self.core.t_s)
            self.core.step()
            self.ep.service(self.core.t_s)
        return self.drain()

    def drain(self) -> list:
        msgs = [self.parser.decode(bytearray(b)) for b in self.link.tx]
        self.link.tx.clear()
        return msgs


def of(msgs: list, name: str) -> list:
    return [m for m in msgs if m.get_type() == name]


def acks(msgs: list, cmd: int) -> list[int]:
    return [a.result for a in of(msgs, "COMMAND_ACK") if a.command == cmd]


def test_ground_truth_is_off_until_requested():
    rig = Rig()
    msgs = rig.run(1.0)
    assert of(msgs, "ATTITUDE") and not of(msgs, "HIL_STATE_QUATERNION")


def test_set_message_interval_streams_it_at_the_rate_asked_and_minus_one_stops_it():
    rig = Rig()
    rig.command(511, HIL, 20_000)  # 50 Hz
    msgs = rig.run(2.0)
    assert acks(msgs, 511) == [0]
    assert len(of(msgs, "HIL_STATE_QUATERNION")) == pytest.approx(100, abs=2)
    rig.command(511, HIL, -1)
    rig.run(0.1)
    assert not of(rig.run(1.0), "HIL_STATE_QUATERNION")
    rig.command(511, HIL, 0)  # "default rate": the GROUND_TRUTH stream's default is off
    assert not of(rig.run(1.0), "HIL_STATE_QUATERNION")


def test_fields_are_the_true_state_in_common_xml_units_not_the_estimate():
    rig = Rig()
    core = rig.core
    q = np.array([math.cos(0.2), 0.0, 0.0, math.sin(0.2)])  # yaw 23 deg
    core.quad.reset(
        pos_ned=[12.0, -7.5, -20.0],
        vel_ned=[3.0, -1.25, 0.5],
        q_ned_frd=q,
        omega_frd=[0.1, 0, 0],
        rotor_speed_rad_s=0.0,
    )
    core.run_for(0.2)  # the estimate (Gauss-Markov error, latency-free) catches up
    rig.drain()
    rig.command(512, HIL)
    rig.ep.poll(core.t_s)  # REQUEST_MESSAGE: built from the state at this instant
    msgs = rig.drain()
    assert acks(msgs, 512) == [0]
    (m,) = of(msgs, "HIL_STATE_QUATERNION")
    tr = core.truth()
    # As real PX4 SIH v1.17 sends it: no time of its own (the client stamps it on arrival).
    assert m.time_usec == 0
    assert np.array(m.attitude_quaternion) == pytest.approx(tr.q_ned_frd, abs=1e-6)
    assert (m.rollspeed, m.pitchspeed, m.yawspeed) == pytest.approx(tr.omega_frd, abs=1e-6)
    lat = HOME_LAT_DEG + math.degrees(tr.pos_ned[0] / 6378137.0)
    lon = HOME_LON_DEG + math.degrees(
        tr.pos_ned[1] / (6378137.0 * math.cos(math.radians(HOME_LAT_DEG)))
    )
    assert m.lat == round(lat * 1e7) and m.lon == round(lon * 1e7)  # degE7
    assert m.alt == round((HOME_ALT_M - tr.pos_ned[2]) * 1000)  # mm AMSL
    assert (m.vx, m.vy, m.vz) == tuple(round(v * 100) for v in tr.vel_ned)  # cm/s
    assert m.true_airspeed == round(np.linalg.norm(tr.vel_ned) * 100)  # calm: = ground speed
    assert 0.95 * m.true_airspeed < m.ind_airspeed <= m.true_airspeed  # 508 m AMSL, ISA
    # Falling freely (disarmed, rotors off): ~1 g down, in mG.
    assert (m.xacc, m.yacc) == pytest.approx((0, 0), abs=60)
    assert m.zacc == pytest.approx(1000, abs=60)
    # The estimate the other streams carry is not the truth.
    est = core.estimate()
    assert not np.allclose(est.pos_ned, tr.pos_ned, atol=1e-4)
    assert np.allclose(est.pos_ned, tr.pos_ned, atol=0.1)


def test_ardupilot_personality_does_not_offer_px4s_ground_truth_stream():
    rig = Rig("ardupilot")
    rig.command(511, HIL, 20_000)
    rig.command(512, HIL)
    msgs = rig.run(0.5)
    assert acks(msgs, 511) == [2]  # DENIED
    assert acks(msgs, 512) == [3]  # UNSUPPORTED
    assert not of(msgs, "HIL_STATE_QUATERNION")


def test_requests_the_bridge_cannot_answer_are_refused_not_errors():
    rig = Rig()
    rig.command(510, 70_000)  # GET_MESSAGE_INTERVAL: MESSAGE_INTERVAL has a 16-bit id
    rig.command(512, 300)  # REQUEST_MESSAGE PROTOCOL_VERSION: pymavlink cannot encode it
    msgs = rig.run(0.1)
    assert acks(msgs, 510) == [2]  # DENIED, and no MESSAGE_INTERVAL sent
    assert not of(msgs, "MESSAGE_INTERVAL")
    assert acks(msgs, 512) and acks(msgs, 512)[0] != 0
    assert rig.ep.drops["handler_error"] == 0
