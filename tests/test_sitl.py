"""Software in the loop: the plant process and the companion over real sockets and a real pty.

Every flight here is a real two-process MAVLink flight: ``ftfosmc plant`` as a child
process, the companion loop in the test's process (or as ``ftfosmc fly``, where it has
to be killed).
"""

import json
import os
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
from pymavlink import mavutil

from firmware_link.codec import Codec, RateSetpoint
from firmware_link.companion import COMPANION_COMPONENT
from firmware_link.link import Link
from hil.runner import run_flight
from hil.scenario_file import SCENARIO_DIR, load_scenario
from hil.session import FlightOptions, build_companion
from hil.sitl import _wait_ready, endpoints, plant_command, run_sitl
from hil.telemetry import rrd_series

pytestmark = pytest.mark.flight


def _square(rate_hz, duration_s=None):
    sc = load_scenario("paper-2", model="rigid-body", duration_s=duration_s)
    sc.plant.rate_hz = rate_hz
    return sc


def _rmse(m):
    return np.array([m["axes"][a]["rmse"] for a in "xyz"])


def _assert_flew_the_square(m, result, tol_m=0.03):
    assert m["flight_ok"], (m["companion"]["failsafes"], m["plant"]["outcome"])
    assert m["finite"] and m["controller_faults"] == 0
    rec = result.record
    # at the end of every leg the vehicle is at the leg's corner
    for t_end in (9.5, 19.5, 29.5, 39.5, 49.5):
        k = int(np.searchsorted(rec.t, t_end))
        assert np.all(np.abs(rec.position[k] - rec.position_ref[k]) < tol_m), (t_end, rec.position[k])
    assert np.all(_rmse(m) < 0.02)
    assert m["loop"]["cycles"] >= result.duration_s * result.rate_hz
    assert m["steps_without_a_cycle"] == 0  # every plant step had its own companion cycle
    # nothing was lost or mangled on a clean link
    comp, plant = m["link"]["companion"], m["link"]["plant"]
    for side in (comp, plant):
        assert side["dropped"] == {"malformed": 0, "unknown": 0, "foreign": 0, "other_address": 0,
                                   "lost_in_transit": 0}
    assert plant["rejected"] == {}
    # an IMU message the plant sent again (no answer within 0.1 s of wall time) is a duplicate
    resends = m["plant"]["lockstep_resends"]
    assert comp["rejected"] == ({"IMU.time_not_increasing": resends} if resends else {})
    for kind, n in comp["sent"].items():
        assert plant["received"].get(kind) == n, kind
    for kind, n in plant["sent"].items():
        # the plant's last HEARTBEAT (disarmed) goes out as the companion leaves: it may miss it
        got = comp["received"].get(kind)
        assert got == n or (kind == "HEARTBEAT" and got == n - 1), kind


def test_lockstep_sitl_flies_the_in_process_flight_with_noise_off():
    """Same scenario, sensor noise off, 1 kHz: the lockstep two-process flight and the
    in-process one agree, within what a two-step later arming does to the in-process one.
    The in-process run hands the estimator the samples through the codec (``wire=True``), as
    the link does; without that, HIL_GPS's 1e-7° lat/lon steps (1.1 cm) are the one difference
    (tracking 2.56 → 3.25 mm on x, measured)."""
    duration = 30.0
    m, result = run_sitl(_square(1000.0, duration), "paper-2", model="rigid-body", duration=duration, noise=False)
    sc = _square(1000.0, duration)
    ref = run_flight(sc, "ftfosmc", estimator="eskf", noise=False, wire=True).metrics()
    assert m["flight_ok"]
    sitl, inproc = _rmse(m), _rmse(ref)
    # The two-process flight arms two steps later (the ARM command's acknowledgement): that alone
    # moves these ~3 mm figures by up to ±11 % (in-process, 31 spool-ups a millisecond apart:
    # x 2.87–3.56, y 2.71–2.99, z 3.22–3.55 mm; measured).
    assert np.all(np.abs(sitl / inproc - 1.0) < 0.15), (sitl, inproc)
    assert m["loop"]["cycles"] > duration * 1000
    assert m["plant"]["setpoint_handling"]["late"] == 0


@pytest.mark.parametrize("transport, mode", [("udp", "rates"), ("serial", "motors"), ("serial", "rates")])
def test_sitl_flies_the_paper_square(transport, mode):
    """The whole 60 s square at 250 Hz, in lockstep, over UDP loopback or a pty pair."""
    m, result = run_sitl(_square(250.0), "paper-2", model="rigid-body", rate=250.0, mode=mode, transport=transport)
    startup = m["companion"]["startup"]  # from this (the test's) process start: only its order is asserted
    assert 0.0 < startup["first_imu_s"] <= startup["first_setpoint_s"]
    _assert_flew_the_square(m, result)
    assert m["sitl"]["transport"] == transport and m["sitl"]["mode"] == mode
    if transport == "serial":
        assert m["sitl"]["companion_url"].startswith("/dev/pts/") and m["sitl"]["companion_url"].endswith(",921600")
        assert m["plant"]["serial_budget_used"] < 1.0  # the traffic fits 921600 baud at 250 Hz


def test_px4_sim_profile_and_tcp():
    m, result = run_sitl(_square(250.0, 20.0), "paper-2", model="rigid-body", rate=250.0, duration=20.0,
                         profile="px4-sim")  # fmt: skip
    assert m["flight_ok"] and m["sitl"]["transport"] == "tcp"
    assert m["link"]["plant"]["sent"]["HIL_SENSOR"] >= 20 * 250
    assert "HIGHRES_IMU" not in m["link"]["plant"]["sent"]
    sent = m["link"]["companion"]["sent"]["HIL_ACTUATOR_CONTROLS"]
    assert m["link"]["plant"]["received"]["HIL_ACTUATOR_CONTROLS"] == sent
    assert np.all(_rmse(m) < 0.02)
    # The companion asks for the truth stream as jMAVSim takes the request (SET_MESSAGE_INTERVAL,
    # 50 Hz), and the plant honours it: ~50 a second of the simulated time from the request on.
    truth = m["link"]["plant"]["sent"].get("HIL_STATE_QUATERNION", 0)
    assert 45 * 20.0 < truth < 50 * (20.0 + 40.0) and m["companion"]["truth_messages_seen"] == truth


def test_realtime_sitl_reports_its_timing():
    m, result = run_sitl(load_scenario("hover", duration_s=6.0), "hover", duration=6.0, realtime=True)
    assert m["flight_ok"], (m["verdict"]["reasons"], m["companion"]["failsafes"], m["companion"].get("realtime"))
    loop = m["loop"]
    assert loop["cycles"] >= 6000
    assert 900 < loop["imu_interval_us_p50"] < 1100  # the plant steps on the wall clock
    assert loop["latency_us_p50"] > 0 and loop["plant_rtt_us"]["p50"] > 0
    assert 0.8 < m["plant"]["realtime_factor"] < 1.05


class _Attacker:
    """Sends bad input to the companion's socket while it flies."""

    def __init__(self, link: Link) -> None:
        self.link = link
        self.sent = {"garbage": 0, "truncated": 0, "nan_imu": 0, "unknown": 0, "foreign": 0, "old_imu": 0,
                     "max_time_imu": 0, "future_imu": 0}
        self.stop = threading.Event()

    def run(self) -> None:
        port = self.link.conn.port.getsockname()[1]  # bound by now: the companion has sent
        board = Link(f"udpout:127.0.0.1:{port}", system_id=1, component_id=1)
        foreign = Link(f"udpout:127.0.0.1:{port}", system_id=42, component_id=1)
        c = board.codec
        rng = np.random.default_rng(7)
        from sim.sensors import ImuSample

        imu = ImuSample(0.001, (0.0, 0.0, -9.81), (0.0, 0.0, 0.0), (0.2, 0.0, 0.4))
        while not self.stop.wait(0.005):  # wall time: the lockstep flight runs at ~15x real time
            board.write(bytes(rng.integers(0, 256, 200, dtype=np.uint8)))
            self.sent["garbage"] += 1
            board.write(c.pack(c.imu(imu))[:20])
            self.sent["truncated"] += 1
            bad = c.imu(imu)
            bad.xacc = float("nan")
            board.send(bad)
            self.sent["nan_imu"] += 1
            frame = bytearray(c.pack(c.heartbeat(2, True)))
            frame[7:10] = b"\xfa\xff\x00"
            board.write(bytes(frame))
            self.sent["unknown"] += 1
            foreign.send(foreign.codec.imu(imu))
            self.sent["foreign"] += 1
            board.send(c.imu(imu))  # a valid frame with a timestamp long past
            self.sent["old_imu"] += 1
            board.send(c.imu(ImuSample(2.0**64 * 1e-6, imu.accel_frd_m_s2, imu.gyro_frd_rad_s, imu.mag_frd_gauss)))
            self.sent["max_time_imu"] += 1  # time_usec = 2⁶⁴ − 1 (it used to crash the companion)
            ahead = 1000.0 + 0.004 * self.sent["future_imu"]  # a steady stream 1000 s ahead
            board.send(c.imu(ImuSample(ahead, imu.accel_frd_m_s2, imu.gyro_frd_rad_s, imu.mag_frd_gauss)))
            self.sent["future_imu"] += 1
        board.close()
        foreign.close()


def test_bad_input_on_the_link_is_counted_and_ignored_while_it_flies():
    attacker = None
    threads = []

    def hook(companion):
        nonlocal attacker
        attacker = _Attacker(companion.link)
        th = threading.Thread(target=attacker.run, daemon=True)
        threads.append(th)

        def cycle(t, companion):  # start once airborne
            if t > 3.0 and not th.is_alive() and not attacker.stop.is_set():
                th.start()
            if 18.0 < t:
                attacker.stop.set()

        companion.before_cycle.append(cycle)

    # On the bench's unsigned link, where every frame reaches the checks behind the signature (a
    # signed link refuses all of these first: tests/test_signing.py).
    clean, _ = run_sitl(load_scenario("hover", duration_s=20.0), "hover", duration=20.0, rate=250.0, signed=False)
    m, _ = run_sitl(load_scenario("hover", duration_s=20.0), "hover", duration=20.0, rate=250.0,
                    companion_hook=hook, signed=False)  # fmt: skip
    threads[0].join(2)
    assert m["flight_ok"], m["companion"]["failsafes"]
    link = m["link"]["companion"]
    sent = attacker.sent
    assert sent["garbage"] > 50
    assert link["dropped"]["malformed"] >= sent["garbage"]
    assert link["dropped"]["foreign"] == sent["foreign"]
    assert link["rejected"]["HIGHRES_IMU.xacc"] == sent["nan_imu"]
    assert link["rejected"]["IMU.time_not_increasing"] >= sent["old_imu"] - 3  # a few lost to resync after garbage
    assert link["rejected"]["HIGHRES_IMU.time_usec"] >= sent["max_time_imu"] - 3
    assert link["rejected"]["IMU.time_jump"] >= sent["future_imu"] - 3  # never adopted as the clock
    assert link["dropped"]["unknown"] > 0
    # the flight did not notice: same tracking as without the attack
    assert np.all(np.abs(_rmse(m) - _rmse(clean)) < 0.1 * _rmse(clean) + 1e-4), (_rmse(m), _rmse(clean))


def test_a_forged_disarm_in_flight_is_refused_and_the_flight_goes_on():
    """At 1 m, three COMMAND_LONG disarms with the companion's own ids, through the companion's
    own socket (one used to cut the motors there): refused in the air and counted. And one
    frame from another socket, which used to turn the plant's whole sensor stream towards its
    sender (pymavlink's udpin answers the last sender): dropped, the plant's peer stays pinned.
    The flight lands and disarms as usual."""
    from firmware_link.companion import COMPANION_COMPONENT

    sent = []

    def hook(companion):

        def cycle(t, companion):
            if 6.0 < t and not sent:
                for _ in range(3):
                    companion.link.send(companion.link.codec.arm(False))
                    sent.append("own socket")
                other = Link(companion.link.url, system_id=1, component_id=COMPANION_COMPONENT)
                other.send(other.codec.heartbeat(18, False))
                other.close()
                sent.append("other socket")

        companion.before_cycle.append(cycle)

    # Unsigned: the in-air guard is the last defence there (signed, a forgery never gets this far:
    # tests/test_signing.py).
    m, _ = run_sitl(load_scenario("hover", duration_s=10.0), "hover", duration=10.0, rate=250.0,
                    companion_hook=hook, signed=False)  # fmt: skip
    assert len(sent) == 4
    assert m["flight_ok"], (m["verdict"]["reasons"], m["companion"]["failsafes"])
    assert m["plant"]["disarms"] == {"refused_in_air": 3, "forced_in_air": 0}
    assert m["link"]["plant"]["dropped"]["other_address"] == 1
    assert m["plant"]["outcome"] == "disarmed"


def _hover(duration_s=20.0, rate_hz=250.0):
    sc = load_scenario("hover", duration_s=duration_s)
    sc.plant.rate_hz = rate_hz
    return sc


def _start_plant(tmp_path, scenario="hover", extra=None, duration=20.0):
    listen, connect = endpoints("udp")
    report = tmp_path / "plant.json"
    cmd = plant_command(scenario, listen, report, model=None, duration=duration, rate=250.0, profile="board",
                        realtime=False, noise=None, extra=extra)  # fmt: skip
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=dict(os.environ, PYTHONUNBUFFERED="1"))  # fmt: skip
    _wait_ready(proc)
    return proc, connect, report


def _fly_then(tmp_path, connect, plant, plant_report, tlog_bytes: int, act, *fly_args) -> tuple[int, dict, dict]:
    """``ftfosmc fly`` (hover at 250 Hz, ``fly_args``) against a started plant; once its tlog holds
    ``tlog_bytes`` (in flight, whatever the start-up took), ``act(fly)``; then both to their end.
    Returns the fly's exit status, its report and the plant's."""
    out = tmp_path / "fly.json"
    fly = subprocess.Popen([sys.executable, "-m", "hil.cli", "fly", "--connect", connect, "--scenario", "hover",
                            "--rate", "250", "--json", str(out), "--no-rrd", *fly_args],
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)  # fmt: skip
    try:
        tlog, deadline = out.with_suffix(".tlog"), time.perf_counter() + 90.0
        while (not tlog.exists() or tlog.stat().st_size < tlog_bytes) and time.perf_counter() < deadline:
            time.sleep(0.05)
        act(fly)
        code = fly.wait(120)
        plant.wait(120)
    finally:
        for p in (fly, plant):
            if p.poll() is None:
                p.kill()
    return code, json.loads(out.read_text()), json.loads(plant_report.read_text())


@pytest.mark.parametrize("signals", [1, 2])
def test_sigterm_in_flight_lands_first_and_a_second_stops_at_once(tmp_path, signals):
    """``ftfosmc fly`` sent SIGTERM once in flight lands where it is, disarms and writes its
    report: a failed flight (operator_stop), exit 1, the board disarmed normally. Sent twice, it
    stops at once (operator_abort) and the board's failsafe lands the vehicle."""
    plant, connect, plant_report = _start_plant(tmp_path, duration=300.0)

    def terminate(fly):
        for _ in range(signals):
            fly.send_signal(signal.SIGTERM)
            time.sleep(0.05)

    # In flight: past take-off, ~25 kB of tlog a second of flight, whatever the start-up took.
    code, r, board = _fly_then(tmp_path, connect, plant, plant_report, 300_000, terminate,
                               "--mode", "rates", "--duration", "300", "--lockstep")  # fmt: skip
    reasons = [f["reason"] for f in r["failsafes"]]
    assert code == 1 and not r["flight_ok"]
    if signals == 1:
        assert reasons == ["operator_stop"] and r["outcome"] == "done"
        assert any(t["phase"] == "landing" and t["why"] == "operator_stop" for t in r["phases"]["transitions"])
        assert board["outcome"] == "disarmed" and board["failsafe"] is None
    else:
        assert reasons[-1] == "operator_abort"
        assert board["failsafe"] is not None and board["outcome"] == "failsafe_landed"


def test_a_plant_no_companion_came_to_reports_an_empty_record_not_a_crash(tmp_path):
    """No HEARTBEAT within ``--wait``: the plant says ``no_companion`` (exit 1) and writes every
    column of its truth record with no rows, which the report readers take as they are (the
    record of a flight that never started used to be an empty dict: a KeyError in ``sitl``)."""
    from hil.telemetry import TRUTH, truth_rows

    proc, _, report = _start_plant(tmp_path, extra=["--wait", "0.3"])
    assert proc.wait(60) == 1
    rep = json.loads(report.read_text())
    assert rep["outcome"] == "no_companion" and rep["sim_time_s"] == 0.0
    rec = dict(np.load(report.with_suffix(".npz")))
    assert rec["position"].shape == (0, 3) and rec["airborne"].shape == (0,)
    assert truth_rows(rec).shape == (0, len(TRUTH))


def test_killed_companion_the_plant_lands_and_reports(tmp_path):
    """SIGKILL of ``ftfosmc fly`` in flight: the board's failsafe lands the vehicle and the plant
    reports it; the companion's Rerun recording (written by its own writer process, which outlives
    it) holds the flight up to at most 0.1 s of flight before the last setpoint the board got."""
    proc, connect, report = _start_plant(tmp_path, duration=300.0)
    rrd = tmp_path / "fly.rrd"
    fly = subprocess.Popen([sys.executable, "-m", "hil.cli", "fly", "--connect", connect, "--scenario", "hover",
                            "--duration", "300", "--rate", "250", "--lockstep", "--tlog-clock", "wall",
                            "--json", str(tmp_path / "fly.json"),
                            "--rrd", str(rrd)], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)  # fmt: skip
    try:
        tlog, deadline = tmp_path / "fly.tlog", time.perf_counter() + 90.0
        while (not tlog.exists() or tlog.stat().st_size < 300_000) and time.perf_counter() < deadline:
            time.sleep(0.05)  # in flight (past take-off), whatever the start-up took (a cold numba cache: ~20 s)
        fly.send_signal(signal.SIGKILL)
        killed_unix = time.time()
        fly.wait(5)
        assert proc.wait(30) == 0
    finally:
        for p in (proc, fly):
            if p.poll() is None:
                p.kill()
    rep = json.loads(report.read_text())
    rec = np.load(report.with_suffix(".npz"))
    assert rep["outcome"] == "failsafe_landed"
    assert rep["failsafe"]["reason"] == "setpoint_lost" and rep["failsafe"]["action"] == "land"
    t_fs = rep["failsafe"]["at_s"]
    z, vz, t = rec["position"][:, 2], rec["velocity"][:, 2], rec["t"]
    assert z[t <= t_fs].max() > 0.9  # it was flying at 1 m
    assert z[-1] == 0.0 and not rec["airborne"][-1]
    assert vz[t > t_fs].min() > -0.8  # came down at about the land speed, no fall
    # The recording may lose at most 0.1 s of wall time (its blocks; + 0.05 s of slack for this
    # machine) before the kill: the setpoint of its last cycle went out (the tlog's wall stamp) then.
    time.sleep(1.0)  # the writer finishing what the pipe held
    last_t = rrd_series(rrd)["inputs/thrust_n"][0][-1]
    log = mavutil.mavlink_connection(str(tmp_path / "fly.tlog"))
    sent_wall = None
    while (msg := log.recv_match(type="HIL_ACTUATOR_CONTROLS")) is not None:
        if msg.time_usec == round(last_t * 1e6):
            sent_wall = msg._timestamp
    lost_wall = killed_unix - sent_wall if sent_wall is not None else 0.0  # (None: the tlog lost more)
    assert last_t <= t_fs and lost_wall <= 0.15, (last_t, t_fs, lost_wall)


def _fly_and_signal(companion, link, proc, sig, resume_after_s=None, gap_first_s=None) -> list:
    """Run the companion's flight; at 4 s of it send the plant ``sig`` (and SIGCONT
    ``resume_after_s`` later). ``gap_first_s``: at 3 s stop the plant that long first. The report
    goes to ``companion.report_``; returns [when signalled]."""
    at = []

    def when_airborne():
        if gap_first_s is not None:
            while not companion.rows or companion.rows[-1][0] < 3.0:
                time.sleep(0.01)
            proc.send_signal(signal.SIGSTOP)
            time.sleep(gap_first_s)
            proc.send_signal(signal.SIGCONT)
        while not companion.rows or companion.rows[-1][0] < 4.0:
            time.sleep(0.01)
        proc.send_signal(sig)
        at.append(time.perf_counter())
        at.append(time.time())
        if resume_after_s is not None:
            time.sleep(resume_after_s)
            proc.send_signal(signal.SIGCONT)

    threading.Thread(target=when_airborne, daemon=True).start()
    try:
        companion.report_ = companion.run()
    finally:
        link.close()
        if resume_after_s is not None:
            proc.wait(30)
        elif proc.poll() is None:
            proc.kill()
    return at


@pytest.mark.parametrize("lockstep", [True, False])
def test_killed_plant_the_companion_fails_safe_and_reports(tmp_path, lockstep):
    """Real time: first the plant stopped for 0.12 s at 3 s (a paused or loaded machine: an hour's
    soak here saw four such gaps of 50-83 ms) — held level from 50 ms, then an ``imu_gap`` notice
    with its length, not a failure; then killed at 4 s: level hold setpoints at 20 Hz from 50 ms,
    ``imu_timeout`` at 0.25 s (``imu_gap_fail_s``), ``board_lost`` 2 s later. Lockstep: a silent
    plant may only be stalled (no sample time passes), so no timeout and no hold, ``board_lost``
    after 3 s of wall-clock silence."""
    proc, connect, plant_report = _start_plant(tmp_path, extra=None if lockstep else ["--realtime"])
    link = Link(connect, system_id=1, component_id=COMPANION_COMPONENT, peer_system=1)
    companion = build_companion(link, _hover(), FlightOptions(law="ftfosmc", mode="rates", lockstep=lockstep))
    killed_at = _fly_and_signal(companion, link, proc, signal.SIGKILL, gap_first_s=None if lockstep else 0.12)
    # What the killed plant left: its journal, written at most 0.1 s of wall time before the kill
    # (0.05 s of slack for this loaded machine), the truth up to then, in order.
    from sim.board_server import read_journal

    status, rec = read_journal(plant_report)
    assert not plant_report.exists()  # killed: no final report, only the journal
    assert status["outcome"] == "running" and status["armed"] and status["failsafe"] is None
    assert 0.0 <= killed_at[1] - status["written_unix_s"] < 0.15
    assert len(rec["t"]) == status["rows"] and np.all(np.diff(rec["t"]) > 0)
    # The rows and the status were written together; the kill came at 4 s of the companion's clock and
    # the journal lags it by at most 0.1 s of wall time — up to 2 s of a lockstep flight at ~20x.
    assert status["sim_time_s"] == pytest.approx(rec["t"][-1] + 1.0 / 250.0, abs=1e-9)
    assert rec["t"][-1] > 1.0 and rec["t"][0] == 0.0
    report = companion.report_
    done = time.perf_counter()
    reasons = [f["reason"] for f in report["failsafes"]]
    sent, cycles = report["link"]["sent"]["SET_ATTITUDE_TARGET"], report["loop"]["cycles"]
    if lockstep:
        assert reasons == ["board_lost"]
        assert 2.9 < done - killed_at[0] < 4.5
        assert sent == cycles + report["loop"]["lockstep_reanswers"]  # no hold setpoints
    else:
        gap, timeout = report["failsafes"][0], report["failsafes"][1]
        assert gap["reason"] == "imu_gap" and 100 <= int(gap["detail"].split()[0]) < 250, gap
        assert 3.0 <= gap["at_s"] < 3.5
        assert timeout["reason"] == "imu_timeout" and reasons[-1] == "board_lost", reasons
        assert "imu_gap" not in [f for f in report["failures"]]  # a notice
        assert 1.9 < done - killed_at[0] < 3.0
        assert sent > cycles + 30  # the hold setpoints, 20 Hz for 2 s
    assert report["outcome"] == "flying"


def test_a_stalled_lockstep_plant_is_waited_for(tmp_path):
    """SIGSTOP of the plant for 1.5 s in flight (a loaded machine, a debugger): in lockstep no
    sample time passes meanwhile, so the flight goes on when it resumes — no failsafe, no hold
    (the 0.5 s wall-clock IMU timeout this replaced failed the flight)."""
    proc, connect, _ = _start_plant(tmp_path, duration=10.0)
    link = Link(connect, system_id=1, component_id=COMPANION_COMPONENT, peer_system=1)
    companion = build_companion(link, _hover(10.0), FlightOptions(law="ftfosmc", mode="rates", lockstep=True))
    stalled = _fly_and_signal(companion, link, proc, signal.SIGSTOP, resume_after_s=1.5)
    report = companion.report_
    assert stalled and report["failsafes"] == [], report["failsafes"]
    assert report["outcome"] == "done" and report["phases"]["failure"] is None
    assert report["link"]["sent"]["SET_ATTITUDE_TARGET"] == report["loop"]["cycles"] + report["loop"][
        "lockstep_reanswers"]  # fmt: skip


def test_sitl_flies_beside_two_cpu_hogs():
    """The main job on a loaded machine: two busy processes beside a lockstep flight."""
    hogs = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(2)]
    try:
        m, _ = run_sitl(_hover(6.0), "hover", duration=6.0, rate=250.0)
    finally:
        for h in hogs:
            h.kill()
            h.wait(10)
    assert m["flight_ok"], (m["verdict"]["reasons"], m["companion"]["failsafes"])
    assert m["companion"]["failsafes"] == []


def test_codec_rates_setpoint_stamp_identifies_the_step():
    c = Codec()
    for t in (0.004, 12.348, 59.996):
        (msg,) = c.parse(c.pack(c.rates(RateSetpoint(t, (0.1, 0.2, 0.3), 0.5))))
        assert msg.time_boot_ms * 1000 == int(round(t * 1e6))


@pytest.mark.parametrize("stop_s", [0.2, 2.0])
def test_a_stalled_companion_in_real_time_resumes_or_leaves_the_vehicle_to_the_board(tmp_path, stop_s):
    """``ftfosmc fly`` in real time, SIGSTOPped in flight. 0.2 s, shorter than the board's 1 s
    setpoint timeout: it resumes — the samples queued meanwhile go to the estimator in order and
    only the newest is answered, the laws not stepped through a gap whose outputs the board never
    applied (they wound up, and the vehicle flew away now and then: docs/link-trust.md) — the
    mission goes on and it lands, no failsafe. 2 s: the board's
    failsafe has the vehicle by then; the companion sees it in the board's HEARTBEAT and stops (``board_failsafe``,
    a failed flight, exit 1) instead of fighting the landing, by design."""
    plant, connect, plant_report = _start_plant(tmp_path, extra=["--realtime"], duration=12.0)

    def stall(fly):
        fly.send_signal(signal.SIGSTOP)
        time.sleep(stop_s)
        fly.send_signal(signal.SIGCONT)

    # ~46 kB of tlog a second of flight: 7 s in, in the mission at 1 m.
    code, r, board = _fly_then(tmp_path, connect, plant, plant_report, 330_000, stall,
                               "--mode", "motors", "--duration", "12", "--rt-priority", "0")  # fmt: skip
    reasons = [f["reason"] for f in r["failsafes"]]
    if stop_s < 1.0:
        # Resumed: the mission goes on to its end and lands, no failsafe anywhere. At least 0.1 s of
        # samples queued (25 at 250 Hz) went to the estimator only, and the gap was not stepped through.
        assert reasons == ["companion_stalled"] and r["outcome"] == "done", reasons
        assert r["loop"]["superseded_samples"] >= 25 and r["loop"]["long_gaps"] >= 1, r["loop"]
        assert any(tr["why"] == "mission complete" for tr in r["phases"]["transitions"])
        assert board["failsafe"] is None and board["outcome"] == "disarmed"
        assert r["verdict"]["position_max_error_m"] < 0.3
        assert code == (0 if r["flight_ok"] else 1)
    else:
        assert code == 1 and not r["flight_ok"]
        assert reasons[0] == "companion_stalled" and "board_failsafe" in reasons, reasons
        assert board["failsafe"]["reason"] == "setpoint_lost" and board["outcome"] == "failsafe_landed"


def test_a_loop_that_misses_its_deadlines_lands():
    """Real time at 250 Hz; from 5 s on every third cycle's setpoint goes out 1.5 periods late
    (a machine that cannot keep the rate): a third of the cycles miss, past the watchdog's 20 %
    over one second — it lands where it is (``deadline_watchdog``, a failed flight) within the
    second after, and the board disarms normally."""
    state = {"n": 0}

    def hook(companion):
        def late(t, companion):  # on the latency path: the setpoint goes out later by as much
            if t > 5.0:
                state["n"] += 1
                if state["n"] % 3 == 0:
                    time.sleep(1.5 / companion.rate_hz)

        companion.before_cycle.append(late)

    m, _ = run_sitl(load_scenario("hover", duration_s=10.0), "hover", duration=10.0, rate=250.0, realtime=True,
                    companion_hook=hook)  # fmt: skip
    f = {x["reason"]: x for x in m["companion"]["failsafes"]}
    assert not m["flight_ok"] and "deadline_watchdog" in f, m["companion"]["failsafes"]
    assert 5.5 < f["deadline_watchdog"]["at_s"] < 7.5
    tr = {x["why"]: x["t_s"] for x in m["companion"]["phases"]["transitions"]}
    assert "deadline_watchdog" in tr
    assert m["plant"]["outcome"] == "disarmed" and m["plant"]["failsafe"] is None


def test_a_closed_tcp_peer_is_board_lost_at_once_and_said_once(tmp_path):
    """PX4's simulator protocol over TCP (the plant as jMAVSim's stand-in), the simulator killed in
    flight: its socket closes, and the companion says ``board_lost`` at its next read — within a
    cycle of the last sample, not after the 3 s a silent lockstep peer is given — in one line (it
    used to print pymavlink's "EOF on TCP socket" 111 550 times and notice only after 3 s)."""
    listen, connect = endpoints("tcp")
    report = tmp_path / "plant.json"
    cmd = plant_command("hover", listen, report, model=None, duration=60.0, rate=250.0, profile="px4-sim",
                        realtime=False, noise=None)  # fmt: skip
    plant = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                             env=dict(os.environ, PYTHONUNBUFFERED="1"))  # fmt: skip
    _wait_ready(plant)
    scenario = tmp_path / "hover.toml"  # a file of its own: the plant's vehicle, not the profile's jMAVSim quad
    scenario.write_text((SCENARIO_DIR / "hover.toml").read_text())
    out = tmp_path / "fly.json"
    fly = subprocess.Popen([sys.executable, "-m", "hil.cli", "fly", "--connect", connect, "--profile", "px4-sim",
                            "--scenario", str(scenario), "--duration", "60", "--rate", "250", "--json", str(out),
                            "--no-rrd"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)  # fmt: skip
    try:
        tlog, deadline = out.with_suffix(".tlog"), time.perf_counter() + 90.0
        while (not tlog.exists() or tlog.stat().st_size < 300_000) and time.perf_counter() < deadline:
            time.sleep(0.05)
        plant.send_signal(signal.SIGKILL)
        killed = time.perf_counter()
        code = fly.wait(30)
        noticed = time.perf_counter() - killed
        stdout, stderr = fly.communicate()
    finally:
        for p in (fly, plant):
            if p.poll() is None:
                p.kill()
    r = json.loads(out.read_text())
    lost = r["failsafes"][-1]
    assert lost["reason"] == "board_lost" and "closed" in lost["detail"], r["failsafes"]
    # Noticed at once: the process was done (its report written too) in less than the 3 s of silence
    # that would have said it otherwise; the phase it was lost in is the outcome.
    assert code == 1 and r["outcome"] == "flying" and noticed < 2.0, noticed
    assert r["link_phases"][-1]["why"] == "lost: board_lost"
    assert "EOF" not in stdout + stderr and stderr.count("board_lost") == 1, stderr[-2000:]
