"""Fuzzing during a lockstep flight (tools/fuzz_link.py): 10⁵ hostile datagrams into each side —
random bytes, valid-CRC frames of random messages, the consumed messages with adversarial values
from foreign ids and from the peer's own — and the flight completes, nothing raises, every
datagram is counted by its receiver. ``python tools/fuzz_link.py`` runs 10⁶ per target."""

import pytest

from tools.fuzz_link import fuzz_flight

pytestmark = pytest.mark.flight


@pytest.mark.parametrize("unsigned", [False, True])
def test_a_flight_under_fuzz_completes_and_counts_every_frame(unsigned):
    n = 100_000
    m = fuzz_flight(n, unsigned=unsigned, seed=3, duration_s=8.0)
    f = m["fuzz"]
    assert f["injected"] == n
    assert m["flight_ok"], (m["verdict"]["reasons"], m["companion"]["failsafes"])
    for side in ("companion", "plant"):
        assert f[side]["counted"] >= n, (side, f[side])
        assert sum(f[side]["classes"].values()) == n
    comp, plant = m["link"]["companion"], m["link"]["plant"]
    if unsigned:
        # every peer-id frame carried a NaN or an infinity where the receiver reads a float: refused by name
        assert sum(comp["rejected"].values()) >= f["companion"]["classes"]["consumed_peer"]
        assert sum(plant["rejected"].values()) >= f["plant"]["classes"]["consumed_peer"]
    else:
        for side in (comp, plant):
            refused = side["signing"]["refused"]
            assert refused["replayed"] == 0 and refused["unsigned"] > n // 2 and refused["bad_signature"] > n // 10
