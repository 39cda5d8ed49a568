"""The link's fault shim (firmware_link.link.Impairment) over real sockets, and flights through it:
20 % loss both ways in real time, reordering and duplicates in lockstep — the flight holds, and
every fault is counted."""

import time

import numpy as np
import pytest

from firmware_link.link import Impairment, Link
from hil.scenario_file import load_scenario
from hil.sitl import free_port, run_sitl


def _pair(impairment):
    port = free_port()
    rx = Link(f"udpin:127.0.0.1:{port}", system_id=1, component_id=1, impairment=impairment)
    tx = Link(f"udpout:127.0.0.1:{port}", system_id=1, component_id=191)
    return rx, tx


def _collect(rx, n_expected, timeout_s=5.0):
    got, end = [], time.monotonic() + timeout_s
    while time.monotonic() < end and len(got) < n_expected:
        got += rx.receive(0.02)
    got += rx.receive(0.05)
    return got


@pytest.mark.parametrize("imp", [Impairment(loss=0.2, seed=3), Impairment(duplicate=0.1, seed=4),
                                 Impairment(reorder=0.1, seed=5)])  # fmt: skip
@pytest.mark.flight
def test_each_fault_is_what_it_says_and_counted(imp):
    """3000 numbered HIGHRES_IMU datagrams through the shim: what arrives is exactly what was sent
    less the drops, plus the duplicates, with the reordered ones one place late; the counts add up."""
    rx, tx = _pair(imp)
    try:
        n, got = 3000, []
        for k in range(n):
            tx.send_hot("HIGHRES_IMU", [k + 1] + [0.0] * 13 + [0x1FF, 0])
            if k % 50 == 49:  # read as it goes: a socket buffer holds a few hundred datagrams
                got += rx.receive(0.001)
        got = [m.time_usec - 1 for m in got + _collect(rx, n, timeout_s=0.5)]
    finally:
        rx.close()
        tx.close()
    c = rx.stats.impaired
    assert len(got) == n - c["dropped"] + c["duplicated"]
    if imp.loss:
        assert c["dropped"] == pytest.approx(0.2 * n, rel=0.15) and sorted(got) == got
    if imp.duplicate:
        assert c["duplicated"] == pytest.approx(0.1 * n, rel=0.2) and sorted(set(got)) == list(range(n))
    if imp.reorder:
        swaps = sum(1 for a, b in zip(got, got[1:]) if b < a)
        assert swaps == c["reordered"] > 200 and sorted(got) == list(range(n))


def test_a_delay_holds_every_datagram_that_long():
    rx, tx = _pair(Impairment(delay_s=0.05))
    try:
        t0 = time.monotonic()
        tx.send_hot("HIGHRES_IMU", [1] + [0.0] * 13 + [0x1FF, 0])
        assert rx.receive(0.02) == []
        got = _collect(rx, 1)
        assert len(got) == 1 and time.monotonic() - t0 >= 0.05
    finally:
        rx.close()
        tx.close()
    assert rx.stats.impaired == {"delayed": 1}


def _rmse(m):
    return np.array([m["axes"][a]["rmse"] for a in "xyz"])


@pytest.mark.flight
def test_twenty_percent_loss_both_ways_in_real_time_flies_the_square():
    """The paper's square in real time at 250 Hz, 20 % of every side's datagrams dropped (the IMU,
    GPS, baro samples and the setpoints): it flies, within twice the clean flight's tracking (the
    clean flight in lockstep: the same flight without loss or the wall clock's jitter, 13.7 against
    13.9 mm RMSE in real time in docs/benchmarks.md), and every datagram the companion sent is
    either received or counted as dropped."""
    sc = lambda: load_scenario("paper-2", model="rigid-body", duration_s=10.0)  # noqa: E731
    clean, _ = run_sitl(sc(), "paper-2", model="rigid-body", duration=10.0, rate=250.0)
    lossy, _ = run_sitl(sc(), "paper-2", model="rigid-body", duration=10.0, rate=250.0, realtime=True,
                        impairment=Impairment(loss=0.2, seed=11))  # fmt: skip
    assert clean["flight_ok"] and lossy["flight_ok"], (lossy["verdict"]["reasons"], lossy["companion"]["failsafes"])
    assert np.all(_rmse(lossy) <= 2.0 * _rmse(clean) + 0.002), (_rmse(lossy), _rmse(clean))
    comp, plant = lossy["link"]["companion"], lossy["link"]["plant"]
    for sender, receiver in ((comp, plant), (plant, comp)):
        dropped = receiver["impaired"]["dropped"]
        assert dropped == pytest.approx(0.2 * sum(sender["sent"].values()), rel=0.1)
        # the last few frames of a side may still be in flight as the other closes
        assert 0 <= sum(sender["sent"].values()) - sum(receiver["received"].values()) - dropped <= 3


@pytest.mark.flight
@pytest.mark.parametrize("signed", [True, False])
def test_reordered_and_duplicated_frames_in_lockstep_are_refused_and_counted(signed):
    """10 % reordered, 10 % duplicated both ways in a lockstep hover. Signed: a duplicate is a
    replay, and so is a frame that arrives after a later one of its stream (its timestamp is not
    newer) — refused by the signer, counted. Unsigned: a sample or setpoint not newer than one
    already taken is refused by its time, counted. The flight flies either way."""
    imp = Impairment(duplicate=0.1, reorder=0.1, seed=21)
    m, _ = run_sitl(load_scenario("hover", duration_s=5.0), "hover", duration=5.0, rate=250.0, impairment=imp,
                    signed=signed)  # fmt: skip
    assert m["flight_ok"], (m["verdict"]["reasons"], m["companion"]["failsafes"])
    comp, plant = m["link"]["companion"], m["link"]["plant"]
    for side in (comp, plant):
        assert side["impaired"]["duplicated"] > 150 and side["impaired"]["reordered"] > 150
        if signed:
            dup, late = side["impaired"]["duplicated"], side["impaired"]["reordered"]
            assert dup <= side["signing"]["refused"]["replayed"] <= dup + late
    if not signed:
        assert comp["rejected"].get("IMU.time_not_increasing", 0) >= comp["impaired"]["duplicated"] // 2
        refused = m["plant"]["setpoint_handling"]
        assert refused["duplicate"] + refused["late"] >= plant["impaired"]["duplicated"] // 2
