"""The body of ``sim-bridge relay``: flags and ``--config`` to a case, the trace file, the
foreground run. The parser lives in `sim_bridge.cli`."""

from __future__ import annotations

import logging
from typing import Any

from hmmpc_common.configschema import load_toml
from hmmpc_common.errors import ConfigError
from sim_bridge.relay.case import RelayConfig
from sim_bridge.relay.config import relay_config_from_table
from sim_bridge.relay.core import PacketEvent
from sim_bridge.relay.frames import frame_header, split_frames
from sim_bridge.relay.udp import UdpRelay, _loopback

log = logging.getLogger("sim_bridge.relay")

# Flag name -> Faults key, for the fault flags of `sim-bridge relay`.
CLI_FAULT_FLAGS = (
    "loss",
    "burst_enter",
    "burst_exit",
    "burst_loss",
    "delay_ms",
    "jitter_ms",
    "jitter_dist",
    "fifo",
    "reorder",
    "reorder_ms",
    "duplicate",
    "duplicate_gap_ms",
    "baud",
    "rate_bytes_s",
    "queue_bytes",
    "drop_msgids",
)


def _addr(text: str, what: str) -> tuple[str, int]:
    host, _, port = text.rpartition(":")
    try:
        p = int(port)
    except ValueError:
        raise ConfigError(f"{what} {text!r}: expected HOST:PORT") from None
    if not 0 < p < 65536:
        raise ConfigError(f"{what} {text!r}: port out of range")
    return _loopback(host or "127.0.0.1"), p


def config_from_args(args: Any) -> RelayConfig:
    """The case of ``sim-bridge relay``: the ``--config`` file (if any), then the fault
    flags over its ``[both]`` table (or ``[up]`` / ``[down]`` with ``--only``)."""
    table: dict[str, Any] = dict(load_toml(args.config)) if args.config else {}
    section = args.only or "both"
    flags = {k: getattr(args, k) for k in CLI_FAULT_FLAGS if getattr(args, k) is not None}
    if "drop_msgids" in flags:
        flags["drop_msgids"] = [int(x) for x in flags["drop_msgids"]]
    if args.cut:
        flags["cuts"] = [list(c) for c in args.cut]
    if flags:
        sect = dict(table.get(section, {}))
        if "cuts" in flags and "cuts" in sect:
            flags["cuts"] = list(sect["cuts"]) + flags["cuts"]
        sect.update(flags)
        table[section] = sect
    for key in ("seed", "time_scale", "max_duration_s", "max_packets"):
        v = getattr(args, key)
        if v is not None:
            table[key] = v
    try:
        return relay_config_from_table(table)
    except ConfigError as exc:
        where = f"{args.config} + flags" if args.config else "flags"
        raise ConfigError(f"{where}: {exc}") from None


class _TraceWriter:
    """One JSON line per datagram in: model time, wall time, direction, size, fate, the
    frames' (msgid, sysid, compid, seq), the copies' delivery times."""

    def __init__(self, path: str) -> None:
        try:
            self.fh = open(path, "w", encoding="utf-8")  # closed by close()
        except OSError as exc:
            raise ConfigError(f"--trace {path}: {exc.strerror}") from None

    def __call__(self, ev: PacketEvent) -> None:
        import json

        frames = [list(frame_header(c)) for ok, c in split_frames(ev.data) if ok]
        rec = {
            "t": round(ev.t, 6),
            "wall": round(ev.wall_s, 6),
            "dir": ev.direction,
            "len": len(ev.data),
            "fate": ev.fate,
            "frames": frames,
            "deliveries": [round(x, 6) for x in ev.deliveries],
        }
        if ev.injected:
            rec["injected"] = True
        self.fh.write(json.dumps(rec) + "\n")

    def close(self) -> None:
        self.fh.close()


def run_from_args(args: Any) -> int:
    """Handler of ``sim-bridge relay``: run the relay in the foreground until a bound,
    Ctrl-C or SIGTERM; print the counters as JSON on stdout at the end."""
    import json
    import signal
    import sys

    logging.basicConfig(
        stream=sys.stderr,
        level=logging.DEBUG if args.verbose else logging.INFO,
        format="%(asctime)s %(name)s %(levelname)s %(message)s",
    )
    cfg = config_from_args(args)
    client = _addr(args.client, "--client")
    autopilot = _addr(args.autopilot, "--autopilot") if args.autopilot else None
    trace = _TraceWriter(args.trace) if args.trace else None
    relay = UdpRelay(
        cfg,
        client_addr=client,
        autopilot_addr=autopilot,
        autopilot_port=args.listen,
        client_port=args.client_port,
        host=args.host,
        observer=trace,
    )

    def _on_signal(signum: int, frame: Any) -> None:
        relay._stop.set()

    signal.signal(signal.SIGINT, _on_signal)
    signal.signal(signal.SIGTERM, _on_signal)
    log.info(
        "relay ready: autopilots send to %s:%d; client %s:%d hears us from %s:%d; "
        "bounded by %g s / %d datagrams",
        relay.host,
        relay.autopilot_port,
        client[0],
        client[1],
        relay.host,
        relay.client_port,
        cfg.max_duration_s,
        cfg.max_packets,
    )
    try:
        relay.run()
    finally:
        relay.close()
        if trace is not None:
            trace.close()
    print(json.dumps(relay.counters(), indent=2))
    return 0
