"""The two dynamics models, as pure-Python derivative functions.

Both work in the paper's frame (world NWU z-up, body FLU; see :mod:`sim.vehicle`)
and share the rotor model: actuator levels ``a_i`` (rad/s for a quadratic actuator,
0..1 for a linear one) with a first-order lag towards the command, per-rotor thrust
``T_i`` and drag moment ``Q_i``, and the quad-X moments

    Γ2 = Σ y_i T_i,    Γ3 = −Σ x_i T_i,    Γ4 = −Σ s_i Q_i

(x_i, y_i the rotor position in body FLU, s_i = +1 for a rotor that spins
counter-clockwise seen from above: its reaction torque points down).

``paper`` — MATH.md §2 exactly: state ``[x y z, ẋ ẏ ż, φ θ ψ, φ̇ θ̇ ψ̇, a1..a4]``.

``rigid-body`` — full 6-DOF Newton–Euler with a unit quaternion: state
``[p(3), v(3), q_wxyz(4), ω_body(3), a1..a4]``::

    m v̇ = R e3 ΣT − m g e3 − k∘v + F_ext
    I ω̇ = Γ − ω×(Iω) − ω×(0, 0, h_r) − Ka∘ω + τ_ext,   h_r = Jr Ω_r
    q̇ = ½ q ⊗ (0, ω)

Ω_r is the net rotor spin about body +z, ``Ω_r = Σ s_i ω_i``. In both models the
gyroscopic torque is ``(−Jr q Ω_r, +Jr p Ω_r, 0)``, MATH.md's signs. Why not the
text's ``Ω_r = Ω3 + Ω4 − Ω1 − Ω2``: with PX4's spins (1, 2 counter-clockwise) that
sum is the spin about −z, and MATH.md's signs would then point the torque the wrong
way; taking the spin sense from the vehicle file keeps the paper model, the rigid
body and the physics in agreement for any layout.

The derivative functions are closures over the vehicle's constants and use plain
floats: for a 17-element state a numpy-based derivative costs ~20 µs of call
overhead, this one a few µs (see ``tools/bench_plant.py``).

``ext(t, vx, vy, vz, r)`` supplies the external wrench: it gets the time, the world
velocity and the rotation matrix (row-major 9-tuple, body→world) and returns
``(Fx, Fy, Fz, τx, τy, τz)``, force in the world frame (N), torque in body axes
(N·m). In the paper model the torque enters the Euler-angle equations directly,
as the paper's D_φ, D_θ, D_ψ do.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

from sim.vehicle import ROTOR_DIRECTIONS_FLU, LinearActuator, Vehicle

ExternalWrench = Callable[[float, float, float, float, tuple], tuple]
Derivative = Callable[[float, Sequence[float], Sequence[float], "ExternalWrench | None"], list]

MODEL_NAMES = ("paper", "rigid-body")

#: Index of the first actuator level in each model's state vector.
LEVELS_START = {"paper": 12, "rigid-body": 13}
STATE_SIZE = {"paper": 16, "rigid-body": 17}


def _rotor_constants(vehicle: Vehicle):
    d = vehicle.arm_length_m
    xs = [d * u for u, _ in ROTOR_DIRECTIONS_FLU]
    ys = [d * v for _, v in ROTOR_DIRECTIONS_FLU]
    act = vehicle.actuator
    linear = isinstance(act, LinearActuator)
    if linear:
        ct = act.max_thrust_per_rotor_n
        cq = act.max_thrust_per_rotor_n * act.yaw_moment_per_thrust_m
    else:
        ct = act.thrust_coefficient
        cq = act.moment_coefficient
    tau = act.time_constant_s
    inv_tau = 1.0 / tau if tau > 0.0 else 0.0
    return xs, ys, ct, cq, linear, act.speed_max_rad_s, inv_tau


class RotorModel:
    """Per-rotor thrust, drag moment and spin of a vehicle's actuators, and their sums."""

    def __init__(self, vehicle: Vehicle) -> None:
        self.xs, self.ys, self.ct, self.cq, self.linear, self.wmax, _ = _rotor_constants(vehicle)
        self.spin = vehicle.rotor_spin

    def outputs(self, levels: Sequence[float]) -> tuple[float, float, float, float, float]:
        """(Γ1, Γ2, Γ3, Γ4, Ω_r) for actuator levels: total thrust N, body moments N·m, net spin rad/s."""
        xs, ys, ct, cq, spin = self.xs, self.ys, self.ct, self.cq, self.spin
        g1 = g2 = g3 = g4 = om = 0.0
        for i in range(4):
            a = levels[i]
            if self.linear:
                t_i, q_i, w_i = ct * a, cq * a, self.wmax * math.sqrt(max(a, 0.0))
            else:
                t_i, q_i, w_i = ct * a * a, cq * a * a, a
            g1 += t_i
            g2 += ys[i] * t_i
            g3 -= xs[i] * t_i
            g4 -= spin[i] * q_i
            om += spin[i] * w_i
        return g1, g2, g3, g4, om


def make_derivative(model: str, vehicle: Vehicle) -> Derivative:
    """The state derivative ``f(t, state, command, ext) -> list`` of the named model."""
    if model == "paper":
        return _paper_derivative(vehicle)
    if model == "rigid-body":
        return _rigid_body_derivative(vehicle)
    raise ValueError(f"model: unknown dynamics model {model!r}; expected one of {', '.join(MODEL_NAMES)}")


def _paper_derivative(vehicle: Vehicle) -> Derivative:
    m = vehicle.mass_kg
    g = vehicle.gravity_m_s2
    ix, iy, iz = vehicle.inertia_kg_m2
    jr = vehicle.rotor_inertia_kg_m2
    kax, kay, kaz = vehicle.rotational_drag_nms_rad
    kx, ky, kz = vehicle.translational_drag_ns_m
    j1, j2, j3 = (iy - iz) / ix, -jr / ix, -kax / ix
    j4, j5, j6 = (iz - ix) / iy, jr / iy, -kay / iy
    j7, j8 = (ix - iy) / iz, -kaz / iz
    j9, j10, j11 = -kx / m, -ky / m, -kz / m
    xs, ys, ct, cq, linear, wmax, inv_tau = _rotor_constants(vehicle)
    x1, x2, x3, x4 = xs
    y1, y2, y3, y4 = ys
    s1, s2, s3, s4 = vehicle.rotor_spin
    sqrt, sin, cos = math.sqrt, math.sin, math.cos
    inv_m, inv_ix, inv_iy, inv_iz = 1.0 / m, 1.0 / ix, 1.0 / iy, 1.0 / iz

    def f(t, s, cmd, ext):
        _, _, _, vx, vy, vz, ph, th, ps, dph, dth, dps, a1, a2, a3, a4 = s
        if linear:
            t1, t2, t3, t4 = ct * a1, ct * a2, ct * a3, ct * a4
            w1, w2, w3, w4 = wmax * sqrt(a1), wmax * sqrt(a2), wmax * sqrt(a3), wmax * sqrt(a4)
            q1, q2, q3, q4 = cq * a1, cq * a2, cq * a3, cq * a4
        else:
            t1, t2, t3, t4 = ct * a1 * a1, ct * a2 * a2, ct * a3 * a3, ct * a4 * a4
            w1, w2, w3, w4 = a1, a2, a3, a4
            q1, q2, q3, q4 = cq * a1 * a1, cq * a2 * a2, cq * a3 * a3, cq * a4 * a4
        g1 = t1 + t2 + t3 + t4
        g2 = y1 * t1 + y2 * t2 + y3 * t3 + y4 * t4
        g3 = -(x1 * t1 + x2 * t2 + x3 * t3 + x4 * t4)
        g4 = -(s1 * q1 + s2 * q2 + s3 * q3 + s4 * q4)
        om = s1 * w1 + s2 * w2 + s3 * w3 + s4 * w4
        cph, sph, cth, sth, cps, sps = cos(ph), sin(ph), cos(th), sin(th), cos(ps), sin(ps)
        ax = (cph * sth * cps + sph * sps) * g1 * inv_m + j9 * vx
        ay = (cph * sth * sps - sph * cps) * g1 * inv_m + j10 * vy
        az = cph * cth * g1 * inv_m - g + j11 * vz
        aph = j1 * dth * dps + j2 * om * dth + j3 * dph + g2 * inv_ix
        ath = j4 * dph * dps + j5 * om * dph + j6 * dth + g3 * inv_iy
        aps = j7 * dph * dth + j8 * dps + g4 * inv_iz
        if ext is not None:
            r = (
                cps * cth, cps * sth * sph - sps * cph, cps * sth * cph + sps * sph,
                sps * cth, sps * sth * sph + cps * cph, sps * sth * cph - cps * sph,
                -sth, cth * sph, cth * cph,
            )  # fmt: skip
            fx, fy, fz, tx, ty, tz = ext(t, vx, vy, vz, r)
            ax += fx * inv_m
            ay += fy * inv_m
            az += fz * inv_m
            aph += tx * inv_ix
            ath += ty * inv_iy
            aps += tz * inv_iz
        c1, c2, c3, c4 = cmd
        return [
            vx, vy, vz, ax, ay, az, dph, dth, dps, aph, ath, aps,
            (c1 - a1) * inv_tau, (c2 - a2) * inv_tau, (c3 - a3) * inv_tau, (c4 - a4) * inv_tau,
        ]  # fmt: skip

    return f


def _rigid_body_derivative(vehicle: Vehicle) -> Derivative:
    m = vehicle.mass_kg
    g = vehicle.gravity_m_s2
    ix, iy, iz = vehicle.inertia_kg_m2
    jr = vehicle.rotor_inertia_kg_m2
    kax, kay, kaz = vehicle.rotational_drag_nms_rad
    kx, ky, kz = vehicle.translational_drag_ns_m
    xs, ys, ct, cq, linear, wmax, inv_tau = _rotor_constants(vehicle)
    x1, x2, x3, x4 = xs
    y1, y2, y3, y4 = ys
    s1, s2, s3, s4 = vehicle.rotor_spin
    sqrt = math.sqrt
    inv_m, inv_ix, inv_iy, inv_iz = 1.0 / m, 1.0 / ix, 1.0 / iy, 1.0 / iz

    def f(t, s, cmd, ext):
        _, _, _, vx, vy, vz, qw, qx, qy, qz, p, q, r, a1, a2, a3, a4 = s
        if linear:
            t1, t2, t3, t4 = ct * a1, ct * a2, ct * a3, ct * a4
            w1, w2, w3, w4 = wmax * sqrt(a1), wmax * sqrt(a2), wmax * sqrt(a3), wmax * sqrt(a4)
            q1, q2, q3, q4 = cq * a1, cq * a2, cq * a3, cq * a4
        else:
            t1, t2, t3, t4 = ct * a1 * a1, ct * a2 * a2, ct * a3 * a3, ct * a4 * a4
            w1, w2, w3, w4 = a1, a2, a3, a4
            q1, q2, q3, q4 = cq * a1 * a1, cq * a2 * a2, cq * a3 * a3, cq * a4 * a4
        g1 = t1 + t2 + t3 + t4
        g2 = y1 * t1 + y2 * t2 + y3 * t3 + y4 * t4
        g3 = -(x1 * t1 + x2 * t2 + x3 * t3 + x4 * t4)
        g4 = -(s1 * q1 + s2 * q2 + s3 * q3 + s4 * q4)
        hr = jr * (s1 * w1 + s2 * w2 + s3 * w3 + s4 * w4)
        # Third column of R (body z in the world frame), from the unit quaternion.
        r02 = 2.0 * (qx * qz + qw * qy)
        r12 = 2.0 * (qy * qz - qw * qx)
        r22 = 1.0 - 2.0 * (qx * qx + qy * qy)
        ax = (r02 * g1 - kx * vx) * inv_m
        ay = (r12 * g1 - ky * vy) * inv_m
        az = (r22 * g1 - kz * vz) * inv_m - g
        # I ω̇ = Γ − ω × (Iω + (0,0,h_r)) − Ka∘ω
        lx, ly, lz = ix * p, iy * q, iz * r + hr
        mx = g2 - (q * lz - r * ly) - kax * p
        my = g3 - (r * lx - p * lz) - kay * q
        mz = g4 - (p * ly - q * lx) - kaz * r
        if ext is not None:
            rot = (
                1.0 - 2.0 * (qy * qy + qz * qz), 2.0 * (qx * qy - qw * qz), r02,
                2.0 * (qx * qy + qw * qz), 1.0 - 2.0 * (qx * qx + qz * qz), r12,
                2.0 * (qx * qz - qw * qy), 2.0 * (qy * qz + qw * qx), r22,
            )  # fmt: skip
            fx, fy, fz, tx, ty, tz = ext(t, vx, vy, vz, rot)
            ax += fx * inv_m
            ay += fy * inv_m
            az += fz * inv_m
            mx += tx
            my += ty
            mz += tz
        c1, c2, c3, c4 = cmd
        return [
            vx, vy, vz, ax, ay, az,
            0.5 * (-qx * p - qy * q - qz * r),
            0.5 * (qw * p + qy * r - qz * q),
            0.5 * (qw * q + qz * p - qx * r),
            0.5 * (qw * r + qx * q - qy * p),
            mx * inv_ix, my * inv_iy, mz * inv_iz,
            (c1 - a1) * inv_tau, (c2 - a2) * inv_tau, (c3 - a3) * inv_tau, (c4 - a4) * inv_tau,
        ]  # fmt: skip

    return f


def rk4_step(f: Derivative, t: float, s: list, cmd, ext, h: float) -> list:
    """One classical Runge–Kutta step of size ``h`` with the command held."""
    k1 = f(t, s, cmd, ext)
    hh = 0.5 * h
    k2 = f(t + hh, [a + hh * b for a, b in zip(s, k1)], cmd, ext)
    k3 = f(t + hh, [a + hh * b for a, b in zip(s, k2)], cmd, ext)
    k4 = f(t + h, [a + h * b for a, b in zip(s, k3)], cmd, ext)
    h6 = h / 6.0
    return [a + h6 * (b1 + 2.0 * (b2 + b3) + b4) for a, b1, b2, b3, b4 in zip(s, k1, k2, k3, k4)]


def euler_step(f: Derivative, t: float, s: list, cmd, ext, h: float) -> list:
    """One explicit Euler step (for comparison; first order)."""
    k1 = f(t, s, cmd, ext)
    return [a + h * b for a, b in zip(s, k1)]


INTEGRATORS = {"rk4": rk4_step, "euler": euler_step}
