"""The Python API: the bundled laws and a law of your own through the same runner."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

from ftfosmc import Law, simulate

ROOT = Path(__file__).resolve().parent.parent


def _example():
    spec = importlib.util.spec_from_file_location("my_law", ROOT / "docs" / "examples" / "my_law.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.mark.flight
def test_a_law_of_your_own_flies_the_whole_stack_and_is_judged_like_any_other():
    """The documented example's PD law in the position loop: it is what flies (every control period
    of the mission calls it), the flight is judged as any (clean, within the verdict's bounds), and
    it is not the bundled law's flight."""
    law = _example().PdLaw()
    mine = simulate("hover", duration_s=6.0, position_law=law)
    bundled = simulate("hover", duration_s=6.0)
    assert mine.verdict()["flight_ok"], mine.verdict()
    assert law.calls > 6000  # 1 kHz through the mission (and the take-off before it)
    assert mine.controller_config["kernel"] == "python"
    a, b = mine.full_record.position, bundled.full_record.position
    assert a.shape != b.shape or abs(a - b).max() > 1e-6  # another law flew


def test_a_law_missing_the_protocol_is_refused_naming_what_it_lacks():
    from firmware_link.files import ConfigError

    class Half:
        def step(self, *a, **k):
            raise AssertionError("never called")

    lacks = "bank, reset, forget_differences, fractional_channels, mark_saturated, retune"
    with pytest.raises(ConfigError, match=f"position_law: Half has no {lacks}"):
        simulate("hover", duration_s=2.0, position_law=Half())
    assert issubclass(_example().PdLaw, Law)
