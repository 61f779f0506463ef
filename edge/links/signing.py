"""MAVLink 2 signing keys for the daemon: the key file rules, and the signing timestamp of a wall-clock time.

A key file holds one of (the rules of `hil/mavlink/signing.py`, kept identical so one file keys both ends;
edge may not import hil):

- exactly 32 bytes that are not all printable ASCII: the raw secret key;
- one line of 64 hex digits: the key in hex (a line of 32 or more hex digits only is taken for a hex key,
  so a truncated one is an error rather than a passphrase that silently gives another key);
- one line of anything else: a passphrase, hashed with SHA-256 as MAVProxy, Mission Planner and
  QGroundControl do.
"""

from __future__ import annotations

import hashlib
import os
import string
from pathlib import Path

SIGNING_KEY_LEN = 32
_HEX_KEY_LEN = 2 * SIGNING_KEY_LEN
_PRINTABLE = frozenset(string.printable.encode("ascii"))
# 2015-01-01T00:00:00Z, the signing timestamp's epoch.
_SIGNING_EPOCH_UNIX_S = 1_420_070_400


class SigningKeyError(ValueError):
    """A signing key file is missing or does not hold a usable key; the message names the file."""


def passphrase_to_key(passphrase: str) -> bytes:
    """The 32-byte key MAVProxy, Mission Planner and QGroundControl derive from a passphrase."""
    return hashlib.sha256(passphrase.encode("utf-8")).digest()


def load_signing_key(path: str | os.PathLike[str]) -> bytes:
    """Read a key file (raw 32 bytes, 64 hex digits or a passphrase line); SigningKeyError says why not."""
    p = Path(path)
    try:
        raw = p.read_bytes()
    except FileNotFoundError:
        raise SigningKeyError(f"{p}: signing key file not found") from None
    except OSError as exc:
        raise SigningKeyError(f"{p}: cannot read signing key file: {exc.strerror or exc}") from None
    if len(raw) == SIGNING_KEY_LEN and not set(raw) <= _PRINTABLE:
        return raw
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError:
        raise SigningKeyError(
            f"{p}: {len(raw)} bytes of binary data; a raw key must be exactly {SIGNING_KEY_LEN} bytes"
        ) from None
    lines = [line.strip() for line in text.splitlines() if line.strip()]
    if not lines:
        raise SigningKeyError(f"{p}: empty signing key file")
    if len(lines) > 1:
        raise SigningKeyError(f"{p}: {len(lines)} lines; a key or passphrase file holds one line")
    line = lines[0]
    if all(c in string.hexdigits for c in line) and len(line) >= SIGNING_KEY_LEN:
        if len(line) != _HEX_KEY_LEN:
            raise SigningKeyError(f"{p}: hex key has {len(line)} digits, expected {_HEX_KEY_LEN}")
        return bytes.fromhex(line)
    return passphrase_to_key(line)


def signing_timestamp(unix_time_s: float) -> int:
    """The signing timestamp (10 us units since 2015-01-01) of a Unix time, as mavutil and ArduPilot count.

    A peer refuses a new stream whose timestamp is more than 60 s behind its own, so a live link must
    start from the wall clock, never from 0.
    """
    return max(0, int((unix_time_s - _SIGNING_EPOCH_UNIX_S) * 100_000))
