"""Streaming fractional operators with a per-step cost that does not grow with time.

Method: a sum-of-exponentials (SOE) representation of the fractional kernel with the
most recent step integrated exactly.

The Riemann–Liouville integral of order a in (0, 1) is ``I^a f(t) = ∫_0^t k(t−τ) f(τ) dτ``
with ``k(u) = u^(a−1)/Γ(a) = (sin πa/π) ∫_0^∞ s^(−a) e^(−s u) ds``. The s-integral is
discretised once, at construction:

* ``[0, 1/T]`` (T the horizon) by Gauss–Jacobi with the weight ``s^(−a)`` — exact for
  the kernel's long memory up to the horizon;
* ``[1/T, 40/h]`` by Gauss–Legendre panels in ``ln s`` (panel width 4, 14 nodes);
* above ``40/h`` nothing: those modes decay by ``e^(−40)`` within one step.

so that ``k(u) ≈ Σ_j w_j e^(−s_j u)`` with relative error ~1e-9 for ``h ≤ u ≤ T``
(about 74 exponentials for h = 1 ms, T = 1 h; checked in the tests and by
``tools/bench_fractional.py``). With f linear between samples, each mode
``Y_j(t) = ∫_0^t e^(−s_j (t−τ)) f(τ) dτ`` advances exactly:

    Y_j ← A_j Y_j + B0_j f_prev + B1_j f_now,     A_j = e^(−s_j h)

and the output splits into the last step, integrated exactly against the true
kernel, and the history, from the modes:

    I^a f(t) = (a h^a/Γ(a+2)) f_prev + (h^a/Γ(a+2)) f_now + Σ_j w_j A_j Y_j(t − h).

Why not the alternatives: the full Grünwald–Letnikov sum costs O(n) per step and grows
without bound; short memory truncation biases integrals (the weights of I^a decay
like k^(a−1)); Oustaloup filters are accurate only inside their band. The SOE has a
fixed cost (O(nodes) per channel), bounded memory (``nodes`` floats per channel) and
an error bound over the whole horizon; beyond the horizon the slowest memory is
under-represented and the error grows slowly (documented, not hidden).

Caputo derivative of order α in (0, 1): ``D^α x = I^(1−α) ẋ``. It never sees x(0),
so a nonzero initial value does not blow it up (the Riemann–Liouville derivative
would have a ``t^(−α) x(0)`` singularity). ẋ is given when known (a velocity) or
formed from the samples by a second-order backward difference.

All objects are vectorised over channels, each channel with its own order. The
split ``predict()`` / ``commit(f)`` lets a caller read the part of this step's
output that does not depend on this step's input first — the cascade needs it,
because the switching integral's input depends on σ computed in the same step.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.special import gamma, roots_jacobi, roots_legendre

from controller import kernels

DEFAULT_HORIZON_S = 3600.0
_FLUSH = 1e-100


def soe_kernel(order: float, dt_s: float, horizon_s: float = DEFAULT_HORIZON_S,
               *, jacobi_nodes: int = 4, panel_width: float = 4.0, panel_nodes: int = 14):  # fmt: skip
    """Nodes s_j (1/s) and weights w_j of ``u^(a−1)/Γ(a) ≈ Σ w_j exp(−s_j u)`` on [dt, horizon]."""
    if not 0.0 < order < 1.0:
        raise ValueError(f"order: must be in (0, 1), got {order}")
    a = order
    s_lo, s_hi = 1.0 / horizon_s, 40.0 / dt_s
    xi, wj = roots_jacobi(jacobi_nodes, 0.0, -a)
    nodes = [s_lo * (1.0 + xi) / 2.0]
    weights = [(s_lo / 2.0) ** (1.0 - a) * wj]
    x0, x1 = math.log(s_lo), math.log(s_hi)
    panels = max(1, math.ceil((x1 - x0) / panel_width))
    edges = np.linspace(x0, x1, panels + 1)
    g, gw = roots_legendre(panel_nodes)
    for lo, hi in zip(edges[:-1], edges[1:]):
        x = 0.5 * (hi - lo) * g + 0.5 * (hi + lo)
        nodes.append(np.exp(x))
        weights.append(0.5 * (hi - lo) * gw * np.exp((1.0 - a) * x))
    scale = math.sin(math.pi * a) / math.pi
    return np.concatenate(nodes), scale * np.concatenate(weights)


class FractionalIntegralBank:
    """``I^a`` on several channels at once, each with its own order a in (0, 1).

    The first ``step`` is at t = 0 and returns 0; each further step advances the time
    by ``dt_s``. ``step(f)`` equals ``predict() + local_now * f`` followed by
    ``commit(f)``.
    """

    def __init__(self, orders, dt_s: float, horizon_s: float = DEFAULT_HORIZON_S, kernel: str = "python") -> None:
        if kernel not in kernels.KERNELS:
            raise ValueError(f"kernel: {kernel!r}; expected one of {', '.join(kernels.KERNELS)}")
        if kernel == "numba":
            if not kernels.available():
                raise ValueError("kernel: numba is not installed")
            kernels.warmup()  # compiled now, never at the first step in flight
        self.kernel = kernel
        self.orders = np.atleast_1d(np.asarray(orders, dtype=float))
        if not (np.isfinite(dt_s) and dt_s > 0):
            raise ValueError(f"dt_s: must be a positive number, got {dt_s}")
        self.dt_s = float(dt_s)
        self.horizon_s = float(horizon_s)
        rows = [soe_kernel(a, dt_s, horizon_s) for a in self.orders]
        s = np.array([r[0] for r in rows])
        w = np.array([r[1] for r in rows])
        h = self.dt_s
        sh = s * h
        a_ = np.exp(-sh)
        # Exact response of one mode to f linear over a step (see the module docstring).
        c0 = -np.expm1(-sh) / s  # ∫_0^h e^{-s(h-u)} du
        c1 = c0 - (1.0 - a_ * (1.0 + sh)) / (s * s * h)  # ∫_0^h e^{-s(h-u)} u/h du
        # For the fastest modes the closed form cancels badly; use its series there.
        small = sh < 1e-4
        c1 = np.where(small, h * (0.5 - sh / 3.0), c1)
        self._a = a_
        self._b0 = c0 - c1
        self._b1 = c1
        self._wa = w * a_
        a = self.orders
        self.local_prev = a * h**a / gamma(a + 2.0)
        self.local_now = h**a / gamma(a + 2.0)
        self.nodes_per_channel = s.shape[1]
        self.reset()

    @property
    def channels(self) -> int:
        return self.orders.size

    @property
    def started(self) -> bool:
        """True once every channel has had its first (t = 0) sample."""
        return self._all_started

    @property
    def state_size(self) -> int:
        """Floats of memory: the modes plus the previous input, per channel."""
        return self._y.size + self._f_prev.size

    def reset(self, mask=None) -> None:
        """Forget the past (all channels, or those where ``mask`` is true): time restarts at 0."""
        if mask is None:
            self._y = np.zeros((self.channels, self.nodes_per_channel))
            self._tmp = np.empty_like(self._y)
            self._f_prev = np.zeros(self.channels)
            self._started = np.zeros(self.channels, dtype=bool)
            self._all_started = False
            self._steps = 0
        else:
            m = np.asarray(mask, dtype=bool)
            self._y[m] = 0.0
            self._f_prev[m] = 0.0
            self._started[m] = False
            self._all_started = bool(self._started.all())

    def predict(self) -> np.ndarray:
        """This step's output less ``local_now * f_now`` (zero for channels not started)."""
        if self.kernel == "numba":
            base = np.empty(self.channels)
            kernels.bank_predict(self._y, self._wa, self.local_prev, self._f_prev, self._started, base)
            return base
        base = np.vecdot(self._y, self._wa)
        base += self.local_prev * self._f_prev
        if not self._all_started:
            base[~self._started] = 0.0
        return base

    def commit(self, f) -> None:
        """Take this step's input and advance the modes."""
        f = np.asarray(f, dtype=float)
        if self.kernel == "numba":
            if f.shape != (self.channels,):  # the kernel does not check its bounds
                raise ValueError(f"f: expected {self.channels} values, got shape {f.shape}")
            self._steps += 1
            kernels.bank_commit(self._y, self._a, self._b0, self._b1, self._f_prev, f, self._started,
                                self._steps & 7 == 0)  # fmt: skip
            self._all_started = True
            return
        y, tmp = self._y, self._tmp
        y *= self._a
        np.multiply(self._b0, self._f_prev[:, None], out=tmp)
        y += tmp
        np.multiply(self._b1, f[:, None], out=tmp)
        y += tmp
        if not self._all_started:
            y[~self._started] = 0.0  # a channel's first sample is at its t = 0: nothing integrated yet
            self._started[:] = True
            self._all_started = True
        self._steps += 1
        if self._steps & 7 == 0:
            # Fast modes decay by up to e^-40 a step: with a zero input they would reach
            # subnormal floats within ~18 steps, and arithmetic on those is 20x slower.
            # (y + c) - c is exact for |y| > 1e-84 and zero below ~1e-116.
            y += _FLUSH
            y -= _FLUSH
        self._f_prev = f.copy()

    def step(self, f) -> np.ndarray:
        f = np.asarray(f, dtype=float)
        if self.kernel == "numba":
            if f.shape != (self.channels,):  # the kernel does not check its bounds
                raise ValueError(f"f: expected {self.channels} values, got shape {f.shape}")
            out = np.empty(self.channels)
            self._steps += 1
            kernels.bank_step(self._y, self._a, self._b0, self._b1, self._wa, self.local_prev, self.local_now,
                              self._f_prev, f, self._started, self._steps & 7 == 0, out)  # fmt: skip
            self._all_started = True
            return out
        out = self.predict()
        if self._all_started:
            out += self.local_now * f
        else:
            out += np.where(self._started, self.local_now * f, 0.0)
        self.commit(f)
        return out


class CaputoDerivativeBank:
    """Caputo ``D^α x`` on several channels, α in (0, 1) per channel: ``I^(1−α) ẋ``.

    ``step(x)`` differentiates the samples (second-order backward difference; first
    order on the first interval); ``step(x, dx)`` uses the given derivative.
    """

    def __init__(self, orders, dt_s: float, horizon_s: float = DEFAULT_HORIZON_S) -> None:
        self.orders = np.atleast_1d(np.asarray(orders, dtype=float))
        if np.any((self.orders <= 0) | (self.orders >= 1)):
            raise ValueError(f"order: must be in (0, 1), got {self.orders}")
        self.integral = FractionalIntegralBank(1.0 - self.orders, dt_s, horizon_s)
        self.dt_s = float(dt_s)
        self.reset()

    @property
    def state_size(self) -> int:
        return self.integral.state_size + 2 * self.orders.size

    def reset(self) -> None:
        self.integral.reset()
        self._x1 = None  # x at the previous sample
        self._x2 = None  # x two samples back

    def step(self, x, dx=None) -> np.ndarray:
        x = np.array(x, dtype=float)
        if dx is not None:
            self._x2, self._x1 = self._x1, x
            return self.integral.step(dx)
        h = self.dt_s
        if self._x1 is None:
            self._x1 = x
            return np.zeros_like(x)
        if self._x2 is None:
            d = (x - self._x1) / h
            self.integral.step(d)  # the derivative at t = 0, taken as the first slope
            out = self.integral.step(d)
        else:
            d = (3.0 * x - 4.0 * self._x1 + self._x2) / (2.0 * h)
            out = self.integral.step(d)
        self._x2, self._x1 = self._x1, x
        return out


def grunwald_letnikov(samples, order: float, dt_s: float) -> float:
    """Full-history Grünwald–Letnikov ``D^order`` (order < 0: an integral) at the last sample.

    O(n): the reference the streaming operators are checked against, not for a loop.
    """
    n = len(samples)
    w = np.empty(n)
    w[0] = 1.0
    for k in range(1, n):
        w[k] = w[k - 1] * (1.0 - (order + 1.0) / k)
    return float(dt_s ** (-order) * np.dot(w, np.asarray(samples)[::-1]))
