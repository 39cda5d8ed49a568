"""What the ground station is told, unasked: the vehicle's streams and its modes (the custom modes of
its HEARTBEAT), timed on the flight's clock — a part of :class:`firmware_link.gcs.GroundStation`."""

from __future__ import annotations

import math

from pymavlink.dialects.v20 import common as mavlink2

from firmware_link.link_phases import LinkPhase

M = mavlink2
#: The custom modes. Numbered as ArduCopter numbers its nearest mode, so that the tools that name a
#: quadrotor's custom modes by ArduCopter's table (pymavlink's ``mode_string_v10``: MAVProxy,
#: ``mavflightmodes``) name these sensibly and MAVProxy's ``mode LOITER`` commands a hold; the
#: failsafe has no ArduCopter counterpart (shown as ``Mode(30)``).
CUSTOM_MODES = {"idle": 0, "takeoff": 4, "mission": 3, "hold": 5, "return": 6, "land": 9, "failsafe": 30}
MODE_NAMES = {v: k for k, v in CUSTOM_MODES.items()}
PHASE_MODES = {"wait_estimate": "idle", "arming": "idle", "spool_up": "takeoff", "takeoff": "takeoff",
               "mission": "mission", "hold": "hold", "return": "return", "landing": "land", "landed": "idle",
               "disarmed": "idle", "recover": "failsafe"}  # fmt: skip
#: Hz of the flight's clock. Sized for a 57 600 baud radio with margin (the README's budget table).
DEFAULT_RATES_HZ = {"HEARTBEAT": 1.0, "SYS_STATUS": 1.0, "EXTENDED_SYS_STATE": 1.0, "ATTITUDE": 10.0,
                    "LOCAL_POSITION_NED": 5.0, "GLOBAL_POSITION_INT": 5.0, "GPS_RAW_INT": 10.0, "VFR_HUD": 2.0,
                    "ESTIMATOR_STATUS": 1.0, "DEBUG_VECT": 4.0, "NAMED_VALUE_FLOAT": 3.0}  # fmt: skip
#: Messages a ground station may ask for (REQUEST_MESSAGE, SET_MESSAGE_INTERVAL).
STREAMABLE = set(DEFAULT_RATES_HZ) | {"AUTOPILOT_VERSION", "HOME_POSITION"}
MAX_RATE_HZ = 50.0
MAX_OUT_PER_CYCLE = 2  # frames of the streams a cycle (a burst of them would sit in one cycle's idle time)
SENSORS = (M.MAV_SYS_STATUS_SENSOR_3D_GYRO | M.MAV_SYS_STATUS_SENSOR_3D_ACCEL | M.MAV_SYS_STATUS_SENSOR_3D_MAG
           | M.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE | M.MAV_SYS_STATUS_SENSOR_GPS
           | M.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION | M.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
           | M.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL | M.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
           | M.MAV_SYS_STATUS_AHRS)  # fmt: skip
COUNTERS = ("LNK_LOST", "LNK_BAD", "LNK_REJECT")
LANDED_STATES = {"landing": M.MAV_LANDED_STATE_LANDING, "mission": M.MAV_LANDED_STATE_IN_AIR,
                 "hold": M.MAV_LANDED_STATE_IN_AIR, "return": M.MAV_LANDED_STATE_IN_AIR,
                 "recover": M.MAV_LANDED_STATE_IN_AIR}  # fmt: skip  # NAMED_VALUE_FLOAT: the board link's loss counters


def mode_of(director) -> str:
    mode = PHASE_MODES.get(director.phase, "idle")
    if mode == "land" and director.failure is not None:
        return "failsafe"
    return mode




class Streams:
    """The ground station's streams (:class:`firmware_link.gcs.GroundStation` is one): each message
    at its rate on the flight's clock, a change of mode or landed state at once, at most
    MAX_OUT_PER_CYCLE frames a cycle."""

    # -- streams ---------------------------------------------------------------------------
    def _stream(self, t: float, comp, state) -> None:
        sent = 0
        # A change of mode or of the landed state goes at once (a take-off's or a return's can be
        # shorter than the stream's period).
        if self.rates_hz.get("HEARTBEAT", 0.0) > 0.0 and mode_of(comp.core.director) != self._mode_sent:
            self._msg_heartbeat(t, comp, state)
            sent += 1
        if self.rates_hz.get("EXTENDED_SYS_STATE", 0.0) > 0.0 and self.landed_state(comp) != self._landed_sent:
            self._msg_extended_sys_state(t, comp, state)
            sent += 1
        for name, hz in self.rates_hz.items():
            if sent >= MAX_OUT_PER_CYCLE:
                break
            if hz <= 0.0:
                continue
            due = self._next.get(name, 0.0)
            if t < due:
                continue
            if name == "GPS_RAW_INT" and comp.gps_fixes == self._gps_seen:
                continue  # as received: a new fix, at most at the rate
            nxt = due + 1.0 / hz  # on the rate's grid; after a gap (a new rate), from now
            self._next[name] = nxt if nxt > t else t + 1.0 / hz
            self._send_named(name, t, comp, state)
            sent += 1

    def _send_named(self, name: str, t: float, comp, state) -> None:
        getattr(self, f"_msg_{name.lower()}")(t, comp, state)

    def _geo(self, comp, state):
        """(lat deg, lon deg, alt MSL m, the home's alt m) of the estimate, or None before a home."""
        home = comp.core.est.home
        if home is None:
            return None
        lat0, lon0, alt0, r_m, r_e = home
        x, y, z = state.position_m  # north, west, up
        return lat0 + math.degrees(x / r_m), lon0 - math.degrees(y / r_e), alt0 + z, alt0

    def _msg_heartbeat(self, t: float, comp, state) -> None:
        d = comp.core.director
        armed = self.airborne(comp)
        mode = self._mode_sent = mode_of(d)
        base = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (M.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0)
        if mode in ("mission", "return", "takeoff", "land"):
            base |= M.MAV_MODE_FLAG_AUTO_ENABLED
        if mode != "idle":
            base |= M.MAV_MODE_FLAG_STABILIZE_ENABLED | M.MAV_MODE_FLAG_GUIDED_ENABLED
        if mode == "failsafe" or d.failure is not None and armed:
            status = M.MAV_STATE_CRITICAL
        elif armed:
            status = M.MAV_STATE_ACTIVE
        elif comp.phase is LinkPhase.DONE:
            status = M.MAV_STATE_POWEROFF
        else:
            status = M.MAV_STATE_STANDBY
        self._send(self.mav.heartbeat_encode(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_GENERIC, base,
                                             CUSTOM_MODES[mode], status))  # fmt: skip

    def _msg_sys_status(self, t: float, comp, state) -> None:
        h = comp.core.est.health
        healthy = SENSORS
        if not h.gps_fresh:
            healthy &= ~M.MAV_SYS_STATUS_SENSOR_GPS
        if not h.baro_fresh:
            healthy &= ~M.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
        if not h.imu_fresh:
            healthy &= ~(M.MAV_SYS_STATUS_SENSOR_3D_GYRO | M.MAV_SYS_STATUS_SENSOR_3D_ACCEL)
        if h.diverged or not h.attitude_initialised:
            healthy &= ~M.MAV_SYS_STATUS_AHRS
        load = min(int(1000 * comp.last_busy_s * comp.rate_hz), 1000)
        st = comp.link.stats
        lost, got = st.lost, sum(st.received.values())
        drop = int(10000 * lost / (lost + got)) if lost + got else 0
        self._send(self.mav.sys_status_encode(SENSORS, SENSORS, healthy, load, 65535, -1, -1, drop, st.malformed,
                                              0, 0, 0, 0))  # fmt: skip

    @staticmethod
    def landed_state(comp) -> int:
        d = comp.core.director
        if d.phase == "takeoff":
            return M.MAV_LANDED_STATE_IN_AIR if d.liftoff_s is not None else M.MAV_LANDED_STATE_TAKEOFF
        return LANDED_STATES.get(d.phase, M.MAV_LANDED_STATE_ON_GROUND)

    def _msg_extended_sys_state(self, t: float, comp, state) -> None:
        self._landed_sent = self.landed_state(comp)
        self._send(self.mav.extended_sys_state_encode(M.MAV_VTOL_STATE_UNDEFINED, self._landed_sent))

    @staticmethod
    def _boot_ms(t: float) -> int:
        return int(max(t, 0.0) * 1000) & 0xFFFFFFFF

    def _msg_attitude(self, t: float, comp, state) -> None:
        r, p, y = state.euler_rad  # FLU/NWU → FRD/NED: pitch and yaw change sign
        wx, wy, wz = state.body_rate_rad_s
        self._send(self.mav.attitude_encode(self._boot_ms(t), r, -p, _wrap(-y), wx, -wy, -wz))

    def _msg_local_position_ned(self, t: float, comp, state) -> None:
        x, y, z = state.position_m
        vx, vy, vz = state.velocity_m_s
        self._send(self.mav.local_position_ned_encode(self._boot_ms(t), x, -y, -z, vx, -vy, -vz))

    def _msg_global_position_int(self, t: float, comp, state) -> None:
        g = self._geo(comp, state)
        if g is None:
            return
        lat, lon, alt, alt0 = g
        vx, vy, vz = state.velocity_m_s
        hdg = int(round(math.degrees(_wrap(-state.euler_rad[2])) % 360.0 * 100)) % 36000
        self._send(self.mav.global_position_int_encode(self._boot_ms(t), int(round(lat * 1e7)), int(round(lon * 1e7)),
                                                       int(round(alt * 1000)), int(round((alt - alt0) * 1000)),
                                                       _cm(vx), _cm(-vy), _cm(-vz), hdg))  # fmt: skip

    def _msg_home_position(self, t: float, comp, state) -> None:
        home = comp.core.est.home
        if home is None:
            return
        lat0, lon0, alt0 = home[:3]
        self._send(self.mav.home_position_encode(int(round(lat0 * 1e7)), int(round(lon0 * 1e7)),
                                                 int(round(alt0 * 1000)), 0.0, 0.0, 0.0, [1.0, 0.0, 0.0, 0.0],
                                                 0.0, 0.0, 0.0))  # fmt: skip

    def _msg_gps_raw_int(self, t: float, comp, state) -> None:
        g = comp.last_gps_msg
        if g is None:
            return
        self._gps_seen = comp.gps_fixes
        if g.get_type() == "GPS_RAW_INT":  # the board's own GPS_RAW_INT: passed on as it came
            self._send(self.mav.gps_raw_int_encode(g.time_usec, g.fix_type, g.lat, g.lon, g.alt, g.eph, g.epv, g.vel,
                                                   g.cog, g.satellites_visible))  # fmt: skip
            return
        vn, ve = g.vn / 100.0, g.ve / 100.0
        vel = int(round(math.hypot(vn, ve) * 100))
        self._send(self.mav.gps_raw_int_encode(g.time_usec, g.fix_type, g.lat, g.lon, g.alt, g.eph, g.epv,
                                               min(vel, 65534), g.cog, g.satellites_visible))  # fmt: skip

    def _msg_vfr_hud(self, t: float, comp, state) -> None:
        g = self._geo(comp, state)
        vx, vy, vz = state.velocity_m_s
        speed = math.hypot(vx, vy)
        heading = int(round(math.degrees(_wrap(-state.euler_rad[2])))) % 360
        out = comp.last_output
        thrust = out.thrust_n / (4.0 * comp.core.cascade.model.thrust_max_n) if out is not None else 0.0
        self._send(self.mav.vfr_hud_encode(speed, speed, heading, int(round(100 * min(max(thrust, 0.0), 1.0))),
                                           g[2] if g else state.position_m[2], vz))  # fmt: skip

    def _msg_estimator_status(self, t: float, comp, state) -> None:
        est = comp.core.est
        h = est.health
        flags = 0
        if h.attitude_initialised and not h.diverged:
            flags |= M.ESTIMATOR_ATTITUDE | M.ESTIMATOR_VELOCITY_VERT | M.ESTIMATOR_POS_VERT_ABS
        if est.ready():
            flags |= (M.ESTIMATOR_VELOCITY_HORIZ | M.ESTIMATOR_POS_HORIZ_REL | M.ESTIMATOR_POS_HORIZ_ABS
                      | M.ESTIMATOR_PRED_POS_HORIZ_REL | M.ESTIMATOR_PRED_POS_HORIZ_ABS)  # fmt: skip
        if not h.gps_fresh:
            flags |= M.ESTIMATOR_GPS_GLITCH
        sig = est.position_sigma_m()
        self._send(self.mav.estimator_status_encode(int(max(t, 0.0) * 1e6), flags, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
                                                    math.hypot(sig[0], sig[1]), sig[2]))  # fmt: skip

    def _msg_debug_vect(self, t: float, comp, state) -> None:
        """The sliding variables, position loop's and attitude loop's in turn (one frame a call)."""
        if comp.last_output is None:
            return
        s = comp.last_output.sliding
        k = self._turn["DEBUG_VECT"] = (self._turn.get("DEBUG_VECT", -1) + 1) % 2
        name, values = (b"SIGMA_POS", s[:3]) if k == 0 else (b"SIGMA_ATT", s[3:6])
        self._send(self.mav.debug_vect_encode(name, int(max(t, 0.0) * 1e6), *(float(v) for v in values)))

    def _msg_named_value_float(self, t: float, comp, state) -> None:
        """The board link's loss counters, one a call in turn."""
        st = comp.link.stats
        k = self._turn["NAMED_VALUE_FLOAT"] = (self._turn.get("NAMED_VALUE_FLOAT", -1) + 1) % len(COUNTERS)
        value = (st.lost, st.malformed, sum(st.rejected.values()))[k]
        self._send(self.mav.named_value_float_encode(self._boot_ms(t), COUNTERS[k].encode(), float(value)))

    def _msg_autopilot_version(self, t: float, comp, state) -> None:
        caps = (M.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | M.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
                | M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST | M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT)  # fmt: skip
        parts = [int(x) if x.isdigit() else 0 for x in (self.version.split(".") + ["0", "0"])[:3]]
        sw = (parts[0] << 24) | (parts[1] << 16) | (parts[2] << 8) | 0xFF  # FIRMWARE_VERSION_TYPE_OFFICIAL
        self._send(self.mav.autopilot_version_encode(caps, sw, 0, 0, 0, b"\0" * 8, b"\0" * 8, b"\0" * 8, 0, 0, 1))



def _wrap(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def _cm(v: float) -> int:
    return max(min(int(round(v * 100)), 32767), -32768)
