"""MAVLink 2 signing keys: the one format both sides read.

Owns `parse_signing_key`, used by ``hmmpc fly --signing-key`` and ``sim-bridge run
--signing-key`` alike, so the same text or file always means the same 32-byte key on both
ends. Accepted, in this order:

1. 64 hex digits (the key itself, as QGroundControl and MAVProxy print it);
2. the path of a file holding either 64 hex digits (whitespace around them ignored) or
   exactly 32 raw bytes; anything else in a file is refused (a 32-character text file would
   otherwise be ambiguous: raw key or passphrase?);
3. any other text: a passphrase, hashed with SHA-256 (MAVProxy's ``signing setup
   PASSPHRASE``).

Refused with a `ConfigError` naming the option: an empty key (omit the option for an
unsigned link instead of getting one silently), an all-zero key (MAVLink's SETUP_SIGNING
reads it as "signing off", so it would sign nothing while claiming to), a missing or
unreadable file (text with a path separator is a path, never a passphrase).
"""

from __future__ import annotations

import hashlib
import os
import re
from pathlib import Path

from hmmpc_common.errors import ConfigError

__all__ = ["KEY_FORMS", "parse_signing_key"]

KEY_FORMS = "64 hex digits, a file holding 64 hex digits or 32 raw bytes, or a passphrase"
_HEX64 = re.compile(r"[0-9a-fA-F]{64}")


def parse_signing_key(text: str, what: str = "--signing-key") -> bytes:
    """The 32-byte key ``text`` stands for (see the module docstring)."""
    s = text.strip()
    if not s:
        raise ConfigError(f"{what}: empty (omit it for an unsigned link; allowed: {KEY_FORMS})")
    if _HEX64.fullmatch(s):
        key = bytes.fromhex(s)
    elif os.sep in s or (os.altsep and os.altsep in s) or _exists(s):
        key = _from_file(Path(s), what)
    else:
        key = hashlib.sha256(s.encode()).digest()
    if not any(key):
        raise ConfigError(
            f"{what}: an all-zero key means 'signing off' in MAVLink; choose another key"
        )
    return key


def _exists(s: str) -> bool:
    try:
        return len(s) < 4096 and Path(s).exists()
    except (OSError, ValueError):
        return False


def _from_file(p: Path, what: str) -> bytes:
    try:
        if not p.is_file():
            raise ConfigError(f"{what} {p}: no such file (allowed: {KEY_FORMS})")
        raw = p.read_bytes()[:4096]
    except OSError as exc:
        raise ConfigError(f"{what} {p}: {exc.strerror or exc}") from None
    txt = raw.strip()
    if _HEX64.fullmatch(txt.decode("ascii", errors="replace")):
        return bytes.fromhex(txt.decode("ascii"))
    if len(raw) == 32:
        return raw
    raise ConfigError(
        f"{what} {p}: holds {len(raw)} bytes; a key file holds 64 hex digits or exactly 32 "
        "raw bytes (give a passphrase on the command line instead)"
    )
