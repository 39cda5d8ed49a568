"""A fan-bench plan (``hil/bench/*.toml``, :mod:`hil.bench`): its schema, its runs as timed windows,
the scenario it flies and the fan's jet as the vehicle meets it."""


from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Annotated

import numpy as np
from pydantic import Field, model_validator

from firmware_link.files import ConfigError, bundled_path, load_toml
from firmware_link.schema import Boolean, Integer, Schema, String, choice, field_error, number, validate, vector
from sim.disturbances import PROFILE_SHAPES

BENCH_DIR = Path(__file__).parent / "bench"
MAV_CMD_DO_SET_RELAY = 181
MAV_CMD_DO_SET_SERVO = 183


class FanPlan(Schema):
    """``[fan]``: where the fan stands, how fast it can blow, how the board switches it."""

    position_m: vector(3)  # world frame (z up); it blows toward the hover point
    max_speed_m_s: number(gt=0.0) = 8.0  # at the nozzle, as every speed of a plan
    time_constant_s: number(ge=0.0) = 0.3  # its spin-up
    nozzle_area_m2: number(gt=0.0) = 0.05  # sets how the jet slows before it reaches the vehicle
    switch: choice("relay", "servo", "operator") = "relay"
    relay: Annotated[Integer, Field(ge=0)] = 0
    servo: Annotated[Integer, Field(ge=0)] = 9
    pwm_off_us: number(ge=0.0) = 1000.0
    pwm_full_us: number(gt=0.0) = 2000.0
    update_hz: number(gt=0.0, le=50.0) = 10.0  # servo: how often the profile's PWM is sent
    confirm_timeout_s: number(gt=0.0) = 30.0  # operator: no Enter by then → the bench lands the vehicle


class Criteria(Schema):
    """A run's pass criteria (each repetition judged on its own)."""

    max_deviation_m: number(gt=0.0) = 0.2
    recovery_band_m: number(gt=0.0) = 0.05
    max_recovery_s: number(gt=0.0) = 3.0
    max_tilt_deg: number(gt=0.0) = 30.0
    max_effort: number(gt=0.0) | None = None  # ∫ (Γ2² + Γ3² + Γ4²) dt over the run, N²·m²·s
    hard_deviation_m: number(gt=0.0) = 1.0  # crossed: the fan stops and the vehicle lands


class RunPlan(Schema):
    """One ``[[runs]]``: the fan's profile while it is on (an :class:`sim.disturbances.AirProfile`
    from the switch-on), then the recovery with it off."""

    name: String
    shape: choice(*PROFILE_SHAPES) = "step"
    speed_m_s: number(ge=0.0) | None = None  # default: the fan's max (a relay's only speed)
    on_s: number(gt=0.0)
    recovery_s: number(gt=0.0) = 5.0
    rise_s: number(gt=0.0) = 1.0
    amplitude_m_s: number(ge=0.0) = 0.0
    frequency_hz: number(ge=0.0) = 0.0
    criteria: Criteria = Criteria()


class SafetyPlan(Schema):
    """``[safety]``: what holds the vehicle if the controller does not."""

    tether: Boolean = False  # the operator confirms the vehicle is tethered
    geofence_m: number(gt=0.0) | None = None  # or: land beyond this from the hover point


class BenchPlan(Schema):
    """A bench plan file."""

    name: String
    vehicle: String = "paper"
    model: choice("paper", "rigid-body") = "rigid-body"
    rate_hz: number(gt=0.0) = 250.0
    sensors: String = "rtk"
    seed: Annotated[Integer, Field(ge=0)] = 1
    hover_m: vector(3) = (0.0, 0.0, 1.0)
    settle_s: number(gt=0.0) = 5.0  # hover before the first run
    repetitions: Annotated[Integer, Field(ge=1)] = 1
    fan: FanPlan
    runs: Annotated[list[RunPlan], Field(min_length=1)]
    safety: SafetyPlan = SafetyPlan()

    @model_validator(mode="after")
    def _check(self):
        for i, r in enumerate(self.runs):
            if self.fan.switch == "relay" and (r.shape != "step" or r.speed_m_s not in (None, self.fan.max_speed_m_s)):
                raise field_error(f"runs[{i}]", "a relay switches the fan on at its one speed (fan.max_speed_m_s): "
                                  "a step at that speed, or switch = \"servo\"")  # fmt: skip
            if self.fan.switch == "operator" and r.shape != "step":
                raise field_error(f"runs[{i}]", "an operator switches the fan on and off: a step (a profile needs "
                                  "switch = \"servo\")")  # fmt: skip
        for i, r in enumerate(self.runs):
            if (r.speed_m_s or 0.0) + r.amplitude_m_s > self.fan.max_speed_m_s + 1e-9:
                raise field_error(f"runs[{i}]", f"asks for more than the fan's {self.fan.max_speed_m_s} m/s")
            if r.shape == "gust" and r.on_s <= 0.0:
                raise field_error(f"runs[{i}]", "a gust needs on_s > 0")
        if self.hover_m[2] <= 0.2:
            raise field_error("hover_m", f"the hover point must be above 0.2 m, got {self.hover_m[2]}")
        return self


@dataclasses.dataclass(frozen=True)
class Bench:
    plan: BenchPlan
    path: Path


def load_bench(name_or_path: str | Path) -> Bench:
    path = bundled_path(name_or_path, BENCH_DIR, "bench plan")
    return Bench(validate(BenchPlan, load_toml(path), "bench"), path.resolve())


@dataclasses.dataclass
class Window:
    """One repetition of one run on the mission's clock (s)."""

    run: int
    repetition: int
    on_s: float
    off_s: float
    end_s: float


def schedule(plan: BenchPlan) -> list[Window]:
    """Every run's repetitions, in order, after the settling hover."""
    out, t = [], plan.settle_s
    for rep in range(plan.repetitions):
        for i, r in enumerate(plan.runs):
            out.append(Window(i, rep, t, t + r.on_s, t + r.on_s + r.recovery_s))
            t += r.on_s + r.recovery_s
    return out


def fan_direction(plan: BenchPlan) -> tuple[float, float, float]:
    d = np.subtract(plan.hover_m, plan.fan.position_m)
    n = float(np.linalg.norm(d))
    if n == 0.0:
        raise ConfigError("bench.fan.position_m: the fan stands at the hover point")
    return tuple(float(c) for c in d / n)


#: A round free jet's centreline speed past its core: u(x) = u0 · JET_DECAY · d / x (d the nozzle's
#: diameter), the core (u = u0) reaching about JET_DECAY diameters out (Rajaratnam, Turbulent Jets, 1976).
JET_DECAY = 6.0


def jet_factor(plan: BenchPlan) -> float:
    """The fraction of the nozzle's speed that reaches the hover point."""
    d = math.sqrt(4.0 * plan.fan.nozzle_area_m2 / math.pi)
    x = float(np.linalg.norm(np.subtract(plan.hover_m, plan.fan.position_m)))
    return min(1.0, JET_DECAY * d / x) if x > 0.0 else 1.0


def scenario_data(plan: BenchPlan, duration_s: float) -> dict:
    """The SITL scenario the plan flies: a hover at the plan's point, the board's fan (its speeds as
    they reach the vehicle: :func:`jet_factor`)."""
    f = plan.fan
    worst = max(r.criteria.hard_deviation_m for r in plan.runs)
    return {
        "name": f"bench-{plan.name}", "duration_s": duration_s, "seed": plan.seed,
        "plant": {"model": plan.model, "vehicle": plan.vehicle, "rate_hz": plan.rate_hz},
        "sensors": {"profile": plan.sensors},
        "reference": {"kind": "hover", "position_m": list(plan.hover_m)},
        "disturbances": {"bench_fan": {"direction": list(fan_direction(plan)),
                                       "max_speed_m_s": f.max_speed_m_s * jet_factor(plan),
                                       "time_constant_s": f.time_constant_s,
                                       **({"relay": f.relay} if f.switch == "relay" else {"servo": f.servo}),
                                       "pwm_off_us": f.pwm_off_us, "pwm_full_us": f.pwm_full_us}},
        # The flight's own verdict is about flying (the runs' criteria judge the bench): the fan
        # is meant to push the vehicle off its point.
        "verdict": {"tracking_rmse_m": worst, "max_error_m": worst + 0.5},
    }  # fmt: skip
