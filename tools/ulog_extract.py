"""Cut a small real extract out of a PX4 ULog (.ulg), reproducibly (the tests/data fixtures).

    python tools/ulog_extract.py SRC.ulg DST.ulg --max-bytes 300000 --skip-s 10

The command line of `hmmpc_offboard.ulog_extract.extract` (what is kept and how: its module
docstring). Times are boot time in seconds.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run as a script: the repo

from hmmpc_offboard.ulog_extract import DEFAULT_THIN_S, DEFAULT_TOPICS, extract


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("src", help="source .ulg")
    ap.add_argument("dst", help="extract .ulg to write")
    ap.add_argument("--max-bytes", type=int, required=True, help="size limit of the extract")
    ap.add_argument("--start-s", type=float, default=None, help="window start, boot time (s)")
    ap.add_argument("--skip-s", type=float, default=0.0, help="added to the window start (s)")
    ap.add_argument(
        "--topics", default=",".join(DEFAULT_TOPICS), help="comma-separated topics to keep"
    )
    ap.add_argument(
        "--thin",
        action="append",
        default=None,
        metavar="TOPIC=SECONDS",
        help="at most one message per SECONDS of TOPIC (default: "
        + ", ".join(f"{k}={v}" for k, v in DEFAULT_THIN_S.items())
        + "); 'none' keeps every message",
    )
    args = ap.parse_args(argv)
    thin: dict[str, float] | None = None
    if args.thin is not None:
        thin = {}
        for item in args.thin:
            if item == "none":
                continue
            name, sep, value = item.partition("=")
            if not sep:
                ap.error(f"--thin {item!r}: expected TOPIC=SECONDS")
            thin[name] = float(value)
    try:
        blob = extract(
            args.src,
            max_bytes=args.max_bytes,
            start_s=args.start_s,
            skip_s=args.skip_s,
            topics=tuple(t for t in args.topics.split(",") if t),
            thin_s=thin,
        )
    except ValueError as exc:
        print(f"ulog_extract: {exc}", file=sys.stderr)
        return 2
    Path(args.dst).write_bytes(blob)
    print(f"{args.dst}: {len(blob)} bytes")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
