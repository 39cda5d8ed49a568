"""The estimate the controller flies on: one type for every estimator and for the true state."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class StateEstimate:
    """The state the controller needs, in the paper's frame (world z up, body FLU)."""

    position_m: tuple[float, float, float]
    velocity_m_s: tuple[float, float, float]
    euler_rad: tuple[float, float, float]
    body_rate_rad_s: tuple[float, float, float]
    # World acceleration (accelerometer rotated, gravity removed), when the source has it.
    # The position loop then takes ë from it instead of differencing the velocity: an
    # estimator's velocity steps at every GPS correction, and a step differenced at 1 kHz
    # is a 10 m/s² spike inside σ.
    accel_m_s2: tuple[float, float, float] | None = None
