"""Splits one link's bytes into MAVLink frames and decodes them, resynchronising after any bad data.

pymavlink's `parse_buffer` drops a whole frame's worth of bytes when a checksum fails, so a truncated
frame swallows the start of the frame behind it, and its non-robust mode raises on the first stray byte.
Here framing is done by hand and `MAVLink.decode` (checksum, signature, unpacking) is called once per
candidate frame: after a failure the scan resumes one byte after the failed start, so any intact frame
in the stream is found again. Until a checksummed frame of a known message has been seen since the last
bad byte, a candidate with an unknown message id (which pymavlink cannot checksum) is treated as noise:
random bytes after a stray 0xFD or 0xFE look like an unknown message far more often than like a known one.
"""

from __future__ import annotations

import enum
import logging
import re
import struct
from dataclasses import dataclass

from pymavlink.dialects.v20 import ardupilotmega as mavlink

log = logging.getLogger(__name__)

_MAGIC = re.compile(rb"[\xfd\xfe]")
_V2 = 0xFD
_V1 = 0xFE
# Header (magic included) plus checksum, and the signature block: the MAVLink 2 wire format's constants.
_V2_OVERHEAD = 10 + 2
_V1_OVERHEAD = 6 + 2
_SIG_LEN = 13
_IFLAG_SIGNED = 0x01
_CRC = struct.Struct("<H")


def _worth_logging(count: int) -> bool:
    """Log the first few of a kind of bad input, then every hundredth: a noisy link must not flood logs."""
    return count <= 5 or count % 100 == 0


@dataclass(slots=True)
class FrameStats:
    """What one link's decoder has seen; bytes are counted once, events once each."""

    rx_bytes: int = 0
    rx_messages: int = 0
    garbage_bytes: int = 0
    bad_crc: int = 0
    truncated_frames: int = 0
    malformed_frames: int = 0
    unknown_msgid: int = 0
    refused_unsigned: int = 0
    bad_signature: int = 0


class FrameDecoder:
    """One link's reassembly buffer and decoder (`mav` carries the link's signing state).

    With `datagrams=True` every `feed` is a whole datagram and a frame never continues into the next one
    (true of MAVLink over UDP), so a frame cut short at the end of a datagram is dropped at once instead
    of waiting for bytes that belong to the next datagram.
    """

    def __init__(self, mav: mavlink.MAVLink, *, name: str, datagrams: bool = False) -> None:
        self.mav = mav
        self.name = name
        self.datagrams = datagrams
        self.stats = FrameStats()
        self._buf = bytearray()
        # Stream offset of _buf[0], so a failed frame's extent survives across feeds.
        self._base = 0
        # End (stream offset) of the last failed candidate frame not yet classified, and whether it
        # failed for want of bytes; a valid frame starting before that end means it was truncated.
        self._bad_end: int | None = None
        self._bad_incomplete = False
        self._hunting = True

    def feed(self, data: bytes) -> list[mavlink.MAVLink_message]:
        """Take bytes from the link; return the messages they complete, in order."""
        self.stats.rx_bytes += len(data)
        buf = self._buf
        buf += data
        out: list[mavlink.MAVLink_message] = []
        i = 0
        n = len(buf)
        while i < n:
            b = buf[i]
            if b not in (_V2, _V1):
                m = _MAGIC.search(buf, i)
                j = m.start() if m is not None else n
                self._discard(j - i)
                i = j
                continue
            flen = self._frame_len(buf, i, n)
            if flen is None:
                if not self.datagrams:
                    break
                # The datagram ended inside this frame's header.
                self._failed(i, n - i, incomplete=True)
                self._discard(1)
                i += 1
                continue
            if flen < 0:
                # A magic byte followed by impossible flags: noise, not a frame.
                self._discard(1)
                i += 1
                continue
            if n - i < flen:
                if not self.datagrams:
                    break
                self._failed(i, flen, incomplete=True)
                self._discard(1)
                i += 1
                continue
            msg = self._decode(buf, i, flen)
            if msg is _Verdict.NOT_A_FRAME:
                self._discard(1)
                i += 1
                continue
            if not isinstance(msg, _Verdict):
                out.append(msg)
            i += flen
        if self.datagrams:
            self._settle_bad(None)
        del buf[:i]
        self._base += i
        return out

    def _frame_len(self, buf: bytearray, i: int, n: int) -> int | None:
        """Length of the frame starting at i; None while the header is incomplete, -1 if impossible."""
        if buf[i] == _V2:
            if n - i < 3:
                return None
            incompat = buf[i + 2]
            if incompat & ~_IFLAG_SIGNED:
                return -1
            return _V2_OVERHEAD + buf[i + 1] + (_SIG_LEN if incompat & _IFLAG_SIGNED else 0)
        if n - i < 2:
            return None
        return _V1_OVERHEAD + buf[i + 1]

    def _decode(self, buf: bytearray, i: int, flen: int) -> mavlink.MAVLink_message | _Verdict:
        frame = buf[i : i + flen]
        start = self._base + i
        signing = self.mav.signing
        streams = dict(signing.stream_timestamps) if signing.secret_key is not None else None
        try:
            msg = self.mav.decode(frame)
        except Exception as exc:  # pymavlink raises MAVError, struct.error or TypeError on bad input
            if streams is not None:
                # pymavlink stores a stream's timestamp before checking the signature: a forged packet
                # with a far-future timestamp would otherwise make every genuine one look replayed.
                signing.stream_timestamps.clear()
                signing.stream_timestamps.update(streams)
            if not _crc_ok(frame):
                self._failed(i, flen, incomplete=False)
                return _Verdict.NOT_A_FRAME
            # The checksum is right, so the framing is: consume the frame whatever else is wrong with it.
            self._settle_bad(start)
            self._hunting = False
            self._count_refused(frame, exc)
            return _Verdict.REFUSED
        if isinstance(msg, mavlink.MAVLink_unknown):
            if self._hunting:
                self._failed(i, flen, incomplete=False)
                return _Verdict.NOT_A_FRAME
            self._settle_bad(start)
            self.stats.unknown_msgid += 1
            if _worth_logging(self.stats.unknown_msgid):
                log.info(
                    "%s: %s is not in the dialect; ignored (%d so far)",
                    self.name,
                    msg.get_type(),
                    self.stats.unknown_msgid,
                )
            return _Verdict.REFUSED
        self._settle_bad(start)
        self._hunting = False
        self.stats.rx_messages += 1
        return msg

    def _count_refused(self, frame: bytearray, exc: Exception) -> None:
        signed = frame[0] == _V2 and bool(frame[2] & _IFLAG_SIGNED)
        msgid = _msgid(frame)
        sysid, compid = (frame[5], frame[6]) if frame[0] == _V2 else (frame[3], frame[4])
        st = self.stats
        if self.mav.signing.secret_key is not None and not signed:
            st.refused_unsigned += 1
            if _worth_logging(st.refused_unsigned):
                log.warning(
                    "%s: unsigned message id %d from %d/%d refused: signing is required (%d so far)",
                    self.name,
                    msgid,
                    sysid,
                    compid,
                    st.refused_unsigned,
                )
        elif self.mav.signing.secret_key is not None:
            st.bad_signature += 1
            if _worth_logging(st.bad_signature):
                log.warning(
                    "%s: message id %d from %d/%d refused: wrong key or replayed timestamp (%d so far)",
                    self.name,
                    msgid,
                    sysid,
                    compid,
                    st.bad_signature,
                )
        else:
            st.malformed_frames += 1
            if _worth_logging(st.malformed_frames):
                log.warning(
                    "%s: message id %d from %d/%d could not be decoded: %s (%d so far)",
                    self.name,
                    msgid,
                    sysid,
                    compid,
                    exc,
                    st.malformed_frames,
                )

    def _failed(self, i: int, flen: int, *, incomplete: bool) -> None:
        """A candidate frame at buffer index i did not decode."""
        start = self._base + i
        if self._bad_end is not None and start < self._bad_end:
            # A false start inside a frame that already failed: part of the same event.
            return
        self._settle_bad(None)
        self._bad_end = start + flen
        self._bad_incomplete = incomplete
        self._hunting = True

    def _settle_bad(self, next_frame_start: int | None) -> None:
        """Classify the pending failed frame once the next good frame (or the datagram's end) is known."""
        end = self._bad_end
        if end is None:
            return
        self._bad_end = None
        st = self.stats
        if self._bad_incomplete or (next_frame_start is not None and next_frame_start < end):
            st.truncated_frames += 1
            if _worth_logging(st.truncated_frames):
                log.warning(
                    "%s: truncated frame dropped, stream bytes up to %d (%d so far)",
                    self.name,
                    end,
                    st.truncated_frames,
                )
        else:
            st.bad_crc += 1
            if _worth_logging(st.bad_crc):
                log.warning(
                    "%s: frame with a wrong checksum dropped, stream bytes up to %d (%d so far)",
                    self.name,
                    end,
                    st.bad_crc,
                )

    def _discard(self, count: int) -> None:
        if count <= 0:
            return
        before = self.stats.garbage_bytes
        self.stats.garbage_bytes += count
        if not self._hunting and before == 0:
            log.warning("%s: bytes that are not MAVLink frames are being skipped", self.name)
        self._hunting = True


class _Verdict(enum.Enum):
    """What became of a candidate frame that produced no message."""

    NOT_A_FRAME = enum.auto()  # skip one byte and look again
    REFUSED = enum.auto()  # a real frame, consumed, but not for us (unknown id, signing)


def _msgid(frame: bytearray) -> int:
    if frame[0] == _V2:
        return int(frame[7] | (frame[8] << 8) | (frame[9] << 16))
    return int(frame[5])


def _crc_ok(frame: bytearray) -> bool:
    """Does the frame's checksum match (message must be in the dialect)?"""
    msgid = _msgid(frame)
    cls = mavlink.mavlink_map.get(msgid)
    if cls is None:
        return False
    if frame[0] == _V2:
        end = len(frame) - (_SIG_LEN if frame[2] & _IFLAG_SIGNED else 0) - 2
    else:
        end = len(frame) - 2
    crc = mavlink.x25crc(frame[1:end])
    crc.accumulate(struct.pack("B", cls.crc_extra))
    return bool(crc.crc == _CRC.unpack_from(frame, end)[0])
