"""Cut a small test fixture out of a `sim-bridge px4-sim --record` exchange with real PX4.

Keeps two windows, at message boundaries (each message's own bytes, in the order they
crossed the socket): PX4's boot (its first HEARTBEAT and COMMAND_LONG, and the first
``--boot-steps`` lockstep steps) and ``--armed-steps`` steps from the first armed
HIL_ACTUATOR_CONTROLS. Each window starts at a HIL_SENSOR the bridge sent, so every PX4
answer in the file follows the sensor message it answers.

    python tools/hil_exchange_extract.py RECORDING.bin tests/data/px4_hil_exchange.bin
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))

from pymavlink.dialects.v20 import common as mavlink2  # noqa: E402

from sim_bridge.px4sim import EXCHANGE_FROM_BRIDGE, read_exchange, write_exchange  # noqa: E402


def messages(chunks: list[tuple[int, bytes]]) -> list[tuple[int, object]]:
    """(direction, message) in crossing order, one parser per direction."""
    parsers: dict[int, mavlink2.MAVLink] = {}
    out = []
    for d, data in chunks:
        p = parsers.setdefault(d, mavlink2.MAVLink(None))
        p.robust_parsing = True
        for m in p.parse_buffer(data) or []:
            if m.get_type() != "BAD_DATA":
                out.append((d, m))
    return out


def extract(
    chunks: list[tuple[int, bytes]], boot_steps: int, armed_steps: int
) -> list[tuple[int, bytes]]:
    msgs = messages(chunks)
    sensor_idx = [
        i
        for i, (d, m) in enumerate(msgs)
        if d == EXCHANGE_FROM_BRIDGE and m.get_type() == "HIL_SENSOR"
    ]
    armed = next(
        i
        for i, (d, m) in enumerate(msgs)
        if m.get_type() == "HIL_ACTUATOR_CONTROLS" and m.mode & 128
    )
    k_armed = max(k for k, i in enumerate(sensor_idx) if i < armed)
    windows = [(0, sensor_idx[boot_steps])]
    windows.append(
        (sensor_idx[k_armed - 5], sensor_idx[min(k_armed + armed_steps, len(sensor_idx) - 1)])
    )
    out = []
    for lo, hi in windows:
        out += [(d, bytes(m.get_msgbuf())) for d, m in msgs[lo:hi]]
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("recording")
    ap.add_argument("out")
    ap.add_argument("--boot-steps", type=int, default=250)
    ap.add_argument("--armed-steps", type=int, default=250)
    a = ap.parse_args(argv)
    chunks = extract(read_exchange(a.recording), a.boot_steps, a.armed_steps)
    write_exchange(a.out, chunks)
    print(f"{a.out}: {len(chunks)} messages, {Path(a.out).stat().st_size} bytes")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
