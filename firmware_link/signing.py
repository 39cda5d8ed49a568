"""MAVLink 2 message signing: keys, signing outgoing frames, verifying incoming ones.

A signed frame carries, after its checksum, a link id (1 byte), a 48-bit timestamp (units of
10 µs since 2015-01-01 00:00 UTC) and the first 6 bytes of SHA-256(key ‖ frame up to and with the
timestamp). A receiver keeps the newest timestamp per stream (link id, system, component) and
refuses a frame whose timestamp is not newer (a replay).

**Verify first.** pymavlink 2.4's ``MAVLink.check_signature`` stores a stream's timestamp
*before* it checks the signature: one forged frame with a timestamp far in the future — no key
needed — makes every later frame of the real sender "old", and the link is locked out. The MAVLink
specification updates the timestamp only for a frame whose signature holds; :class:`Signer` does
that, and replaces pymavlink's method on the link's parser (:meth:`Signer.install`), so pymavlink's
own parsing and this project's fast path (:mod:`firmware_link.fastwire`) apply the same rule.

Every refusal is counted by reason (:attr:`Signer.refused`): ``unsigned``, ``bad_signature``,
``replayed`` (not newer than the stream's last), ``stale_stream`` (a new stream more than a minute
behind this side's clock: the specification's rule, which stops replays recorded before a restart).

A key file holds the 32 key bytes, raw (``ftfosmc keygen FILE`` writes one, mode 0600) or as 64
hex digits; a key file others can read is refused, as ssh refuses a private key.
"""

from __future__ import annotations

import hashlib
import os
import stat
import struct
import time
from collections import Counter

KEY_BYTES = 32
SIGNATURE_BYTES = 13  # link id, 6 timestamp bytes, 6 signature bytes
SIGNED_FLAG = 0x01  # MAVLink 2 incompat flag
EPOCH_2015_S = 1_420_070_400
#: 10 µs units: a new stream more than a minute behind this side's timestamp is refused.
NEW_STREAM_SLACK = 6_000_000
REASONS = ("unsigned", "bad_signature", "replayed", "stale_stream")


def timestamp_now() -> int:
    """The signing clock: 10 µs units since 2015-01-01 00:00 UTC (the wall clock)."""
    return int((time.time() - EPOCH_2015_S) * 1e5)


def write_key(path: str, *, overwrite: bool = False) -> bytes:
    """A fresh random key written to ``path`` (mode 0600; an existing file is kept unless
    ``overwrite``). Returns the key."""
    key = os.urandom(KEY_BYTES)
    flags = os.O_WRONLY | os.O_CREAT | (os.O_TRUNC if overwrite else os.O_EXCL)
    fd = os.open(path, flags, 0o600)
    try:
        os.fchmod(fd, 0o600)
        os.write(fd, key)
    finally:
        os.close(fd)
    return key


def read_key(path: str) -> bytes:
    """The 32-byte key in ``path`` (raw, or 64 hex digits). Raises ValueError naming the file and
    what is wrong: missing, readable by others, or not a key."""
    try:
        mode = os.stat(path).st_mode
        with open(path, "rb") as f:
            data = f.read(200)
    except OSError as exc:
        raise ValueError(f"--key {path}: {exc.strerror}") from None
    if mode & (stat.S_IRWXG | stat.S_IRWXO):
        raise ValueError(f"--key {path}: readable by others (mode {stat.S_IMODE(mode):o}); chmod 600 it")
    if len(data) == KEY_BYTES:
        return data
    text = data.strip()
    if len(text) == 2 * KEY_BYTES:
        try:
            return bytes.fromhex(text.decode("ascii"))
        except (UnicodeDecodeError, ValueError):
            pass
    raise ValueError(f"--key {path}: expected {KEY_BYTES} key bytes or {2 * KEY_BYTES} hex digits, "
                     f"got {len(data)} bytes")  # fmt: skip


class Signer:
    """Signing for one link: :meth:`sign` outgoing frames, :meth:`verify` incoming ones.

    ``link_id`` names this side's outgoing stream; ``clock`` gives the signing timestamp (10 µs
    units; the wall clock by default). The outgoing timestamp only increases: one per frame, and
    never behind the newest verified incoming one (the specification's rule)."""

    def __init__(self, key: bytes, link_id: int = 0, clock=timestamp_now) -> None:
        if len(key) != KEY_BYTES:
            raise ValueError(f"key: expected {KEY_BYTES} bytes, got {len(key)}")
        self.key = bytes(key)
        self._keyed = hashlib.sha256(self.key)  # the key's block hashed once; copied per frame
        self.link_id = link_id & 0xFF
        self._clock = clock
        self.timestamp = clock()
        self.streams: dict[tuple[int, int, int], int] = {}
        self.refused: Counter = Counter()
        self.verified = 0
        self._mav = None
        self._checked = False

    # -- outgoing -----------------------------------------------------------------------
    def next_timestamp(self) -> int:
        t = max(self.timestamp + 1, self._clock())
        self.timestamp = t
        return t

    def signature_block(self, frame: bytes) -> bytes:
        """The 13 bytes that follow ``frame`` (a MAVLink 2 frame with the signed flag set and its
        checksum computed over that header)."""
        tail = struct.pack("<BQ", self.link_id, self.next_timestamp())[:7]
        h = self._keyed.copy()
        h.update(frame + tail)
        return tail + h.digest()[:6]

    # -- incoming -----------------------------------------------------------------------
    def verify(self, frame: bytes, system_id: int, component_id: int) -> str | None:
        """Check a signed frame (its 13 signature bytes included): None if it holds — the stream's
        timestamp then advances — else the reason it is refused (counted)."""
        h = self._keyed.copy()
        h.update(frame[:-6])
        if h.digest()[:6] != frame[-6:]:
            return self._refuse("bad_signature")
        link_id = frame[-13]
        t = int.from_bytes(frame[-12:-6], "little")
        key = (link_id, system_id, component_id)
        last = self.streams.get(key)
        if last is not None:
            if t <= last:
                return self._refuse("replayed")
        elif t + NEW_STREAM_SLACK < self.timestamp:
            return self._refuse("stale_stream")
        self.streams[key] = t
        if t > self.timestamp:
            self.timestamp = t
        self.verified += 1
        return None

    def unsigned(self) -> str:
        return self._refuse("unsigned")

    def _refuse(self, reason: str) -> str:
        self.refused[reason] += 1
        return reason

    # -- pymavlink ----------------------------------------------------------------------
    def install(self, mav) -> None:
        """Make pymavlink's parser ``mav`` sign what it packs and verify what it parses by these
        rules: its ``check_signature`` replaced (verify first), unsigned frames refused and
        counted, its timestamp kept equal to this signer's."""
        self._mav = mav
        s = mav.signing
        s.secret_key = self.key
        s.link_id = self.link_id
        s.sign_outgoing = True
        s.timestamp = self.timestamp
        mav.check_signature = self._check_signature
        s.allow_unsigned_callback = self._allow_unsigned

    def _check_signature(self, msgbuf, src_system: int, src_component: int) -> bool:
        ok = self.verify(bytes(msgbuf), src_system, src_component) is None
        self._checked = not ok
        if self._mav is not None:
            self._mav.signing.timestamp = self.timestamp
        return ok

    def _allow_unsigned(self, mav, msg_id: int) -> bool:
        # pymavlink asks this for an unsigned frame, and again for a signed one that failed (already counted).
        if self._checked:
            self._checked = False
            return False
        self.unsigned()
        return False

    def as_dict(self) -> dict:
        return {"verified": self.verified, "refused": {r: self.refused.get(r, 0) for r in REASONS},
                "streams": len(self.streams)}  # fmt: skip
