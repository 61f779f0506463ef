"""MAVLink 2 message signing for the virtual autopilot: key files, and pymavlink's own signing switched on.

Key files hold one of (checked in this order):

- exactly 32 bytes that are not all printable ASCII: the raw secret key;
- one line of 64 hex digits: the key in hex (a line of 32 or more hex digits only is taken for a hex key,
  so a truncated one is an error rather than a passphrase that silently gives another key);
- one line of anything else: a passphrase, turned into the key with SHA-256 the way MAVProxy's `signing
  setup PASSPHRASE` does (`hashlib.sha256(passphrase).digest()`, MAVProxy/modules/mavproxy_signing.py; Mission
  Planner and QGroundControl hash passphrases the same way). Surrounding whitespace is dropped: a MAVProxy
  passphrase is one command-line word and cannot hold any.

How a bare pymavlink 2.4.50 `MAVLink` parser (not mavutil) treats incoming packets once
`mav.signing.secret_key` is set, measured, and what the server must do about it:

- A correctly signed packet decodes, `msg._signed` is True, `signing.goodsig_count` grows. Its timestamp
  must be newer than the last one of its (link_id, sysid, compid) stream; a new stream is accepted only if
  its timestamp is at most 60 s behind this side's `signing.timestamp` (10 us units since 2015-01-01).
- An unsigned packet, or one whose signature is wrong or replayed, is passed to
  `signing.allow_unsigned_callback(mav, msgid)` (bad signatures too: `badsig_count` grows first). If that
  returns False, or no callback is set, `parse_char` raises `MAVError("Invalid signature")`. With no
  callback pymavlink counts nothing for an unsigned packet, so `apply_signing` always installs one.
- `parse_buffer` raises on the first refused packet and the messages it had already decoded in that call
  are lost from its return value; the bytes after the refused packet stay buffered and come out of the
  next `parse_char(b"")`. So the server must loop `parse_char` itself and catch `MAVError` per packet:
  `SigningGuard.parse` does exactly that.
- mavutil instead sets `robust_parsing`, which turns the same refusal into a `BAD_DATA` message whose
  reason is "Invalid signature".
- pymavlink records a stream's timestamp before it checks the signature, so one forged packet with a
  far-future timestamp would make every genuine packet of that stream look replayed. `SigningGuard.parse`
  puts the stream table back after each refused packet.
"""

from __future__ import annotations

import collections
import logging
import os
from collections.abc import Iterable
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from edge.links import signing as edge_signing
from edge.links.signing import SIGNING_KEY_LEN, passphrase_to_key, signing_timestamp
from hil.errors import ConfigError

__all__ = [
    "SIGNING_KEY_LEN",
    "SigningGuard",
    "SigningKeyError",
    "apply_signing",
    "load_signing_key",
    "passphrase_to_key",
    "signing_timestamp",
]

log = logging.getLogger(__name__)


class SigningKeyError(ConfigError):
    """A signing key file is missing or does not hold a usable key."""


def load_signing_key(path: str | os.PathLike[str]) -> bytes:
    """Read a key file with the daemon's rules (one file keys both ends); SigningKeyError says why not."""
    try:
        return edge_signing.load_signing_key(path)
    except edge_signing.SigningKeyError as exc:
        raise SigningKeyError(str(exc)) from None


class SigningGuard:
    """pymavlink's allow_unsigned_callback for one MAVLink object, with counts of what it refused.

    Refused: every badly signed packet (wrong key, replayed or too old timestamp), and every unsigned one
    when signing is required, except message ids in `accept_unsigned_ids` (ArduPilot lets RADIO_STATUS
    through unsigned because SiK radios inject it).
    """

    def __init__(self, mav: Any, require_signed: bool, accept_unsigned_ids: Iterable[int] = ()) -> None:
        self.mav = mav
        self.require_signed = require_signed
        self.accept_unsigned_ids = frozenset(accept_unsigned_ids)
        self.refused_unsigned = 0
        self.refused_bad_signature = 0
        self.accepted_unsigned = 0
        self.refused_by_msgid: collections.Counter[int] = collections.Counter()
        self._badsig_seen = int(mav.signing.badsig_count)

    @property
    def refused(self) -> int:
        """All packets refused for their signature."""
        return self.refused_unsigned + self.refused_bad_signature

    @property
    def good_signatures(self) -> int:
        return int(self.mav.signing.goodsig_count)

    def allow(self, mav: Any, msgid: int) -> bool:
        """The callback pymavlink calls for each packet without a valid signature."""
        # pymavlink counts a bad signature just before asking; an unchanged count means "unsigned".
        badsig = int(mav.signing.badsig_count)
        bad_signature = badsig != self._badsig_seen
        self._badsig_seen = badsig
        if bad_signature:
            self.refused_bad_signature += 1
            self.refused_by_msgid[msgid] += 1
            return False
        if self.require_signed and msgid not in self.accept_unsigned_ids:
            self.refused_unsigned += 1
            self.refused_by_msgid[msgid] += 1
            return False
        self.accepted_unsigned += 1
        return True

    def parse(self, data: bytes) -> list[Any]:
        """Feed bytes to the parser and return every message it accepts, skipping refused packets.

        Unlike `parse_buffer`, a refused packet neither raises nor loses the messages around it. Other
        `MAVError`s (bad CRC, bad prefix) still raise: they are the link's problem, not signing's; the
        bytes after the bad packet stay buffered and `parse(b"")` goes on with them.
        """
        out: list[Any] = []
        chunk = data
        while True:
            streams = dict(self.mav.signing.stream_timestamps)
            refused_before = self.refused
            try:
                msg = self.mav.parse_char(chunk)
            except mavlink.MAVError as exc:
                if self.refused == refused_before:
                    raise
                # Undo the stream timestamp pymavlink stored for the refused packet (see module docstring).
                self.mav.signing.stream_timestamps.clear()
                self.mav.signing.stream_timestamps.update(streams)
                log.debug("refused packet: %s", exc)
                chunk = b""
                continue
            chunk = b""
            if msg is None:
                return out
            out.append(msg)


def apply_signing(
    mav: Any,
    key: bytes,
    link_id: int,
    require_signed: bool,
    *,
    initial_timestamp: int = 0,
    accept_unsigned_ids: Iterable[int] = (),
) -> SigningGuard:
    """Switch on pymavlink's signing for `mav`: outgoing packets signed on `link_id`, incoming ones checked.

    `initial_timestamp` (10 us units since 2015-01-01) starts the outgoing timestamp; peers refuse a new
    stream more than 60 s behind their own, so a live link passes `signing_timestamp(time.time())` and a
    lockstep bench a fixed value. Returns the guard that counts refusals.
    """
    if len(key) != SIGNING_KEY_LEN:
        raise SigningKeyError(f"signing key is {len(key)} bytes, expected {SIGNING_KEY_LEN}")
    if not 0 <= link_id <= 255:
        raise ValueError(f"signing link_id {link_id} outside 0..255")
    if initial_timestamp < 0 or initial_timestamp >= 2**48:
        raise ValueError(f"signing timestamp {initial_timestamp} outside the 48-bit range")
    guard = SigningGuard(mav, require_signed, accept_unsigned_ids)
    mav.signing.secret_key = bytes(key)
    mav.signing.sign_outgoing = True
    mav.signing.link_id = link_id
    mav.signing.timestamp = initial_timestamp
    mav.signing.allow_unsigned_callback = guard.allow
    return guard
