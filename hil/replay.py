"""``ftfosmc replay FILE.tlog``: the Rerun recording of a flight, rebuilt from its tlog alone.

The tlog holds every message of the link in both directions (MAVProxy's format; read here
with pymavlink's ``mavutil``, the tool everyone else uses). Replay:

* logs the board's sensor messages (``sensors/imu/*`` FRD, ``sensors/gps/*``,
  ``sensors/baro/*``), the companion's setpoints (``setpoints/*``) and, when present, the
  ground truth of HIL_STATE_QUATERNION (``position/*/truth``, ``attitude/*/truth``, NWU/FLU);
* runs the same companion — estimator, cascade and the flight logic — over the received
  messages in their recorded order, with the configuration in the tlog's ``.meta.json``
  (or the command line's), and logs its cycles exactly as the live recording did
  (references, estimates, Γ, rotor commands, σ, errors). The companion is deterministic
  in its inputs, so these series equal the live ones; the setpoints it computes are
  checked against the ones the tlog says were sent (``setpoint_mismatches``).

Loop timing (``loop/*``) is wall-clock and is not rebuilt; it is in the live recording.
"""

from __future__ import annotations

import json
import math
from collections import Counter
from pathlib import Path

import numpy as np
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink2

from firmware_link import fastwire
from firmware_link.codec import Codec, q_ned_frd_from_nwu_flu
from firmware_link.companion import COMPANION_COMPONENT
from firmware_link.files import ConfigError
from firmware_link.gcs import LOG_COMPONENT
from firmware_link.link import LinkStats
from hil.scenario_file import load_scenario
from hil.telemetry import Telemetry, TelemetryConfig, attach, write_truth
from sim.plant import euler_from_quaternion


class ReplayLink:
    """Stands in for :class:`firmware_link.link.Link`: what the companion sends is kept."""

    tlog = signer = None
    spin_s = 0.0

    def __init__(self) -> None:
        self.codec = Codec(1, COMPANION_COMPONENT)
        self.stats = LinkStats()
        self.sent: list = []

    def send(self, msg) -> None:
        self.stats.sent[msg.get_type()] += 1
        self.sent.append(msg)

    def send_hot(self, name: str, flat) -> None:
        """What :meth:`firmware_link.link.Link.send_hot` would send, as the pymavlink message."""
        lay = fastwire.V2[name]
        cls = mavlink2.mavlink_map[lay.msg_id]
        fields = lay.group(list(flat))
        self.send(cls(*(fields[n] for n in cls.fieldnames)))

    def reject(self, what: str) -> None:
        self.stats.rejected[what] += 1

    def close(self) -> None:
        pass


def read_tlog(path) -> list:
    """Every message of a tlog, in order, each with its ``_timestamp`` (s)."""
    log = mavutil.mavlink_connection(str(path), dialect="common", robust_parsing=True)
    msgs = []
    while (m := log.recv_match()) is not None:
        if m.get_type() != "BAD_DATA":
            msgs.append(m)
    log.close()
    return msgs


SETPOINTS = ("SET_ATTITUDE_TARGET", "HIL_ACTUATOR_CONTROLS")


def _setpoint_values(m) -> tuple:
    if m.get_type() == "HIL_ACTUATOR_CONTROLS":
        return tuple(m.controls[:4])
    return (m.body_roll_rate, m.body_pitch_rate, m.body_yaw_rate, m.thrust)


def replay(tlog, rrd: str, overrides: dict | None = None) -> dict:
    msgs = read_tlog(tlog)
    if not msgs:
        raise ConfigError(f"replay: {tlog} holds no MAVLink frames (is it a tlog?)")
    meta_path = Path(str(tlog) + ".meta.json")
    meta = json.loads(meta_path.read_text()) if meta_path.exists() else {}
    meta.update({k: v for k, v in (overrides or {}).items() if v is not None})
    tel = Telemetry(TelemetryConfig(rrd=rrd, name=f"replay {Path(tlog).name}"))
    imu, gps, baro, truth = [], [], [], []
    logged_sp, logged_sp_t = [], []
    companion = None
    if meta.get("scenario"):
        from hil.session import FlightOptions, build_companion

        scenario = load_scenario(meta["scenario"], model=meta.get("model"), duration_s=meta.get("duration_s"))
        if meta.get("rate_hz"):
            scenario.plant.rate_hz = meta["rate_hz"]
        link = ReplayLink()
        companion = build_companion(link, scenario, FlightOptions(
            profile=meta.get("profile", "board"), mode=meta.get("mode", "motors"),
            law=meta.get("controller", "ftfosmc"), r=meta.get("r"), lockstep=meta.get("lockstep", True)))
        attach(companion, tel)
    received = Counter()
    home: list = []  # the first truth fix: the local origin
    for m in msgs:
        kind = m.get_type()
        if m.get_srcComponent() == LOG_COMPONENT:
            continue  # the companion's copy of what it told a ground station: not the board's
        if m.get_srcComponent() == COMPANION_COMPONENT:
            if kind in SETPOINTS:
                logged_sp.append(_setpoint_values(m))
                logged_sp_t.append(m.time_usec * 1e-6 if kind == "HIL_ACTUATOR_CONTROLS" else m.time_boot_ms * 1e-3)
            continue
        received[kind] += 1
        if kind in ("HIGHRES_IMU", "HIL_SENSOR"):
            imu.append((m.time_usec * 1e-6, m.xacc, m.yacc, m.zacc, m.xgyro, m.ygyro, m.zgyro))
        elif kind == "HIL_GPS":
            gps.append((m.time_usec * 1e-6, m.lat * 1e-7, m.lon * 1e-7, m.alt * 1e-3, m.vn * 0.01, m.ve * 0.01,
                        m.vd * 0.01, m.satellites_visible))  # fmt: skip
        elif kind == "SCALED_PRESSURE":
            baro.append((m.time_boot_ms * 1e-3, m.press_abs * 100.0, m.temperature * 0.01))
        elif kind == "HIL_STATE_QUATERNION":
            truth.append(_truth_row(m, home))
        if companion is not None:
            companion.handle(m, m._timestamp)
    if imu:
        tel.series("sensors/imu", ("accel_x", "accel_y", "accel_z", "gyro_x", "gyro_y", "gyro_z"), imu)
    if gps:
        tel.series("sensors/gps", ("lat_deg", "lon_deg", "alt_m", "vn_m_s", "ve_m_s", "vd_m_s", "satellites"), gps)
    if baro:
        tel.series("sensors/baro", ("pressure_pa", "temperature_c"), baro)
    if logged_sp:
        names = ("c1", "c2", "c3", "c4") if len(logged_sp[0]) == 4 and meta.get("mode") != "rates" else \
            ("roll_rate", "pitch_rate", "yaw_rate", "thrust")  # fmt: skip
        tel.series("setpoints", names, [(t, *v) for t, v in zip(logged_sp_t, logged_sp)])
    write_truth(tel, truth)
    mismatches = None
    if companion is not None:
        replayed = [_setpoint_values(m) for m in companion.link.sent if m.get_type() in SETPOINTS]
        n = min(len(replayed), len(logged_sp))
        a = np.array(replayed[:n], dtype=np.float32)
        b = np.array(logged_sp[:n], dtype=np.float32)
        mismatches = int(np.sum(np.any(a != b, axis=1))) + abs(len(replayed) - len(logged_sp)) if n else None
    tel.close()
    return {
        "tlog": str(tlog),
        "rrd": rrd,
        "messages": len(msgs),
        "received": dict(received),
        "setpoints_logged": len(logged_sp),
        "cycles_replayed": len(companion.rows) if companion else 0,
        "setpoint_mismatches": mismatches,
        "truth_samples": len(truth),
        "telemetry": tel.report(),
    }


def _truth_row(m, home: list) -> tuple:
    """HIL_STATE_QUATERNION (NED/FRD, lat/lon) → a TRUTH row (NWU/FLU, metres from the first fix)."""
    q = q_ned_frd_from_nwu_flu(tuple(m.attitude_quaternion))
    roll, pitch, yaw = euler_from_quaternion(q)
    lat, lon = m.lat * 1e-7, m.lon * 1e-7
    if not home:
        home.append((lat, lon, m.alt * 1e-3))
    lat0, lon0, alt0 = home[0]
    r = 6_378_137.0
    north = math.radians(lat - lat0) * r
    east = math.radians(lon - lon0) * r * math.cos(math.radians(lat0))
    return (m.time_usec * 1e-6, north, -east, m.alt * 1e-3 - alt0, roll, pitch, yaw, m.vx * 0.01, -m.vy * 0.01,
            -m.vz * 0.01, *q, *(math.nan,) * 6)  # fmt: skip
