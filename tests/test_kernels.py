"""Compiled kernels held to their pure-Python references (issue 12)."""

from __future__ import annotations

import numpy as np
import pytest

from controller import kernels
from controller.fractional import FractionalIntegralBank

pytestmark = pytest.mark.skipif(not kernels.available(), reason="numba is not installed")


def test_the_fractional_bank_kernel_follows_the_reference_over_a_long_run():
    """24 channels (the cascade's count) for 20 000 steps of mixed inputs — smooth, steps, noise,
    zeros long enough to reach the subnormal flush, and a partial reset midway: the modes stay
    bit for bit the reference's (same operations in the same order); the outputs differ by
    rounding only (the kernel sums each row in order, numpy's vecdot does not): within 1e-14 of
    the sum of the terms' magnitudes."""
    rng = np.random.default_rng(3)
    orders = np.concatenate([np.full(18, 0.68), np.full(6, 0.32)])
    ref = FractionalIntegralBank(orders, 1e-3)
    fast = FractionalIntegralBank(orders, 1e-3, kernel="numba")
    worst = 0.0
    for k in range(20000):
        if 5000 <= k < 5400:
            f = np.zeros(24)
        elif k % 1000 < 3:
            f = rng.normal(size=24) * 1e3
        else:
            f = np.sin(k * 1e-3 * np.arange(1, 25)) + 0.1 * rng.normal(size=24)
        if k == 12000:
            mask = np.arange(24) % 3 == 0
            ref.reset(mask)
            fast.reset(mask)
        terms = np.sum(np.abs(ref._y * ref._wa), axis=1)
        terms = terms + np.abs(ref.local_prev * ref._f_prev) + np.abs(ref.local_now * f) + 1e-300
        a, b = ref.step(f), fast.step(f)
        worst = max(worst, float(np.max(np.abs(a - b) / terms)))
        assert np.array_equal(ref._y, fast._y), k
    assert worst < 1e-14
    assert np.array_equal(ref._f_prev, fast._f_prev)


def test_the_kernel_refuses_an_input_of_the_wrong_size():
    bank = FractionalIntegralBank([0.5, 0.5], 1e-3, kernel="numba")
    bank.step([1.0, 2.0])
    with pytest.raises(ValueError, match="expected 2 values"):
        bank.step([1.0])
    with pytest.raises(ValueError, match="kernel"):
        FractionalIntegralBank([0.5], 1e-3, kernel="fortran")


def test_warmup_compiles_every_kernel():
    spent = kernels.warmup()
    assert set(spent) == {"bank_commit", "bank_predict"} and all(s >= 0 for s in spent.values())


@pytest.mark.parametrize("estimator", ["truth", "eskf"])
def test_a_whole_flight_with_the_compiled_fractional_memories_matches_the_reference(estimator):
    """Scenario 2 through every phase at 1 kHz, FTFOSMC, the compiled fractional memories against
    the Python ones: positions within 1e-9 m and rotor commands within 1e-9 of their range at every
    step (only the bank's row sums differ, by rounding; on the ESKF the closed loop carries that
    rounding to ~2e-7 rad/s of a 600 rad/s rotor command, 4e-10 of it)."""
    from dataclasses import replace

    from hil.runner import load_scenario, resolve_controller_config, run_flight

    runs = []
    for kernel in ("python", "numba"):
        sc = load_scenario("paper-2", duration_s=20.0)
        cfg = replace(resolve_controller_config(sc, "ftfosmc"), kernel=kernel)
        runs.append(run_flight(sc, estimator=estimator, controller_config=cfg).full_record)
    ref, fast = runs
    assert len(ref.t) == len(fast.t) > 20000
    assert np.max(np.abs(ref.position - fast.position)) < 1e-9
    assert np.max(np.abs(ref.levels - fast.levels)) < 1e-9 * np.max(np.abs(ref.levels))
