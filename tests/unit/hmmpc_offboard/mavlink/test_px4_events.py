"""PX4's reports on the wire: EVENT (410) and chunked STATUSTEXT, bridge side and client side.

GIVEN PX4's rules (events::ID = FNV-1a low 24 bits | 1 << 24; EVENT's layout from the
MAVLink XML; STATUSTEXT split in 50-character chunks sharing an id, the text twin of an
event ending in a TAB), WHEN the emulated PX4 sends and the client reads, THEN the ids match
an independent table of ids seen from real PX4, the wire layout matches what pymavlink's own
generator derives from the XML, frames with a bad CRC are refused, and chunks are joined
into the one sentence PX4 logged.
"""

from __future__ import annotations

import os

import pytest

os.environ["MAVLINK20"] = "1"
from pymavlink.dialects.v20 import common as ml
from pymavlink.generator import mavparse

from hmmpc_offboard.mavlink import decode as dec
from hmmpc_offboard.mavlink.decode import StatusTextAssembler, decode, decode_px4_event
from sim_bridge.px4events import (
    CurrentEventSequenceMessage,
    EventMessage,
    px4_event_id,
    statustext_chunks,
)

# EVENT / CURRENT_EVENT_SEQUENCE as common.xml defines them (field order as declared).
XML = """<?xml version="1.0"?>
<mavlink><version>3</version><messages>
<message id="410" name="EVENT"><description>Event message.</description>
  <field type="uint8_t" name="destination_component">c</field>
  <field type="uint8_t" name="destination_system">s</field>
  <field type="uint32_t" name="id">Event ID</field>
  <field type="uint32_t" name="event_time_boot_ms" units="ms">t</field>
  <field type="uint16_t" name="sequence">seq</field>
  <field type="uint8_t" name="log_levels">levels</field>
  <field type="uint8_t[40]" name="arguments">args</field>
</message>
<message id="411" name="CURRENT_EVENT_SEQUENCE"><description>x</description>
  <field type="uint16_t" name="sequence">seq</field>
  <field type="uint8_t" name="flags">flags</field>
</message>
</messages></mavlink>
"""


def test_event_ids_match_real_px4():
    # 133277 is the low 24 bits a third-party tool maps to "Arming denied: Resolve system
    # health failures first" from real PX4 traffic; both sides must compute it.
    for fn in (px4_event_id, dec.px4_event_id):
        eid = fn("commander_arm_denied_resolve_failures")
        assert eid >> 24 == 1 and eid & 0xFFFFFF == 133277


def test_wire_layout_is_what_pymavlinks_generator_derives_from_the_xml(tmp_path):
    p = tmp_path / "events.xml"
    p.write_text(XML)
    x = mavparse.MAVXML(str(p), mavparse.PROTOCOL_2_0)
    got = {m.name: m for m in x.message}
    ev, seq = got["EVENT"], got["CURRENT_EVENT_SEQUENCE"]
    assert (ev.crc_extra, ev.wire_length) == (EventMessage.crc_extra, EventMessage.unpacker.size)
    assert [f.name for f in ev.ordered_fields] == EventMessage.ordered_fieldnames
    assert (seq.crc_extra, seq.wire_length) == (
        CurrentEventSequenceMessage.crc_extra,
        CurrentEventSequenceMessage.unpacker.size,
    )
    assert (dec._EVENT_CRC_EXTRA, dec._EVENT_LEN) == (ev.crc_extra, ev.wire_length)


def _frame(msg) -> bytes:
    return msg.pack(ml.MAVLink(None, srcSystem=1, srcComponent=1))


def test_bridge_event_frames_decode_on_the_client_and_bad_crc_is_refused():
    eid = px4_event_id("check_modes_offboard_signal")
    frame = _frame(EventMessage(0, 0, eid, 12_345, 65_530, 3 << 4 | 3))
    assert len(frame) < 12 + 53  # MAVLink 2 trimmed the zero arguments
    ev = decode_px4_event(frame)
    assert ev is not None
    assert (ev.name, ev.text) == ("check_modes_offboard_signal", "No offboard signal")
    assert (ev.log_level, ev.sequence, ev.t_boot_s) == (3, 65_530, 12.345)
    bad = bytearray(frame)
    bad[12] ^= 0x40
    assert decode_px4_event(bytes(bad)) is None
    assert decode_px4_event(frame[:-1]) is None
    unknown = decode_px4_event(_frame(EventMessage(0, 0, px4_event_id("x_y"), 0, 1, 6)))
    assert unknown is not None and unknown.name is None and "0x01" in unknown.text
    # pymavlink itself sees an unknown message, with the whole frame to read it from.
    (m,) = ml.MAVLink(None).parse_buffer(frame)
    assert m.get_type() == "UNKNOWN_410" and decode_px4_event(bytes(m.data)) == ev


def _texts(text: str, first_id: int) -> list:
    return [
        decode(ml.MAVLink_statustext_message(2, raw, cid, seq))
        for cid, seq, raw in statustext_chunks(text, first_id)
    ]


def test_px4_chunks_are_joined_into_one_sentence_without_the_tab():
    text = "Arming denied: Resolve system health failures first\t"
    parts = _texts(text, 0)  # PX4's first message on a link has id 0 and may be chunked
    assert [(p.chunk_id, p.chunk_seq, p.complete) for p in parts] == [(0, 0, False), (0, 1, True)]
    a = StatusTextAssembler()
    assert a.feed((1, 1), parts[0], 0.0) == []
    (done,) = a.feed((1, 1), parts[1], 0.01)
    assert done.text == "Arming denied: Resolve system health failures first"
    assert a.flush(10.0) == []


def test_short_texts_pass_at_once_and_an_orphan_chunk_is_flushed():
    a = StatusTextAssembler(timeout_s=0.5)
    (one,) = a.feed((1, 1), _texts("Ready for takeoff!", 7)[0], 0.0)
    assert one.text == "Ready for takeoff!"
    head = _texts("x" * 50 + "tail", 8)[0]
    assert a.feed((1, 1), head, 1.0) == []
    # A new message from the same source closes the old one; a stale one is flushed.
    out = a.feed((1, 1), _texts("next", 9)[0], 1.1)
    assert [t.text for t in out] == ["x" * 50, "next"]
    assert a.feed((1, 1), head, 2.0) == []
    assert a.flush(2.2) == []
    assert [t.text for t in a.flush(2.6)] == ["x" * 50]


def test_exactly_fifty_characters_is_one_chunk_without_a_terminator():
    assert [(c[0], c[1]) for c in statustext_chunks("y" * 50, 3)] == [(3, 0)]
    assert [(c[0], c[1]) for c in statustext_chunks("y" * 101, 3)] == [(3, 0), (3, 1), (3, 2)]


@pytest.mark.parametrize("n", [1, 49])
def test_chunks_are_nul_padded(n):
    ((_, _, raw),) = statustext_chunks("z" * n, 0)
    assert len(raw) == 50 and raw[n:] == b"\x00" * (50 - n)
