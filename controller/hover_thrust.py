"""The hover-thrust estimator: the collective that holds this vehicle up, learned in flight.

The cascade turns its vertical demand into a collective with a mass (Eq. 3: Γ1 = m |Γ + g e3|).
From the vehicle file that mass is the file's, and a vehicle heavier than its file (a payload, a
bigger battery) or with weaker rotors than stated (worn propellers, a low battery) is given too
little thrust: 30 % too heavy is 3 m/s² of standing vertical error, which the slowed position loop
of a lagging airframe does not reject in seconds (measured: it sat back on the ground after
lift-off and tipped over; docs/robust-flight.md, "Model error"). Like PX4's
``mc_hover_thrust_estimator``, a one-state Kalman filter learns it from the accelerometer.

Model (world z up)::

    a_z + g = w (T cos φ cos θ − k_z ż) + d,      w = κ / m

``T`` the collective the rotors give: the achieved collective the cascade commanded, through the
rotors' first-order lag (``rotor_time_constant_s``, the file's); ``κ`` the rotors' thrust against the
file's; ``k_z`` the file's vertical drag; ``d`` what is left (a disturbance, the accelerometer's
noise), taken as white with ``noise_m_s2``. The state ``w`` (1/kg) is linear in the measurement, so
the filter is exact for this model: ``x ← x + K (y − x φ)`` with ``φ = T cos φ cos θ − k_z ż``. Its
process noise is set from ``time_constant_s`` of the estimate itself: at steady state the filter
is a first-order low-pass of the instantaneous ``y / φ`` with that time constant (a sinusoidal
disturbance at the paper's 10–12 rad/s reaches it at 1/(1 + 10 τ)); from lift-off, with the prior
``σ = prior_fraction · w0``, the first samples weigh the most and the estimate is within a few per
cent in a tenth of a second. The vertical disturbance that stays (a steady downdraft) is learned as
hover thrust: integral action on the collective, which is what it should have.

The measurement is the estimate's world acceleration when it has one (an accelerometer: the
ESKF), else the vertical velocity differenced over the period (the true state, truth-fed). Updated
only in free flight (the laws active, not landing, tilt under ``max_tilt_deg``): on the ground the
legs carry part of the weight; in the touchdown the ground stops the descent. An innovation past
``gate_sigma`` standard deviations is refused (a knock, a touchdown's spike), and counted.

Pure: the time is the samples', no clock, no I/O. SI units; ``hover_thrust_n`` in N.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from controller.state import StateEstimate


@dataclass(frozen=True)
class HoverThrustSettings:
    """The estimator's settings (the controller file's ``hover_thrust_*``; defaults measured,
    docs/robust-flight.md)."""

    time_constant_s: float = 1.0  # the estimate's own time constant at steady state
    noise_m_s2: float = 2.0  # σ of what the model leaves in one sample (noise, the paper's z disturbance)
    prior_fraction: float = 0.5  # σ of the prior on w, of the file's (a mass off by up to ~50 %)
    bound_fraction: float = 2.0  # the estimated mass stays within [file / this, file × this]
    gate_sigma: float = 5.0
    max_tilt_deg: float = 30.0


class HoverThrustEstimator:
    """One flight's hover-thrust estimate (module docstring). ``mass_kg``, ``gravity_m_s2``,
    ``vertical_drag_ns_m``, ``rotor_time_constant_s``: the vehicle file's; ``dt_s`` the control
    period."""

    def __init__(self, mass_kg: float, gravity_m_s2: float, dt_s: float, rotor_time_constant_s: float = 0.0,
                 vertical_drag_ns_m: float = 0.0, settings: HoverThrustSettings | None = None) -> None:  # fmt: skip
        s = settings or HoverThrustSettings()
        if not (mass_kg > 0 and gravity_m_s2 > 0 and dt_s > 0 and s.time_constant_s > 0 and s.noise_m_s2 > 0):
            raise ValueError("hover_thrust: mass, gravity, period, time constant and noise must be > 0")
        self.settings = s
        self.file_mass_kg = float(mass_kg)
        self.g = float(gravity_m_s2)
        self.dt_s = float(dt_s)
        self.k_z = float(vertical_drag_ns_m)
        tau = max(float(rotor_time_constant_s), 0.0)
        self._lag_gain = 1.0 - math.exp(-dt_s / tau) if tau > 0 else 1.0
        self._r = s.noise_m_s2**2
        # Process noise per period for the steady-state time constant τ_h at the hover regressor
        # φ0 = m g: the continuous filter's gain is sqrt(q / r_c) φ0 = 1 / τ_h with r_c = r dt.
        phi0 = self.file_mass_kg * self.g
        self._q = self._r * dt_s * dt_s / (s.time_constant_s**2 * phi0 * phi0)
        w0 = 1.0 / self.file_mass_kg
        self._w_lo, self._w_hi = w0 / s.bound_fraction, w0 * s.bound_fraction
        self._cos_max_tilt = math.cos(math.radians(s.max_tilt_deg))
        self.w0 = w0
        self.updates = 0
        self.rejected = 0  # innovations past the gate
        self.reset()

    def reset(self) -> None:
        """Back to the file's mass, the prior, and no history (the lag model starts at the next collective)."""
        self.w = self.w0
        self.p = (self.settings.prior_fraction * self.w0) ** 2
        self._thrust_lag_n: float | None = None
        self._vz_prev: float | None = None

    @property
    def mass_kg(self) -> float:
        """The effective mass: the collective per unit of specific force (kg)."""
        return 1.0 / self.w

    @property
    def hover_thrust_n(self) -> float:
        """The collective that holds the vehicle level in still air (N)."""
        return self.g / self.w

    @property
    def sigma_fraction(self) -> float:
        """The estimate's standard deviation, of itself."""
        return math.sqrt(self.p) / self.w

    def step(self, state: StateEstimate, applied_thrust_n: float, free_flight: bool) -> bool:
        """One control period: ``applied_thrust_n`` the achieved collective commanded for the period
        that ends at ``state`` (N), ``free_flight`` whether a measurement may be taken. Returns
        whether the estimate was updated."""
        prev = self._thrust_lag_n
        lagged = applied_thrust_n if prev is None else prev + self._lag_gain * (applied_thrust_n - prev)
        self._thrust_lag_n = lagged
        vz = float(state.velocity_m_s[2])
        vz_prev, self._vz_prev = self._vz_prev, vz
        self.p += self._q
        if not free_flight:
            self._vz_prev = None  # (a difference across a period not flown freely is not one)
            return False
        phi_e, theta_e = state.euler_rad[0], state.euler_rad[1]
        c_tilt = math.cos(phi_e) * math.cos(theta_e)
        if c_tilt < self._cos_max_tilt:
            return False
        acc = state.accel_m_s2
        if acc is not None:
            y = float(acc[2]) + self.g
            thrust = lagged
        elif vz_prev is not None:
            y = (vz - vz_prev) / self.dt_s + self.g
            thrust = lagged if prev is None else 0.5 * (prev + lagged)  # the period's mean
        else:
            return False
        phi = thrust * c_tilt - self.k_z * vz
        if not (math.isfinite(y) and math.isfinite(phi)) or phi <= 0.0:
            return False
        s = phi * phi * self.p + self._r
        innovation = y - self.w * phi
        if innovation * innovation > self.settings.gate_sigma**2 * s:
            self.rejected += 1
            return False
        k = self.p * phi / s
        self.w = min(max(self.w + k * innovation, self._w_lo), self._w_hi)
        self.p *= 1.0 - k * phi
        self.updates += 1
        return True

    def summary(self) -> dict:
        """For the reports: the estimate against the file's."""
        return {"mass_kg": self.mass_kg, "file_mass_kg": self.file_mass_kg, "hover_thrust_n": self.hover_thrust_n,
                "ratio_to_file": self.w0 / self.w,
                "sigma_fraction": self.sigma_fraction, "updates": self.updates, "rejected": self.rejected}
