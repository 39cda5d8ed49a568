"""The ground-station link (issue 17): the parameter table, a gain retuned between two cycles, and
the vehicle seen, tuned and commanded over a real link — a 57 600 baud pty pair (a serial radio) and
MAVProxy over UDP — during lockstep SITL flights; then the tlog read by pymavlink's log tools."""

from __future__ import annotations

import dataclasses
import json
import math
import os
import select
import shutil
import subprocess
import sys
import threading
import time
import tty

import numpy as np
import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as M

from controller.config import ControllerConfig
from controller.estimator import EstimatorConfig
from controller.flight import FailsafeConfig
from controller.laws import BsmcGains, FosmcGains, FtfosmcGains
from firmware_link.params import NAME_MAX, ParamError, ParamTable


def _table() -> ParamTable:
    return ParamTable(ControllerConfig(), FailsafeConfig(), EstimatorConfig())


def test_every_parameter_has_a_short_unique_name_and_every_controller_number_is_one():
    table = _table()
    names = [p.name for p in table.params]
    assert len(set(names)) == len(names) and max(map(len, names)) <= NAME_MAX == 16
    assert names == sorted(names)  # the protocol's index order
    paths = {p.path for p in table.params}
    cfg = ControllerConfig()
    for f in dataclasses.fields(cfg):
        v = getattr(cfg, f.name)
        if dataclasses.is_dataclass(v):
            assert {f"{f.name}.{g.name}" for g in dataclasses.fields(v)} <= paths, f.name
        elif isinstance(v, (int, float)):
            assert f.name in paths
    assert table.value(table.by_name["FT_DELTA2"]) == 16.3 and table.value(table.by_name["FT_R"]) == 0.68
    assert math.isnan(table.value(table.by_name["FT_SIG_CLIP"]))  # none: the crossover (laws.py)
    assert table.value(table.by_name["FS_GPS_TMO"]) == 1.0 and table.value(table.by_name["CTL_MEAS_ACC"]) == 0.0
    assert table.value(table.by_name["EKF_GPS_V_SD"]) == EstimatorConfig().gps_pos_sigma_m[1]


def test_a_set_is_checked_as_the_controller_file_is_and_by_when_it_may_change():
    table = _table()
    cfg, _ = table.with_value("FT_DELTA2", 18.0, airborne=True)
    assert cfg.ftfosmc.delta2 == 18.0 and cfg.ftfosmc.delta1 == 0.21 and table.controller.ftfosmc.delta2 == 16.3
    with pytest.raises(ParamError, match=r"^FT_DELTA1: must be >= 0.0, got -1.0$"):
        table.with_value("FT_DELTA1", -1.0, airborne=False)
    with pytest.raises(ParamError, match=r"^FT_R: not in the air \(a fractional order"):
        table.with_value("FT_R", 0.5, airborne=True)
    assert table.with_value("FT_R", 0.5, airborne=False)[0].ftfosmc.r == 0.5
    with pytest.raises(ParamError, match=r"^FT_R: must be < 1.0, got 1.5"):
        table.with_value("FT_R", 1.5, airborne=False)
    with pytest.raises(ParamError, match="LIM_HOR_SPD: not in the air"):
        table.with_value("LIM_HOR_SPD", 3.0, airborne=True)
    with pytest.raises(ParamError, match="EKF_BARO_SD: read only"):
        table.with_value("EKF_BARO_SD", 0.2, airborne=False)
    with pytest.raises(ParamError, match="CTL_MEAS_ACC: 0 or 1, got 2"):
        table.with_value("CTL_MEAS_ACC", 2.0, airborne=False)
    with pytest.raises(ParamError, match="NOPE: no such parameter"):
        table.with_value("NOPE", 1.0, airborne=False)
    with pytest.raises(ParamError, match="FT_GAMMA: must be finite"):
        table.with_value("FT_GAMMA", math.inf, airborne=True)
    assert table.with_value("FT_SIG_CLIP", 3.0, airborne=False)[0].ftfosmc.sigma_clip == 3.0
    assert table.with_value("FT_SIG_CLIP", math.nan, airborne=False)[0].ftfosmc.sigma_clip is None
    assert table.with_value("FS_GPS_TMO", 2.5, airborne=False)[1].gps_timeout_s == 2.5


NEW_GAINS = {"ftfosmc": dataclasses.replace(FtfosmcGains(), delta2=19.0, gamma=9.0, p1=3.5),
             "fosmc": dataclasses.replace(FosmcGains(), k=5.0, eta=1.0),
             "bsmc": dataclasses.replace(BsmcGains(), c1=5.0, k=7.0)}  # fmt: skip


@pytest.mark.parametrize("law", ["ftfosmc", "fosmc", "bsmc"])
def test_a_cascade_retuned_between_two_steps_flies_on_with_its_memory_and_the_new_gains(law):
    """Retuned after 400 steps: the compiled cascade's parameters are those of one built with the
    new gains, and it goes on within 1e-9 of the Python cascade retuned the same way (same memories,
    same gains); before the retune both are the never-retuned twin's, after it they are not. A new
    fractional order is refused and changes nothing."""
    from controller.cascade import CascadeController, StateEstimate
    from controller.model import vehicle_model_from_sim
    from controller.reference import ReferenceSample
    from sim.vehicle import load_vehicle

    model = vehicle_model_from_sim(load_vehicle("paper"))
    ref_c, fast_c, twin = (CascadeController(model, law, 1e-3, kernel=k) for k in ("python", "numba", "numba"))
    fresh = CascadeController(model, law, 1e-3, position_gains=NEW_GAINS[law], kernel="numba")
    rng = np.random.default_rng(5)
    for k in range(800):
        s = 0.002 * k
        state = StateEstimate((0.1 * math.sin(s), 0.05, 1.0 + 0.02 * rng.normal()), (0.01, 0.0, 0.0),
                              tuple(rng.normal(size=3) * 0.02), tuple(rng.normal(size=3) * 0.05))  # fmt: skip
        ref = ReferenceSample((0.0, 0.0, 1.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0)
        if k == 400:
            kst = fast_c._kst.copy()
            for c in (ref_c, fast_c):
                c.retune(NEW_GAINS[law])
            assert np.array_equal(fast_c._kp, fresh._kp)  # the new gains, scaled as at construction
            assert np.array_equal(fast_c._kst, kst)  # the memories untouched
        a, b, c = ref_c.step(state, ref), fast_c.step(state, ref), twin.step(state, ref)
        for name in ("thrust_n", "moments_nm", "sliding"):
            x, y = np.asarray(getattr(a, name), float), np.asarray(getattr(b, name), float)
            assert np.max(np.abs(x - y) / np.maximum(1.0, np.abs(x))) < 1e-9, (k, name)
        def flat(o):
            return np.concatenate([np.atleast_1d(np.asarray(getattr(o, n), float))
                                   for n in ("thrust_n", "moments_nm", "sliding", "virtual_accel")])  # fmt: skip

        assert np.array_equal(flat(b), flat(c)) == (k < 400), k
    if law != "bsmc":
        order = "r" if law == "ftfosmc" else "alpha"
        kp = fast_c._kp.copy()
        with pytest.raises(ValueError, match=f"gains.{order}: the fractional order cannot change in flight"):
            fast_c.retune(dataclasses.replace(NEW_GAINS[law], **{order: 0.5}))
        assert np.array_equal(fast_c._kp, kp)  # nothing changed


def _sitl(args: list[str], out, key=None) -> subprocess.Popen:
    sign = ["--key", str(key)] if key else ["--unsigned"]
    return subprocess.Popen([sys.executable, "-m", "hil.cli", "sitl", "--rate", "250", *sign, "--no-rrd",
                             "--out", str(out), *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=dict(os.environ, PYTHONUNBUFFERED="1"))  # fmt: skip


@pytest.mark.flight
def test_a_signed_serial_radio_at_57600_baud_carries_the_streams_and_the_commands_fly(tmp_path):
    """``sitl --key K --gcs /dev/pts/N,57600`` (a pty pair: a real serial port; the ground-station
    link signed with the board link's key), a ground station with the key on its other end,
    paper-1's square at 250 Hz, lockstep. An unsigned NAV_LAND (a forged frame) is refused and
    counted, and nothing lands; REQUEST_MESSAGE gets AUTOPILOT_VERSION, SET_MESSAGE_INTERVAL takes
    ATTITUDE to 2 Hz; a hold (DO_SET_MODE, custom mode 5) holds the vehicle within 5 cm and stops
    the mission's clock, a disarm in the air is DENIED, MISSION_START resumes, a 1 kHz flood is
    rate-limited and counted, RETURN brings it down within 10 cm of its take-off point; each command
    acknowledged within 200 ms of the wall clock; the streams under 70 % of the line (bytes a second
    of the flight's clock). Then pymavlink's log tools read the flight's tlog."""
    from firmware_link.signing import write_key

    key = write_key(str(tmp_path / "k.key"))
    master, slave = os.openpty()
    tty.setraw(master)
    out = tmp_path / "out"
    proc = _sitl(["--scenario", "paper-1", "--model", "rigid-body", "--duration", "30",
                  "--gcs", f"{os.ttyname(slave)},57600"], out, key=tmp_path / "k.key")  # fmt: skip
    mav = M.MAVLink(None, srcSystem=255, srcComponent=190)
    mav.signing.secret_key, mav.signing.sign_outgoing = key, True
    mav.signing.timestamp = int((time.time() - 1420070400) * 1e5)  # 10 µs since 2015 (MAVLink 2's clock)
    forger = M.MAVLink(None, srcSystem=255, srcComponent=190)

    def send(msg, by=mav) -> None:
        os.write(master, msg.pack(by))
        by.seq = (by.seq + 1) % 256

    def command(cmd: int, *params: float, by=mav) -> None:
        sent[cmd] = time.perf_counter()
        send(mav.command_long_encode(1, 1, cmd, 0, *(list(params) + [0.0] * (7 - len(params)))), by)

    def flood() -> None:
        for i in range(400):  # 1 kHz for 0.4 s
            send(mav.param_request_read_encode(1, 1, b"", i % 50))
            time.sleep(0.001)

    nbytes, t_flight, t_first = 0, 0.0, None
    positions, acks, sent, modes, attitude_t, got = [], {}, {}, [], [], set()
    plan = [(4.0, lambda: command(M.MAV_CMD_NAV_LAND, by=forger)),
            (5.0, lambda: command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION)),
            (5.5, lambda: command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE, 500_000)),
            (6.0, lambda: command(M.MAV_CMD_DO_SET_MODE, 1, 5)),
            (7.0, lambda: command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0)),
            (9.0, lambda: command(M.MAV_CMD_MISSION_START)),
            (13.0, flood), (16.0, lambda: command(M.MAV_CMD_NAV_RETURN_TO_LAUNCH))]  # fmt: skip
    try:
        deadline = time.time() + 120
        while time.time() < deadline and proc.poll() is None:
            if not select.select([master], [], [], 0.2)[0]:
                continue
            data = os.read(master, 4096)
            if t_first is not None:
                nbytes += len(data)
            for m in mav.parse_buffer(data) or []:
                kind = m.get_type()
                got.add(kind)
                if kind == "LOCAL_POSITION_NED":  # 5 Hz, timed on the flight's clock
                    t_flight = m.time_boot_ms / 1000.0
                    t_first = t_first if t_first is not None else t_flight
                    positions.append((t_flight, m.x, m.y, m.z))
                elif kind == "ATTITUDE":
                    attitude_t.append(m.time_boot_ms / 1000.0)
                elif kind == "COMMAND_ACK":
                    acks[m.command] = (m.result, time.perf_counter() - sent[m.command])
                elif kind == "HEARTBEAT" and (not modes or modes[-1] != m.custom_mode):
                    modes.append(m.custom_mode)
            while plan and t_flight >= plan[0][0]:
                plan.pop(0)[1]()
        code = proc.wait(60)
    finally:
        if proc.poll() is None:
            proc.kill()
        os.close(master)
        os.close(slave)
    m = json.loads((out / "metrics.json").read_text())
    g = m["companion"]["ground_station"]
    assert code == 1 and m["verdict"]["reasons"] == ["mission_incomplete"]  # it returned: the mission was cut short
    assert mav.signing.badsig_count == 0 and mav.signing.goodsig_count > 500  # what the vehicle sent: signed
    assert g["link"]["signing"]["refused"]["unsigned"] == 1 and M.MAV_CMD_NAV_LAND not in acks  # the forged land
    span = t_flight - t_first
    assert span > 15.0 and nbytes / span < 0.7 * 57600 / 10, nbytes / span  # 10 bits a byte on the line
    ok = {M.MAV_CMD_REQUEST_MESSAGE, M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAV_CMD_DO_SET_MODE, M.MAV_CMD_MISSION_START,
          M.MAV_CMD_NAV_RETURN_TO_LAUNCH}  # fmt: skip
    assert all(acks[c][0] == M.MAV_RESULT_ACCEPTED for c in ok), acks
    assert acks[M.MAV_CMD_COMPONENT_ARM_DISARM][0] == M.MAV_RESULT_DENIED  # not in the air
    assert all(s < 0.2 for _, s in acks.values()) and "AUTOPILOT_VERSION" in got
    rate = sum(1 for t in attitude_t if 10.0 <= t < 13.0) / 3.0
    assert rate == pytest.approx(2.0, abs=0.34), rate  # was 10 Hz
    tr = [(x["phase"], x["why"]) for x in m["phases"]["transitions"]]
    assert {("hold", "ground station"), ("mission", "ground station"), ("return", "ground station")} <= set(tr)
    assert modes[:4] == [0, 4, 3, 5] and modes[4:7] == [3, 6, 9], modes  # idle, take-off, mission, hold, …
    t_hold = next(x["t_s"] for x in m["phases"]["transitions"] if x["phase"] == "hold")
    held = np.array([p[1:] for p in positions if t_hold + 0.5 <= p[0] <= t_hold + 3.0])
    assert len(held) > 10 and np.max(np.ptp(held, axis=0)) < 0.05  # held still, where it was
    missions = [x["t_s"] for x in m["phases"]["transitions"] if x["phase"] == "mission"]
    start = m["phases"]["mission_start_s"] - (missions[1] - t_hold)  # the mission's clock waited out the hold
    assert missions[0] - 0.3 <= start <= missions[0]  # its start: the lift-off (back-dated at most 0.3 s)
    assert g["rate_limited"] > 200 and g["received"]["PARAM_REQUEST_READ"] + g["rate_limited"] == 400
    x, y = positions[-1][1:3]
    assert math.hypot(x, y) < 0.10 and m["plant"]["outcome"] == "disarmed"  # landed where it took off
    _log_tools_read(out / "metrics.tlog", m, start)


@pytest.mark.flight
def test_a_radio_that_stops_taking_bytes_never_stalls_the_flight(tmp_path):
    """A ground-station serial link whose far end never reads (a pty nobody drains: a radio with
    its flow control held, a full buffer): the flight flies and lands as it would, the frames the
    line could not take dropped and counted — a blocking write would have stopped the loop."""
    master, slave = os.openpty()
    out = tmp_path / "out"
    try:
        proc = _sitl(["--scenario", "hover", "--duration", "15", "--gcs", f"{os.ttyname(slave)},57600"], out)
        code = proc.wait(120)
    finally:
        os.close(master)
        os.close(slave)
    m = json.loads((out / "metrics.json").read_text())
    g = m["companion"]["ground_station"]
    assert code == 0 and m["flight_ok"], m["verdict"]
    assert g["dropped_out"] > 100 and g["link"]["bytes_sent"] > 1000, g  # took what fitted, then dropped


def _log_tools_read(tlog, m, liftoff_s: float) -> None:
    """mavsummarize, mavtogpx and mavflighttime (pymavlink's) on the flight's tlog."""
    tools = {name: shutil.which(f"{name}.py") for name in ("mavsummarize", "mavtogpx", "mavflighttime")}
    assert all(tools.values()), tools
    summary = subprocess.run([sys.executable, tools["mavsummarize"], str(tlog)], capture_output=True, text=True,
                             timeout=120).stdout  # fmt: skip
    assert "Travelled from" in summary and "No GPS" not in summary, summary
    # mavtogpx merges every position message it knows by default (the estimate's GLOBAL_POSITION_INT
    # too, as for any vehicle that streams both); the receiver's track is GPS_RAW_INT's.
    subprocess.run([sys.executable, tools["mavtogpx"], str(tlog), "--type", "GPS_RAW_INT"], capture_output=True,
                   timeout=120, check=True)  # fmt: skip
    gpx = (tlog.parent / (tlog.name + ".gpx")).read_text()
    fixes = 0
    log = mavutil.mavlink_connection(str(tlog))
    while log.recv_match(type="GPS_RAW_INT") is not None:
        fixes += 1
    assert fixes > 150 and gpx.count("<trkpt") == fixes  # one point per fix
    # mavflighttime's in-air rule is a plane's (faster than 3 m/s over the ground); a multicopter's
    # is its height: the fixes more than 0.1 m above the first one, from the first to the last.
    first = mavutil.mavlink_connection(str(tlog)).recv_match(type="GPS_RAW_INT")
    air = subprocess.run([sys.executable, tools["mavflighttime"], "--groundspeed", "-1", "--condition",
                          f"GPS_RAW_INT.alt > {first.alt + 100}", str(tlog)], capture_output=True, text=True,
                         timeout=120).stdout  # fmt: skip
    minutes, seconds = map(int, air.split("Total time in air:")[1].split()[0].split(":"))
    aloft = next(x["t_s"] for x in m["phases"]["transitions"] if x["phase"] == "landed") - liftoff_s
    # The tool gives whole seconds (floored), and the vehicle spends well under a second below 0.1 m
    # on its way up and down: the tool's figure is the flight's to within 1 s and its rounding.
    assert 0.0 <= aloft - (60 * minutes + seconds) < 2.0, (air, aloft)


@pytest.mark.flight
def test_mavproxy_fetches_every_parameter_sets_a_gain_in_flight_is_refused_and_lands_the_vehicle(tmp_path):
    """MAVProxy (scripted on its stdin) on ``sitl --gcs udpout:… --wait-for-start`` in a lockstep
    hover: it sees the vehicle idle on the ground, commands a take-off to 1.5 m (it climbs and holds
    there) and the mission (``mode AUTO``), sees the modes change, fetches every parameter, sets
    FT_DELTA2 in flight (applied after a cycle: the record's cycle times hold its time), is refused
    FT_DELTA1 = -1 with the reason and the old value, saves the parameters (PREFLIGHT_STORAGE: a
    controller file with the new gain), is denied a disarm in the air, commands NAV_LAND, and the
    vehicle lands."""
    exe = shutil.which("mavproxy.py")
    assert exe, "MAVProxy is a test dependency (pip install -e .[test])"
    from hil.sitl import free_port

    port = free_port()
    out = tmp_path / "out"
    params = tmp_path / "vehicle.toml"
    proc = _sitl(["--scenario", "hover", "--duration", "900", "--gcs", f"udpout:127.0.0.1:{port}", "--params",
                  str(params), "--wait-for-start"], out)  # fmt: skip
    mp = subprocess.Popen([sys.executable, exe, f"--master=udpin:127.0.0.1:{port}", "--no-state",
                           "--default-modules=param,cmdlong,mode", "--target-system=1", "--target-component=1"],
                          stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                          cwd=tmp_path)  # fmt: skip
    lines: list[str] = []
    threading.Thread(target=lambda: lines.extend(line.rstrip() for line in mp.stdout), daemon=True).start()

    def until(pattern: str, since: int = 0, timeout_s: float = 60.0) -> str:
        end = time.time() + timeout_s
        while time.time() < end:
            hit = next((line for line in list(lines)[since:] if pattern in line), None)
            if hit is not None:
                return hit
            time.sleep(0.05)
        raise AssertionError(f"MAVProxy never said {pattern!r}: {lines[-20:]}")

    def say(command: str) -> None:
        mp.stdin.write(command + "\n")
        mp.stdin.flush()

    try:
        until("Detected vehicle 1:1")
        until("STABILIZE>")  # idle on the ground (ArduCopter's name for our mode 0: gcs.CUSTOM_MODES)
        until("Received 8")  # MAVProxy's own fetch at connection: it sets only what it has fetched
        since = len(lines)
        say("param set LIM_HOR_SPD 1.5")  # a limit: on the ground only (the controller rebuilt)
        for _ in range(40):  # MAVProxy shows its cache: until the vehicle's PARAM_VALUE is in it
            say("param show LIM_HOR_SPD")
            time.sleep(0.25)
            if any("LIM_HOR_SPD      1.5" in line for line in lines[since:]):
                break
        until("LIM_HOR_SPD      1.5", since)
        say("long NAV_TAKEOFF 0 0 0 0 0 0 1.5")
        until("NAV_TAKEOFF: ACCEPTED")
        until("AP: hold: at the take-off altitude (1.5 m)")  # the phases as STATUSTEXT
        until("Mode LOITER")
        time.sleep(1.0)  # a while in the hold (lockstep: seconds of the flight)
        say("mode AUTO")  # the mission, from the hold
        until("AP: mission: ground station")
        until("Mode AUTO")
        since = len(lines)
        say("param fetch")
        until("Requested parameter list", since)
        count = int(until("Received 8", since).split("Received ")[1].split()[0])
        say("param set FT_DELTA2 18.5")
        say("param set FT_DELTA1 -1")
        until("AP: refused: FT_DELTA1: must be >= 0.0, got -1.0")
        since = len(lines)
        say("param show FT_DELTA*")
        until("FT_DELTA2        18.5", since)
        until("FT_DELTA1        0.2099", since)  # the old value, kept
        say("long PREFLIGHT_STORAGE 1")
        until("PREFLIGHT_STORAGE: ACCEPTED")
        say("long COMPONENT_ARM_DISARM 0")
        until("COMPONENT_ARM_DISARM: DENIED")  # not in the air
        say("long NAV_LAND")
        until("NAV_LAND: ACCEPTED")
        until("AP: landed: touchdown")
        code = proc.wait(120)
    finally:
        for p in (mp, proc):
            if p.poll() is None:
                p.kill()
    m = json.loads((out / "metrics.json").read_text())
    g = m["companion"]["ground_station"]
    assert count == len(_table()) and code == 1 and m["plant"]["outcome"] == "disarmed"
    sets = {s["name"]: s for s in g["param_sets"]}
    assert sets["FT_DELTA2"]["result"] == "accepted" and sets["FT_DELTA1"]["result"] == "refused"
    assert sets["LIM_HOR_SPD"]["result"] == "accepted"
    flown = m["controller_config"]  # what the flight flew with, both sets in it
    assert flown["limits"]["horizontal_speed_m_s"] == 1.5 and flown["ftfosmc"]["delta2"] == 18.5
    assert "FT_DELTA1: must be >= 0.0" in sets["FT_DELTA1"]["why"]
    t_set = sets["FT_DELTA2"]["t_s"]
    log = mavutil.mavlink_connection(str(out / "metrics.tlog"))
    cycles = []
    while (x := log.recv_match(type="HIL_ACTUATOR_CONTROLS")) is not None:
        cycles.append(x.time_usec * 1e-6)
    k = int(np.argmin(np.abs(np.array(cycles) - t_set)))
    assert abs(cycles[k] - t_set) < 1e-6 and cycles[k + 1] - cycles[k] == pytest.approx(1 / 250, abs=1e-6)
    assert g["commands"][-1]["command"] == M.MAV_CMD_NAV_LAND and g["commands"][-1]["result"] == 0
    from hil.gains import load_controller_config

    saved = load_controller_config(params)  # a controller file that --gains flies
    assert saved.ftfosmc.delta2 == 18.5 and saved.ftfosmc.delta1 == 0.21
    tr = m["phases"]["transitions"]
    assert any(x["phase"] == "landing" and x["why"] == "ground station" for x in tr)
    t_hold, t_mission = (next(x["t_s"] for x in tr if x["phase"] == ph) for ph in ("hold", "mission"))
    log = mavutil.mavlink_connection(str(out / "metrics.tlog"))
    held = []
    while (x := log.recv_match(type="LOCAL_POSITION_NED")) is not None:
        if x.get_srcComponent() == 192 and t_hold + 1.0 <= x.time_boot_ms / 1000 <= t_mission:
            held.append(-x.z)
    assert len(held) > 3 and all(abs(z - 1.5) < 0.05 for z in held), (held, tr)  # held at the take-off altitude


@pytest.mark.flight
def test_mavsdk_reads_the_flights_values_and_its_kill_cuts_the_motors(tmp_path):
    """MAVSDK (the ``mavsdk`` package, its own C++ core) as the ground station of a lockstep SITL
    flight of paper-1's square: ``position()``, ``attitude_euler()``, ``armed()`` and
    ``get_param_float()`` give what the vehicle sent, to the messages' resolution (each attitude
    the ATTITUDE of its timestamp, each position one GLOBAL_POSITION_INT), and what it sent is the
    flight's — its map position within 5 cm of the plant's truth at the same instant (the frames
    converted once, right); then ``Action.kill()`` cuts the motors in the air (a forced disarm)."""
    from mavsdk import ComponentType, Configuration, Mavsdk
    from mavsdk.plugins.action import Action
    from mavsdk.plugins.param import Param
    from mavsdk.plugins.telemetry import Telemetry

    from hil.scenario_file import load_scenario
    from hil.sitl import free_port, run_sitl

    port = free_port()
    sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    sdk.add_any_connection(f"udpin://127.0.0.1:{port}")
    tlog = tmp_path / "f.tlog"
    done: dict = {}
    scenario = load_scenario("paper-1", model="rigid-body", duration_s=300.0)
    flight = threading.Thread(target=lambda: done.update(m=run_sitl(
        scenario, "paper-1", model="rigid-body", duration=300.0, rate=250.0, tlog=tlog, signed=False,
        gcs=f"udpout:127.0.0.1:{port}", plant_extra=["--truth-hz", "25"])[0]), daemon=True)  # fmt: skip
    flight.start()
    try:
        system = sdk.first_autopilot(60.0)
        assert system is not None
        telemetry, param = Telemetry(system), Param(system)
        positions, attitudes, armed = [], [], []
        end = time.time() + 60.0
        while time.time() < end and len(attitudes) < 12:
            time.sleep(0.2)
            armed.append(telemetry.armed())
            if armed[-1]:
                positions.append(telemetry.position())
                attitudes.append(telemetry.attitude_euler())
        delta2 = param.get_param_float("FT_DELTA2")
        Action(system).kill()
        flight.join(120)
        later = telemetry.armed()
    finally:
        sdk.destroy()
    m = done["m"]
    assert m["plant"]["outcome"] == "disarmed" and True in armed and later is False
    assert "kill" in m["verdict"]["reasons"] and m["plant"]["disarms"]  # the motors cut in the air
    assert delta2 == pytest.approx(16.3, rel=1e-7)  # REAL32
    commands = m["companion"]["ground_station"]["commands"]
    kills = [c for c in commands if c["command"] == M.MAV_CMD_COMPONENT_ARM_DISARM]
    assert kills and kills[0]["result"] == M.MAV_RESULT_ACCEPTED and kills[0]["why"] == "kill: the motors are cut"
    sent_att, sent_pos, truth = {}, set(), []
    log = mavutil.mavlink_connection(str(tlog))
    while (x := log.recv_match(type=["ATTITUDE", "GLOBAL_POSITION_INT", "HIL_STATE_QUATERNION"])) is not None:
        if x.get_type() == "ATTITUDE":
            sent_att[x.time_boot_ms] = (x.roll, x.pitch, x.yaw)
        elif x.get_type() == "GLOBAL_POSITION_INT":
            sent_pos.add((x.lat, x.lon, x.relative_alt))
            sent_att.setdefault("pos", []).append((x.time_boot_ms, x.lat, x.lon, x.alt))
        else:
            truth.append((x.time_usec // 1000, x.lat, x.lon, x.alt))
    for a in attitudes:
        r, p, y = sent_att[a.timestamp_us // 1000]
        assert (a.roll_deg, a.pitch_deg, a.yaw_deg) == pytest.approx(tuple(map(math.degrees, (r, p, y))), abs=1e-4)
    for p in positions:
        key = (round(p.latitude_deg * 1e7), round(p.longitude_deg * 1e7), round(p.relative_altitude_m * 1000))
        assert key in sent_pos, key
    tr = np.array(truth, dtype=float)  # ms, lat 1e-7 deg, lon, alt mm: the plant's, at 25 Hz
    r_m, r_e = 6.37e6, 6.37e6 * math.cos(math.radians(47.4))
    matched = 0
    for ms, lat, lon, alt in sent_att["pos"]:
        if tr[0, 0] <= ms <= tr[-1, 0] and m["phases"]["mission_start_s"] * 1000 < ms:
            tlat, tlon, talt = (np.interp(ms, tr[:, 0], tr[:, k]) for k in (1, 2, 3))  # to the instant
            north, east = math.radians((lat - tlat) * 1e-7) * r_m, math.radians((lon - tlon) * 1e-7) * r_e
            assert math.hypot(north, east) < 0.05 and abs(alt - talt) < 50, (ms, north, east, alt - talt)
            matched += 1
    assert matched >= 10, matched
