"""The command line's argument types: each checks its value before anything opens or flies, and a
refusal is argparse's one line naming the option (``argument --rate: 0: expected > 0``, exit 2)."""

from __future__ import annotations

import argparse


def rt_priority(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if not 0 <= value <= 99:
        raise argparse.ArgumentTypeError(f"{value}: expected 1..99 (SCHED_FIFO) or 0 (off)")
    return value


def number(lo: float | None = None, hi: float | None = None, *, lo_open: bool = True, integer: bool = False):
    """An argparse type: a finite number in (lo, hi) — [lo, …) with ``lo_open=False`` — named in
    the error argparse prints (``argument --rate: …``, exit 2)."""

    def parse(text: str):
        try:
            value = int(text) if integer else float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not {'an integer' if integer else 'a number'}") from None
        if value != value or value in (float("inf"), float("-inf")):
            raise argparse.ArgumentTypeError(f"{text!r}: expected a finite number")
        if lo is not None and (value <= lo if lo_open else value < lo):
            raise argparse.ArgumentTypeError(f"{text}: expected {'>' if lo_open else '>='} {lo:g}")
        if hi is not None and value >= hi:
            raise argparse.ArgumentTypeError(f"{text}: expected < {hi:g}")
        return value

    return parse


def connection(text: str) -> str:
    """An argparse type: a pymavlink connection string this project takes (udpin:/udpout:/udp:/
    tcp:/tcpin:HOST:PORT, pty:, or a serial DEVICE[,BAUD]), checked before anything opens it."""
    scheme, sep, rest = text.partition(":")
    if text == "pty:" or (sep and scheme in ("udpin", "udpout", "udp", "tcp", "tcpin")):
        host, sep2, port = rest.rpartition(":")
        if scheme != "pty" and not (sep2 and host and port.isdigit() and 0 < int(port) < 65536):
            raise argparse.ArgumentTypeError(f"{text!r}: expected {scheme}:HOST:PORT with a port 1-65535")
        return text
    device, _, baud = text.partition(",")
    if device.startswith(("/dev/", "COM")) and (not baud or baud.isdigit()):
        return text
    raise argparse.ArgumentTypeError(f"{text!r}: expected udpin:/udpout:/udp:/tcp:/tcpin:HOST:PORT, pty:, "
                                     "or a serial DEVICE[,BAUD] (/dev/…, COMn)")


POSITIVE = number(0.0)
NON_NEGATIVE = number(0.0, lo_open=False)
PROBABILITY = number(0.0, 1.0, lo_open=False)
