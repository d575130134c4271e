"""PX4 v1.17 behaviour on the wire (docs/protocol.md#observed), pymavlink client, loopback UDP.

The bridge runs in lockstep: the client sends, advances simulated time, then reads.
"""

from __future__ import annotations

import pytest
from sitl_helpers import HOLD, OFFBOARD, RTL, lockstep_px4

from hmmpc_offboard.mavlink.decode import decode_px4_event

MAV_CMD_DO_SET_MODE = 176
MAV_CMD_ARM = 400
MAV_CMD_REQUEST_MESSAGE = 512
MAV_CMD_SET_MESSAGE_INTERVAL = 511
MAV_CMD_NAV_TAKEOFF = 22
MAV_CMD_NAV_LAND = 21


@pytest.fixture
def px4():
    bridge, client = lockstep_px4()
    yield bridge, client
    client.close()
    bridge.stop()


def rates_setpoint(client, thrust):
    def send(t):
        client.m.mav.set_attitude_target_send(
            int(t * 1000), 1, 1, 128, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, thrust
        )

    return send


@pytest.mark.slow
def test_px4_full_handshake_climb_offboard_loss_rtl_land_disarm(px4):
    bridge, c = px4
    hover = bridge.autopilot.params["MPC_THR_HOVER"]
    # Boot: heartbeat from sysid 1 / compid 1 at 1 Hz, PX4 quadrotor, custom mode enabled.
    msgs = c.run(2.0)
    hbs = c.heartbeats(msgs)
    assert len(hbs) in (2, 3)  # t = 0, 1 (and 2) s: 1 Hz
    hb = hbs[-1]
    assert (hb.type, hb.autopilot, hb.get_srcSystem()) == (2, 12, 1)
    assert hb.base_mode & 1 and not hb.base_mode & 128
    assert hb.custom_mode == HOLD and hb.system_status == 0  # not ready before ~4.5 s
    c.gcs_heartbeat()
    msgs = c.run(3.6)
    assert c.heartbeats(msgs)[-1].system_status == 3
    assert any(m.get_type() == "STATUSTEXT" and "Ready for takeoff" in m.text for m in msgs)

    # AUTOPILOT_VERSION on request, ACK addressed to the requester.
    c.command(MAV_CMD_REQUEST_MESSAGE, 148)
    msgs = c.run(0.1)
    (ack,) = c.acks(msgs, MAV_CMD_REQUEST_MESSAGE)
    assert (ack.result, ack.target_system, ack.target_component) == (0, 255, 190)
    (ver,) = [m for m in msgs if m.get_type() == "AUTOPILOT_VERSION"]
    assert ver.capabilities & 8192 and ver.capabilities & 64  # MAVLINK2, SET_ATTITUDE_TARGET

    # OFFBOARD with no setpoints: ACCEPTED twice (a mode intention), heartbeat OFFBOARD + UNINIT.
    c.command(MAV_CMD_DO_SET_MODE, 1, 6)
    msgs = c.run(1.1)
    acks = c.acks(msgs, MAV_CMD_DO_SET_MODE)
    assert [a.result for a in acks] == [0, 0]
    hb = c.heartbeats(msgs)[-1]
    assert hb.custom_mode == OFFBOARD and hb.system_status == 0

    # Arming refused until the stream is live ("Resolve system health failures first").
    c.command(MAV_CMD_ARM, 1)
    msgs = c.run(0.1)
    assert [a.result for a in c.acks(msgs, MAV_CMD_ARM)] == [1]
    assert any("Resolve system health" in m.text for m in msgs if m.get_type() == "STATUSTEXT")

    # Stream setpoints ~0.5 s: system_status STANDBY, arming accepted, ACTIVE + armed bit.
    send = rates_setpoint(c, 0.0)
    msgs = c.run(1.1, each=send)
    assert c.heartbeats(msgs)[-1].system_status == 3
    c.command(MAV_CMD_ARM, 1)
    msgs = c.run(1.1, each=send)
    assert [a.result for a in c.acks(msgs, MAV_CMD_ARM)] == [0]
    hb = c.heartbeats(msgs)[-1]
    assert hb.base_mode & 128 and hb.system_status == 4 and hb.custom_mode == OFFBOARD

    # Climb on thrust above hover, seen in LOCAL_POSITION_NED.
    msgs = c.run(2.5, each=rates_setpoint(c, hover + 0.1))
    z = [m.z for m in msgs if m.get_type() == "LOCAL_POSITION_NED"]
    assert z[0] - z[-1] > 1.5  # z is down: rising means z decreasing
    alt_before_loss = -z[-1]
    c.run(0.5, each=rates_setpoint(c, hover))

    # Stream stops: failsafe after COM_OF_LOSS_T -> RTL (no RC), system_status CRITICAL.
    t_last = bridge.t_s
    hb = c.wait_for(lambda m: m.get_type() == "HEARTBEAT" and m.custom_mode == RTL, 4.0)
    assert hb is not None, "no RTL failsafe"
    assert hb.system_status == 5
    t_rtl = next(t for t, m in c.log if m is hb)
    assert 1.0 < t_rtl - t_last < 2.7  # 1 Hz heartbeat on top of the ~1.6 s observed
    assert alt_before_loss > 1.0

    # RTL lands and disarms; the heartbeat then returns to the user's intention (OFFBOARD).
    msgs = c.run(20.0, step=0.1)
    hb = c.heartbeats(msgs)[-1]
    assert not hb.base_mode & 128
    assert hb.custom_mode == OFFBOARD
    ext = [m for m in msgs if m.get_type() == "EXTENDED_SYS_STATE"]
    assert ext[-1].landed_state == 1
    texts = [m.text for m in msgs if m.get_type() == "STATUSTEXT"]
    assert any("Landing detected" in t for t in texts) and any("Disarmed" in t for t in texts)
    assert bridge.drop_counters().get("handler_error", 0) == 0


@pytest.mark.slow
def test_px4_takeoff_land_disarm_and_message_interval(px4):
    _bridge, c = px4
    c.run(5.0)
    # SET_MESSAGE_INTERVAL: LOCAL_POSITION_NED to 10 Hz, then 50 Hz.
    c.command(MAV_CMD_SET_MESSAGE_INTERVAL, 32, 100_000)
    c.run(0.1)
    msgs = c.run(2.0)
    n = sum(m.get_type() == "LOCAL_POSITION_NED" for m in msgs)
    assert 18 <= n <= 22
    c.command(MAV_CMD_SET_MESSAGE_INTERVAL, 32, 20_000)
    c.run(0.1)
    msgs = c.run(2.0)
    assert 95 <= sum(m.get_type() == "LOCAL_POSITION_NED" for m in msgs) <= 105
    c.command(MAV_CMD_SET_MESSAGE_INTERVAL, 32, -1)
    c.run(0.1)
    assert not any(m.get_type() == "LOCAL_POSITION_NED" for m in c.run(1.0))
    c.command(MAV_CMD_SET_MESSAGE_INTERVAL, 32, 0)  # back to the default 30 Hz

    c.command(MAV_CMD_ARM, 1)
    c.command(MAV_CMD_NAV_TAKEOFF, 0, 0, 0, float("nan"), float("nan"), float("nan"), float("nan"))
    msgs = c.run(8.0, step=0.05)
    assert [a.result for a in c.acks(msgs, MAV_CMD_NAV_TAKEOFF)] == [0]
    alt = [m.relative_alt / 1000 for m in msgs if m.get_type() == "GLOBAL_POSITION_INT"]
    assert alt[-1] == pytest.approx(2.5, abs=0.3)
    assert c.heartbeats(msgs)[-1].custom_mode == HOLD
    c.command(MAV_CMD_NAV_LAND)
    msgs = c.run(10.0, step=0.05)
    assert [a.result for a in c.acks(msgs, MAV_CMD_NAV_LAND)] == [0]
    hb = c.heartbeats(msgs)[-1]
    assert not hb.base_mode & 128
    assert [m for m in msgs if m.get_type() == "EXTENDED_SYS_STATE"][-1].landed_state == 1


def test_px4_answers_ping_timesync_params_mission_and_unknown_command(px4):
    bridge, c = px4
    c.run(0.2)
    c.m.mav.ping_send(123456, 7, 0, 0)
    c.m.mav.timesync_send(0, 987654321)
    c.m.mav.param_request_read_send(1, 1, b"COM_OF_LOSS_T", -1)
    c.m.mav.param_set_send(1, 1, b"COM_OF_LOSS_T", 2.5, 9)
    c.m.mav.mission_request_list_send(1, 1)
    c.command(31000)  # an unknown command -> UNSUPPORTED, never silence
    msgs = c.run(0.1)
    (ping,) = [m for m in msgs if m.get_type() == "PING"]
    assert (ping.seq, ping.target_system, ping.target_component) == (7, 255, 190)
    ts = [m for m in msgs if m.get_type() == "TIMESYNC" and m.ts1 == 987654321]
    assert len(ts) == 1 and ts[0].tc1 == pytest.approx(bridge.t_s * 1e9, rel=0.5)
    pv = [m for m in msgs if m.get_type() == "PARAM_VALUE"]
    assert [round(p.param_value, 3) for p in pv] == [1.0, 2.5]
    assert bridge.autopilot.params["COM_OF_LOSS_T"] == 2.5
    (count,) = [m for m in msgs if m.get_type() == "MISSION_COUNT"]
    assert count.count == 0 and count.target_system == 255
    assert [a.result for a in c.acks(msgs, 31000)] == [3]
    c.m.mav.param_request_list_send(1, 1)
    msgs = c.run(0.1)
    pv = [m for m in msgs if m.get_type() == "PARAM_VALUE"]
    assert len(pv) == len(bridge.autopilot.params) and pv[0].param_count == len(pv)
    names = {p.param_id for p in pv}
    assert {"COM_OF_LOSS_T", "COM_OBL_RC_ACT", "MPC_THR_HOVER", "NAV_DLL_ACT"} <= names
    # Int params travel bytewise (PX4): COM_OBL_RC_ACT = 0 -> int bits 0.
    (rc_act,) = [p for p in pv if p.param_id == "COM_OBL_RC_ACT"]
    assert rc_act.param_type == 6


def test_px4_nominal_telemetry_rates(px4):
    _bridge, c = px4
    c.run(1.0)
    msgs = c.run(4.0)
    counts: dict[str, int] = {}
    for m in msgs:
        counts[m.get_type()] = counts.get(m.get_type(), 0) + 1
    nominal = {
        "ATTITUDE": 100,
        "ATTITUDE_QUATERNION": 50,
        "HIGHRES_IMU": 50,
        "LOCAL_POSITION_NED": 30,
        "ODOMETRY": 30,
        "GLOBAL_POSITION_INT": 50,
        "ALTITUDE": 10,
        "SYS_STATUS": 5,
        "EXTENDED_SYS_STATE": 5,
        "HEARTBEAT": 1,
        "TIMESYNC": 10,
        "ATTITUDE_TARGET": 10,
    }
    for name, hz in nominal.items():
        assert counts.get(name, 0) == pytest.approx(4 * hz, rel=0.06), name


def test_px4_thrust_body_extension_is_read_from_the_wire(px4):
    from sim_bridge.link import encode_set_attitude_target

    bridge, c = px4
    c.run(0.2)
    frame = encode_set_attitude_target(
        c.m.mav, 0, 1, 1, 7 | 32, (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0, (0.0, 0.0, -0.6)
    )
    c.m.write(frame)
    c.run(0.05)
    sp = bridge.autopilot.setpoint
    assert sp is not None and sp.kind == "attitude"
    assert sp.thrust_n == pytest.approx(bridge.autopilot.thrust_map.to_newtons(0.6), rel=1e-6)


def test_arming_refusal_is_an_event_pair_and_a_chunked_text_only_a_gcs_gets(px4):
    """PX4's Commander: the health report (events only) then "Arming denied: Resolve system
    health failures first" as an event and as a TAB-marked STATUSTEXT in two chunks, which
    PX4 sends only while a GCS (or onboard controller) heartbeats on the link."""
    _, c = px4
    c.run(5.0)  # booted, no GCS heartbeat yet (NAV_DLL_ACT = 0 on this airframe)
    c.command(MAV_CMD_DO_SET_MODE, 1, 6)
    c.run(0.2)
    c.command(MAV_CMD_ARM, 1)
    msgs = c.run(0.2)
    assert [a.result for a in c.acks(msgs, MAV_CMD_ARM)] == [1]  # TEMPORARILY_REJECTED
    assert not [m for m in msgs if m.get_type() == "STATUSTEXT"]
    events = [decode_px4_event(bytes(m.data)) for m in msgs if m.get_type() == "UNKNOWN_410"]
    assert [e.name for e in events] == [
        "check_modes_offboard_signal",
        "commander_arm_denied_resolve_failures",
    ]
    assert events[1].sequence == (events[0].sequence + 1) % 65536
    assert events[1].log_level == 2  # critical
    c.gcs_heartbeat()
    c.command(MAV_CMD_ARM, 1)
    msgs = c.run(0.2)
    texts = [m for m in msgs if m.get_type() == "STATUSTEXT"]
    assert [(t.id, t.chunk_seq) for t in texts] == [(texts[0].id, 0), (texts[0].id, 1)]
    assert "".join(t.text for t in texts) == "Arming denied: Resolve system health failures first\t"
    # CURRENT_EVENT_SEQUENCE (411, also not in pymavlink's dialects) rides with the heartbeat.
    assert sum(m.get_type() == "UNKNOWN_411" for _, m in c.log) >= 5
