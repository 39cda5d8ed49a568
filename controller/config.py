"""Every gain, order and limit of the flight controller, in one typed record.

Defaults are the paper's Table 2 (FTFOSMC) and the project's documented choices (FOSMC,
BSMC, limits, phases). ``hil.gains`` reads a controller TOML file into this record (with the
field named on any error); ``controller/`` itself never reads files.

**Bandwidth from the actuator** (``bandwidth = "auto"``). Table 2's gains, with the attitude
loop time-scaled 3× faster than the position loop, fly the paper's ideal vehicle. They do
not fly a vehicle whose rotors lag or whose moment authority is small: measured truth-fed on
scenario 1 at 1 kHz, the paper vehicle with a 20 ms rotor lag crashes at any attitude
speed-up from 1 to 3, and the ``compact`` vehicle (183 rad/s² of roll authority against the
paper vehicle's 1143) limit-cycles at ±0.9 N·m from t = 0. Both fly when the whole cascade is
slowed. The rule, fitted on those runs with a margin::

    a = min(1, 1 / sqrt((τ / lag_margin_s)² + authority_ref / α)),   τ = max(lag + 2 delay, 3 T)
    attitude speed-up k_att = 3 a        (the attitude loop's time scale)
    position scale    s     = min(max(a^1.5, k_att / 5), position_scale_max)   (3 ≤ k_att/s ≤ 5)

with τ the rotor time constant plus twice the loop's transport delay (a delay costs more phase
than a lag of the same length), or three control periods T if more (at 250 Hz the rigid body
under the paper's disturbance overshot the tilt limit with a = 1), and α the smaller roll/pitch
angular acceleration one axis can have at hover. The paper vehicle with an ideal or 5 ms
rotor gets a = 1: Table 2 exactly. The position loop drops faster than the attitude loop
because under the paper's 12 rad/s disturbance a cascade slowed as one (ratio 3) still
resonated on ``compact`` (tilt 60°, 5 cm RMSE) where a ratio of 4 flew it (11 mm). **[choice]
The ratio at most 5** (:data:`POSITION_RATIO_MAX`): a^1.5 alone keeps widening it as a falls
(7 at a = 0.18, PX4's SIH quadrotor with its 50 ms rotors), and a position loop that slow left
the hover 12 cm from its target there (the vehicle's own estimate wandering under a 0.9 rad/s
loop); at ratio 5, 8 cm (docs/px4.md). It changes only a < 0.36. What this
costs the fixed-time argument: the bound T1 of Theorem 1 grows as 1/s; it stays a fixed-time
bound, just a longer one (figures in ``docs/robust-flight.md``).

**[choice] The position loop at most 0.7 of Table 2's time scale** (``position_scale_max``):
with a = 1 (the paper vehicle at 1 kHz) the outer loop ran only 3× slower than the attitude
loop, and a kick of a few degrees — the board holding the last motor command for 0.1 s while
the companion was paused — set off a second, large limit cycle of the cascade: the tilt target
swinging between the ±35° limits at ~5 Hz, the motors between 0 and the top, the collective
climbing (a fly-away in the hour's soak, upsets past 100° in the stall storm). In-process, ESKF-
fed hover at 1 kHz with 0.1 s holds every 1.5–4 s: at s = 1 eight seeds of eight failed (largest
tilt 37–176°), at 0.85 two of three, at 0.7 none of eight (4.5–11°); at 250 Hz the rule already
gives s = 0.51 (5.6–8.2°). What it costs: scenario 2 truth-fed at 1 kHz, 3.1 → 5.0 mm RMSE per
axis; ``bandwidth = "fixed"`` with ``position_scale = 1`` is Table 2 exactly (docs/controller.md).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from controller.laws import BsmcGains, FosmcGains, FtfosmcGains

LAW_NAMES = ("ftfosmc", "fosmc", "bsmc")


@dataclass(frozen=True)
class DemandLimits:
    """What the position loop may be asked for: the reference governor's limits (world frame).

    Measured on a 5 m diagonal with 2 m of climb (truth- and ESKF-fed, 250 Hz): a 2 m/s climb
    braking while the vehicle also braked horizontally drove the collective to its floor and the
    tilt to 38°; at 1 m/s, 12–15°."""

    horizontal_speed_m_s: float = 2.0
    horizontal_accel_m_s2: float = 2.0
    climb_speed_m_s: float = 1.0
    descent_speed_m_s: float = 1.0
    vertical_accel_m_s2: float = 1.0
    jerk_m_s3: float = 5.0
    governor_hz: float = 0.35  # natural frequency of the governor's catch-up (critically damped)


@dataclass(frozen=True)
class TakeoffConfig:
    spool_up_s: float = 0.5  # rotors at idle, laws held in reset
    idle_thrust_fraction: float = 0.1  # of the weight, during spool-up
    thrust_ramp_per_s: float = 1.0  # weights per second, from idle until lift-off
    max_thrust_fraction: float = 1.8  # of the weight: the ramp stops here
    liftoff_speed_m_s: float = 0.1  # estimated climb rate that says airborne
    liftoff_height_m: float = 0.05  # or estimated height above the arming point
    # ... and only with the ramp past this share of the weight: below it the vehicle cannot have
    # left, whatever a noisy estimate says (one jMAVSim run "lifted off" at 0.73 of the weight and
    # its mission strayed 2 m).
    liftoff_thrust_fraction: float = 0.9
    # A lift-off with the ramp past this share of the weight was a release: the ground held the vehicle
    # (mud, grass, a simulator's contact model) while the thrust rose, and it leaves fast. The mission
    # then waits until it is led back to the reference's start and is still (controller.phases).
    # Measured on flat ground: lift-off seen at 1.02-1.12 of the weight.
    release_thrust_fraction: float = 1.25
    timeout_s: float = 5.0  # no lift-off within this after spool-up: never took off
    climb_speed_m_s: float = 0.5  # to the reference's first altitude, if it starts above ground


@dataclass(frozen=True)
class RecoveryConfig:
    """Upset recovery (``controller.phases``): level the vehicle first, then go back to the mission.

    Entered when the tilt passes the controller's limit plus ``enter_margin_deg`` (a release or a
    throw, a gust, a collision); left when the tilt is under ``exit_tilt_deg`` and every body rate
    under ``exit_rate_rad_s``, with the vertical speed under ``exit_vertical_speed_m_s``, for
    ``exit_hold_s`` (a vehicle that levels while falling at 4 m/s, 0.8 m up, is not recovered: the
    mission's 1 m/s² would not stop it in time — measured, a knock that flipped it at 3 m)."""

    enter_margin_deg: float = 15.0
    exit_tilt_deg: float = 10.0
    exit_rate_rad_s: float = 0.5
    exit_hold_s: float = 0.1
    exit_vertical_speed_m_s: float = 0.5  # ... and falling or climbing slower than this
    climb_gain_per_s: float = 4.0  # the collective's vertical-speed feedback while levelling
    max_thrust_fraction: float = 2.0  # of the weight
    max_lateral_accel_m_s2: float = 3.0  # the most the collective may push sideways while tilted
    rate_gain_per_s: float = 12.0  # × the attitude speed-up: the moment per rate error (× inertia)
    rate_to_angle_gain_ratio: float = 3.0  # the angle gain is the rate gain over this
    rate_limit_rad_s: float = 8.0  # the most body rate asked while levelling
    timeout_s: float = 5.0  # not level by then: a failure (upright, the recovery goes on)
    cut_tilt_deg: float = 90.0  # not level by timeout_s and tilted past this (inverted): the motors are cut
    # The geofence (controller.phases): the mission's reference box (and where it armed) grown by this;
    # outside it in take-off or the mission → land where it is; outside twice this, in any airborne
    # phase (the landing or the recovery not bringing it back either) → the motors are cut.
    fence_margin_m: float = 5.0


@dataclass(frozen=True)
class ControllerConfig:
    law: str = "ftfosmc"
    kernel: str = "numba"  # the compiled control step (controller/kernels.py); "python": the reference
    ftfosmc: FtfosmcGains = field(default_factory=FtfosmcGains)
    fosmc: FosmcGains = field(default_factory=FosmcGains)
    bsmc: BsmcGains = field(default_factory=BsmcGains)
    bandwidth: str = "auto"  # "auto": from the actuator (module docstring); "fixed": the two below
    attitude_speedup: float = 3.0  # with bandwidth = "fixed"
    position_scale: float = 1.0  # with bandwidth = "fixed": position gains time-scaled by this
    position_scale_max: float = 0.7  # with bandwidth = "auto": the position loop's ceiling (module docstring)
    lag_margin_s: float = 0.01
    authority_ref_rad_s2: float = 508.0
    loop_delay_s: float = 0.0  # transport delay from state to effect, beyond the rotor lag
    max_tilt_deg: float = 35.0
    min_thrust_fraction: float = 0.2  # the least collective the position loop may ask, of the weight
    tilt_floor_fraction: float = 0.5  # attitude targets as if the vertical demand were at least this (of g)
    attitude_filter_hz: float = 15.0  # the attitude reference filter (cascade.py: why not 20)
    # The position law's ë from the accelerometer (True) or differenced from the velocity error, as
    # the attitude law's (False, the default): the measured one closes a loop through the attitude
    # loop (tilt demand → attitude → g·tilt → σ) that burst into a 14 Hz limit cycle at 1 kHz
    # (z RMSE 27 mm against 12 on a seed; 3 of 49 noise-free flights a millisecond apart), and at
    # 250 Hz it was 1-5 % worse on every case of tools/robust_flight.py (measured).
    measured_accel: bool = False
    # The horizontal disturbance observer (controller/cascade.py): D̂x, D̂y from the accelerometer less
    # what the collective and the drag model explain, low-passed at disturbance_observer_hz. "auto":
    # on when the bandwidth rule slowed the position loop below DOB_AUTO_SCALE (a weak or lagging
    # actuator: the slowed sliding-mode loop rejects less); "on", "off" (the paper's D̂ = 0).
    disturbance_observer: str = "auto"
    disturbance_observer_hz: float = 4.0
    # The hover-thrust estimator (controller/hover_thrust.py): Eq. 3's mass learned in flight from the
    # accelerometer (a payload, weaker rotors than the file's). "auto": on where the bandwidth rule
    # slowed the position loop below DOB_AUTO_SCALE (at full bandwidth the laws reject a 30 % error
    # themselves); "on", "off" (the file's mass, the paper's). Its time constant at steady state:
    hover_thrust_estimator: str = "auto"
    hover_thrust_time_constant_s: float = 1.0
    # "auto": the tilt and the governor's limits lowered to what the vehicle's thrust margin gives
    # (controller/airframe.py; never raised); "fixed": max_tilt_deg and [limits] as given.
    vehicle_limits: str = "auto"
    land_height_m: float = 0.03
    land_speed_m_s: float = 0.4
    landing_timeout_s: float = 30.0
    limits: DemandLimits = field(default_factory=DemandLimits)
    takeoff: TakeoffConfig = field(default_factory=TakeoffConfig)
    recovery: RecoveryConfig = field(default_factory=RecoveryConfig)

    def __post_init__(self) -> None:
        if self.law not in LAW_NAMES:
            raise ValueError(f"controller.law: unknown law {self.law!r}; expected one of {', '.join(LAW_NAMES)}")
        if self.kernel not in ("python", "numba"):
            raise ValueError(f"controller.kernel: {self.kernel!r}; expected python or numba")
        if self.bandwidth not in ("auto", "fixed"):
            raise ValueError(f"controller.bandwidth: {self.bandwidth!r}; expected auto or fixed")
        if self.vehicle_limits not in ("auto", "fixed"):
            raise ValueError(f"controller.vehicle_limits: {self.vehicle_limits!r}; expected auto or fixed")
        dob, dob_hz = self.disturbance_observer, self.disturbance_observer_hz
        if dob not in ("auto", "on", "off"):
            raise ValueError(f"controller.disturbance_observer: {dob!r}; expected auto, on or off")
        if not (0.0 <= dob_hz < 1e3):
            raise ValueError(f"controller.disturbance_observer_hz: {dob_hz!r}; expected 0 to 1000")
        if self.hover_thrust_estimator not in ("auto", "on", "off"):
            raise ValueError(f"controller.hover_thrust_estimator: {self.hover_thrust_estimator!r}; "
                             "expected auto, on or off")  # fmt: skip
        if not (0.05 <= self.hover_thrust_time_constant_s <= 100.0):
            raise ValueError(f"controller.hover_thrust_time_constant_s: {self.hover_thrust_time_constant_s!r}; "
                             "expected 0.05 to 100 s")  # fmt: skip

    @property
    def gains(self):
        return {"ftfosmc": self.ftfosmc, "fosmc": self.fosmc, "bsmc": self.bsmc}[self.law]


#: A pure delay costs more phase than a first-order lag of the same time: it counts twice. Fitted on
#: PX4-simulator timing at 250 Hz (8 ms from state to effect): a = 0.6 flies scenario 2 (12.7 mm).
DELAY_WEIGHT = 2.0
#: The control period itself (sample, compute, hold): at least three periods of lag (the larger of
#: this and the actuator's: added, they slowed a lagging vehicle at 250 Hz twice over). Fitted on the rigid
#: body at 250 Hz under the paper's disturbance: with a = 1 the tilt overshot the 35° limit to
#: 43° and the lockstep SITL flight was chaotic (one run crashed at 36 s after a change in its
#: first second); a = 0.73 keeps it at 34° with 1 cm RMSE. At 1 kHz this term leaves a = 1.
PERIOD_WEIGHT = 3.0


def effective_lag_s(rotor_time_constant_s: float, loop_delay_s: float = 0.0, period_s: float = 0.0) -> float:
    """τ of the module docstring: the rotor's lag plus twice the transport delay, or three control
    periods if more — the lag the loop sees between its command and the moment."""
    return max(max(rotor_time_constant_s, 0.0) + DELAY_WEIGHT * max(loop_delay_s, 0.0), PERIOD_WEIGHT * period_s)


def actuator_scale_terms(rotor_time_constant_s: float, loop_delay_s: float, authority_rad_s2: float,
                         lag_margin_s: float = 0.01, authority_ref_rad_s2: float = 508.0,
                         period_s: float = 0.0) -> tuple[float, float]:  # fmt: skip
    """The two terms under the root of ``a`` (module docstring): the lag's ``(τ / lag_margin)²`` and
    the authority's ``authority_ref / α`` — the larger is what limits the cascade."""
    tau = effective_lag_s(rotor_time_constant_s, loop_delay_s, period_s)
    return (tau / lag_margin_s) ** 2, (authority_ref_rad_s2 / authority_rad_s2 if authority_rad_s2 > 0 else math.inf)


def actuator_scale(rotor_time_constant_s: float, loop_delay_s: float, authority_rad_s2: float,
                   lag_margin_s: float = 0.01, authority_ref_rad_s2: float = 508.0,
                   period_s: float = 0.0) -> float:  # fmt: skip
    """``a`` of the module docstring: 1 for an actuator that Table 2's gains fly, less otherwise."""
    inv2 = sum(actuator_scale_terms(rotor_time_constant_s, loop_delay_s, authority_rad_s2, lag_margin_s,
                                    authority_ref_rad_s2, period_s))  # fmt: skip
    return min(1.0, 1.0 / math.sqrt(inv2)) if inv2 > 0 else 1.0


#: ``disturbance_observer = "auto"`` turns the observer on below this position scale. Measured
#: (docs/robust-flight.md, "Disturbance observer"): every slowed loop tried (scales 0.32–0.44) settles
#: more legs with it; at full bandwidth (the paper vehicle at 1 kHz, scale 1) on the rigid-body
#: plant it burst into the outer-loop limit cycle (z 8 → 24–106 mm) at 1, 2 and 4 Hz.
DOB_AUTO_SCALE = 0.5


#: A loop's bandwidth at time scale 1, rad/s: FTFOSMC's sliding-surface slope γ (Table 2: 12); the
#: other laws are time-scaled the same way from gains of the same speed, and take Table 2's.
TABLE2_BANDWIDTH_RAD_S = 12.0


def loop_bandwidth_rad_s(cfg: ControllerConfig, time_scale: float) -> float:
    """The bandwidth of a loop flown at ``time_scale`` (the position scale or the attitude speed-up)."""
    gamma = float(np.max(cfg.ftfosmc.gamma)) if cfg.law == "ftfosmc" else TABLE2_BANDWIDTH_RAD_S
    return gamma * time_scale


#: With ``"auto"``, the observer's bandwidth at most the attitude loop's (γ × the attitude speed-up,
#: rad/s) over this. The observer closes a loop through the attitude loop (D̂ → tilt target →
#: attitude → the accelerometer → D̂): at 4 Hz beside a slowed attitude loop (5–13 rad/s) it climbed
#: away on the ESKF (the 450-class and racer of issue 30; 3 of 6 generated airframes, tilt 54–63°).
#: Measured on 16 generated airframes (docs/robust-flight.md, "Any airframe"): a ratio of 3 lost one
#: of them on the ESKF (position watchdog, 54°), 5 and 8 flew all 16 and a second 16 drawn after;
#: 8 left the paper vehicle with a 20 ms rotor a leg unsettled (15.9 mm), 5 settles it (15.6 mm,
#: against 11.6–14 at the old fixed 4 Hz).
DOB_ATTITUDE_RATIO = 5.0


def disturbance_observer_hz(cfg: ControllerConfig, position_scale: float,
                            attitude_speedup: float | None = None) -> float:  # fmt: skip
    """The observer's bandwidth for a loop of these time scales (0: off): ``"on"`` at
    ``disturbance_observer_hz``; ``"auto"`` on below :data:`DOB_AUTO_SCALE`, at most the attitude
    loop's bandwidth over :data:`DOB_ATTITUDE_RATIO` (``attitude_speedup`` given)."""
    on = cfg.disturbance_observer == "on" or (cfg.disturbance_observer == "auto" and position_scale < DOB_AUTO_SCALE)
    if not on:
        return 0.0
    if cfg.disturbance_observer == "auto" and attitude_speedup is not None:
        w_att = loop_bandwidth_rad_s(cfg, attitude_speedup)
        return min(cfg.disturbance_observer_hz, w_att / (2.0 * math.pi * DOB_ATTITUDE_RATIO))
    return cfg.disturbance_observer_hz


def hover_thrust_on(cfg: ControllerConfig, position_scale: float) -> bool:
    """Whether the hover-thrust estimator flies: ``"on"``, or ``"auto"`` below :data:`DOB_AUTO_SCALE`
    (the same slowed loops the observer serves; the paper vehicle, at full bandwidth, flies the file's
    mass and Table 2's comparison unchanged)."""
    mode = cfg.hover_thrust_estimator
    return mode == "on" or (mode == "auto" and position_scale < DOB_AUTO_SCALE)


#: The attitude loop at most this many times faster than the position loop under ``"auto"`` (module
#: docstring): ratio 4 flew ``compact`` under the paper's disturbance; 5 keeps a margin over it.
POSITION_RATIO_MAX = 5.0


def cascade_scales(cfg: ControllerConfig, rotor_time_constant_s: float, authority_rad_s2: float,
                   period_s: float = 0.0) -> tuple[float, float]:  # fmt: skip
    """(position scale s, attitude speed-up k_att) for this vehicle and loop."""
    if cfg.bandwidth == "fixed":
        return cfg.position_scale, cfg.attitude_speedup * cfg.position_scale
    a = actuator_scale(rotor_time_constant_s, cfg.loop_delay_s, authority_rad_s2, cfg.lag_margin_s,
                       cfg.authority_ref_rad_s2, period_s)  # fmt: skip
    k_att = cfg.attitude_speedup * a
    return min(max(a**1.5, k_att / POSITION_RATIO_MAX), cfg.position_scale_max), k_att
