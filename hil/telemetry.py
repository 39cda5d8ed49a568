"""Telemetry to Rerun, off the control loop's hot path.

The loop calls :meth:`Telemetry.cycle` (and :meth:`Telemetry.truth`, :meth:`Telemetry.health`)
with a tuple of floats. That only appends to a list; every 0.1 s (wall time) the list is
packed into one float64 block and written to a pipe whose write end is non-blocking. A writer
*process* (:func:`_writer_main`) reads the blocks and turns each into a few
``rr.send_columns`` calls — one per series group, hundreds of samples per call (Rerun's
``rr.log`` tops out near 20 000 calls/s, ``send_columns`` passes millions of scalars/s).
If the pipe is full, the block waits in a bounded backlog; past it, the block is dropped
and counted (``dropped_rows``) — the loop never waits for telemetry. A process rather
than a thread: a thread doing numpy and Rerun work would hold the GIL the loop needs.

Sinks (any combination): an ``.rrd`` file (the default, beside the metrics), ``spawn`` (the
native viewer), ``serve`` (the web viewer bound to 127.0.0.1 only: the ``rerun`` CLI with
``--bind 127.0.0.1``; Rerun's Python serve functions bind 0.0.0.0), ``connect`` (a running
viewer's gRPC URL).

Entity paths, grouped by what a person looks at (timeline ``sim_time``, seconds)::

    position/{x,y,z}/{reference,estimate,truth}          m, world NWU z up
    attitude/{roll,pitch,yaw}/{reference,estimate,truth} rad
    inputs/{thrust_n,moment_roll_nm,moment_pitch_nm,moment_yaw_nm}   Γ1..Γ4 demanded
    inputs/rotor/{1..4}                                  rotor commands (actuator unit)
    sliding/{x,y,z,roll,pitch,yaw}, error/{x,y,z,roll,pitch,yaw}
    estimation/{position_error_m,velocity_error_m_s,attitude_error_deg}   when truth exists
    disturbance/{force_x_n,...,torque_z_nm}               where the plant's record has it
    link/{received_per_s,sent_per_s,malformed,unknown,foreign,lost,rejected}
    loop/{cycle_us,latency_us,deadline_misses}, telemetry/dropped_rows
    world/{path,reference_path,vehicle}                   3D, z up

The blueprint lays these out like the paper's figures: positions (Figs. 3/6), attitudes
(Figs. 4/7), control inputs (Figs. 5/8), the 3D path (Fig. 9), then sliding variables and
errors, estimation, disturbance, link and loop.
"""

from __future__ import annotations

import contextlib
import math
import multiprocessing as mp
import os
import shutil
import signal
import struct
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

AXES = ("x", "y", "z")
ANGLES = ("roll", "pitch", "yaw")
SIX = AXES + ANGLES

#: Row layouts of the three kinds of block (column names, in order).
CYCLE = ("t", "ref_x", "ref_y", "ref_z", "est_x", "est_y", "est_z", "ref_roll", "ref_pitch", "ref_yaw",
         "est_roll", "est_pitch", "est_yaw", "thrust_n", "moment_roll_nm", "moment_pitch_nm", "moment_yaw_nm",
         "rotor_1", "rotor_2", "rotor_3", "rotor_4", *(f"sliding_{a}" for a in SIX), *(f"error_{a}" for a in SIX),
         "est_vx", "est_vy", "est_vz", "cycle_us", "latency_us")  # fmt: skip
TRUTH = ("t", "x", "y", "z", "roll", "pitch", "yaw", "vx", "vy", "vz", "qw", "qx", "qy", "qz",
         "force_x_n", "force_y_n", "force_z_n", "torque_x_nm", "torque_y_nm", "torque_z_nm")  # fmt: skip
HEALTH = ("t", "received_per_s", "sent_per_s", "malformed", "unknown", "foreign", "lost", "rejected",
          "deadline_misses", "dropped_rows")  # fmt: skip
KINDS = {1: CYCLE, 2: TRUTH, 3: HEALTH}
_HEADER = struct.Struct("<III")
BACKLOG_LIMIT_BYTES = 8 << 20
#: s of wall time: the writer flushes the recording to its sinks at least this often.
WRITER_FLUSH_S = 0.1


@dataclass(frozen=True)
class TelemetryConfig:
    rrd: str | None = None
    spawn: bool = False
    serve: bool = False  # web viewer on 127.0.0.1
    connect: str | None = None
    name: str = "ftfosmc"
    # A block goes out every ``batch_s`` of wall time (or ``batch`` rows), and the writer
    # flushes the recording to its sinks every WRITER_FLUSH_S of wall time: a killed companion
    # loses at most ~0.1 s of wall time of it (issue 13). Wall time, not flight time: Rerun's cost
    # is per send_columns call (measured: 160 µs for 200 rows, 230 µs for 1000), paid in the writer
    # process, and blocks of 0.1 s of a lockstep flight at 8x (80 a second) left the writer behind —
    # 1.3 s of flight lost at a SIGKILL in a CI run, in its backlog.
    batch: int = 1000
    batch_s: float = 0.1
    serve_ports: tuple[int, int] = (9876, 9090)  # gRPC, web viewer
    spawn_port: int = 9876  # the native viewer's gRPC port (127.0.0.1)
    # The recording's series at most DASHBOARD_HZ (100 Hz: a plot 1000 pixels wide shows 17 points
    # a second of a minute's flight; a minute in-process: 48 MB every step, 15 at 250 Hz, 9 at 100), True: every step.
    full_rate: bool = False
    # Where the 3D view looks: the centre (m, world) and size (m) of the mission's reference path
    # (None: a view of the paper's square).
    frame: tuple | None = None

    @property
    def enabled(self) -> bool:
        return bool(self.rrd or self.spawn or self.serve or self.connect)


MOMENTS = ("moment_roll_nm", "moment_pitch_nm", "moment_yaw_nm")
FORCES = ("force_x_n", "force_y_n", "force_z_n")
TORQUES = ("torque_x_nm", "torque_y_nm", "torque_z_nm")
DASHBOARD_HZ = 100.0
#: Fixed series styles: the reference grey, the estimate blue, the truth orange; four rotors apart.
SOURCE_COLOURS = {"reference": (150, 150, 150), "estimate": (31, 119, 180), "truth": (255, 127, 14)}
ROTOR_COLOURS = ((31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40))
UNITS = {**{f"position/{a}": "m" for a in AXES}, **{f"attitude/{a}": "rad" for a in ANGLES}}


def series_styles() -> list[tuple[str, tuple, str]]:
    """(entity, colour, legend name with its unit) for every series the writer logs with a fixed style."""
    out = []
    for base, unit in UNITS.items():
        for src, colour in SOURCE_COLOURS.items():
            out.append((f"{base}/{src}", colour, f"{base.split('/')[1]} {src} ({unit})"))
    for i, colour in enumerate(ROTOR_COLOURS, 1):
        out.append((f"inputs/rotor/{i}", colour, f"rotor {i} (rad/s; 0..1 linear)"))
    out.append(("inputs/thrust_n", SOURCE_COLOURS["estimate"], "Γ1 thrust (N)"))
    for m, colour, axis in zip(MOMENTS, ROTOR_COLOURS, ("roll", "pitch", "yaw")):
        out.append((f"inputs/{m}", colour, f"Γ {axis} moment (N·m)"))
    six = ROTOR_COLOURS[:3] * 2
    for a, colour in zip(SIX, six):
        unit = "m" if a in AXES else "rad"
        out.append((f"error/{a}", colour, f"{a} error ({unit})"))
        out.append((f"sliding/{a}", colour, f"σ {a}"))
    for n, colour in zip(FORCES + TORQUES, six):
        out.append((f"disturbance/{n}", colour, f"{n[:-3] if n.endswith('_nm') else n[:-2]} "
                                                f"({'N·m' if n.endswith('_nm') else 'N'})"))  # fmt: skip
    out += [("loop/cycle_us", ROTOR_COLOURS[0], "cycle (µs)"), ("loop/latency_us", ROTOR_COLOURS[1], "latency (µs)"),
            ("loop/deadline_misses", ROTOR_COLOURS[3], "deadline misses (count)"),
            ("telemetry/dropped_rows", ROTOR_COLOURS[2], "dropped telemetry rows (count)"),
            ("link/received_per_s", ROTOR_COLOURS[0], "received (messages/s)"),
            ("link/sent_per_s", ROTOR_COLOURS[1], "sent (messages/s)")]
    for n, colour in zip(HEALTH[3:8], ROTOR_COLOURS + ROTOR_COLOURS[:1]):
        out.append((f"link/{n}", colour, f"{n} (count)"))
    return out


def path_frame(reference, duration_s: float) -> tuple:
    """The centre and size (m) of a reference's path over ``duration_s``: what the 3D view frames."""
    pts = np.array([reference.sample(t).position_m for t in np.linspace(0.0, duration_s, 200)])
    lo, hi = pts.min(axis=0), np.maximum(pts.max(axis=0), [0.0, 0.0, 0.0])
    lo = np.minimum(lo, 0.0)  # the take-off point (the origin) in view too
    return tuple(((lo + hi) / 2).tolist()), float(max(np.max(hi - lo), 0.5))


def blueprint(frame: tuple | None = None):
    """The layout: the paper's figures first, then what a person checks next."""
    import rerun.blueprint as rrb

    def series(title, paths):
        return rrb.TimeSeriesView(name=title, origin="/", contents=[f"+ {p}/**" for p in paths])

    positions = rrb.Vertical(*(series(f"{a} (m)", [f"position/{a}"]) for a in AXES), name="Positions (Figs. 3/6)")
    attitudes = rrb.Vertical(*(series(f"{a} (rad)", [f"attitude/{a}"]) for a in ANGLES), name="Attitudes (Figs. 4/7)")
    inputs = rrb.Vertical(
        rrb.TimeSeriesView(name="Γ1 thrust (N)", contents=["+ inputs/thrust_n"]),
        rrb.TimeSeriesView(name="Γ2..Γ4 moments (N·m)", contents=[f"+ inputs/{m}" for m in MOMENTS]),
        rrb.TimeSeriesView(name="rotor commands (rad/s; 0..1 for a linear actuator)", contents=["+ inputs/rotor/**"]),
        name="Inputs (Figs. 5/8)",
    )
    whole_flight = rrb.VisibleTimeRange("sim_time", start=rrb.TimeRangeBoundary.infinite(),
                                        end=rrb.TimeRangeBoundary.cursor_relative())  # fmt: skip
    centre, size = frame or ((0.3, 0.3, 0.3), 0.6)
    cx, cy, cz = centre
    eye = rrb.EyeControls3D(kind=rrb.Eye3DKind.Orbital, look_target=[cx, cy, cz], eye_up=[0.0, 0.0, 1.0],
                            position=[cx + 1.6 * size, cy - 1.6 * size, cz + 1.2 * size])  # fmt: skip
    path = rrb.Spatial3DView(name="3D path (Fig. 9)", origin="world", time_ranges=[whole_flight], eye_controls=eye)
    sliding = rrb.Vertical(rrb.TimeSeriesView(name="sliding variables σ", contents=["+ sliding/**"]),
                           rrb.TimeSeriesView(name="tracking errors (m, rad)", contents=["+ error/**"]),
                           name="Sliding & errors")  # fmt: skip
    disturbance = rrb.Vertical(rrb.TimeSeriesView(name="disturbance force (N, world)",
                                                  contents=[f"+ disturbance/{n}" for n in FORCES]),
                               rrb.TimeSeriesView(name="disturbance torque (N·m, body)",
                                                  contents=[f"+ disturbance/{n}" for n in TORQUES]),
                               name="Disturbance")  # fmt: skip
    health = rrb.Vertical(rrb.TimeSeriesView(name="link (messages/s, counts)", contents=["+ link/**"]),
                          rrb.TimeSeriesView(name="loop timing (µs) and losses",
                                             contents=["+ loop/**", "+ telemetry/**"]),
                          name="Link & loop")  # fmt: skip
    return rrb.Blueprint(
        rrb.Tabs(rrb.Horizontal(positions, attitudes, name="Tracking"), inputs, path, sliding, disturbance, health),
        rrb.TimePanel(state="collapsed"),
    )


# -- the writer process -------------------------------------------------------------------
def _columns(rec, entity: str, t, values) -> None:
    import rerun as rr

    rec.send_columns(entity, indexes=[rr.TimeColumn("sim_time", duration=t)],
                     columns=rr.Scalars.columns(scalars=values))  # fmt: skip


def decimate(kind: int, a: np.ndarray, hz: float = DASHBOARD_HZ, last: dict | None = None) -> np.ndarray:
    """A block's rows at most ``hz`` (the first row of each 1/hz bin of ``t``), the loop's cycle
    and latency as the worst of each bin (a spike is what the timing plot is for). ``last``: the
    bin each kind's previous block ended in (updated), so that the rows kept do not depend on
    where the blocks were cut (a replay cuts them elsewhere)."""
    if kind not in (1, 2) or len(a) == 0:
        return a
    bins = np.floor(a[:, 0] * hz + 1e-9)
    prev = np.concatenate(([(last or {}).get(kind, np.nan)], bins[:-1]))
    starts = np.flatnonzero(bins != prev)
    if last is not None:
        last[kind] = float(bins[-1])
    if len(starts) == len(a):
        return a
    if len(starts) == 0:
        return a[:0]
    out = a[starts].copy()
    if kind == 1:
        for name in ("cycle_us", "latency_us"):
            i = CYCLE.index(name)
            out[:, i] = np.fmax.reduceat(a[:, i], starts) if starts[0] == 0 else \
                np.fmax.reduceat(a[starts[0]:, i], starts - starts[0])  # fmt: skip
    return out


def _send_block(rec, kind: int, a: np.ndarray, full_rate: bool = True, last: dict | None = None) -> None:
    import rerun as rr

    if not full_rate:
        a = decimate(kind, a, last=last)
        if len(a) == 0:
            return
    names = KINDS[kind]
    col = {n: a[:, i] for i, n in enumerate(names)}
    t = col["t"]
    if kind == 1:
        for a_ in AXES:
            _columns(rec, f"position/{a_}/reference", t, col[f"ref_{a_}"])
            _columns(rec, f"position/{a_}/estimate", t, col[f"est_{a_}"])
        for a_ in ANGLES:
            _columns(rec, f"attitude/{a_}/reference", t, col[f"ref_{a_}"])
            _columns(rec, f"attitude/{a_}/estimate", t, col[f"est_{a_}"])
        for n in ("thrust_n", "moment_roll_nm", "moment_pitch_nm", "moment_yaw_nm"):
            _columns(rec, f"inputs/{n}", t, col[n])
        for i in range(1, 5):
            _columns(rec, f"inputs/rotor/{i}", t, col[f"rotor_{i}"])
        for a_ in SIX:
            _columns(rec, f"sliding/{a_}", t, col[f"sliding_{a_}"])
            _columns(rec, f"error/{a_}", t, col[f"error_{a_}"])
        _columns(rec, "loop/cycle_us", t, col["cycle_us"])
        _columns(rec, "loop/latency_us", t, col["latency_us"])
        # 3D, every 10th row: the pose, and the estimated and reference paths as points over
        # time (the 3D view shows all of them up to the time cursor): columnar, so the cost per
        # block stays constant however long the flight.
        k = 10 if full_rate else 3
        est = np.stack([col["est_x"], col["est_y"], col["est_z"]], 1)[::k]
        ref = np.stack([col["ref_x"], col["ref_y"], col["ref_z"]], 1)[::k]
        tt = rr.TimeColumn("sim_time", duration=t[::k])
        rec.send_columns("world/vehicle", indexes=[tt], columns=rr.Transform3D.columns(translation=est))
        rec.send_columns("world/path", indexes=[tt], columns=rr.Points3D.columns(positions=est))
        rec.send_columns("world/reference_path", indexes=[tt], columns=rr.Points3D.columns(positions=ref))
    elif kind == 2:
        for a_ in AXES:
            _columns(rec, f"position/{a_}/truth", t, col[a_])
        for a_ in ANGLES:
            _columns(rec, f"attitude/{a_}/truth", t, col[a_])
        for n in ("force_x_n", "force_y_n", "force_z_n", "torque_x_nm", "torque_y_nm", "torque_z_nm"):
            _columns(rec, f"disturbance/{n}", t, col[n])
    else:
        for n in HEALTH[1:-2]:
            _columns(rec, f"link/{n}", t, col[n])
        _columns(rec, "loop/deadline_misses", t, col["deadline_misses"])
        _columns(rec, "telemetry/dropped_rows", t, col["dropped_rows"])


def _send_named(rec, payload: bytes) -> None:
    """Kind 4: ``"base|col1,col2,..."`` (utf-8, length-prefixed) then rows of [t, col1, col2, ...]."""
    (n,) = struct.unpack_from("<I", payload)
    base, cols = payload[4 : 4 + n].decode().split("|")
    names = cols.split(",")
    a = np.frombuffer(payload[4 + n :], dtype=np.float64).reshape(-1, len(names) + 1)
    for i, c in enumerate(names):
        _columns(rec, f"{base}/{c}", a[:, 0], a[:, i + 1])


def _writer_main(conn, cfg: TelemetryConfig) -> None:
    import rerun as rr

    with contextlib.suppress(OSError):
        os.nice(5)  # the control loop (and, in SITL, the plant) come first when cores are short

    rec = rr.RecordingStream("ftfosmc")
    bp = blueprint(cfg.frame)
    sinks = []
    if cfg.rrd:
        sinks.append(rr.FileSink(cfg.rrd))
    if cfg.connect:
        sinks.append(rr.GrpcSink(cfg.connect))
    if cfg.serve:
        sinks.append(rr.GrpcSink(f"rerun+http://127.0.0.1:{cfg.serve_ports[0]}/proxy"))
    if cfg.spawn:  # the native viewer, started by the loop's side on 127.0.0.1 (NativeViewer)
        sinks.append(rr.GrpcSink(f"rerun+http://127.0.0.1:{cfg.spawn_port}/proxy"))
    rec.set_sinks(*sinks, default_blueprint=bp)
    rec.send_recording_name(cfg.name)
    rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    for entity, colour, label in series_styles():
        rec.log(entity, rr.SeriesLines(colors=[colour], names=[label]), static=True)
    rec.log("world/vehicle/body", rr.Boxes3D(half_sizes=[[0.25, 0.25, 0.04]], colors=[[200, 200, 200]]), static=True)
    rec.log("world/path", rr.Points3D.from_fields(colors=[[40, 140, 255]], radii=[0.004]), static=True)
    rec.log("world/reference_path", rr.Points3D.from_fields(colors=[[255, 120, 0]], radii=[0.004]), static=True)
    f = os.fdopen(os.dup(conn.fileno()), "rb")
    conn.close()
    last_flush = time.monotonic()
    last_bins: dict = {}  # the decimation's state across blocks
    while True:
        head = f.read(_HEADER.size)
        if len(head) < _HEADER.size:
            break
        kind, rows, cols = _HEADER.unpack(head)
        size = rows * cols if kind == 4 else rows * cols * 8  # kind 4: (bytes, 1)
        data = f.read(size)
        if len(data) < size:
            break
        if kind == 4:
            _send_named(rec, data)
        else:
            _send_block(rec, kind, np.frombuffer(data, dtype=np.float64).reshape(rows, cols), cfg.full_rate, last_bins)
        now = time.monotonic()
        if now - last_flush >= WRITER_FLUSH_S:
            rec.flush(timeout_sec=1.0)  # to the file/viewer now: what a SIGKILL of the group would lose
            last_flush = now
    rec.flush()
    rec.disconnect()


# -- the loop's side ----------------------------------------------------------------------
class Telemetry:
    """Hand rows over, never wait. ``close()`` flushes and waits for the writer."""

    def __init__(self, config: TelemetryConfig) -> None:
        self.config = config
        self.rows = {1: [], 2: [], 3: []}
        self._first_wall = {1: 0.0, 2: 0.0}  # when each kind's pending block got its first row
        self.optimized: dict | None = None  # optimize_rrd's answer after close (None: not run)
        self.sent_rows = {1: 0, 2: 0, 3: 0}
        self.dropped_rows = 0
        self._backlog = bytearray()
        self.viewer = None
        self.native = None
        if config.serve:
            self.viewer = serve_web_viewer(None, *config.serve_ports)
            print(f"telemetry: web viewer at {self.viewer.url} (127.0.0.1 only)", flush=True)
        if config.spawn:
            self.native = NativeViewer(config.spawn_port)
        ctx = mp.get_context("spawn")  # a fresh interpreter: nothing of the loop's state, no fork hazards
        reader, writer = ctx.Pipe(duplex=False)
        self._proc = ctx.Process(target=_writer_main, args=(reader, config), daemon=True)
        self._proc.start()
        reader.close()
        self._conn = writer  # raw framed bytes go on its descriptor, not pickles
        self._w = writer.fileno()
        os.set_blocking(self._w, False)
        # A pipe of 1 MiB where the OS allows (Linux; 64 KiB otherwise): what is in the pipe outlives
        # a SIGKILL of this process (the writer drains it), what waits in the backlog here does not —
        # and the writer takes a second or two to start (importing Rerun) while the flight goes on.
        with contextlib.suppress(AttributeError, OSError):
            import fcntl

            fcntl.fcntl(self._w, fcntl.F_SETPIPE_SZ, 1 << 20)

    # hot path -------------------------------------------------------------------------
    def cycle(self, row: tuple) -> None:
        self._add(1, row)

    def truth(self, row: tuple) -> None:
        self._add(2, row)

    def _add(self, kind: int, row: tuple) -> None:
        rows = self.rows[kind]
        now = time.perf_counter()
        if not rows:
            self._first_wall[kind] = now
        rows.append(row)
        if len(rows) >= self.config.batch or now - self._first_wall[kind] >= self.config.batch_s:
            self._ship(kind)

    def health(self, row: tuple) -> None:
        self.rows[3].append(row)
        self._ship(3)

    def series(self, base: str, columns: tuple[str, ...], rows) -> None:
        """Any other scalar series (not on the hot path): ``base/<column>`` over ``rows`` of
        ``(t, value, ...)``, sent as one block."""
        a = np.asarray(rows, dtype=np.float64).reshape(-1, len(columns) + 1)
        name = f"{base}|{','.join(columns)}".encode()
        payload = struct.pack("<I", len(name)) + name + a.tobytes()
        self._backlog += _HEADER.pack(4, len(payload), 1) + payload
        self._pump()

    def _ship(self, kind: int) -> None:
        rows = self.rows[kind]
        if not rows:
            return
        a = np.asarray(rows, dtype=np.float64)
        self.rows[kind] = []
        block = _HEADER.pack(kind, a.shape[0], a.shape[1]) + a.tobytes()
        if len(self._backlog) + len(block) > BACKLOG_LIMIT_BYTES:
            self.dropped_rows += a.shape[0]
            return
        self._backlog += block
        self.sent_rows[kind] += a.shape[0]
        self._pump()

    def _pump(self) -> None:
        try:
            n = os.write(self._w, self._backlog)
        except BlockingIOError:
            return
        except BrokenPipeError:  # the writer is gone: count what cannot be delivered
            self.dropped_rows += sum(self.sent_rows.values())
            self._backlog.clear()
            return
        del self._backlog[:n]

    # after the flight ------------------------------------------------------------------
    def close(self, timeout_s: float = 60.0) -> None:
        for kind in (1, 2, 3):
            self._ship(kind)
        os.set_blocking(self._w, True)
        if self._backlog:
            os.write(self._w, bytes(self._backlog))
            self._backlog.clear()
        self._conn.close()
        self._proc.join(timeout_s)
        if self.config.rrd and self._proc.exitcode == 0:
            self.optimized = optimize_rrd(self.config.rrd)

    def report(self) -> dict:
        return {"rows_sent": {"cycle": self.sent_rows[1], "truth": self.sent_rows[2], "health": self.sent_rows[3]},
                "dropped_rows": self.dropped_rows, "rrd": self.config.rrd, "rrd_optimized": self.optimized}  # fmt: skip


def optimize_rrd(path: str | Path, timeout_s: float = 120.0) -> dict:
    """Merge the recording's chunks once it is complete (``rerun rrd optimize``, the viewer's own
    tool, into a temporary file that then replaces it). While the flight runs the writer sends a
    chunk per series every ~0.1 s of wall time, so that a killed process loses little; those
    thousands of small chunks were nearly half of the file (the main job's: 5006 chunks → 119,
    12.0 → 6.85 MB in 0.7 s; docs/telemetry.md). The answer: ``{"bytes_before", "bytes_after"}``, or ``{"error"}``
    with the file left as written."""
    path = Path(path)
    tmp = path.with_name(path.name + ".optimizing")
    before = path.stat().st_size
    try:
        done = subprocess.run([sys.executable, "-m", "rerun", "rrd", "optimize", str(path), "-o", str(tmp)],
                              capture_output=True, text=True, timeout=timeout_s)  # fmt: skip
    except (OSError, subprocess.TimeoutExpired) as exc:
        tmp.unlink(missing_ok=True)
        return {"error": f"{type(exc).__name__}: {exc}"}
    if done.returncode != 0 or not tmp.exists() or tmp.stat().st_size == 0:
        tmp.unlink(missing_ok=True)
        lines = (done.stderr or done.stdout).strip().splitlines()
        return {"error": f"rerun rrd optimize exited {done.returncode}: {lines[-1] if lines else ''}"}
    os.replace(tmp, path)
    return {"bytes_before": before, "bytes_after": path.stat().st_size}


def display_problem() -> str | None:
    """Why a native viewer cannot open here (None: it can): on Linux and the BSDs it needs an X11
    or Wayland display; a headless machine has neither."""
    if sys.platform.startswith(("linux", "freebsd", "openbsd", "netbsd")) and not (
            os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):  # fmt: skip
        return ("no display here (DISPLAY and WAYLAND_DISPLAY are unset): use --serve for the web viewer, "
                "or open the saved recording on a machine with a screen: rerun FILE.rrd")  # fmt: skip
    if not shutil.which("rerun"):
        return "the rerun viewer is not on PATH (pip install rerun-sdk)"
    return None


class NativeViewer:
    """The native Rerun viewer, listening for the recording on 127.0.0.1 only (Rerun's own
    ``spawn`` listens on every interface). It outlives the flight: the user closes it."""

    def __init__(self, port: int = 9876) -> None:
        self.port = port
        self.proc = subprocess.Popen([shutil.which("rerun") or "rerun", "--bind", "127.0.0.1", "--port", str(port),
                                      "--expect-data-soon"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                                     start_new_session=True)  # fmt: skip


class ViewerServer:
    """The ``rerun`` CLI serving the web viewer (and a gRPC proxy for live data) on 127.0.0.1 only.

    ``stop()`` ends the whole process group: the ``rerun`` script runs the viewer binary as a
    child, and terminating the script alone leaves the binary serving (and spinning a core)."""

    def __init__(self, rrd: str | None, grpc_port: int = 9876, web_port: int = 9090) -> None:
        exe = shutil.which("rerun")
        cmd = [exe] if exe else [sys.executable, "-m", "rerun"]
        cmd += ["--serve-web", "--bind", "127.0.0.1", "--port", str(grpc_port), "--web-viewer-port", str(web_port)]
        if rrd:
            cmd.append(str(rrd))
        self.grpc_port, self.web_port = grpc_port, web_port
        self.proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.web_port}/?url=rerun%2Bhttp%3A%2F%2F127.0.0.1%3A{self.grpc_port}%2Fproxy"

    def stop(self) -> None:
        try:
            os.killpg(self.proc.pid, signal.SIGTERM)
            self.proc.wait(10)
        except (ProcessLookupError, subprocess.TimeoutExpired):
            with contextlib.suppress(ProcessLookupError):
                os.killpg(self.proc.pid, signal.SIGKILL)
            self.proc.wait(10)


def serve_web_viewer(rrd: str | None, grpc_port: int = 9876, web_port: int = 9090) -> ViewerServer:
    return ViewerServer(rrd, grpc_port, web_port)


def cycle_row(t: float, ref, out, state, cycle_s: float = math.nan, latency_s: float = math.nan) -> tuple:
    """One :data:`CYCLE` row from a control step's reference, output and state estimate."""
    return (t, *ref.position_m, *state.position_m, *out.attitude_ref_rad.tolist(), *state.euler_rad, out.thrust_n,
            *out.moments_nm.tolist(), *out.levels.tolist(), *out.sliding.tolist(), *out.errors.tolist(),
            *state.velocity_m_s, cycle_s * 1e6, latency_s * 1e6)  # fmt: skip


def truth_rows(record: dict) -> np.ndarray:
    """:data:`TRUTH` rows from a plant record (``sim.board_server`` or the in-process runner's)."""
    return np.column_stack([record["t"], record["position"], record["euler"], record["velocity"],
                            record["quaternion"], record["disturbance"]])  # fmt: skip


def write_truth(tel: Telemetry, rows: np.ndarray) -> None:
    for r in rows:
        tel.truth(tuple(r))


def rrd_series(path: str | Path) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Every scalar series in an ``.rrd`` file, read back with Rerun's own reader:
    ``{entity: (sim_time s, values)}``, sorted by time."""
    from rerun.chunk import RrdReader

    out: dict[str, list] = {}
    for ch in RrdReader(str(Path(path))).stream():
        if ch.is_static or not ch.num_rows or "sim_time" not in ch.timeline_names:
            continue
        b = ch.to_record_batch()
        names = b.schema.names
        if "Scalars:scalars" not in names:
            continue
        t = b.column(names.index("sim_time")).to_numpy(zero_copy_only=False).astype("timedelta64[ns]")
        v = b.column(names.index("Scalars:scalars")).to_pylist()
        out.setdefault(ch.entity_path.lstrip("/"), []).append((t.astype(np.int64) * 1e-9, np.array([x[0] for x in v])))
    series = {}
    for k, parts in out.items():
        t = np.concatenate([p[0] for p in parts])
        v = np.concatenate([p[1] for p in parts])
        order = np.argsort(t, kind="stable")
        series[k] = (t[order], v[order])
    return series


def attach(companion, tel: Telemetry) -> None:
    """Wire a companion's observers to ``tel``: a cycle row per control step, a health row
    per second (link counters, message rates, deadline misses, telemetry drops)."""
    last = {"t": None, "rx": 0, "tx": 0, "misses": 0}

    def on_cycle(t, ref, out, state, cycle_s, latency_s):
        tel.cycle(cycle_row(t, ref, out, state, cycle_s, latency_s))

    def on_health(t, c):
        st = c.link.stats
        rx, tx = sum(st.received.values()), sum(st.sent.values())
        last["misses"] = c.loop.deadline_misses + c.superseded_samples  # late, or never answered
        dt = t - last["t"] if last["t"] is not None else 0.0
        rate_rx = (rx - last["rx"]) / dt if dt > 0 else 0.0
        rate_tx = (tx - last["tx"]) / dt if dt > 0 else 0.0
        last.update(t=t, rx=rx, tx=tx)
        tel.health((t, rate_rx, rate_tx, st.malformed, st.unknown, st.foreign, st.lost, sum(st.rejected.values()),
                    last["misses"], tel.dropped_rows))  # fmt: skip

    companion.on_cycle = on_cycle
    companion.on_health = on_health
