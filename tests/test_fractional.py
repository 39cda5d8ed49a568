"""Streaming fractional operators against closed forms and full-history Grünwald–Letnikov."""

import math

import numpy as np
import pytest
from scipy.special import gamma

from controller.fractional import CaputoDerivativeBank, FractionalIntegralBank, grunwald_letnikov

ORDERS = np.array([0.32, 0.34, 0.66, 0.68])
H = 1e-3


@pytest.mark.flight
def test_closed_forms_at_1_10_and_600_s():
    """I^a 1 = t^a/Γ(a+1); D^a t = I^(1-a) 1; D^a t² = I^(1-a) 2t, all to 1e-4 absolute. On the
    compiled bank where numba is installed (600 000 steps: 3 s against 15 s; test_kernels holds it
    to the Python bank, its modes bit for bit), else on the Python one."""
    from controller import kernels

    kernel = "numba" if kernels.available() else "python"
    bank = FractionalIntegralBank(np.concatenate([ORDERS, 1 - ORDERS, 1 - ORDERS]), H, kernel=kernel)
    checks = {1000: 1.0, 10_000: 10.0, 600_000: 600.0}
    worst = {}
    f = np.ones(12)
    for k in range(600_001):
        t = k * H
        f[8:] = 2 * t
        out = bank.step(f)
        if k in checks:
            want = np.concatenate([t**ORDERS / gamma(ORDERS + 1), t ** (1 - ORDERS) / gamma(2 - ORDERS),
                                   2 * t ** (2 - ORDERS) / gamma(3 - ORDERS)])  # fmt: skip
            worst[t] = float(np.max(np.abs(out - want)))
    assert max(worst.values()) <= 1e-4, worst
    assert worst[600.0] < 1e-6  # the measured margin, so a regression shows


def test_caputo_derivative_from_samples_of_t_squared():
    d = CaputoDerivativeBank(ORDERS, H)
    for k in range(10_001):
        t = k * H
        out = d.step(np.full(4, t * t))
    np.testing.assert_allclose(out, 2 * 10.0 ** (2 - ORDERS) / gamma(3 - ORDERS), atol=1e-4)


def test_caputo_does_not_blow_up_with_a_nonzero_initial_value():
    d = CaputoDerivativeBank(ORDERS, H)
    outs = [d.step(np.full(4, 5.0 + k * H)) for k in range(3000)]  # e(t) = 5 + t
    outs = np.array(outs)
    assert np.isfinite(outs).all()
    t = 2999 * H
    # Monotone up to the closed form (the Riemann-Liouville form would start at +inf from e(0) = 5).
    assert np.max(np.abs(outs)) <= np.max(t ** (1 - ORDERS) / gamma(2 - ORDERS)) + 1e-6
    assert np.max(np.abs(outs[1])) < 0.2
    np.testing.assert_allclose(outs[-1], t ** (1 - ORDERS) / gamma(2 - ORDERS), atol=1e-6)
    const = CaputoDerivativeBank(ORDERS, H)
    assert max(np.max(np.abs(const.step(np.full(4, 3.0)))) for _ in range(100)) == 0.0


def test_agrees_with_full_history_grunwald_letnikov_over_60_s():
    n = 60_000
    t = np.arange(n + 1) * H
    f = 1.0 + np.sin(0.7 * t) + 0.3 * np.cos(3.1 * t)
    bank = FractionalIntegralBank(ORDERS, H)
    for k in range(n + 1):
        out = bank.step(np.full(4, f[k]))
    for i, a in enumerate(ORDERS):
        gl = grunwald_letnikov(f, -a, H)
        # GL is first order: its own error here is about h * |f| * t^a ~ 1e-2; they must agree to that.
        assert out[i] == pytest.approx(gl, abs=3e-3 * max(1.0, 60**a))
    # and the streaming one is the more accurate: a finer GL moves towards it
    t_fine = np.arange(240_001) * H / 4
    gl_fine = grunwald_letnikov(1.0 + np.sin(0.7 * t_fine) + 0.3 * np.cos(3.1 * t_fine), -ORDERS[0], H / 4)
    gl_coarse = grunwald_letnikov(f, -ORDERS[0], H)
    assert abs(out[0] - gl_fine) < abs(out[0] - gl_coarse)


def test_short_memory_would_be_biased_ours_is_not():
    """The issue's example: I^0.5 of 1 at t = 5 s with 1 s of memory is off by 1.4."""
    bank = FractionalIntegralBank([0.5], H)
    for _ in range(5001):
        out = bank.step([1.0])
    exact = 5**0.5 / gamma(1.5)
    short_memory = 1**0.5 / gamma(1.5)
    assert exact - short_memory == pytest.approx(1.39, abs=0.01)
    assert out[0] == pytest.approx(exact, abs=1e-9)


def test_memory_is_bounded_and_reset_is_explicit():
    bank = FractionalIntegralBank(ORDERS, H)
    size = bank.state_size
    assert size < 400 * len(ORDERS)  # a few hundred floats per channel, whatever the flight time
    rng = np.random.default_rng(0)
    for _ in range(5000):
        bank.step(rng.normal(size=4))
    assert bank.state_size == size
    bank.reset()
    fresh = FractionalIntegralBank(ORDERS, H)
    for k in range(100):
        x = np.full(4, math.sin(k * H))
        np.testing.assert_array_equal(bank.step(x), fresh.step(x))


def test_predict_commit_equals_step():
    a, b = FractionalIntegralBank(ORDERS, H), FractionalIntegralBank(ORDERS, H)
    rng = np.random.default_rng(1)
    for _ in range(500):
        x = rng.normal(size=4)
        started = b.started
        split = b.predict() + (b.local_now * x if started else 0.0)
        b.commit(x)
        np.testing.assert_allclose(a.step(x), split, rtol=1e-14, atol=1e-15)


def test_zero_input_does_not_slow_down_into_subnormals():
    bank = FractionalIntegralBank(ORDERS, H)
    bank.step(np.ones(4))
    for _ in range(200):
        bank.step(np.zeros(4))
    tiny = np.abs(bank._y[(bank._y != 0)])
    assert tiny.size == 0 or tiny.min() > np.finfo(float).tiny
