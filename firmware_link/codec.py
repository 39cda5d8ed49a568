"""The MAVLink wire contract (DESIGN.md) as typed samples and setpoints, both directions.

Board → companion: HIGHRES_IMU (accel m/s², gyro rad/s, mag gauss, FRD) → :class:`ImuSample`;
HIL_GPS (lat/lon 1e-7 deg, alt mm, vn/ve/vd cm/s, NED) → :class:`GpsSample`; GPS_RAW_INT (a flight
stack's GPS: ground speed cm/s and course cdeg, no vertical velocity) → :class:`GpsSample` with
``velocity_axes = 2``;
SCALED_PRESSURE (hPa, cdegC) → :class:`BaroSample`; ATT_POS_MOCAP (a motion-capture system's
quaternion and NED position) and VISION_POSITION_ESTIMATE (NED position, Euler angles) →
:class:`MocapSample`; a flight stack's own estimate,
ATTITUDE_QUATERNION (FRD → NED) → :class:`AttitudeSample` and LOCAL_POSITION_NED →
:class:`LocalPositionSample` (``fly --state autopilot``). Companion → board:
SET_ATTITUDE_TARGET with type_mask 0x80 (body rates FRD rad/s + thrust 0..1) and
HIL_ACTUATOR_CONTROLS (controls[0..3] 0..1, PX4 quad-X order).

The samples keep MAVLink's frames (FRD, NED) and SI units, field for field as the
estimator reads them; the controller's frame conversion happens once, in the
estimator's front end (:mod:`controller.estimator`). This module converts units and
scales only, and :func:`frd_from_flu` / :func:`ned_from_nwu` are the one place the
companion's outgoing setpoints are put back into the wire's frames.

The sample types are :mod:`firmware_link.samples`', the one definition both sides use
(the plant's sensor models produce them; the companion never imports the plant).

Decoding validates: a message whose fields are not finite, or out of their message's
range, is rejected with a :class:`RejectedMessage` naming the message and the field,
so the link can count it and nothing reaches the estimator.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink2

from controller.frames import quaternion_from_euler
from firmware_link.samples import AttitudeSample, BaroSample, GpsSample, ImuSample, LocalPositionSample, MocapSample

ATTITUDE_IGNORE = 0x80  # SET_ATTITUDE_TARGET type_mask: ignore the attitude quaternion
HIL_ACTUATOR_LOCKSTEP = 1  # HIL_ACTUATOR_CONTROLS flags bit 0
HIGHRES_IMU_FIELDS = 0x1FFF  # accel, gyro, mag, abs/diff pressure, pressure alt, temperature
HIL_SENSOR_IMU = 0x1FF  # fields_updated: accel 0x7 | gyro 0x38 | mag 0x1C0
HIL_SENSOR_BARO = 0x1A00  # abs pressure 0x200 | pressure alt 0x800 | temperature 0x1000
ARM_DISARM = mavlink2.MAV_CMD_COMPONENT_ARM_DISARM
ARMED_FLAG = mavlink2.MAV_MODE_FLAG_SAFETY_ARMED


class RejectedMessage(ValueError):
    """A decoded message is not usable; ``str()`` names the message and the field."""

    def __init__(self, message: str, field: str, value) -> None:
        super().__init__(f"{message}.{field}: {value!r} rejected")
        self.message, self.field, self.value = message, field, value


@dataclass(frozen=True)
class RateSetpoint:
    """SET_ATTITUDE_TARGET (type_mask 0x80): body rates FRD (rad/s) and thrust 0..1."""

    time_s: float
    rates_frd_rad_s: tuple[float, float, float]
    thrust: float


@dataclass(frozen=True)
class MotorSetpoint:
    """HIL_ACTUATOR_CONTROLS: four motor commands 0..1, PX4 quad-X order."""

    time_s: float
    controls: tuple[float, float, float, float]
    armed: bool
    lockstep: bool


def frd_from_flu(v):
    """Body FLU → FRD (and back: the map is its own inverse)."""
    return (v[0], -v[1], -v[2])


def ned_from_nwu(v):
    """World NWU (the paper's z-up frame here) → NED (its own inverse too)."""
    return (v[0], -v[1], -v[2])


_ZEROS_12 = (0.0,) * 12


#: µs. A time_usec above this (2⁵³ µs, 285 years: past any boot or Unix clock, and where a float
#: of seconds no longer holds the microsecond) is refused by :meth:`Codec.decode`.
TIME_USEC_MAX = 2**53


def _usec(t_s: float) -> int:
    """Seconds → a uint64 time_usec, clamped (an out-of-range time encodes; it never raises)."""
    return min(max(int(round(t_s * 1e6)), 0), 2**64 - 1)


def _check_time(name: str, time_usec: int) -> None:
    if not 0 <= time_usec <= TIME_USEC_MAX:
        raise RejectedMessage(name, "time_usec", time_usec)


def _int16(v: float) -> int:
    return max(-32768, min(32767, int(round(v))))


def _check(name: str, fields: dict, limits: dict | None = None) -> None:
    for field, value in fields.items():
        if isinstance(value, float) and not math.isfinite(value):
            raise RejectedMessage(name, field, value)
        if limits and field in limits:
            lo, hi = limits[field]
            if not lo <= value <= hi:
                raise RejectedMessage(name, field, value)


def _isa_altitude_m(pressure_pa: float) -> float:
    return 288.15 / 0.0065 * (1.0 - (pressure_pa / 101325.0) ** (1.0 / 5.25588))


def q_ned_frd_from_nwu_flu(q):
    """The body→world quaternion (w, x, y, z) re-expressed NED/FRD (and back: its own inverse)."""
    return (q[0], q[1], -q[2], -q[3])


class Codec:
    """Encode and decode the contract's messages with pymavlink's MAVLink 2 codec."""

    def __init__(self, system_id: int = 1, component_id: int = 1) -> None:
        self.mav = mavlink2.MAVLink(None, srcSystem=system_id, srcComponent=component_id)
        self.mav.robust_parsing = True

    # -- board side ---------------------------------------------------------------------
    def imu(self, s, baro=None) -> mavlink2.MAVLink_highres_imu_message:
        ax, ay, az = s.accel_frd_m_s2
        gx, gy, gz = s.gyro_frd_rad_s
        mx, my, mz = s.mag_frd_gauss
        p_hpa = baro.pressure_pa / 100.0 if baro else 0.0
        alt = baro.pressure_altitude_m if baro else 0.0
        temp = baro.temperature_c if baro else 0.0
        fields = HIGHRES_IMU_FIELDS if baro else 0x1FF
        return self.mav.highres_imu_encode(_usec(s.time_s), ax, ay, az, gx, gy, gz, mx, my, mz,
                                           p_hpa, 0.0, alt, temp, fields)  # fmt: skip

    @staticmethod
    def _fix_fields(s) -> tuple[int, ...]:
        """What HIL_GPS and GPS_RAW_INT share, in their order: time (µs), fix type, lat, lon (1e-7°),
        alt (mm), eph, epv (cm)."""
        return (_usec(s.time_s), int(s.fix_type), int(round(s.lat_deg * 1e7)), int(round(s.lon_deg * 1e7)),
                int(round(s.alt_m * 1000.0)), min(int(round(s.eph_m * 100)), 65535),
                min(int(round(s.epv_m * 100)), 65535))  # fmt: skip

    def gps(self, s) -> mavlink2.MAVLink_hil_gps_message:
        vn, ve, vd = s.vel_ned_m_s
        ground = math.hypot(vn, ve)
        cog = (math.degrees(math.atan2(ve, vn)) % 360.0) * 100.0 if ground > 0.05 else 65535
        return self.mav.hil_gps_encode(*self._fix_fields(s), min(int(round(ground * 100)), 65535),
                                       int(round(vn * 100)), int(round(ve * 100)), int(round(vd * 100)), int(cog),
                                       int(s.satellites))  # fmt: skip

    def gps_raw_int(self, s) -> mavlink2.MAVLink_gps_raw_int_message:
        """The fix as a flight stack's GPS sends it (GPS_RAW_INT): ground speed and course, no
        vertical velocity; the accuracies in the message's extension fields (mm, mm/s)."""
        vn, ve, _ = s.vel_ned_m_s
        ground = math.hypot(vn, ve)
        cog = (math.degrees(math.atan2(ve, vn)) % 360.0) * 100.0 if ground > 0.0 else 0.0
        return self.mav.gps_raw_int_encode(*self._fix_fields(s), min(int(round(ground * 100)), 65534),
                                           int(round(cog)) % 36000, int(s.satellites),
                                           alt_ellipsoid=int(round(s.alt_m * 1000.0)), h_acc=int(round(s.eph_m * 1000)),
                                           v_acc=int(round(s.epv_m * 1000)), vel_acc=0, hdg_acc=0, yaw=0)  # fmt: skip

    def mocap(self, s) -> mavlink2.MAVLink_att_pos_mocap_message:
        """A motion-capture fix as ATT_POS_MOCAP (time µs, attitude quaternion, NED position m; no
        covariance: its first element NaN, as the message defines)."""
        x, y, z = s.position_ned_m
        return self.mav.att_pos_mocap_encode(_usec(s.time_s), list(s.q_ned_frd_wxyz), x, y, z,
                                             [math.nan] + [0.0] * 20)  # fmt: skip

    def baro(self, s) -> mavlink2.MAVLink_scaled_pressure_message:
        return self.mav.scaled_pressure_encode(int(round(s.time_s * 1000)), s.pressure_pa / 100.0, 0.0,
                                               int(round(s.temperature_c * 100)))  # fmt: skip

    def hil_sensor(self, s, baro=None) -> mavlink2.MAVLink_hil_sensor_message:
        """PX4-simulator profile: one HIL_SENSOR per step, the baro group flagged only when fresh."""
        ax, ay, az = s.accel_frd_m_s2
        gx, gy, gz = s.gyro_frd_rad_s
        mx, my, mz = s.mag_frd_gauss
        fields = HIL_SENSOR_IMU | (HIL_SENSOR_BARO if baro else 0)
        p_hpa = baro.pressure_pa / 100.0 if baro else 0.0
        alt = baro.pressure_altitude_m if baro else 0.0
        temp = baro.temperature_c if baro else 0.0
        return self.mav.hil_sensor_encode(_usec(s.time_s), ax, ay, az, gx, gy, gz, mx, my, mz, p_hpa, 0.0, alt, temp,
                                          fields)  # fmt: skip

    def truth(self, time_s, q_ned_frd, rates_frd, lat_deg, lon_deg, alt_m, vel_ned, accel_ned):
        """HIL_STATE_QUATERNION: ground truth for evaluation and telemetry (never for the estimator)."""
        g = 9.80665
        return self.mav.hil_state_quaternion_encode(
            _usec(time_s), list(q_ned_frd), *rates_frd, int(round(lat_deg * 1e7)), int(round(lon_deg * 1e7)),
            int(round(alt_m * 1000)), *(_int16(v * 100) for v in vel_ned), 0, 0,
            *(_int16(a / g * 1000) for a in accel_ned),
        )  # fmt: skip

    def heartbeat(self, mav_type: int, armed: bool, autopilot: int = mavlink2.MAV_AUTOPILOT_INVALID,
                  status: int = mavlink2.MAV_STATE_ACTIVE):  # fmt: skip
        return self.mav.heartbeat_encode(mav_type, autopilot, ARMED_FLAG if armed else 0, 0, status)

    def arm(self, armed: bool, target_system: int = 1, target_component: int = 1, force: bool = False):
        """MAV_CMD_COMPONENT_ARM_DISARM; ``force``: param2 = 21196, a disarm the board takes in the air."""
        return self.mav.command_long_encode(target_system, target_component, ARM_DISARM, 0, 1.0 if armed else 0.0,
                                            21196.0 if force else 0.0, 0, 0, 0, 0, 0)  # fmt: skip

    def ack(self, command: int, result: int, target_system: int = 0, target_component: int = 0):
        return self.mav.command_ack_encode(command, result, 0, 0, target_system, target_component)

    # -- companion side -----------------------------------------------------------------
    def rates(self, sp: RateSetpoint, target_system: int = 1, target_component: int = 1):
        p, q, r = sp.rates_frd_rad_s
        return self.mav.set_attitude_target_encode(int(round(sp.time_s * 1000)) & 0xFFFFFFFF, target_system,
                                                   target_component, ATTITUDE_IGNORE, [1.0, 0.0, 0.0, 0.0],
                                                   p, q, r, sp.thrust)  # fmt: skip

    def motors(self, sp: MotorSetpoint):
        controls = list(sp.controls) + [0.0] * 12
        mode = mavlink2.MAV_MODE_FLAG_SAFETY_ARMED if sp.armed else 0
        flags = HIL_ACTUATOR_LOCKSTEP if sp.lockstep else 0
        return self.mav.hil_actuator_controls_encode(_usec(sp.time_s), controls, mode, flags)

    # The same two setpoints as flat values in wire order, for :mod:`firmware_link.fastwire` (the
    # link frames them without a pymavlink object; the bytes are pymavlink's, tested). They take
    # the setpoint's fields, not the setpoint: the cycle builds no object it would only unpack.
    @staticmethod
    def rates_flat(time_s: float, rates_frd_rad_s, thrust: float, target_system: int = 1,
                   target_component: int = 1) -> tuple:  # fmt: skip
        """:class:`RateSetpoint`'s fields → SET_ATTITUDE_TARGET's values in wire order."""
        p, q, r = rates_frd_rad_s
        return (int(round(time_s * 1000)) & 0xFFFFFFFF, 1.0, 0.0, 0.0, 0.0, p, q, r, thrust, target_system,
                target_component, ATTITUDE_IGNORE)  # fmt: skip

    @staticmethod
    def motors_flat(time_s: float, controls, armed: bool, lockstep: bool = True) -> tuple:
        """:class:`MotorSetpoint`'s fields → HIL_ACTUATOR_CONTROLS's values in wire order."""
        mode = mavlink2.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0
        flags = HIL_ACTUATOR_LOCKSTEP if lockstep else 0
        return (_usec(time_s), flags, *controls, *_ZEROS_12, mode)

    # -- bytes --------------------------------------------------------------------------
    def pack(self, msg) -> bytes:
        return msg.pack(self.mav)

    def parse(self, data: bytes) -> list:
        """Messages in a byte string (garbage and truncated frames are skipped by the parser)."""
        return self.mav.parse_buffer(data) or []

    # -- decoding with validation -------------------------------------------------------
    @staticmethod
    def decode(msg):
        """A typed sample or setpoint from a message of the contract; None for other messages.

        HIL_SENSOR gives a pair ``(ImuSample, BaroSample or None)``."""
        kind = msg.get_type()
        if kind == "HIGHRES_IMU":
            names = ("xacc", "yacc", "zacc", "xgyro", "ygyro", "zgyro", "xmag", "ymag", "zmag")
            f = {k: getattr(msg, k) for k in names}
            _check(kind, f)
            _check_time(kind, msg.time_usec)
            return ImuSample(msg.time_usec * 1e-6, (msg.xacc, msg.yacc, msg.zacc), (msg.xgyro, msg.ygyro, msg.zgyro),
                             (msg.xmag, msg.ymag, msg.zmag))  # fmt: skip
        if kind == "HIL_SENSOR":
            names = ("xacc", "yacc", "zacc", "xgyro", "ygyro", "zgyro", "xmag", "ymag", "zmag")
            f = {k: getattr(msg, k) for k in names}
            _check(kind, f)
            if msg.fields_updated & 0x3F != 0x3F:
                raise RejectedMessage(kind, "fields_updated", msg.fields_updated)
            _check_time(kind, msg.time_usec)
            t = msg.time_usec * 1e-6
            imu = ImuSample(t, (msg.xacc, msg.yacc, msg.zacc), (msg.xgyro, msg.ygyro, msg.zgyro),
                            (msg.xmag, msg.ymag, msg.zmag))  # fmt: skip
            if msg.fields_updated & HIL_SENSOR_BARO != HIL_SENSOR_BARO:
                return imu, None
            _check(kind, {"abs_pressure": msg.abs_pressure, "temperature": msg.temperature},
                   {"abs_pressure": (10.0, 1200.0)})  # fmt: skip
            p = msg.abs_pressure * 100.0
            return imu, BaroSample(t, p, msg.temperature, _isa_altitude_m(p))
        if kind == "HIL_GPS":
            _check(kind, {"lat": msg.lat, "lon": msg.lon},
                   {"lat": (-900_000_000, 900_000_000), "lon": (-1_800_000_000, 1_800_000_000)})  # fmt: skip
            _check_time(kind, msg.time_usec)
            return GpsSample(msg.time_usec * 1e-6, msg.lat * 1e-7, msg.lon * 1e-7, msg.alt * 1e-3,
                             (msg.vn * 0.01, msg.ve * 0.01, msg.vd * 0.01), msg.fix_type, msg.satellites_visible,
                             msg.eph * 0.01, msg.epv * 0.01)  # fmt: skip
        if kind == "GPS_RAW_INT":
            _check(kind, {"lat": msg.lat, "lon": msg.lon},
                   {"lat": (-900_000_000, 900_000_000), "lon": (-1_800_000_000, 1_800_000_000)})  # fmt: skip
            _check_time(kind, msg.time_usec)
            known = msg.vel != 65535 and msg.cog != 65535  # UINT16_MAX: unknown
            speed, course = (msg.vel * 0.01, math.radians(msg.cog * 0.01)) if known else (0.0, 0.0)
            h_acc, v_acc = getattr(msg, "h_acc", 0), getattr(msg, "v_acc", 0)  # mm (MAVLink 2 extensions)
            return GpsSample(msg.time_usec * 1e-6, msg.lat * 1e-7, msg.lon * 1e-7, msg.alt * 1e-3,
                             (speed * math.cos(course), speed * math.sin(course), 0.0), msg.fix_type,
                             msg.satellites_visible, h_acc * 1e-3 if h_acc else msg.eph * 0.01,
                             v_acc * 1e-3 if v_acc else msg.epv * 0.01, velocity_axes=2 if known else 0)  # fmt: skip
        if kind in ("ATT_POS_MOCAP", "VISION_POSITION_ESTIMATE"):
            _check(kind, {"x": msg.x, "y": msg.y, "z": msg.z})
            _check_time(kind, msg.time_usec if kind == "ATT_POS_MOCAP" else msg.usec)
            if kind == "ATT_POS_MOCAP":
                q = tuple(msg.q)
                _check(kind, {f"q[{i}]": v for i, v in enumerate(q)})
                norm = math.sqrt(sum(v * v for v in q))
                if not 0.9 < norm < 1.1:
                    raise RejectedMessage(kind, "q", q)
                q = tuple(v / norm for v in q)
                t = msg.time_usec * 1e-6
            else:
                _check(kind, {"roll": msg.roll, "pitch": msg.pitch, "yaw": msg.yaw})
                q = quaternion_from_euler(msg.roll, msg.pitch, msg.yaw)  # (the angles' own frames: NED/FRD)
                t = msg.usec * 1e-6
            return MocapSample(t, (msg.x, msg.y, msg.z), q)
        if kind == "SCALED_PRESSURE":
            _check(kind, {"press_abs": msg.press_abs}, {"press_abs": (10.0, 1200.0)})
            p = msg.press_abs * 100.0
            return BaroSample(msg.time_boot_ms * 1e-3, p, msg.temperature * 0.01, _isa_altitude_m(p))
        if kind == "ATTITUDE_QUATERNION":
            names = ("q1", "q2", "q3", "q4", "rollspeed", "pitchspeed", "yawspeed")
            _check(kind, {k: getattr(msg, k) for k in names})
            q = (msg.q1, msg.q2, msg.q3, msg.q4)
            norm = math.sqrt(sum(v * v for v in q))
            if not 0.9 < norm < 1.1:  # a quaternion, not a corrupt or uninitialised one
                raise RejectedMessage(kind, "q", q)
            return AttitudeSample(msg.time_boot_ms * 1e-3, tuple(v / norm for v in q),
                                  (msg.rollspeed, msg.pitchspeed, msg.yawspeed))  # fmt: skip
        if kind == "LOCAL_POSITION_NED":
            names = ("x", "y", "z", "vx", "vy", "vz")
            _check(kind, {k: getattr(msg, k) for k in names})
            return LocalPositionSample(msg.time_boot_ms * 1e-3, (msg.x, msg.y, msg.z), (msg.vx, msg.vy, msg.vz))
        if kind == "SET_ATTITUDE_TARGET":
            f = {"body_roll_rate": msg.body_roll_rate, "body_pitch_rate": msg.body_pitch_rate,
                 "body_yaw_rate": msg.body_yaw_rate, "thrust": msg.thrust}  # fmt: skip
            _check(kind, f, {"thrust": (0.0, 1.0)})
            if not msg.type_mask & ATTITUDE_IGNORE:
                raise RejectedMessage(kind, "type_mask", msg.type_mask)
            return RateSetpoint(msg.time_boot_ms * 1e-3, (msg.body_roll_rate, msg.body_pitch_rate, msg.body_yaw_rate),
                                msg.thrust)  # fmt: skip
        if kind == "HIL_ACTUATOR_CONTROLS":
            c = tuple(msg.controls[:4])
            _check(kind, {f"controls[{i}]": v for i, v in enumerate(c)},
                   {f"controls[{i}]": (0.0, 1.0) for i in range(4)})  # fmt: skip
            _check_time(kind, msg.time_usec)
            return MotorSetpoint(msg.time_usec * 1e-6, c, bool(msg.mode & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED),
                                 bool(msg.flags & HIL_ACTUATOR_LOCKSTEP))  # fmt: skip
        return None
