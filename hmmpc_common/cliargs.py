"""Command-line argument types and the parser class both CLIs (``hmmpc``, ``sim-bridge``) use.

Owns the one validation of flags: every numeric flag declares its allowed range here, the
way config keys do (`hmmpc_common.configschema`), and a bad value is one line naming the flag,
the value and the range, with exit code 2 -- never a traceback later (a NaN timeout that
hangs, a port of 99999 that overflows, a sysid of 300 that breaks struct packing).
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable
from typing import Any

__all__ = ["OneLineParser", "UsageError", "number", "path_arg"]

UINT32_MAX = 2**32 - 1


class UsageError(Exception):
    """Bad command-line input; the CLI's main() prints the message and returns 2."""


class OneLineParser(argparse.ArgumentParser):
    """argparse prints a usage block and calls sys.exit(2); this raises `UsageError` with
    one line instead, so main() is callable in-process and says one thing."""

    def error(self, message: str) -> Any:
        raise UsageError(f"{self.prog}: error: {message}")


def number(
    lo: float | None = None,
    hi: float | None = None,
    *,
    unit: str = "",
    integer: bool = False,
    lo_open: bool = False,
) -> Callable[[str], Any]:
    """argparse type: a finite number (an int if ``integer``) in [lo, hi] (``lo_open``:
    (lo, hi])."""

    def fmt(v: float | None, inf: str) -> str:
        if v is None:
            return inf
        return str(int(v)) if integer else f"{v:g}"

    left = "(" if lo_open else "["
    rng = f"{left}{fmt(lo, '-inf')}, {fmt(hi, 'inf')}]"
    rng += f" {unit}" if unit else ""

    def parse(text: str) -> Any:
        try:
            value: Any = int(text) if integer else float(text)
        except ValueError:
            kind = "an integer" if integer else "a number"
            raise argparse.ArgumentTypeError(f"{text!r} is not {kind}; allowed {rng}") from None
        if not math.isfinite(value):
            raise argparse.ArgumentTypeError(f"{text!r} is not finite; allowed {rng}")
        bad_lo = lo is not None and (value <= lo if lo_open else value < lo)
        if bad_lo or (hi is not None and value > hi):
            raise argparse.ArgumentTypeError(f"{text!r} is out of range; allowed {rng}")
        return value

    parse.__name__ = "integer" if integer else "number"
    return parse


def path_arg(kind: str = "file") -> Callable[[str], str]:
    """argparse type for a path given on the command line: non-empty. Whether it exists
    and what it holds is checked where it is read (one message per problem there)."""

    def parse(text: str) -> str:
        if not text.strip():
            raise argparse.ArgumentTypeError(f"empty {kind} path")
        return text

    parse.__name__ = kind
    return parse


SEED = number(0, UINT32_MAX, integer=True)
PORT = number(0, 65535, integer=True)
SYSID = number(1, 255, integer=True)
