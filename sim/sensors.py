"""Sensor models: IMU (accelerometer, gyroscope, magnetometer), barometer, GPS.

The sensors measure the plant's truth (paper frame: world NWU z-up, body FLU) and
report what a flight board would: body **FRD** and world **NED**, MAVLink's
conventions. This is the plant's one frame conversion; the companion converts
back once at its link boundary.

Noise model, per axis and per sample at rate f (period dt = 1/f):

* white noise of density N (unit/√Hz) → standard deviation ``σ = N √f``;
* bias random walk of density B (unit/s/√Hz): ``b ← b + B √dt · n``, so the bias
  spread grows as ``B √t``; plus a constant initial bias;
* readings clip at the sensor's range (±16 g, ±2000 °/s by default), as real ones do —
  the plant's touchdown is an instantaneous inelastic impact, a 1 ms spike of ~30 g;
* GPS position errors optionally first-order Gauss–Markov with correlation time τ
  (stationary σ unchanged), white when τ = 0.

Every model draws from its own seeded generator, in blocks for speed. With
``noise = false`` every noise and bias is zero and the readings are the truth.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Annotated

import numpy as np
from pydantic import Field

from firmware_link.files import ConfigError, bundled_path, load_toml
from firmware_link.samples import BaroSample, GpsSample, ImuSample, MocapSample  # what the board reports (FRD/NED)
from firmware_link.schema import Boolean, Integer, Schema, String, choice, number, validate, vector
from sim import kernels as sim_kernels
from sim.plant import TruthState, quaternion_from_euler

PROFILE_DIR = Path(__file__).parent / "sensor_profiles"

WGS84_A_M = 6378137.0
WGS84_E2 = 6.69437999014e-3
ISA_P0_PA = 101325.0
ISA_T0_K = 288.15
ISA_LAPSE_K_M = 0.0065
ISA_EXPONENT = 5.25588  # g M / (R L)


# -- configuration --------------------------------------------------------------------
@dataclass(frozen=True)
class ImuConfig:
    rate_hz: float
    accel_noise_density: float  # m/s^2/sqrt(Hz)
    accel_bias_random_walk: float  # m/s^3/sqrt(Hz)
    accel_bias_initial: tuple[float, float, float]  # m/s^2, FRD
    gyro_noise_density: float  # rad/s/sqrt(Hz)
    gyro_bias_random_walk: float  # rad/s^2/sqrt(Hz)
    gyro_bias_initial: tuple[float, float, float]  # rad/s, FRD
    mag_noise_gauss: float  # standard deviation per sample
    accel_range_m_s2: float = 16 * 9.80665  # readings clip here, as a real accelerometer's do
    gyro_range_rad_s: float = 34.9  # 2000 deg/s

    @property
    def accel_noise_std(self) -> float:
        return self.accel_noise_density * math.sqrt(self.rate_hz)

    @property
    def gyro_noise_std(self) -> float:
        return self.gyro_noise_density * math.sqrt(self.rate_hz)


@dataclass(frozen=True)
class BaroConfig:
    rate_hz: float
    noise_pa: float


@dataclass(frozen=True)
class GpsConfig:
    rate_hz: float
    delay_s: float
    horizontal_noise_m: float
    vertical_noise_m: float
    velocity_noise_m_s: float
    correlation_time_s: float
    fix_type: int
    satellites: int
    # "validity": a fix is stamped with the time it was measured (what this board sends);
    # "arrival": with the time it is sent, ``delay_s`` later (jMAVSim's HIL_GPS).
    stamp: str = "validity"
    fix_after_s: float = 0.0  # no fix (fix_type 1) before this time: a receiver's cold start
    # (start, end) s: the receiver has no fix to report over these windows (a planted GPS loss:
    # the failsafes' tests, in-process and over MAVLink alike).
    outages_s: tuple[tuple[float, float], ...] = ()

    def __post_init__(self) -> None:
        if self.stamp not in GPS_STAMPS:
            raise ConfigError(f"gps.stamp: {self.stamp!r}; expected one of {', '.join(GPS_STAMPS)}")
        for k, (a, b) in enumerate(self.outages_s):
            if not b > a:
                raise ConfigError(f"gps.outages_s[{k}]: must end after it starts, got [{a}, {b}]")

    @property
    def stamp_delay_s(self) -> float:
        """How long before its stamp a fix was valid (what the estimator must be told)."""
        return self.delay_s if self.stamp == "arrival" else 0.0


GPS_STAMPS = ("validity", "arrival")


@dataclass(frozen=True)
class MocapConfig:
    """A motion-capture system (a lab's cameras): position and heading at ``rate_hz``, each fix
    stamped with the time it was valid and delivered ``latency_s`` later; white noise."""

    rate_hz: float = 120.0
    latency_s: float = 0.01
    position_noise_m: float = 0.001
    yaw_noise_rad: float = 0.002
    outages_s: tuple[tuple[float, float], ...] = ()  # (start, end) s: the vehicle out of the cameras' view

    def __post_init__(self) -> None:
        for k, (a, b) in enumerate(self.outages_s):
            if not b > a:
                raise ConfigError(f"mocap.outages_s[{k}]: must end after it starts, got [{a}, {b}]")


@dataclass(frozen=True)
class SensorProfile:
    name: str
    noise: bool
    imu: ImuConfig
    baro: BaroConfig
    gps: GpsConfig
    mocap: MocapConfig | None = None  # a motion-capture system (ATT_POS_MOCAP on the board's link)


@dataclass(frozen=True)
class Home:
    """Where the local frame's origin is on Earth, and the field there."""

    lat_deg: float = 47.397742
    lon_deg: float = 8.545594
    alt_m: float = 488.0
    mag_field_ned_gauss: tuple[float, float, float] = (0.21, 0.015, 0.42)


class ImuTable(Schema):
    """``[imu]``: the accelerometer, gyroscope and magnetometer (:class:`ImuConfig`)."""

    rate_hz: number(gt=0.0)
    accel_noise_density: number(ge=0.0)
    accel_bias_random_walk: number(ge=0.0)
    accel_bias_initial: vector(3) = (0.0, 0.0, 0.0)
    gyro_noise_density: number(ge=0.0)
    gyro_bias_random_walk: number(ge=0.0)
    gyro_bias_initial: vector(3) = (0.0, 0.0, 0.0)
    mag_noise_gauss: number(ge=0.0)
    accel_range_m_s2: number(gt=0.0) = 16 * 9.80665
    gyro_range_rad_s: number(gt=0.0) = 34.9


class BaroTable(Schema):
    """``[baro]`` (:class:`BaroConfig`)."""

    rate_hz: number(gt=0.0)
    noise_pa: number(ge=0.0)


class GpsTable(Schema):
    """``[gps]`` (:class:`GpsConfig`); a GPS reports at 5-20 Hz."""

    rate_hz: number(ge=5.0, le=20.0)
    delay_s: number(ge=0.0)
    horizontal_noise_m: number(ge=0.0)
    vertical_noise_m: number(ge=0.0)
    velocity_noise_m_s: number(ge=0.0)
    correlation_time_s: number(ge=0.0) = 0.0
    fix_type: Annotated[Integer, Field(ge=0)] = 3
    satellites: Annotated[Integer, Field(ge=0)] = 12
    stamp: choice(*GPS_STAMPS) = "validity"
    fix_after_s: number(ge=0.0) = 0.0
    outages_s: tuple[vector(2, ge=0.0), ...] = ()


class MocapTable(Schema):
    """``[mocap]`` (:class:`MocapConfig`): a motion-capture system, 1-1000 Hz."""

    rate_hz: number(ge=1.0, le=1000.0) = 120.0
    latency_s: number(ge=0.0, le=0.5) = 0.01
    position_noise_m: number(ge=0.0) = 0.001
    yaw_noise_rad: number(ge=0.0) = 0.002
    outages_s: tuple[vector(2, ge=0.0), ...] = ()


class SensorFile(Schema):
    """A sensor profile file."""

    name: String
    noise: Boolean = True
    imu: ImuTable
    baro: BaroTable
    gps: GpsTable
    mocap: MocapTable | None = None


def parse_sensor_profile(data: dict, path: str = "sensors") -> SensorProfile:
    """A :class:`SensorProfile` from a sensor file's data (at ``path``), naming the field on any error."""
    f = validate(SensorFile, data, path)
    mocap = None if f.mocap is None else MocapConfig(**f.mocap.model_dump())
    return SensorProfile(name=f.name, noise=f.noise, imu=ImuConfig(**f.imu.model_dump()),
                         baro=BaroConfig(**f.baro.model_dump()), gps=GpsConfig(**f.gps.model_dump()),
                         mocap=mocap)  # fmt: skip


def load_sensor_profile(name_or_path: str | Path, *, noise: bool | None = None) -> SensorProfile:
    """Load a bundled profile (``rtk``, ``standard``) or a TOML file; ``noise`` overrides the switch."""
    path = bundled_path(name_or_path, PROFILE_DIR, "sensor profile")
    profile = parse_sensor_profile(load_toml(path))
    return profile if noise is None else replace(profile, noise=noise)


# -- noise ----------------------------------------------------------------------------
class NormalBlocks:
    """Seeded standard-normal vectors of a fixed width, drawn in blocks (cheap per call): as Python
    rows (``next``) or as a row of the block array (``take``, for a compiled model); the draws are
    the same either way."""

    BLOCK = 4096

    def __init__(self, seed: int, stream: int, width: int) -> None:
        self._rng = np.random.default_rng([seed, stream])
        self._width = width
        self._block: np.ndarray | None = None
        self._rows: list | None = None
        self._i = self.BLOCK

    def _refill(self) -> None:
        self._block = self._rng.standard_normal((self.BLOCK, self._width))
        self._rows = None
        self._i = 0

    def next(self) -> list:
        if self._i >= self.BLOCK:
            self._refill()
        if self._rows is None:
            self._rows = self._block.tolist()
        row = self._rows[self._i]
        self._i += 1
        return row

    def take(self) -> tuple[np.ndarray, int]:
        """The block and the index of the next row in it."""
        if self._i >= self.BLOCK:
            self._refill()
        i = self._i
        self._i += 1
        return self._block, i


class _Schedule:
    """Sample times ``k / rate`` on the plant's clock, without accumulated rounding."""

    def __init__(self, rate_hz: float) -> None:
        self.rate_hz = rate_hz
        self.count: int | None = None

    def due(self, t: float) -> bool:
        if self.count is None:  # the first grid point at or after the first look
            self.count = math.ceil(t * self.rate_hz - 1e-6)
        if t + 1e-9 >= self.count / self.rate_hz:
            self.count += 1
            return True
        return False


# -- models ---------------------------------------------------------------------------
class Imu:
    """Accelerometer, gyroscope and magnetometer, sampled together at ``rate_hz``.

    ``kernel = "numba"``: each sample's arithmetic compiled (:func:`sim.kernels.imu_sample`), the
    same operations in the same order as the Python reference, so the same samples bit for bit."""

    def __init__(self, cfg: ImuConfig, home: Home, gravity_m_s2: float, noise: bool, seed: int,
                 kernel: str = "numba") -> None:  # fmt: skip
        self.cfg = cfg
        self.noise = noise
        self.gravity = gravity_m_s2
        n, e, d = home.mag_field_ned_gauss
        self._mag_world = (n, -e, -d)  # NED → NWU
        self._schedule = _Schedule(cfg.rate_hz)
        self._normals = NormalBlocks(seed, 1, 15)
        dt = 1.0 / cfg.rate_hz
        if noise:
            self._sa, self._sg, self._sm = cfg.accel_noise_std, cfg.gyro_noise_std, cfg.mag_noise_gauss
            self._wa = cfg.accel_bias_random_walk * math.sqrt(dt)
            self._wg = cfg.gyro_bias_random_walk * math.sqrt(dt)
            self.accel_bias = list(cfg.accel_bias_initial)
            self.gyro_bias = list(cfg.gyro_bias_initial)
        else:
            self._sa = self._sg = self._sm = self._wa = self._wg = 0.0
            self.accel_bias = [0.0, 0.0, 0.0]
            self.gyro_bias = [0.0, 0.0, 0.0]
        if kernel not in ("python", "numba"):
            raise ConfigError(f"kernel: {kernel!r}; expected python or numba")
        self._fast = kernel == "numba" and sim_kernels.available()
        if self._fast:
            self._kc = np.array([gravity_m_s2, *self._mag_world, self._sa, self._sg, self._sm, self._wa, self._wg,
                                 cfg.accel_range_m_s2, cfg.gyro_range_rad_s, 1.0 if noise else 0.0])  # fmt: skip
            self._kbias = np.array([*self.accel_bias, *self.gyro_bias], dtype=float)
            self._kout = np.zeros(9)
            self._kzero = np.zeros((1, 15))
            # Compiled (or loaded from the cache) now, on copies.
            sim_kernels.imu_sample(1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, self._kc, self._kbias.copy(),
                                   self._kzero, 0, self._kout)  # fmt: skip

    def sample(self, truth: TruthState) -> ImuSample | None:
        if not self._schedule.due(truth.time_s):
            return None
        if self._fast:
            return self._compiled_sample(truth)
        w, x, y, z = truth.quaternion_wxyz
        # Rows of Rᵀ (world → body FLU); then FLU → FRD negates y and z.
        r00, r01, r02 = 1 - 2 * (y * y + z * z), 2 * (x * y + w * z), 2 * (x * z - w * y)
        r10, r11, r12 = 2 * (x * y - w * z), 1 - 2 * (x * x + z * z), 2 * (y * z + w * x)
        r20, r21, r22 = 2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)
        ax, ay, az = truth.accel_m_s2
        az += self.gravity
        mx, my, mz = self._mag_world
        p, qr, r = truth.body_rate_rad_s
        accel = [r00 * ax + r01 * ay + r02 * az, -(r10 * ax + r11 * ay + r12 * az), -(r20 * ax + r21 * ay + r22 * az)]
        gyro = [p, -qr, -r]
        mag = [r00 * mx + r01 * my + r02 * mz, -(r10 * mx + r11 * my + r12 * mz), -(r20 * mx + r21 * my + r22 * mz)]
        if self.noise:
            n = self._normals.next()
            ab, gb = self.accel_bias, self.gyro_bias
            sa, sg, sm, wa, wg = self._sa, self._sg, self._sm, self._wa, self._wg
            for i in (0, 1, 2):
                ab[i] += wa * n[9 + i]
                gb[i] += wg * n[12 + i]
                accel[i] += ab[i] + sa * n[i]
                gyro[i] += gb[i] + sg * n[3 + i]
                mag[i] += sm * n[6 + i]
        ra, rg = self.cfg.accel_range_m_s2, self.cfg.gyro_range_rad_s
        accel = [min(max(v, -ra), ra) for v in accel]
        gyro = [min(max(v, -rg), rg) for v in gyro]
        return ImuSample(truth.time_s, tuple(accel), tuple(gyro), tuple(mag))  # type: ignore[arg-type]

    def _compiled_sample(self, truth: TruthState) -> ImuSample:
        block, i = self._normals.take() if self.noise else (self._kzero, 0)
        w, x, y, z = truth.quaternion_wxyz
        ax, ay, az = truth.accel_m_s2
        p, q, r = truth.body_rate_rad_s
        out = self._kout
        sim_kernels.imu_sample(w, x, y, z, ax, ay, az, p, q, r, self._kc, self._kbias, block, i, out)
        v = out.tolist()
        return ImuSample(truth.time_s, (v[0], v[1], v[2]), (v[3], v[4], v[5]), (v[6], v[7], v[8]))

    @property
    def biases(self) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
        """The accelerometer's (m/s²) and gyroscope's (rad/s) biases now, body FRD."""
        if self._fast:
            b = self._kbias.tolist()
            return (b[0], b[1], b[2]), (b[3], b[4], b[5])
        return tuple(self.accel_bias), tuple(self.gyro_bias)  # type: ignore[return-value]


def isa_pressure_pa(altitude_m: float) -> float:
    """ISA static pressure (Pa) at a geopotential altitude (m AMSL), troposphere."""
    return ISA_P0_PA * (1.0 - ISA_LAPSE_K_M * altitude_m / ISA_T0_K) ** ISA_EXPONENT


def isa_altitude_m(pressure_pa: float) -> float:
    """Inverse of :func:`isa_pressure_pa`."""
    return ISA_T0_K / ISA_LAPSE_K_M * (1.0 - (pressure_pa / ISA_P0_PA) ** (1.0 / ISA_EXPONENT))


class Barometer:
    def __init__(self, cfg: BaroConfig, home: Home, noise: bool, seed: int) -> None:
        self.cfg = cfg
        self.home = home
        self._sigma = cfg.noise_pa if noise else 0.0
        self._schedule = _Schedule(cfg.rate_hz)
        self._normals = NormalBlocks(seed, 2, 1)

    def sample(self, truth: TruthState) -> BaroSample | None:
        if not self._schedule.due(truth.time_s):
            return None
        alt = self.home.alt_m + truth.position_m[2]
        pressure = isa_pressure_pa(alt)
        if self._sigma:
            pressure += self._sigma * self._normals.next()[0]
        temperature_c = ISA_T0_K - ISA_LAPSE_K_M * alt - 273.15
        return BaroSample(truth.time_s, pressure, temperature_c, isa_altitude_m(pressure))


class Gps:
    """Position (lat/lon/alt around ``home``) and NED velocity, reported ``delay_s`` late."""

    def __init__(self, cfg: GpsConfig, home: Home, noise: bool, seed: int) -> None:
        self.cfg = cfg
        self.home = home
        self.noise = noise
        lat0 = math.radians(home.lat_deg)
        k = 1.0 - WGS84_E2 * math.sin(lat0) ** 2
        self.meridian_radius_m = WGS84_A_M * (1.0 - WGS84_E2) / k**1.5
        self.normal_radius_m = WGS84_A_M / math.sqrt(k)
        self._cos_lat0 = math.cos(lat0)
        self._schedule = _Schedule(cfg.rate_hz)
        self._normals = NormalBlocks(seed, 3, 6)
        self._pending: list[GpsSample] = []
        dt = 1.0 / cfg.rate_hz
        tau = cfg.correlation_time_s
        self._phi = math.exp(-dt / tau) if tau > 0 else 0.0
        self._err = [0.0, 0.0, 0.0]

    def measure(self, truth: TruthState) -> GpsSample:
        """The fix for the truth now (without the reporting delay)."""
        north, west, up = truth.position_m
        vx, vy, vz = truth.velocity_m_s
        vel = [vx, -vy, -vz]
        err = self._err
        cfg = self.cfg
        if self.noise:
            n = self._normals.next()
            phi = self._phi
            c = math.sqrt(1.0 - phi * phi)
            sig = (cfg.horizontal_noise_m, cfg.horizontal_noise_m, cfg.vertical_noise_m)
            for i in range(3):
                err[i] = phi * err[i] + c * sig[i] * n[i]
                vel[i] += cfg.velocity_noise_m_s * n[3 + i]
        lat = self.home.lat_deg + math.degrees((north + err[0]) / self.meridian_radius_m)
        lon = self.home.lon_deg + math.degrees((-west + err[1]) / (self.normal_radius_m * self._cos_lat0))
        return GpsSample(
            time_s=truth.time_s,
            lat_deg=lat,
            lon_deg=lon,
            alt_m=self.home.alt_m + up + err[2],
            vel_ned_m_s=tuple(vel),  # type: ignore[arg-type]
            fix_type=cfg.fix_type,
            satellites=cfg.satellites,
            eph_m=max(cfg.horizontal_noise_m, 0.01),
            epv_m=max(cfg.vertical_noise_m, 0.01),
        )

    def sample(self, truth: TruthState) -> GpsSample | None:
        """The fix that becomes available now, if any (measured ``delay_s`` ago)."""
        if self._schedule.due(truth.time_s):
            self._pending.append(self.measure(truth))
        cfg = self.cfg
        if self._pending and truth.time_s + 1e-9 >= self._pending[0].time_s + cfg.delay_s:
            fix = self._pending.pop(0)
            if any(a <= fix.time_s < b for a, b in cfg.outages_s):
                return None
            if fix.time_s < cfg.fix_after_s:
                fix = replace(fix, fix_type=1, satellites=min(fix.satellites, 3))
            if cfg.stamp == "arrival":
                fix = replace(fix, time_s=truth.time_s)
            return fix
        return None

    def local_from_fix(self, sample: GpsSample) -> tuple[float, float, float]:
        """(north, east, down) metres of a fix relative to home: the inverse of ``measure``."""
        north = math.radians(sample.lat_deg - self.home.lat_deg) * self.meridian_radius_m
        east = math.radians(sample.lon_deg - self.home.lon_deg) * self.normal_radius_m * self._cos_lat0
        return north, east, -(sample.alt_m - self.home.alt_m)


class Mocap:
    """Motion capture: the true position (NED) and heading with white noise, each fix delivered
    ``latency_s`` after the time it was valid (and stamped with that time)."""

    def __init__(self, cfg: MocapConfig, noise: bool, seed: int) -> None:
        self.cfg = cfg
        self.noise = noise
        self._schedule = _Schedule(cfg.rate_hz)
        self._normals = NormalBlocks(seed, 4, 4)
        self._pending: list[MocapSample] = []

    def measure(self, truth: TruthState) -> MocapSample:
        north, west, up = truth.position_m
        pos = [north, -west, -up]
        roll, pitch, yaw = truth.euler_rad  # NWU/FLU: NED/FRD's roll, -pitch, -yaw
        if self.noise:
            n = self._normals.next()
            for i in range(3):
                pos[i] += self.cfg.position_noise_m * n[i]
            yaw += self.cfg.yaw_noise_rad * n[3]
        return MocapSample(truth.time_s, (pos[0], pos[1], pos[2]), quaternion_from_euler(roll, -pitch, -yaw))

    def sample(self, truth: TruthState) -> MocapSample | None:
        if self._schedule.due(truth.time_s):
            self._pending.append(self.measure(truth))
        if self._pending and truth.time_s + 1e-9 >= self._pending[0].time_s + self.cfg.latency_s:
            fix = self._pending.pop(0)
            if any(a <= fix.time_s < b for a, b in self.cfg.outages_s):
                return None
            return fix
        return None


class SensorSuite:
    """The board's sensors. ``update(truth)`` returns the samples that are ready now."""

    def __init__(self, profile: SensorProfile, gravity_m_s2: float, home: Home | None = None, seed: int = 0,
                 kernel: str = "numba") -> None:  # fmt: skip
        self.profile = profile
        self.home = home or Home()
        self.imu = Imu(profile.imu, self.home, gravity_m_s2, profile.noise, seed, kernel)
        self.baro = Barometer(profile.baro, self.home, profile.noise, seed)
        self.gps = Gps(profile.gps, self.home, profile.noise, seed)
        self.mocap = None if profile.mocap is None else Mocap(profile.mocap, profile.noise, seed)
        self._sensors = (self.imu, self.baro, self.gps) + ((self.mocap,) if self.mocap is not None else ())

    def update(self, truth: TruthState) -> list:
        out = []
        for sensor in self._sensors:
            s = sensor.sample(truth)
            if s is not None:
                out.append(s)
        return out
