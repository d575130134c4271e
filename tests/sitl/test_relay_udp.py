"""The lossy-link relay (`sim_bridge.relay.UdpRelay`) on real loopback sockets.

Two plain UDP sockets play the autopilot and the client (PX4's layout: the autopilot sends
to the relay, the relay forwards to the client's port, the client answers the address it
heard from and the relay sends that back to the autopilot). Then the thread runner with
loss and delay on the wall clock, `pump` with a fake clock (lockstep), the bounds, the
``sim-bridge relay`` command, and the relay between a lockstep bridge and a pymavlink
client with the delay counted in simulated time. Everything binds 127.0.0.1; every test is
bounded to a few seconds.
"""

from __future__ import annotations

import json
import os
import select
import socket
import struct
import subprocess
import sys
import time
from pathlib import Path

os.environ["MAVLINK20"] = "1"

from pymavlink import mavutil
from sitl_helpers import X500, free_port

from sim_bridge.bridge import Bridge, BridgeConfig
from sim_bridge.relay import DOWN, UP, RelayConfig, UdpRelay, relay_config_from_table

ROOT = Path(__file__).resolve().parents[2]


def _sock() -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    return s


def _recv_all(s: socket.socket, until: float) -> list[tuple[float, bytes, tuple[str, int]]]:
    out = []
    while True:
        left = until - time.monotonic()
        if left <= 0:
            return out
        r, _, _ = select.select([s], [], [], min(left, 0.05))
        if r:
            data, addr = s.recvfrom(65536)
            out.append((time.monotonic(), data, addr))


def test_thread_runner_forwards_both_ways_with_loss_and_delay():
    ap, client = _sock(), _sock()
    cfg = relay_config_from_table(
        {"max_duration_s": 5.0, "seed": 2, "down": {"loss": 0.2, "delay_ms": 40.0}}
    )
    relay = UdpRelay(cfg, client_addr=client.getsockname()).start()
    try:
        sent: dict[int, float] = {}
        for i in range(200):  # 1 s at 200 Hz from the "autopilot"
            sent[i] = time.monotonic()
            ap.sendto(struct.pack("<I", i) + bytes(40), ("127.0.0.1", relay.autopilot_port))
            time.sleep(0.005)
        got = _recv_all(client, time.monotonic() + 0.5)
        idx = [struct.unpack_from("<I", d)[0] for _, d, _ in got]
        delays = [t - sent[i] for (t, _, _), i in zip(got, idx, strict=True)]
        assert 0.7 < len(got) / 200 < 0.9  # 20 % lost
        assert min(delays) >= 0.039  # never earlier than the configured delay
        assert all(a == ("127.0.0.1", relay.client_port) for _, _, a in got)
        # The client answers whoever it heard from; the relay takes it back to the autopilot.
        for _, d, a in got[:20]:
            client.sendto(b"ack" + d[:4], a)
        back = _recv_all(ap, time.monotonic() + 0.5)
        assert len(back) == 20 and all(d.startswith(b"ack") for _, d, _ in back)
        c = relay.counters()
        assert c[DOWN]["packets_in"] == 200 and c[DOWN]["passed"] == len(got)
        assert c[DOWN]["dropped_loss"] == 200 - len(got)
        assert c[UP]["passed"] == 20 and c[DOWN]["delay_max_s"] >= 0.04
    finally:
        relay.close()
        ap.close()
        client.close()


def test_pump_with_a_fake_clock_releases_at_the_model_time():
    now = [0.0]
    ap, client = _sock(), _sock()
    client.setblocking(False)
    cfg = relay_config_from_table({"both": {"delay_ms": 100.0}})
    relay = UdpRelay(cfg, client_addr=client.getsockname(), clock=lambda: now[0])
    try:
        relay.pump()  # t0 = 0
        ap.sendto(b"hello", ("127.0.0.1", relay.autopilot_port))
        select.select([relay.ap_sock], [], [], 1.0)  # loopback: queued at once
        # A datagram arrives at the model time of the pump that reads it.
        for t, expect in ((0.0, False), (0.05, False), (0.0999, False), (0.1, True)):
            now[0] = t
            relay.pump()
            r, _, _ = select.select([client], [], [], 0.05)
            assert bool(r) == expect, t
        assert client.recv(100) == b"hello"
    finally:
        relay.close()
        ap.close()
        client.close()


def test_bounds_stop_the_relay_by_itself():
    ap, client = _sock(), _sock()
    relay = UdpRelay(RelayConfig(max_packets=5), client_addr=client.getsockname())
    try:
        for _ in range(10):
            ap.sendto(b"x", ("127.0.0.1", relay.autopilot_port))
        select.select([relay.ap_sock], [], [], 1.0)
        time.sleep(0.05)
        assert relay.pump() is False
        assert relay.pump() is False  # stays stopped
        assert "max_packets" in relay.counters()["stop_reason"]
    finally:
        relay.close()
        ap.close()
        client.close()
    t0 = time.monotonic()
    relay = UdpRelay(RelayConfig(max_duration_s=0.3), client_addr=("127.0.0.1", 9)).start()
    try:
        assert relay._thread is not None
        relay._thread.join(3.0)
        assert not relay._thread.is_alive() and time.monotonic() - t0 < 2.0
        assert "max_duration_s" in relay.counters()["stop_reason"]
    finally:
        relay.close()


def test_sim_bridge_relay_command_is_bounded_and_prints_its_counters(tmp_path):
    listen, client = free_port(), _sock()
    trace = tmp_path / "trace.jsonl"
    proc = subprocess.Popen(
        [sys.executable, "-m", "sim_bridge.cli", "relay", "--listen", str(listen),
         "--client", f"127.0.0.1:{client.getsockname()[1]}", "--loss", "0.5",
         "--seed", "1", "--max-duration-s", "3", "--trace", str(trace)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT,
    )  # fmt: skip
    ap = _sock()
    try:
        # Wait for its ready line instead of guessing how long the import takes.
        t_end = time.monotonic() + 10.0
        line = ""
        while "relay ready" not in line and time.monotonic() < t_end:
            line = proc.stderr.readline()
        assert "relay ready" in line, line
        for i in range(100):
            ap.sendto(struct.pack("<I", i), ("127.0.0.1", listen))
        got = _recv_all(client, time.monotonic() + 0.5)
        out, _ = proc.communicate(timeout=10.0)
    finally:
        if proc.poll() is None:
            proc.kill()
        ap.close()
        client.close()
    assert proc.returncode == 0
    counters = json.loads(out)
    assert counters[DOWN]["packets_in"] == 100
    assert counters[DOWN]["passed"] == len(got) and 30 < len(got) < 70
    assert "max_duration_s" in counters["stop_reason"]
    lines = [json.loads(x) for x in trace.read_text().splitlines()]
    assert len(lines) == 100 and {x["dir"] for x in lines} == {DOWN}
    assert sum(x["fate"] == "pass" for x in lines) == len(got)


def test_bad_relay_flags_exit_2_with_one_line():
    r = subprocess.run(
        [sys.executable, "-m", "sim_bridge.cli", "relay", "--loss", "1.5"],
        capture_output=True, text=True, cwd=ROOT, timeout=30,
    )  # fmt: skip
    assert r.returncode == 2 and "--loss" in r.stderr and len(r.stderr.splitlines()) == 1
    r = subprocess.run(
        [sys.executable, "-m", "sim_bridge.cli", "relay", "--client", "10.1.2.3:14540",
         "--max-duration-s", "1"],
        capture_output=True, text=True, cwd=ROOT, timeout=30,
    )  # fmt: skip
    assert r.returncode == 2 and "127.0.0.1 only" in r.stderr


def test_lockstep_relay_between_the_bridge_and_a_client_delays_in_simulated_time():
    # The relay's clock is the bridge's simulated time: a 300 ms downlink delay is 300 ms of
    # autopilot time however slowly the machine runs the lockstep loop.
    client_port = free_port()
    client = mavutil.mavlink_connection(f"udpin:127.0.0.1:{client_port}", source_system=245)
    cfg = relay_config_from_table({"down": {"delay_ms": 300.0}, "max_duration_s": 60.0})
    relay = UdpRelay(cfg, client_addr=("127.0.0.1", client_port), clock=lambda: bridge.t_s)
    bridge = Bridge(
        X500,
        config=BridgeConfig(
            onboard_port=0, onboard_remote=("127.0.0.1", relay.autopilot_port), gcs_port=None
        ),
        lockstep=True,
    ).start()
    try:
        first: float | None = None
        while bridge.t_s < 1.0:
            relay.pump()
            bridge.advance(0.02)
            relay.pump()
            msg = client.recv_match(type="HEARTBEAT", blocking=False)
            if msg is not None and first is None:
                first = bridge.t_s
        # The bridge's first heartbeat leaves at t = 0; it reaches the client 0.3 s later.
        assert first is not None and 0.3 <= first < 0.36, first
        c = relay.counters()
        assert c[DOWN]["passed"] > 100 and 0.29 < c[DOWN]["delay_mean_s"] < 0.32
    finally:
        bridge.stop()
        relay.close()
        client.close()
