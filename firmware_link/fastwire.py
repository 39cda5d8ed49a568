"""The wire's hot messages framed and parsed without pymavlink objects.

The companion's cycle reads one IMU message and writes one setpoint per period; through
pymavlink each costs a message object, a dict of attributes and a CRC object. Here each hot
message is one precomputed :class:`struct.Struct` and the standard library's C CRC turned into
CRC-16/MCRF4XX (the MAVLink checksum, seeded with the message's CRC_EXTRA), for MAVLink 2 and 1. The layouts are
taken from pymavlink's own generated classes at import (wire order, array lengths, CRC_EXTRA;
MAVLink 1 from the v1.0 dialect, which has no extension fields), so the definitions cannot
drift apart; the tests hold the bytes and the decoded values to pymavlink's on 10⁵ random
messages of each type.

What it does not do: signed frames (incompat flag 0x01) and every other message id are left
to pymavlink — :func:`parse_frame` answers ``None`` for them — and nothing here validates
ranges: :mod:`firmware_link.codec` does that on the values, for both paths alike.
"""

from __future__ import annotations

import binascii
import struct
from dataclasses import dataclass

from pymavlink.dialects.v10 import common as mavlink1
from pymavlink.dialects.v20 import common as mavlink2

HOT_MESSAGES = ("HIGHRES_IMU", "HIL_SENSOR", "HIL_GPS", "SCALED_PRESSURE", "HIL_ACTUATOR_CONTROLS",
                "SET_ATTITUDE_TARGET")  # fmt: skip
STX_V2, STX_V1 = 0xFD, 0xFE
SIGNED = 0x01  # MAVLink 2 incompat flag: a 13-byte signature follows the checksum


#: Each byte value with its bits reversed.
_REVERSED = bytes(int(f"{b:08b}"[::-1], 2) for b in range(256))


def crc16(data: bytes, crc: int = 0xFFFF) -> int:
    """The MAVLink checksum of ``data`` (CRC-16/MCRF4XX: X.25's, reflected 0x8408), continuing
    from ``crc``. The C CRC of the standard library (:func:`binascii.crc_hqx`, CRC-CCITT: the same
    polynomial, not reflected) on the bytes with their bits reversed is the reflected CRC with its
    bits reversed — 0.5 µs a 60-byte frame here, against 1.8 for a compiled table loop (its call
    and its array) and 4.3 for the loop in Python; held to pymavlink's own on random data."""
    rev = _REVERSED
    out = binascii.crc_hqx(data.translate(rev), (rev[crc & 0xFF] << 8) | rev[crc >> 8])
    return (rev[out & 0xFF] << 8) | rev[out >> 8]


class FrameError(ValueError):
    """A frame of a hot message that cannot be used; ``reason`` is the counter's name."""

    def __init__(self, reason: str, detail: str) -> None:
        super().__init__(f"{reason}: {detail}")
        self.reason = reason


@dataclass(frozen=True)
class Layout:
    """One message in one protocol version: its id, CRC_EXTRA and payload layout."""

    name: str
    msg_id: int
    crc_extra: int
    packer: struct.Struct  # the whole payload, arrays flattened, wire order
    fields: tuple[str, ...]  # wire order
    lengths: tuple[int, ...]  # array length per field (0: a scalar)

    @property
    def size(self) -> int:
        return self.packer.size

    def __post_init__(self) -> None:
        object.__setattr__(self, "extra_byte", bytes((self.crc_extra,)))
        object.__setattr__(self, "scalar", not any(self.lengths))

    def flatten(self, values: dict) -> list:
        """Field values (by name; arrays as sequences) in the packer's order."""
        flat: list = []
        for name, n in zip(self.fields, self.lengths):
            v = values[name]
            if n:
                flat.extend(v)
            else:
                flat.append(v)
        return flat

    def group(self, flat) -> dict:
        """The packer's flat tuple back into named fields (arrays as lists, as pymavlink gives)."""
        out, i = {}, 0
        for name, n in zip(self.fields, self.lengths):
            if n:
                out[name] = list(flat[i : i + n])
                i += n
            else:
                out[name] = flat[i]
                i += 1
        return out


def _layout(module, name: str) -> Layout:
    cls = module.mavlink_map[getattr(module, "MAVLINK_MSG_ID_" + name)]
    return Layout(name, cls.id, cls.crc_extra, struct.Struct(cls.unpacker.format), tuple(cls.ordered_fieldnames),
                  tuple(cls.array_lengths))  # fmt: skip


V2 = {n: _layout(mavlink2, n) for n in HOT_MESSAGES}
V1 = {n: _layout(mavlink1, n) for n in HOT_MESSAGES}
_BY_ID_V2 = {lay.msg_id: lay for lay in V2.values()}
_BY_ID_V1 = {lay.msg_id: lay for lay in V1.values()}
_HEADER_V2 = struct.Struct("<BBBBBBBHB")  # stx len incompat compat seq sys comp msgid(low 16, high 8)
_HEADER_V1 = struct.Struct("<BBBBBB")


def encode(name: str, values: dict, seq: int, system_id: int, component_id: int, version: int = 2) -> bytes:
    """One frame of a hot message (``values`` by field name), as pymavlink would send it: MAVLink 2
    drops the payload's trailing zero bytes (keeping one); MAVLink 1 has no extension fields."""
    lay = (V2 if version == 2 else V1)[name]
    return encode_flat(lay, lay.flatten(values), seq, system_id, component_id, version)


def encode_flat(lay: Layout, flat, seq: int, system_id: int, component_id: int, version: int = 2,
                signer=None) -> bytes:  # fmt: skip
    """:func:`encode` from values already in the packer's order (the hot path: no dict); signed
    (MAVLink 2) by ``signer`` (:class:`firmware_link.signing.Signer`) if given, as pymavlink signs."""
    payload = lay.packer.pack(*flat)
    if version == 2:
        n = len(payload)
        while n > 1 and payload[n - 1] == 0:
            n -= 1
        payload = payload[:n]
        mid = lay.msg_id
        flags = SIGNED if signer is not None else 0
        head = _HEADER_V2.pack(STX_V2, n, flags, 0, seq & 0xFF, system_id, component_id, mid & 0xFFFF, mid >> 16)
    else:
        head = _HEADER_V1.pack(STX_V1, len(payload), seq & 0xFF, system_id, component_id, lay.msg_id)
    crc = crc16(head[1:] + payload + lay.extra_byte)
    frame = head + payload + struct.pack("<H", crc)
    if signer is not None and version == 2:
        frame += signer.signature_block(frame)
    return frame


class Frame:
    """A parsed hot frame: the message's layout, header fields and the flat payload values (the
    packer's order). A plain slotted class: a frozen dataclass costs a microsecond to build."""

    __slots__ = ("layout", "seq", "system_id", "component_id", "version", "values")

    def __init__(self, layout: Layout, seq: int, system_id: int, component_id: int, version: int,
                 values: tuple) -> None:  # fmt: skip
        self.layout, self.seq, self.system_id, self.component_id = layout, seq, system_id, component_id
        self.version, self.values = version, values

    def fields(self) -> dict:
        return self.layout.group(self.values)


def parse_frame(data: bytes, signed: bool = False) -> Frame | None:
    """One whole frame (``data`` exactly one frame) of a hot message, checked (its signature, if
    ``signed``, is the caller's to verify: here it is only skipped).

    ``None``: not a hot message, or a signed one when not ``signed`` — the caller hands it to
    pymavlink. A hot frame that is short, long, or fails its checksum raises :class:`FrameError`
    (``truncated``, ``bad_length``, ``bad_crc``) and yields nothing."""
    n = len(data)
    if n < 8:
        raise FrameError("truncated", f"{n} bytes")
    stx = data[0]
    if stx == STX_V2:
        if n < 12:
            raise FrameError("truncated", f"{n} bytes")
        plen, incompat = data[1], data[2]
        if incompat & SIGNED:
            if not signed:
                return None
            n -= 13
        mid = data[7] | (data[8] << 8) | (data[9] << 16)
        lay = _BY_ID_V2.get(mid)
        if lay is None:
            return None
        start, version = 10, 2
    elif stx == STX_V1:
        plen, mid = data[1], data[5]
        lay = _BY_ID_V1.get(mid)
        if lay is None:
            return None
        start, version = 6, 1
    else:
        raise FrameError("bad_magic", f"0x{stx:02x}")
    end = start + plen
    if n < end + 2:
        raise FrameError("truncated", f"{lay.name}: {n} bytes, {end + 2} expected")
    if n > end + 2:
        raise FrameError("bad_length", f"{lay.name}: {n} bytes, {end + 2} expected")
    if plen > lay.size or (version == 1 and plen != lay.size):
        raise FrameError("bad_length", f"{lay.name}: payload {plen} bytes, at most {lay.size}")
    crc = crc16(data[1:end] + lay.extra_byte)
    if crc != data[end] | (data[end + 1] << 8):
        raise FrameError("bad_crc", lay.name)
    payload = data[start:end]
    if plen < lay.size:
        payload = payload + bytes(lay.size - plen)
    if version == 2:
        seq, sysid, compid = data[4], data[5], data[6]
    else:
        seq, sysid, compid = data[2], data[3], data[4]
    return Frame(lay, seq, sysid, compid, version, lay.packer.unpack(payload))


class FastMessage:
    """A hot message as the link hands it on: the fields as attributes (arrays as lists), and the
    part of pymavlink's message interface the project uses (``get_type``, ``get_srcSystem``,
    ``get_srcComponent``, ``get_seq``, ``get_msgbuf``) — a drop-in where a pymavlink message went."""

    def __init__(self, frame: Frame, data: bytes) -> None:
        lay = frame.layout
        if lay.scalar:
            self.__dict__.update(zip(lay.fields, frame.values))
        else:
            self.__dict__.update(lay.group(frame.values))
        self._type, self._src, self._seq, self._buf = lay.name, (frame.system_id, frame.component_id), frame.seq, data

    def get_type(self) -> str:
        return self._type

    def get_srcSystem(self) -> int:  # noqa: N802 - pymavlink's name
        return self._src[0]

    def get_srcComponent(self) -> int:  # noqa: N802 - pymavlink's name
        return self._src[1]

    def get_seq(self) -> int:
        return self._seq

    def get_msgbuf(self) -> bytes:
        return self._buf


class SignatureRefused(FrameError):
    """A hot frame refused by the link's signer (counted there, by reason)."""


def hot_datagram(data: bytes, signer=None) -> FastMessage | None:
    """``data`` as one hot message if it is exactly one hot frame (what a UDP datagram from a board
    is); None for anything else, which the caller gives to pymavlink. A hot frame with a bad length
    or checksum raises :class:`FrameError`. With a ``signer`` (a signed link) the frame must be
    signed, and its signature is verified before anything of it is used: an unsigned, wrongly
    signed or replayed one raises :class:`SignatureRefused`. Without one, a signed frame goes to
    pymavlink."""
    if len(data) < 8 or data[0] not in (STX_V2, STX_V1):
        return None
    plen = data[1]
    whole = plen + (12 if data[0] == STX_V2 else 8)
    signed = data[0] == STX_V2 and data[2] & SIGNED
    if signed:
        if signer is None:
            return None
        whole += 13
    if len(data) != whole:  # several frames, or a cut one: the general parser sorts it out
        return None
    frame = parse_frame(data, signed=bool(signed))
    if frame is None:
        return None
    if signer is not None:
        reason = signer.verify(data, frame.system_id, frame.component_id) if signed else signer.unsigned()
        if reason is not None:
            raise SignatureRefused(reason, frame.layout.name)
    return FastMessage(frame, data)
