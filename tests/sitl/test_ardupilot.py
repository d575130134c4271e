"""ArduCopter 4.7 personality over TCP (SITL's 5760 layout, on a free loopback port).

GUIDED rules: GUIDED refused (FAILED + "Mode change to GUIDED failed: requires position")
until the EKF origin is set, no LOCAL_POSITION_NED before it, ArduPilot's EKF texts rather
than PX4's "Ready for takeoff"; refused arm -> FAILED + STATUSTEXT "Arm: ...", climb-rate
thrust by default, GUID_OPTIONS bit 3 for real thrust, GUID_TIMEOUT levels and holds
altitude in GUIDED, PARAM_SET echoed with PARAM_VALUE and no ACK, LAND disarms.
"""

from __future__ import annotations

import socket

import pytest
from sitl_helpers import X500, LockstepClient, free_port

from sim_bridge.bridge import Bridge, BridgeConfig

GUIDED, GUIDED_NOGPS = 4, 20


@pytest.fixture
def copter():
    port = free_port(socket.SOCK_STREAM)
    cfg = BridgeConfig(personality="ardupilot", onboard_port=None, gcs_port=None, tcp_port=port)
    bridge = Bridge(X500, config=cfg, lockstep=True).start()
    client = LockstepClient(f"tcp:127.0.0.1:{port}")
    client.bridge = bridge
    yield bridge, client
    client.close()
    bridge.stop()


def att(client, thrust, q=(1.0, 0.0, 0.0, 0.0), mask=7):
    def send(t):
        client.m.mav.set_attitude_target_send(int(t * 1000), 1, 1, mask, list(q), 0, 0, 0, thrust)

    return send


def climb_rate(msgs):
    pos = [m for m in msgs if m.get_type() == "LOCAL_POSITION_NED"]
    return -pos[-1].vz, -pos[-1].z


@pytest.mark.slow
def test_ardupilot_guided_over_tcp(copter):
    bridge, c = copter
    msgs = c.run(1.5)
    hb = c.heartbeats(msgs)[-1]
    assert (hb.autopilot, hb.type, hb.custom_mode) == (3, 2, 0)  # ArduPilot, quad, STABILIZE

    # Refused arm: FAILED plus STATUSTEXT "Arm: ...".
    c.command(400, 1)
    msgs = c.run(0.1)
    assert [a.result for a in c.acks(msgs, 400)] == [4]
    assert any(m.text.startswith("Arm") for m in msgs if m.get_type() == "STATUSTEXT")

    # Before the EKF origin: GUIDED (requires_GPS) is refused, FAILED plus ArduCopter's
    # mode_change_failed text; there is no local position on the wire yet.
    c.command(176, 1, GUIDED)
    msgs = c.run(0.1)
    assert [a.result for a in c.acks(msgs, 176)] == [4]
    texts = [m.text for m in msgs if m.get_type() == "STATUSTEXT"]
    assert "Mode change to GUIDED failed: requires position" in texts
    assert bridge.autopilot.mode.name == "STABILIZE"
    assert not [m for m in msgs if m.get_type() in ("LOCAL_POSITION_NED", "ODOMETRY")]
    # GUIDED_NOGPS needs no position (a single ACK); arming before the AHRS is healthy is
    # refused the same way as above.
    c.command(176, 1, GUIDED_NOGPS)
    msgs = c.run(0.1)
    assert [a.result for a in c.acks(msgs, 176)] == [0]
    c.command(400, 1)
    msgs = c.run(0.1)
    assert [a.result for a in c.acks(msgs, 400)] == [4]
    assert any("PreArm" in m.text for m in msgs if m.get_type() == "STATUSTEXT")
    msgs = c.run(9.0, step=0.05)
    # Position valid: ArduPilot's EKF texts (never PX4's "Ready for takeoff"), local position.
    texts = [m.text for m in msgs if m.get_type() == "STATUSTEXT"]
    assert "EKF3 IMU0 is using GPS" in texts and "EKF3 IMU0 origin set" in texts
    assert not any("Ready for takeoff" in t for t in texts)
    assert [m for m in msgs if m.get_type() == "LOCAL_POSITION_NED"]
    c.command(176, 1, GUIDED)
    msgs = c.run(0.1)
    assert [a.result for a in c.acks(msgs, 176)] == [0]
    c.command(400, 1)
    msgs = c.run(0.2)
    assert [a.result for a in c.acks(msgs, 400)] == [0]

    # Default GUID_OPTIONS 0: thrust 0.8 is a climb-rate command (0.3 x 2 x 2.5 m/s).
    msgs = c.run(4.0, each=att(c, 0.8))
    vz, alt = climb_rate(msgs)
    assert vz == pytest.approx(1.5, abs=0.2)
    msgs = c.run(3.0, each=att(c, 0.5))  # 0.5 = hold
    vz, alt = climb_rate(msgs)
    assert abs(vz) < 0.15 and alt > 3.0

    # Setpoints stop: after GUID_TIMEOUT it levels and holds altitude, still GUIDED.
    msgs = c.run(6.0, step=0.05)
    texts = [m.text for m in msgs if m.get_type() == "STATUSTEXT"]
    assert any("timed out" in t for t in texts)
    vz, alt2 = climb_rate(msgs)
    assert abs(alt2 - alt) < 0.5
    assert c.heartbeats(msgs)[-1].custom_mode == GUIDED
    att_msgs = [m for m in msgs if m.get_type() == "ATTITUDE"]
    assert abs(att_msgs[-1].roll) < 0.05 and abs(att_msgs[-1].pitch) < 0.05

    # PARAM_SET gets no ACK: it is echoed with PARAM_VALUE.
    c.m.mav.param_set_send(1, 1, b"GUID_OPTIONS", 8, 2)
    msgs = c.run(0.1)
    pv = [m for m in msgs if m.get_type() == "PARAM_VALUE"]
    assert [(p.param_id, p.param_value) for p in pv] == [("GUID_OPTIONS", 8.0)]
    assert not [m for m in msgs if m.get_type() == "COMMAND_ACK"]
    hover = bridge.autopilot.params["MOT_THST_HOVER"]
    msgs = c.run(2.0, each=att(c, hover + 0.1))
    vz, _ = climb_rate(msgs)
    assert vz > 0.5  # real thrust above hover climbs

    # LAND: descends, lands, disarms.
    c.command(176, 1, 9)
    msgs = c.run(30.0, step=0.1)
    hb = c.heartbeats(msgs)[-1]
    assert not hb.base_mode & 128
    assert c.acks(msgs, 176)[0].result == 0
    assert bridge.drop_counters().get("handler_error", 0) == 0


def test_ardupilot_partial_rate_mask_and_bad_quaternion_are_dropped(copter):
    bridge, c = copter
    c.run(0.5)
    c.command(176, 1, GUIDED_NOGPS)  # GUIDED needs the position estimate (10 s)
    c.run(0.1)
    before = dict(bridge.drop_counters())
    c.m.mav.set_attitude_target_send(0, 1, 1, 3, [1, 0, 0, 0], 0, 0, 0, 0.5)  # partial mask
    c.m.mav.set_attitude_target_send(0, 1, 1, 7, [0.9, 0, 0, 0], 0, 0, 0, 0.5)  # not unit
    c.m.mav.set_attitude_target_send(0, 1, 1, 7, [float("nan"), 0, 0, 0], 0, 0, 0, 0.5)
    c.run(0.1)
    after = bridge.drop_counters()
    assert after.get("invalid_field", 0) - before.get("invalid_field", 0) == 3
    assert bridge.autopilot.setpoint is None
