"""Telemetry: the .rrd read back with Rerun's own reader, the tlog with pymavlink's tools,
replay equal to the live recording, the web viewer in a real (headless) browser."""

import io
import os
import shutil
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
from pymavlink import mavutil

from hil import telemetry as telemetry_mod
from hil.replay import replay
from hil.runner import run_flight
from hil.scenario_file import load_scenario
from hil.sitl import run_sitl
from hil.telemetry import CYCLE, Telemetry, TelemetryConfig, rrd_series, serve_web_viewer


def _at(series, t):
    ts, vs = series
    k = int(np.argmin(np.abs(ts - t)))
    assert abs(ts[k] - t) < 1e-6
    return vs[k]


@pytest.mark.flight
def test_rrd_holds_the_flight_and_telemetry_changes_nothing(tmp_path):
    sc = load_scenario("hover", duration_s=4.0)
    rrd = tmp_path / "f.rrd"
    tel = Telemetry(TelemetryConfig(rrd=str(rrd), full_rate=True))  # every step (--rrd-full)
    with_tel = run_flight(sc, "ftfosmc", estimator="eskf", telemetry=tel)
    tel.close()
    without = run_flight(load_scenario("hover", duration_s=4.0), "ftfosmc", estimator="eskf")
    a, b = with_tel.full_record, without.full_record  # every phase, take-off and landing too
    for name in ("position", "inputs", "levels", "sliding", "est_position"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name  # same seed, same flight, bit for bit

    series = rrd_series(rrd)  # after rerun's own optimizer merged its chunks: every value still there
    n = len(a.t)
    assert tel.report()["dropped_rows"] == 0
    opt = tel.report()["rrd_optimized"]
    assert "error" not in opt and opt["bytes_after"] == rrd.stat().st_size <= opt["bytes_before"], opt
    for key in ("position/x/reference", "position/z/estimate", "position/z/truth", "attitude/yaw/truth",
                "inputs/thrust_n", "inputs/rotor/3", "sliding/z", "error/roll", "disturbance/force_x_n"):  # fmt: skip
        assert len(series[key][0]) == n, key
    for t in (0.0, 1.234, 2.5, 3.999, a.t[-1]):
        k = int(round(t * 1000))
        assert _at(series["position/z/truth"], t) == a.position[k, 2]
        assert _at(series["position/x/reference"], t) == a.position_ref[k, 0]
        assert _at(series["position/y/estimate"], t) == a.est_position[k, 1]
        assert _at(series["attitude/pitch/reference"], t) == a.attitude_ref[k, 1]
        assert _at(series["inputs/thrust_n"], t) == a.inputs[k, 0]
        assert _at(series["inputs/moment_yaw_nm"], t) == a.inputs[k, 3]
        assert _at(series["inputs/rotor/2"], t) == a.levels[k, 1]
        assert _at(series["sliding/pitch"], t) == a.sliding[k, 4]


@pytest.mark.flight
def test_a_stalled_writer_never_blocks_the_loop_and_drops_are_counted(tmp_path, monkeypatch):
    monkeypatch.setattr(telemetry_mod, "BACKLOG_LIMIT_BYTES", 1 << 20)
    tel = Telemetry(TelemetryConfig(rrd=str(tmp_path / "s.rrd"), batch=100, full_rate=True))
    time.sleep(2.0)  # let the writer start, then freeze it
    os.kill(tel._proc.pid, signal.SIGSTOP)
    pushed = 40_000
    row = (0.0,) * len(CYCLE)
    done = threading.Event()

    def push():
        for k in range(pushed):
            tel.cycle((k * 1e-3, *row[1:]))
        done.set()

    th = threading.Thread(target=push, daemon=True)
    th.start()
    th.join(60)
    os.kill(tel._proc.pid, signal.SIGCONT)
    assert done.is_set()  # it returned while the writer was frozen
    rep = tel.report()
    assert rep["dropped_rows"] > 0
    assert rep["rows_sent"]["cycle"] + rep["dropped_rows"] == pushed
    tel.close()
    series = rrd_series(tmp_path / "s.rrd")
    assert len(series["position/x/reference"][0]) == rep["rows_sent"]["cycle"]  # what was accepted arrived


@pytest.fixture(scope="module")
def sitl_flight(tmp_path_factory):
    d = tmp_path_factory.mktemp("sitl")
    sc = load_scenario("paper-2", model="rigid-body", duration_s=12.0)
    m, result = run_sitl(sc, "paper-2", model="rigid-body", duration=12.0, rate=250.0, mode="rates",
                         telemetry=TelemetryConfig(rrd=str(d / "f.rrd")), tlog=d / "f.tlog",
                         plant_extra=["--truth-hz", "50"])  # fmt: skip
    return d, m, result


@pytest.mark.flight
def test_tlog_holds_every_message_in_order_with_timestamps(sitl_flight):
    d, m, _ = sitl_flight
    assert m["flight_ok"]
    log = mavutil.mavlink_connection(str(d / "f.tlog"), dialect="common")
    ours, theirs, view, stamps, seqs, view_seqs = {}, {}, {}, [], [], []
    while (msg := log.recv_match()) is not None:
        kind = msg.get_type()
        assert kind != "BAD_DATA"
        stamps.append(msg._timestamp)
        if msg.get_srcComponent() == 191:
            ours[kind] = ours.get(kind, 0) + 1
            seqs.append(msg.get_seq())
        elif msg.get_srcComponent() == 192:  # the copy of the vehicle's ground-station streams
            view[kind] = view.get(kind, 0) + 1
            view_seqs.append(msg.get_seq())
        else:
            theirs[kind] = theirs.get(kind, 0) + 1
    link = m["link"]["companion"]
    assert ours == link["sent"]
    assert theirs == link["received"]
    assert view == m["companion"]["ground_station"]["sent"] and view["GPS_RAW_INT"] > 0
    # µs, in order: the wall clock's until the first IMU sample, then the lockstep flight's own clock
    assert np.all(np.diff(stamps) >= 0) and stamps[0] > 1.7e9
    assert np.all(np.diff(seqs) % 256 == 1)  # every message the companion sent, none missing, in order
    assert np.all(np.diff(view_seqs) % 256 == 1)
    # and MAVProxy's dump tool reads it
    exe = shutil.which("mavlogdump.py")
    if exe:
        out = subprocess.run([sys.executable, exe, "--types", "HEARTBEAT", str(d / "f.tlog")], capture_output=True,
                             text=True, timeout=120).stdout  # fmt: skip
        assert out.count("HEARTBEAT") == ours["HEARTBEAT"] + theirs["HEARTBEAT"] + view["HEARTBEAT"]


def test_the_recording_is_decimated_to_the_dashboards_rate_keeping_the_worst_cycle():
    """By default a block's rows are thinned to 100 Hz (the first row of each 10 ms), the loop's cycle
    and latency kept as each bin's worst; rows already at the rate all stay."""
    from hil.telemetry import DASHBOARD_HZ, decimate

    assert DASHBOARD_HZ == 100.0
    t = np.arange(2000) * 1e-3 + 1.0  # 1 kHz
    a = np.zeros((len(t), len(CYCLE)))
    a[:, 0] = t
    a[:, CYCLE.index("ref_x")] = t * 2.0
    a[:, CYCLE.index("cycle_us")] = 50.0
    a[777, CYCLE.index("cycle_us")] = 900.0  # one late cycle, not on a bin's first row
    assert len(decimate(1, a)) == 200
    last = {}  # cut into blocks anywhere, the same rows as in one block
    cut = np.concatenate([decimate(1, a[i:j], last=last) for i, j in ((0, 7), (7, 333), (333, 1001), (1001, 2000))])
    assert np.array_equal(cut, decimate(1, a))
    d = decimate(1, a, hz=250.0)
    assert len(d) == 500 and np.allclose(np.diff(d[:, 0]), 0.004)
    assert np.array_equal(d[:, CYCLE.index("ref_x")], a[::4, CYCLE.index("ref_x")])
    assert d[:, CYCLE.index("cycle_us")].max() == 900.0 and np.sum(d[:, CYCLE.index("cycle_us")] == 900.0) == 1
    slow = a[::4]
    assert np.array_equal(decimate(1, slow, hz=250.0), slow)


def test_every_dashboard_view_shows_data_and_the_recording_stays_small(sitl_flight):
    """Each view of the blueprint selects at least one entity the SITL recording holds (a view whose
    filter matches nothing is an empty panel), and the default recording is under 10 MB a minute."""
    from hil.telemetry import blueprint

    d, m, _ = sitl_flight
    entities = set(rrd_series(d / "f.rrd")) | {"world/path", "world/reference_path", "world/vehicle"}
    views = []

    def walk(node):
        if type(node).__name__.endswith("View"):  # a view: its filter, or everything under its origin
            origin = str(node.origin).strip("/")
            raw = [node.contents] if isinstance(node.contents, str) else list(node.contents or ["$origin/**"])
            contents = [c if c.startswith(("+ ", "- ")) else f"+ {c}" for c in raw]
            contents = [c.replace("$origin", origin) for c in contents]
            views.append((node.name, contents))
            return
        for child in node.contents:
            walk(child)

    walk(blueprint().root_container)
    assert len(views) >= 14
    for name, contents in views:
        pats = [c[2:] for c in contents if c.startswith("+ ")]
        hit = [e for e in entities for p in pats if (e == p or (p.endswith("/**") and e.startswith(p[:-3] + "/")))]
        assert hit, f"view {name!r} ({contents}) matches nothing in the recording"
    from hil.telemetry import series_styles

    styles = {e: name for e, _, name in series_styles()}
    scalars = set(rrd_series(d / "f.rrd"))
    unstyled = sorted(e for e in scalars if e not in styles)
    assert not unstyled, f"series without a fixed colour and a legend name: {unstyled}"
    assert all("(" in styles[e] or styles[e].startswith("σ") for e in scalars)  # a unit in every legend
    flown_s = m["plant_report"]["sim_time_s"] if "plant_report" in m else 12.0 + 10.0
    assert (d / "f.rrd").stat().st_size / flown_s * 60.0 < 10e6


@pytest.mark.flight
def test_replay_rebuilds_the_live_recording(sitl_flight):
    d, m, result = sitl_flight
    rep = replay(d / "f.tlog", str(d / "r.rrd"))
    assert rep["setpoint_mismatches"] == 0
    assert rep["cycles_replayed"] == m["loop"]["cycles"]
    assert rep["truth_samples"] > 12 * 50 * 0.9
    live, again = rrd_series(d / "f.rrd"), rrd_series(d / "r.rrd")
    controller_series = [k for k in live if k.split("/")[0] in ("position", "attitude", "inputs", "sliding", "error")
                         and not k.endswith("truth")]  # fmt: skip
    assert len(controller_series) == 32  # 12 position/attitude, 8 inputs, 6 sigma, 6 errors
    for k in controller_series:
        assert np.array_equal(live[k][0], again[k][0]) and np.array_equal(live[k][1], again[k][1]), k
    # the tlog's own content: sensors and setpoints, and the truth message (1 cm resolution)
    assert len(again["sensors/imu/accel_z"][0]) == m["link"]["companion"]["received"]["HIGHRES_IMU"]
    assert len(again["setpoints/thrust"][0]) == m["link"]["companion"]["sent"]["SET_ATTITUDE_TARGET"]
    tz, z = again["position/z/truth"]
    t_plant = result.record.t + result.mission_start_s  # the record is on the mission's clock
    sel = (tz > t_plant[0] + 1) & (tz < t_plant[-1])
    k = np.searchsorted(t_plant, tz[sel])
    assert sel.sum() > 100 and np.max(np.abs(z[sel] - result.record.position[k, 2])) < 0.005


@pytest.mark.skipif(shutil.which("chromium") is None, reason="chromium not installed (apt-get install chromium)")
def test_the_web_viewer_loads_the_recording_in_a_real_browser(sitl_flight, tmp_path):
    pytest.importorskip("websocket", reason="websocket-client not installed (pip install websocket-client)")
    import matplotlib.image as mpimg

    from tools.screenshot import screenshot

    d, _, _ = sitl_flight
    from hil.sitl import free_port

    def measure(png: bytes) -> tuple[int, float]:
        img = (mpimg.imread(io.BytesIO(png), format="png")[..., :3] * 255).astype(np.uint8).reshape(-1, 3)
        saturated = float(np.mean(img.max(axis=1).astype(int) - img.min(axis=1) > 100))
        return len(np.unique(img, axis=0)), saturated

    # The loading screen is two colours on black; the loaded viewer draws the blueprint's panels,
    # text and coloured plot lines.
    def loaded(png: bytes) -> bool:
        colours, saturated = measure(png)
        return colours > 1000 and saturated > 0.002

    grpc, web = free_port(), free_port()
    server = serve_web_viewer(str(d / "f.rrd"), grpc, web)
    try:
        time.sleep(3.0)
        out = tmp_path / "viewer.png"
        screenshot(f"http://127.0.0.1:{web}/?url=rerun%2Bhttp%3A%2F%2F127.0.0.1%3A{grpc}%2Fproxy", str(out), 25.0,
                   ready=loaded)  # fmt: skip
    finally:
        server.stop()
    colours, saturated = measure(out.read_bytes())
    assert colours > 1000, colours
    assert saturated > 0.002, saturated
