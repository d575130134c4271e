"""One signing-key format, one parser, both sides (`hmmpc_common.signing`).

Before: the bridge and ``hmmpc fly`` parsed ``--signing-key`` differently (a 32-byte raw
file was a UnicodeDecodeError in hmmpc; 32 ASCII characters were a raw key to one and a
passphrase to the other: a silent mismatch), ``--signing-key ""`` gave an unsigned link
silently, and an all-zero key printed "signing on" while signing nothing.
"""

from __future__ import annotations

import hashlib

import pytest

from hmmpc_common.errors import ConfigError
from hmmpc_common.signing import parse_signing_key
from hmmpc_offboard.cli import main as hmmpc_main
from hmmpc_offboard.mavlink.link import load_signing_key as client_key
from sim_bridge.link import load_signing_key as bridge_key


@pytest.mark.parametrize(
    "content",
    [
        b"ab" * 32,
        b"  " + b"CD" * 32 + b"\n",
        bytes(range(1, 33)),  # raw bytes (not UTF-8 text for some keys)
        b"0123456789abcdefghijklmnopqrstuv",  # 32 ASCII characters: a raw key on both sides
        bytes([0xFF] * 31 + [0x80]),
    ],
)
def test_the_same_key_file_is_the_same_key_on_both_sides(tmp_path, content):
    f = tmp_path / "key"
    f.write_bytes(content)
    k = client_key(str(f))
    assert k == bridge_key(str(f)) and len(k) == 32


def test_forms_hex_file_and_passphrase():
    assert parse_signing_key("ab" * 32) == bytes([0xAB]) * 32
    assert parse_signing_key("a passphrase") == hashlib.sha256(b"a passphrase").digest()


@pytest.mark.parametrize(
    "text, match",
    [
        ("", "empty"),
        ("   ", "empty"),
        ("0" * 64, "all-zero"),
        ("/no/such/key", "no such file"),
        ("keys/missing.key", "no such file"),
    ],
)
def test_refused_keys_say_why(text, match):
    for parse in (client_key, bridge_key):
        with pytest.raises(ConfigError, match=match):
            parse(text)


def test_a_file_that_is_neither_hex_nor_32_bytes_is_refused(tmp_path):
    f = tmp_path / "phrase.txt"
    f.write_text("correct horse battery staple\n")
    with pytest.raises(ConfigError, match="64 hex digits or exactly 32 raw bytes"):
        parse_signing_key(str(f))
    zeros = tmp_path / "zeros"
    zeros.write_bytes(bytes(32))
    with pytest.raises(ConfigError, match="all-zero"):
        parse_signing_key(str(zeros))


def test_hmmpc_fly_with_an_empty_signing_key_exits_2_instead_of_flying_unsigned(capsys):
    rc = hmmpc_main(["fly", "--connect", "udpin://127.0.0.1:9", "--signing-key", ""])
    assert rc == 2
    assert "empty" in capsys.readouterr().err


# -- a mismatch says "signing", not "ACK: none" ------------------------------------------------
def _fly_against_signed_sitl(client_key_bytes):
    from pathlib import Path

    from hmmpc_common.vehicle import load_vehicle
    from hmmpc_offboard.model import NominalModel
    from hmmpc_offboard.runtime.config import RunnerConfig
    from hmmpc_offboard.runtime.missions import Mission
    from hmmpc_offboard.runtime.runner import Runner
    from hmmpc_offboard.runtime.simlink import InProcessSitl
    from hmmpc_offboard.trajectory import Hover
    from sim_bridge.bridge import BridgeConfig

    vehicle = load_vehicle(Path(__file__).resolve().parents[3] / "configs/vehicles/x500.toml")
    sitl = InProcessSitl(vehicle, config=BridgeConfig(signing_key=parse_signing_key("bridge")))
    link = sitl.make_link(signing_key=client_key_bytes)
    runner = Runner(
        link,
        NominalModel.from_params(vehicle),
        Mission("hover", Hover((0.0, 0.0, -2.0)), 2.0),
        RunnerConfig(controller="px4"),
        wall=sitl.wall,
        connect_timeout_s=5.0,
    )
    return runner, sitl


def test_a_wrong_key_says_the_keys_differ():
    # Its (badly signed) heartbeats pass as unsigned-allowed, its telemetry does not.
    runner, sitl = _fly_against_signed_sitl(parse_signing_key("not the bridge's"))
    runner.setup()
    while runner.step(0.002):
        assert sitl.t_s < 120.0, runner.events[-5:]
    res = runner.result
    assert res.outcome == "refused" and res.phase == "SETUP", res  # refused before streaming
    assert "different signing key" in res.reason, res.reason
    assert not sitl.core.autopilot.armed


def test_an_unsigned_client_of_a_signing_autopilot_is_told_so():
    runner, sitl = _fly_against_signed_sitl(None)
    runner.setup()
    while runner.step(0.002):
        assert sitl.t_s < 120.0, runner.events[-5:]
    res = runner.result
    assert res.outcome == "refused", res
    assert "signs its messages and this link does not" in res.reason, res.reason


@pytest.mark.slow
def test_the_right_key_flies_the_whole_mission_signed():
    runner, sitl = _fly_against_signed_sitl(parse_signing_key("bridge"))
    runner.setup()
    while runner.step(0.002):
        assert sitl.t_s < 120.0, runner.events[-5:]
    assert runner.result.outcome == "completed", runner.result
    assert runner.link.stats.signed_ok > 1000 and runner.link.mav.signing.badsig_count == 0
