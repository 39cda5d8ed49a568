"""A MAVLink 2 link over a pymavlink connection string, with every message counted.

``Link(url)`` opens what pymavlink's ``mavutil.mavlink_connection`` opens — ``udpin:HOST:PORT``,
``udpout:HOST:PORT``, ``tcp:HOST:PORT``, ``tcpin:HOST:PORT``, a serial device ``/dev/ttyX``
with ``baud`` (or ``/dev/ttyX,BAUD``) — and uses it as a byte pipe: bytes are parsed and
packed by one MAVLink 2 codec (:class:`firmware_link.codec.Codec`), not by mavutil's
per-message bookkeeping, which costs more than the control step at 1 kHz.

``pty:`` (plant side only) creates a pseudo-terminal pair, a real serial port: the link
holds the master end and :attr:`Link.peer_url` is the device the other side opens.

Nothing is lost silently. :class:`LinkStats` counts, per message type, what was sent and
received, and separately what was dropped before reaching the application: bytes that
did not parse (``malformed``: bad CRC, garbage, truncated frames), message ids outside
the dialect (``unknown``), frames from another system id (``foreign``), and sequence
gaps per sender (``lost``, messages the peer sent that never arrived). Messages the
application refuses (a NaN field, a timestamp going backwards) are counted by it in
:attr:`LinkStats.rejected`, keyed by ``MESSAGE.field`` or ``MESSAGE.reason``.

A tlog (``tlog=PATH``) records every message in both directions as MAVProxy writes it: a
64-bit big-endian microsecond timestamp (the wall clock; a lockstep flight's own clock from its
first IMU sample on, :attr:`Tlog.clock`), then the frame's bytes; readable by
``mavutil.mavlink_connection(PATH)`` and ``mavlogdump.py``. It is flushed at least every
100 ms, so a killed process loses no more than that.
"""

from __future__ import annotations

import os
import random
import select
import struct
import time
import tty
from collections import Counter, deque
from dataclasses import dataclass, field

from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink2

from firmware_link import fastwire
from firmware_link.codec import Codec

TLOG_FLUSH_S = 0.1
REORDER_HOLD_S = 0.005  # a read held back for reordering goes on alone after this


@dataclass
class LinkStats:
    sent: Counter = field(default_factory=Counter)
    received: Counter = field(default_factory=Counter)
    rejected: Counter = field(default_factory=Counter)
    malformed: int = 0
    unknown: int = 0
    foreign: int = 0
    other_address: int = 0  # datagrams to a UDP server from other than its pinned peer
    lost: int = 0
    bytes_sent: int = 0
    bytes_received: int = 0
    write_errors: int = 0  # writes the connection refused (a closed TCP peer): what they held is lost
    impaired: Counter = field(default_factory=Counter)  # what an Impairment did to what arrived

    def as_dict(self) -> dict:
        return {
            "sent": dict(sorted(self.sent.items())),
            "received": dict(sorted(self.received.items())),
            "rejected": dict(sorted(self.rejected.items())),
            "dropped": {"malformed": self.malformed, "unknown": self.unknown, "foreign": self.foreign,
                        "other_address": self.other_address, "lost_in_transit": self.lost},  # fmt: skip
            "bytes_sent": self.bytes_sent,
            "bytes_received": self.bytes_received,
            **({"write_errors": self.write_errors} if self.write_errors else {}),
            **({"impaired": dict(sorted(self.impaired.items()))} if self.impaired else {}),
        }

    def with_signing(self, signer) -> dict:
        """:meth:`as_dict` with the signer's counts (``signing``: verified, refused by reason);
        ``signing: None`` on an unsigned link."""
        out = self.as_dict()
        out["signing"] = None if signer is None else signer.as_dict()
        return out


@dataclass(frozen=True)
class Impairment:
    """Faults put on what a link receives, for tests and bench rehearsal on a loopback link
    (``--link-loss``, ``--link-delay-ms``, ``--link-duplicate``, ``--link-reorder``): each read (a
    datagram; a chunk of a byte stream) is dropped with probability ``loss``, held ``delay_s``,
    delivered twice with probability ``duplicate``, or held back behind the next read with
    probability ``reorder``. Seeded: the same reads get the same faults. Each fault is counted
    (:attr:`LinkStats.impaired`)."""

    loss: float = 0.0
    delay_s: float = 0.0
    duplicate: float = 0.0
    reorder: float = 0.0
    seed: int = 1

    def __post_init__(self) -> None:
        for name in ("loss", "duplicate", "reorder"):
            v = getattr(self, name)
            if not 0.0 <= v <= 1.0:
                raise ValueError(f"link impairment {name}: {v!r}; expected a probability in [0, 1]")
        if not 0.0 <= self.delay_s <= 10.0:
            raise ValueError(f"link impairment delay: {self.delay_s!r} s; expected 0 to 10 s")

    @property
    def active(self) -> bool:
        return bool(self.loss or self.delay_s or self.duplicate or self.reorder)


class _Impairer:
    def __init__(self, imp: Impairment, stats: LinkStats) -> None:
        self.imp, self.stats = imp, stats
        self.rng = random.Random(imp.seed)
        self.held: deque = deque()  # (due wall time, data)
        self.behind: tuple | None = None  # (wall time, data) held back for one read (reordering)

    def take(self, data: bytes) -> list:
        """What arrives now of ``data`` (and of what was held)."""
        imp, st, rng = self.imp, self.stats.impaired, self.rng
        out = []
        if rng.random() < imp.loss:
            st["dropped"] += 1
        elif imp.reorder and self.behind is None and rng.random() < imp.reorder:
            self.behind = (time.monotonic(), data)
            st["reordered"] += 1
            return []
        else:
            out.append(data)
            if rng.random() < imp.duplicate:
                st["duplicated"] += 1
                out.append(data)
        if self.behind is not None:
            out.append(self.behind[1])
            self.behind = None
        if imp.delay_s > 0.0:
            due = time.monotonic() + imp.delay_s
            for d in out:
                self.held.append((due, d))
                st["delayed"] += 1
            return []
        return out

    def due(self) -> list:
        out, held, now = [], self.held, time.monotonic()
        while held and held[0][0] <= now:
            out.append(held.popleft()[1])
        if self.behind is not None and now - self.behind[0] >= REORDER_HOLD_S:
            out.append(self.behind[1])  # nothing came after it: it goes on alone
            self.behind = None
        return out

    def wait_s(self) -> float | None:
        """How long until the next held read is due (None: nothing held)."""
        now = time.monotonic()
        waits = [self.held[0][0] - now] if self.held else []
        if self.behind is not None:
            waits.append(self.behind[0] + REORDER_HOLD_S - now)
        return max(min(waits), 0.0) if waits else None


class Tlog:
    """MAVProxy's tlog format: ``>Q`` µs timestamp + the raw frame, per message."""

    def __init__(self, path) -> None:
        self.file = open(path, "wb")  # noqa: SIM115 - closed in close()
        self._last_flush = time.monotonic()
        # What stamps a frame (s since the epoch): None, the wall clock; a lockstep companion sets its
        # flight's clock here (Companion), so that a log reviewer's tools see the flight's time.
        self.clock = None

    def write(self, frame: bytes, now_s: float | None = None) -> None:
        if now_s is None:
            now_s = self.clock() if self.clock is not None else time.time()
        self.file.write(struct.pack(">Q", int(now_s * 1e6)) + frame)
        mono = time.monotonic()
        if mono - self._last_flush >= TLOG_FLUSH_S:
            self.file.flush()
            self._last_flush = mono

    def close(self) -> None:
        self.file.flush()
        self.file.close()


class _PtyMaster:
    """The master end of a fresh pty pair, as a byte pipe; the slave is the serial device."""

    def __init__(self) -> None:
        self.fd, self._slave = os.openpty()
        tty.setraw(self._slave)
        os.set_blocking(self.fd, False)
        self.device = os.ttyname(self._slave)

    def recv(self, n: int = 65536) -> bytes:
        try:
            return os.read(self.fd, n)
        except (BlockingIOError, OSError):
            return b""

    def write(self, data: bytes) -> int:
        try:
            return os.write(self.fd, data)
        except BlockingIOError:
            return 0

    def close(self) -> None:
        os.close(self.fd)
        os.close(self._slave)


class Link:
    """One MAVLink 2 endpoint. ``send(msg)`` and ``receive(timeout_s) -> [messages]``."""

    def __init__(self, url: str, *, system_id: int = 1, component_id: int = 1, baud: int = 921600,
                 peer_system: int | None = None, tlog=None, spin_s: float = 0.0, signer=None,
                 impairment: Impairment | None = None) -> None:  # fmt: skip
        """``signer`` (:class:`firmware_link.signing.Signer`): sign every frame sent and refuse
        every frame received that is not signed with its key, or is a replay (counted).
        ``impairment``: faults put on what arrives (tests, bench rehearsal)."""
        self.url = url
        self.spin_s = spin_s
        self.codec = Codec(system_id, component_id)
        self.stats = LinkStats()
        self.peer_system = peer_system
        self.tlog = Tlog(tlog) if tlog else None
        self._seq: dict[tuple[int, int], int] = {}
        self.peer_url = url
        self._tcp_client = url.startswith("tcp:")
        if url.startswith("pty:"):
            self.conn = _PtyMaster()
            self.peer_url = f"{self.conn.device},{baud}"
            self._fd = lambda: self.conn.fd
            self._recv = self.conn.recv
        else:
            self.conn = mavutil.mavlink_connection(url, baud=baud, source_system=system_id,
                                                   source_component=component_id, autoreconnect=False)  # fmt: skip
            self._fd = lambda: self.conn.fd
            self._recv = lambda: self.conn.recv(65536)
            if url.startswith("tcp:"):
                # pymavlink's TCP client prints a line on every read of a closed socket (and tries to
                # reconnect): 111 550 "EOF on TCP socket" lines once a simulator had gone, noticed 3 s
                # later. Read and write its socket here instead: a closed or reset peer is a
                # ConnectionError at once, the companion's ``board_lost``, said once.
                self._recv = self._recv_tcp
            if url.startswith("udpout:") and url.split(":")[1] in ("127.0.0.1", "localhost"):
                # The OS would bind the sending socket to 0.0.0.0: every interface could then send
                # to it. Talking to this machine only, it listens on loopback only.
                self.conn.port.bind(("127.0.0.1", 0))
        self._mav = self.codec.mav
        self.signer = signer
        if signer is not None:
            signer.install(self._mav)
        self._datagrams = url.startswith("udp")
        # A UDP server (udpin) in pymavlink sends to every address that ever sent it a datagram, so
        # anyone who sent one frame got the plant's whole sensor stream from then on. It is pinned
        # to the first address whose datagram held a frame it kept; others are dropped, counted.
        self._udp_server = url.startswith("udpin")
        self.peer_addr = None
        if self._udp_server:
            self._recv = self._recv_udp_server
        self._from = None
        self._impairer = _Impairer(impairment, self.stats) if impairment and impairment.active else None
        if self._impairer is not None:
            self._impaired_out: deque = deque()
            self._recv_raw, self._recv = self._recv, self._recv_impaired

    # -- sending ------------------------------------------------------------------------
    def send(self, msg) -> None:
        self.write(self.pack(msg))

    def pack(self, msg) -> bytes:
        """The frame ``send`` would write (signed, its sequence number taken), counted as sent and
        in the tlog — for a writer of its own (:class:`firmware_link.gcs.GroundStation` never blocks)."""
        mav = self._mav
        if self.signer is not None:
            mav.signing.timestamp = self.signer.next_timestamp()
        data = msg.pack(mav)
        mav.seq = (mav.seq + 1) % 256  # pack() stamps the sequence number; MAVLink.send() would advance it
        self.stats.sent[msg.get_type()] += 1
        if self.tlog:
            self.tlog.write(data)
        return data

    def send_hot(self, name: str, flat) -> None:
        """A hot message (:mod:`firmware_link.fastwire`) from its values in wire order: the bytes
        ``send`` would write for the same message, without building it."""
        mav = self._mav
        data = fastwire.encode_flat(fastwire.V2[name], flat, mav.seq, mav.srcSystem, mav.srcComponent,
                                    signer=self.signer)  # fmt: skip
        mav.seq = (mav.seq + 1) % 256
        self.write(data)
        self.stats.sent[name] += 1
        if self.tlog:
            self.tlog.write(data)

    def write(self, data: bytes) -> None:
        """Raw bytes onto the wire (the tests use it for garbage)."""
        if self._tcp_client:
            try:
                self.conn.port.sendall(data)
            except OSError:
                self.stats.write_errors += 1  # a closed peer: the next read says so
                return
        else:
            self.conn.write(data)
        self.stats.bytes_sent += len(data)

    # -- receiving ----------------------------------------------------------------------
    def receive(self, timeout_s: float = 0.0) -> list:
        """The messages that arrive within ``timeout_s`` (all that are waiting, at least one
        read); dropped frames are counted, never returned."""
        fd = self._fd()
        if self.spin_s > 0.0 and timeout_s > 0.0:
            # Busy-poll first: a core that sleeps in select() wakes up slow and cold (measured:
            # the whole control step then costs twice its benchmark).
            end = time.perf_counter() + min(self.spin_s, timeout_s)
            while True:
                out = self._read_all()
                if out or time.perf_counter() >= end:
                    break
            if out:
                return out
            timeout_s -= self.spin_s
        if self._impairer is not None:
            wait = self._impairer.wait_s()  # what it holds (perhaps since the spin) is due then
            if wait is not None:
                timeout_s = min(timeout_s, wait)
        if fd is not None and timeout_s > 0.0:
            try:
                ready, _, _ = select.select([fd], [], [], timeout_s)
            except (OSError, ValueError):
                return []
            if not ready and self._impairer is None:
                return []  # (with an impairment, what it held may be due now)
        return self._read_all()

    def _read_all(self) -> list:
        out = []
        for _ in range(64):
            data = self._recv()
            if data is None:  # a datagram from other than the pinned peer (counted)
                continue
            if not data:
                break
            if isinstance(data, str):
                data = data.encode("latin-1")
            self.stats.bytes_received += len(data)
            if self._datagrams and not self._mav.buf_len():
                # A board's datagram is one frame: a hot one is parsed without pymavlink (fastwire).
                try:
                    fast = fastwire.hot_datagram(data, self.signer)
                except fastwire.SignatureRefused:
                    continue  # counted by the signer
                except fastwire.FrameError:
                    self.stats.malformed += 1
                    continue
                if fast is not None:
                    out.extend(self._pin(self._accept((fast,))))
                    continue
            out.extend(self._pin(self._accept(self._mav.parse_buffer(data) or [])))
            if self._datagrams and self._mav.buf_len():
                # A datagram holds whole frames: what is left is a truncated frame. Drop it here so
                # that the next datagram (perhaps from another sender) starts clean.
                self.stats.malformed += 1
                self._reset_parser()
        return out

    def _recv_impaired(self):
        # One raw read through the impairment; what it releases (now or held earlier) is queued.
        imp = self._impairer
        pending = self._impaired_out
        if not pending:
            while True:
                data = self._recv_raw()
                if data is None:
                    return None
                if not data:
                    break
                pending.extend(imp.take(data))
                if pending:
                    break
            pending.extend(imp.due())
        return pending.popleft() if pending else b""

    def _recv_tcp(self) -> bytes:
        try:
            data = self.conn.port.recv(65536)
        except (BlockingIOError, InterruptedError):
            return b""
        except ConnectionError as exc:
            raise ConnectionResetError(f"the peer reset the TCP connection: {exc.strerror or exc}") from None
        if not data:  # readable with nothing to read: the peer closed its end
            raise ConnectionAbortedError("the peer closed the TCP connection")
        return data

    def _recv_udp_server(self):
        try:
            data, self._from = self.conn.port.recvfrom(65536)
        except (BlockingIOError, OSError):
            return b""
        if self.peer_addr is not None and self._from != self.peer_addr:
            self.stats.other_address += 1
            return None
        return data

    def _pin(self, kept: list) -> list:
        if self._udp_server and self.peer_addr is None and kept:
            self.peer_addr = self._from
            self.conn.clients = {self._from}  # where pymavlink's udpin writes
            self.conn.clients_last_alive = {self._from: time.time()}
        return kept

    def _reset_parser(self) -> None:
        mav = self._mav
        mav.buf = bytearray()
        mav.buf_index = 0
        mav.expected_length = mavlink2.HEADER_LEN_V1 + 2
        mav.have_prefix_error = False

    def _accept(self, msgs: list) -> list:
        st = self.stats
        kept = []
        for msg in msgs:
            kind = msg.get_type()
            if kind == "BAD_DATA":
                if msg.reason != "Invalid signature":  # a signature refusal is counted by the signer
                    st.malformed += 1
                continue
            if kind.startswith("UNKNOWN"):
                st.unknown += 1
                continue
            src = msg.get_srcSystem()
            if self.peer_system is not None and src != self.peer_system:
                st.foreign += 1
                continue
            key = (src, msg.get_srcComponent())
            seq = msg.get_seq()
            last = self._seq.get(key)
            if last is not None:
                gap = (seq - last - 1) % 256
                if gap < 128:  # a larger "gap" is a duplicate or a reordered frame, not a loss
                    st.lost += gap
            self._seq[key] = seq
            st.received[kind] += 1
            if self.tlog:
                self.tlog.write(msg.get_msgbuf())
            kept.append(msg)
        return kept

    def reject(self, what: str) -> None:
        self.stats.rejected[what] += 1

    def close(self) -> None:
        if self.tlog:
            self.tlog.close()
            self.tlog = None
        try:
            self.conn.close()
        except OSError:
            pass
