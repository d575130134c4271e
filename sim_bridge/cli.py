"""The ``sim-bridge`` command line (also ``python -m sim_bridge.cli``).

Owns argument parsing, the subcommand registry and the exit-code convention: 0 on success,
2 on bad arguments or configuration (one ``sim-bridge ...: error: ...`` line on stderr, no
traceback). Subcommands import their heavy modules lazily so ``sim-bridge --help`` is fast.

Adding a subcommand: write ``_add_<name>(subparsers)`` that creates its parser with
``subparsers.add_parser(...)`` and calls ``set_defaults(handler=<fn(args) -> int>)``, then
append it to `SUBCOMMANDS`. Handlers raise `UsageError` (or let `ConfigError` propagate)
for bad input.

``wind`` subcommand
-------------------
Samples a Dryden turbulence layer at a fixed altitude and airspeed (u axis along
``--direction-from-deg``) on its own grid t = k dt, k = 0 .. floor(T / dt), and writes
``t_s,wn_m_s,we_m_s,wd_m_s`` (NED, m/s). ``--config FILE.toml`` adds that wind file's
layers (steady, gusts, even another Dryden) on top, evaluated for a vehicle hovering at
``--altitude-m``; the flag-defined Dryden layer keeps the same samples with or without it.
``--stats`` prints the flag-defined Dryden's sigma and length scale per axis as JSON.

``relay`` subcommand
--------------------
A lossy MAVLink link on loopback UDP between a client and an autopilot
(`sim_bridge.relay`, ``docs/links.md``): fault flags apply to both directions (or
``--only up|down``) over a ``--config`` case file's; times are the autopilot's
(``--time-scale``); it stops by itself (``--max-duration-s``, ``--max-packets``) and prints
its counters as JSON.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Callable, Sequence
from typing import Any

from hmmpc_common import configs
from hmmpc_common.cliargs import PORT, SEED, OneLineParser, UsageError, number
from hmmpc_common.errors import ConfigError
from sim_bridge.personality import NAMES as PERSONALITIES  # the registry only: light

__all__ = ["SUBCOMMANDS", "UsageError", "build_parser", "main"]

PROG = "sim-bridge"
MAX_WIND_SAMPLES = 20_000_000


def _number(kind: str) -> Callable[[str], float]:
    """A finite number: ``kind`` "any", ">=0" or ">0"."""
    if kind == ">=0":
        return number(0.0)
    if kind == ">0":
        return number(0.0, lo_open=True)
    return number()


_seed = SEED
# Config flags: a file, or a packaged config named ``configs/<kind>/<file>`` or bare
# (`hmmpc_common.configs.resolve`); the default vehicle is the packaged x500.
_VEHICLE = {
    "type": configs.arg("vehicles"),
    "default": configs.default("vehicles", "x500.toml"),
    "help": "vehicle TOML",
}
_WIND = {"type": configs.arg("wind"), "default": None, "help": "wind TOML (default: calm)"}


# --------------------------------------------------------------------------------------
# wind
# --------------------------------------------------------------------------------------


def _add_wind(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "wind",
        help="sample Dryden turbulence to CSV / print its statistics",
        description="Sample Dryden turbulence (MIL-HDBK-1797 low altitude) at a fixed "
        "altitude and airspeed; write t_s,wn_m_s,we_m_s,wd_m_s (NED) to CSV.",
    )
    p.add_argument("--altitude-m", type=number(0.0, 1e4), required=True, help="h above ground, m")
    p.add_argument("--w20-m-s", type=number(0.0, 100.0), required=True, help="wind at 6.096 m")
    p.add_argument("--airspeed-m-s", type=number(0.0, 200.0, lo_open=True), required=True,
                   help="airspeed V, m/s")  # fmt: skip
    p.add_argument("--dt-s", type=number(1e-4, 10.0), default=0.01, help="sample time (0.01)")
    p.add_argument("--duration-s", type=number(0.0, 1e6), default=60.0, help="length (60)")
    p.add_argument("--seed", type=_seed, default=0, help="random seed (0)")
    p.add_argument(
        "--direction-from-deg",
        type=_number("any"),
        default=0.0,
        help="mean wind from-direction orienting the u axis, deg from north (0)",
    )
    p.add_argument("--config", type=configs.arg("wind"), metavar="FILE.toml",
                   help="add this wind file's layers")  # fmt: skip
    p.add_argument("--out", metavar="FILE.csv", help="CSV output (required without --stats)")
    p.add_argument("--stats", action="store_true", help="print sigma, L per axis as JSON")
    p.set_defaults(handler=_run_wind)


def _run_wind(args: argparse.Namespace) -> int:
    import numpy as np

    from hmmpc_common.configschema import from_table
    from sim_bridge.wind import DrydenConfig, DrydenWind, WindModel, WindSum, load_wind

    prog = f"{PROG} wind"
    if args.out is None and not args.stats:
        raise UsageError(f"{prog}: error: --out FILE.csv is required unless --stats is given")
    table = {
        "w20_m_s": args.w20_m_s,
        "altitude_m": args.altitude_m,
        "airspeed_m_s": args.airspeed_m_s,
        "dt_s": args.dt_s,
        "direction_from_deg": args.direction_from_deg,
    }
    try:  # the config ranges (e.g. h <= 304.8 m) apply to the flags too
        cfg = from_table(DrydenConfig, table)
    except ConfigError as exc:
        msg = str(exc)
        for key in table:  # name the flag the user typed, not the config key
            msg = msg.replace(f"{key} = ", f"--{key.replace('_', '-')} = ", 1)
        raise UsageError(f"{prog}: error: {msg}") from None
    dryden = DrydenWind(
        cfg.w20_m_s,
        altitude_m=cfg.altitude_m,
        airspeed_m_s=cfg.airspeed_m_s,
        dt_s=cfg.dt_s,
        direction_from_deg=cfg.direction_from_deg,
    )
    extra: dict[str, WindModel] = {}
    if args.config is not None:
        extra = {f"config.{k}": v for k, v in load_wind(args.config).layers.items()}

    n = math.floor(args.duration_s / cfg.dt_s + 1e-9) + 1
    if args.out is not None and n > MAX_WIND_SAMPLES:
        raise UsageError(
            f"{prog}: error: --duration-s / --dt-s = {n} samples; at most {MAX_WIND_SAMPLES} "
            "(about 0.5 GB in memory): shorten it or write several files"
        )
    fh = None
    if args.out is not None:
        try:  # open first so a bad path fails before any work
            fh = open(args.out, "w", encoding="ascii", newline="")
        except OSError as exc:
            raise UsageError(f"{prog}: error: cannot write {args.out}: {exc.strerror}") from None
    try:
        if args.stats:
            print(json.dumps(dryden.stats(), indent=2))
        if fh is None:
            return 0
        # One WindSum owns the seeding, so the Dryden stream is named "dryden" whether or
        # not --config adds layers.
        total = WindSum({"dryden": dryden, **extra})
        total.reset(np.random.default_rng(args.seed))
        wind = dryden.generate(n)  # batch path, bit-identical to wind_ned on the grid
        t = np.arange(n) * cfg.dt_s
        if extra:
            pos = np.array([0.0, 0.0, -cfg.altitude_m])  # hovering vehicle
            vel = np.zeros(3)
            for layer in extra.values():
                for i in range(n):
                    wind[i] += layer.wind_ned(float(t[i]), pos, vel)
        np.savetxt(
            fh,
            np.column_stack([t, wind]),
            fmt="%.9g",
            delimiter=",",
            header="t_s,wn_m_s,we_m_s,wd_m_s",
            comments="",
        )
    except OSError as exc:
        raise UsageError(f"{prog}: error: cannot write {args.out}: {exc.strerror}") from None
    finally:
        if fh is not None:
            fh.close()
    return 0


# --------------------------------------------------------------------------------------
# run (the bundled SITL; implementation in sim_bridge.bridge.run_from_args)
# --------------------------------------------------------------------------------------


def _add_run(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "run",
        help="run the SITL bridge (emulated PX4 / ArduPilot behind a MAVLink endpoint)",
        description="Emulated autopilot + plant behind MAVLink. Default links mirror PX4 "
        "SITL: UDP 14580 -> 127.0.0.1:14540 (offboard/API), 18570 -> 14550 (GCS); "
        "ArduPilot adds a TCP server on 5760. Ctrl-C stops it.",
    )
    p.add_argument("--vehicle", **_VEHICLE)
    p.add_argument("--wind", **_WIND)
    p.add_argument("--personality", choices=PERSONALITIES, default=None,
                   help="autopilot to emulate (default: the profile's, else px4)")  # fmt: skip
    p.add_argument("--profile", type=configs.arg("bridge"), default=None, metavar="FILE.toml",
                   help="bridge profile (configs/bridge/px4_sih.toml: real PX4 SIH)")  # fmt: skip
    p.add_argument("--speed", type=number(0.0, 1000.0), default=1.0, help="x real time (0 = max)")
    p.add_argument("--seed", type=_seed, default=0)
    p.add_argument("--boot-time", type=number(0.0, 3600.0), default=None, help="s until ready")
    p.add_argument("--host", default="127.0.0.1", help="local address to bind")
    p.add_argument("--onboard-port", type=PORT, default=14580, help="0 disables the link")
    p.add_argument("--onboard-remote", default="127.0.0.1:14540")
    p.add_argument("--gcs-port", type=PORT, default=18570)
    p.add_argument("--gcs-remote", default="127.0.0.1:14550")
    p.add_argument("--no-gcs", action="store_true", help="no GCS link")
    p.add_argument("--tcp-port", type=PORT, default=None, help="TCP server port")
    p.add_argument(
        "--connect",
        action="append",
        metavar="CONN",
        help="extra link, pymavlink or MAVSDK syntax (udpin:..., udpout://..., tcpin:..., "
        "serial:///dev/ttyACM0:57600); repeatable",
    )
    p.add_argument("--signing-key", default=None, metavar="FILE", help="MAVLink 2 key file")
    p.add_argument("--ideal-sensors", action="store_true", help="no sensor noise")
    p.add_argument("-v", "--verbose", action="store_true")
    p.set_defaults(handler=_run_run)


def _run_run(args: argparse.Namespace) -> int:
    from sim_bridge.bridge import run_from_args

    return run_from_args(args)


# --------------------------------------------------------------------------------------
# px4-sim (the bridge as real PX4 SITL's simulator; sim_bridge.px4sim)
# --------------------------------------------------------------------------------------


def _add_px4sim(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "px4-sim",
        help="be real PX4 SITL's simulator (simulator_mavlink, TCP 4560, lockstep)",
        description="Plant + Dryden wind + raw sensors for a real PX4 SITL started with "
        "PX4_SYS_AUTOSTART=10016 PX4_SIM_MODEL=none_iris (see docs/px4-hil.md). Listens on "
        "127.0.0.1:PORT; PX4 connects, and its clock follows the bridge's HIL_SENSOR.",
    )
    p.add_argument("--vehicle", **_VEHICLE)
    p.add_argument("--wind", **_WIND)
    p.add_argument("--config", type=configs.arg("px4sim"), default=None, metavar="FILE.toml",
                   help="[sensors] and [faults] (configs/px4sim/*.toml)")  # fmt: skip
    p.add_argument("--seed", type=_seed, default=0)
    p.add_argument("--speed", type=number(0.0, 1000.0), default=1.0,
                   help="x real time in lockstep (0 = as fast as possible)")  # fmt: skip
    p.add_argument("--port", type=PORT, default=4560, help="TCP port (PX4: 4560 + instance)")
    p.add_argument("--initial-yaw-deg", type=number(-180.0, 180.0), default=0.0)
    p.add_argument("--truth-log", default=None, metavar="FILE.csv", help="truth at 50 Hz")
    p.add_argument("--max-sim-s", type=number(0.0, 1e6, lo_open=True), default=None)
    p.add_argument("--record", default=None, metavar="FILE.bin",
                   help="the raw exchange with PX4, both directions (test fixtures)")  # fmt: skip
    p.add_argument("--accept-timeout-s", type=number(0.0, 3600.0, lo_open=True), default=120.0)
    p.add_argument("-v", "--verbose", action="store_true")
    p.set_defaults(handler=_run_px4sim)


def _run_px4sim(args: argparse.Namespace) -> int:
    from sim_bridge.px4sim import run_from_args

    return run_from_args(args)


def _add_px4params(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "px4-params",
        help="PX4 parameters (CA_ROTOR*, THR_MDL_FAC, MPC_THR_HOVER) for a vehicle file",
    )
    p.add_argument("--vehicle", **_VEHICLE)
    p.add_argument("--format", choices=("env", "nsh"), default="env",
                   help="env: PX4_PARAM_* exports for PX4's rcS; nsh: param set lines")  # fmt: skip
    p.set_defaults(handler=_run_px4params)


def _run_px4params(args: argparse.Namespace) -> int:
    from sim_bridge.px4sim import params_from_args

    return params_from_args(args)


# --------------------------------------------------------------------------------------
# relay (a lossy MAVLink link on loopback UDP; implementation in sim_bridge.relay)
# --------------------------------------------------------------------------------------


def _cut_window(text: str) -> tuple[float, float]:
    a, sep, b = text.partition(":")
    try:
        lo, hi = float(a), float(b)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected FROM_S:TO_S") from None
    if not (sep and math.isfinite(hi) and 0 <= lo < hi):
        raise argparse.ArgumentTypeError(f"{text!r}: expected FROM_S:TO_S with 0 <= FROM < TO")
    return lo, hi


def _add_relay(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "relay",
        help="a lossy MAVLink link on loopback UDP (loss, delay, cuts, a radio, injections)",
        description="Sits between a client and an autopilot as PX4's UDP link does: the "
        "autopilot sends to --listen, the relay forwards to --client, and sends the client's "
        "datagrams back to wherever the autopilot's came from. Faults per direction (up: "
        "client -> autopilot, down: autopilot -> client) from --config FILE.toml (windows, "
        "injections, rewrites: docs/links.md) and the flags below (both directions, or "
        "--only one). Times in the autopilot's seconds (--time-scale). Stops by itself after "
        "--max-duration-s or --max-packets; prints its counters as JSON.",
    )
    p.add_argument("--listen", type=PORT, default=14540,
                   help="port the autopilot sends to (PX4 SITL: 14540)")  # fmt: skip
    p.add_argument("--client", default="127.0.0.1:14541", metavar="HOST:PORT",
                   help="where the client listens (its udpin port)")  # fmt: skip
    p.add_argument("--client-port", type=PORT, default=0,
                   help="local port the client hears us from (0: any)")  # fmt: skip
    p.add_argument("--autopilot", default=None, metavar="HOST:PORT",
                   help="an autopilot to send to before it speaks")  # fmt: skip
    p.add_argument("--host", default="127.0.0.1", help="local address (loopback only)")
    p.add_argument("--config", default=None, metavar="FILE.toml", help="a scripted case")
    p.add_argument("--only", choices=("up", "down"), default=None,
                   help="the fault flags apply to this direction only")  # fmt: skip
    prob = number(0.0, 1.0)
    ms = number(0.0, 60_000.0, unit="ms")
    p.add_argument("--loss", type=prob, help="random loss probability")
    p.add_argument("--burst-enter", type=prob, help="burst loss: P(good -> bad) per datagram")
    p.add_argument("--burst-exit", type=prob, help="burst loss: P(bad -> good) per datagram")
    p.add_argument("--burst-loss", type=prob, help="loss probability inside a burst")
    p.add_argument("--delay-ms", type=ms, help="fixed one-way delay")
    p.add_argument("--jitter-ms", type=ms, help="jitter (normal: std; uniform: half-width)")
    p.add_argument("--jitter-dist", choices=("normal", "uniform"))
    p.add_argument("--fifo", action="store_const", const=True, help="no reordering by jitter")
    p.add_argument("--reorder", type=prob, help="P(a datagram is held back by --reorder-ms)")
    p.add_argument("--reorder-ms", type=ms)
    p.add_argument("--duplicate", type=prob, help="P(a datagram is sent twice)")
    p.add_argument("--duplicate-gap-ms", type=ms)
    p.add_argument("--baud", type=number(0.0, 1e8), help="radio throttle: baud / 10 bytes/s")
    p.add_argument("--rate-bytes-s", type=number(0.0, 1e9), help="throttle in bytes/s")
    p.add_argument("--queue-bytes", type=number(1, 1 << 30, integer=True),
                   help="throttle queue; what does not fit is dropped (2048)")  # fmt: skip
    p.add_argument("--drop-msgids", type=number(0, (1 << 24) - 1, integer=True), nargs="+",
                   metavar="ID", help="remove frames with these message ids")  # fmt: skip
    p.add_argument("--cut", type=_cut_window, action="append", metavar="FROM_S:TO_S",
                   help="nothing passes in this window (repeatable)")  # fmt: skip
    p.add_argument("--seed", type=_seed, default=None)
    p.add_argument("--time-scale", type=number(1e-6, 1e4), default=None,
                   help="autopilot seconds per wall second (the bridge's --speed)")  # fmt: skip
    p.add_argument("--max-duration-s", type=number(1e-3, 1e7), default=None,
                   help="stop after this much wall time (600)")  # fmt: skip
    p.add_argument("--max-packets", type=number(1, 10**9, integer=True), default=None,
                   help="stop after this many datagrams in (2000000)")  # fmt: skip
    p.add_argument("--trace", default=None, metavar="FILE.jsonl",
                   help="one JSON line per datagram in (frames, fate, delivery times)")  # fmt: skip
    p.add_argument("-v", "--verbose", action="store_true")
    p.set_defaults(handler=_run_relay)


def _run_relay(args: argparse.Namespace) -> int:
    from sim_bridge.relay import run_from_args

    return run_from_args(args)


# --------------------------------------------------------------------------------------
# entry point
# --------------------------------------------------------------------------------------

SUBCOMMANDS: tuple[Callable[[Any], None], ...] = (
    _add_wind,
    _add_run,
    _add_px4sim,
    _add_px4params,
    _add_relay,
)


def build_parser() -> argparse.ArgumentParser:
    """The top-level parser with every registered subcommand."""
    parser = OneLineParser(prog=PROG, description="Bundled SITL tools for hmmpc-offboard.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=OneLineParser)
    sub.required = True
    for add in SUBCOMMANDS:
        add(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``sim-bridge``; returns the process exit code (2 on bad input)."""
    try:
        args = build_parser().parse_args(argv)
    except UsageError as exc:
        print(str(exc), file=sys.stderr)
        return 2
    try:
        return int(args.handler(args))
    except UsageError as exc:
        print(str(exc), file=sys.stderr)
        return 2
    except ConfigError as exc:
        print(f"{PROG} {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    raise SystemExit(main())
