"""Fan-disturbance bench tests: the paper's Figure 10 rig as a procedure (``ftfosmc bench PLAN``).

A plan (``hil/bench/*.toml``) holds the vehicle at a hover point and runs a fan on it: each run a
speed profile (a step, a ramp, a 1 − cos gust, a sinusoid) for ``on_s`` seconds, then ``recovery_s``
with the fan off, every run repeated ``repetitions`` times, each judged by its criteria — the
largest deviation from the hover point, the time back into a band after the fan stops, the
largest tilt, the moments' effort. The fan is switched the way a rig's is, through the flight
board: a relay (``MAV_CMD_DO_SET_RELAY``: on at the fan's one speed, off) or a servo output
(``MAV_CMD_DO_SET_SERVO``: the PWM sets the speed, streamed at ``update_hz`` through the
profile), sent by the companion at the plan's times and acknowledged by the board.

Or the operator switches it (``switch = "operator"``): at each switch the bench prompts on the
console and the schedule waits for the operator's Enter, its time the fan's confirmed time —
the run's clock then runs from that time (a late switch is a later run, never a shorter one).

``--sitl`` (the default) flies the plan against the bundled plant over MAVLink, the plant's board
owning the fan (``[disturbances.bench_fan]``; an operator's fan is the board's servo there,
switched at the plan's times): the report has, per run, what was commanded and when, when the board switched the
fan (its own clock) and the criteria from the plant's truth. ``--connect`` flies it on a vehicle
through the companion (:func:`run_bench_connected`): the same commands to the board's relay or
servo output, confirmed by its ``COMMAND_ACK`` (or by the operator), the criteria from what the
companion knows — its estimate, or a simulator's ``HIL_STATE_QUATERNION`` truth when the board
sends one; then the plan's simulated twin, flown in SITL at the times the fan actually switched,
beside it in the report.

Bench safety, as a rig needs it: a plan must say the vehicle is tethered or give a geofence
(``[safety]``), or it is refused; a run that crosses its criteria's ``hard_deviation_m`` stops the
fan and lands the vehicle (``bench_hard_limit``, a failed flight), the runs after it not flown.
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np

from firmware_link.files import ConfigError, dump_toml
from hil.bench_plan import (
    MAV_CMD_DO_SET_RELAY,
    MAV_CMD_DO_SET_SERVO,
    Bench,
    BenchPlan,
    Window,
    jet_factor,
    scenario_data,
    schedule,
)
from hil.bench_report import bench_markdown, figure
from sim.disturbances import AirProfile


class Operator:
    """The person at the fan's switch: each prompt written to ``out``, confirmed by the next line
    read from ``source`` (on a thread of its own: the control loop never waits on a keyboard).
    Lines typed before a prompt confirm nothing (counted in ``early``)."""

    def __init__(self, source=None, out=None) -> None:
        import queue
        import sys
        import threading

        self.out = out or sys.stderr
        self._lines: queue.SimpleQueue = queue.SimpleQueue()
        self.early = 0
        src = source or sys.stdin

        def read() -> None:
            for _line in src:
                self._lines.put(True)

        threading.Thread(target=read, name="bench-operator", daemon=True).start()

    def _drain(self) -> int:
        n = 0
        while not self._lines.empty():
            self._lines.get_nowait()
            n += 1
        return n

    def prompt(self, text: str) -> None:
        self.early += self._drain()
        lead = "\n" if getattr(self.out, "isatty", lambda: False)() else ""  # off the progress line
        print(f"{lead}bench: {text}; press Enter when it is done", file=self.out, flush=True)

    def confirmed(self) -> bool:
        if self._lines.empty():
            return False
        self._lines.get_nowait()
        return True


class FanSchedule:
    """The companion's task that runs the plan: switches the fan at the plan's times (mission
    clock), streams a servo fan's PWM through the run's profile, and stops the fan and lands the
    vehicle when a run crosses its hard limit.

    ``commands``: what it asked for, (IMU time s, command, instance, value, window index), the
    command 0 for a prompt to the operator. With an ``operator`` the schedule waits at each
    switch for the operator's confirmation (``confirmations``: (IMU time s, window, value)) and
    shifts the rest of the plan by the wait, the mission's length with it; no confirmation in
    ``fan.confirm_timeout_s`` lands the vehicle (``bench_operator_timeout``). Without one, an
    operator plan's fan is switched as a servo (the SITL plant's stand-in for the person).
    ``windows`` are updated in place to the times the fan actually switched."""

    def __init__(self, plan: BenchPlan, windows: list[Window], operator: Operator | None = None) -> None:
        self.plan = plan
        self.windows = windows
        self.operator = operator
        self.switch = "operator" if operator is not None else ("relay" if plan.fan.switch == "relay" else "servo")
        self.commands: list[tuple[float, int, int, float, int]] = []
        self.confirmations: list[tuple[float, int, float]] = []
        self.aborted: tuple[float, int, float] | None = None  # (mission s, window, deviation m)
        self.abort_reason: str | None = None
        self._k = 0  # the window now or next
        self._on = False
        self._next_servo = -math.inf
        self._pending: tuple[float, float, float] | None = None  # operator: (prompted at s, planned s, value)
        self.companion = None

    def _send(self, comp, t: float, command: int, instance: int, value: float, k: int) -> None:
        c, mav = comp.board.opts, comp.link.codec.mav
        comp.link.send(mav.command_long_encode(c.target_system, c.target_component, command, 0, float(instance),
                                               float(value), 0, 0, 0, 0, 0))  # fmt: skip
        self.commands.append((t, command, instance, value, k))

    def _switch(self, comp, t: float, k: int, speed_m_s: float) -> None:
        f = self.plan.fan
        if self.switch == "relay":
            self._send(comp, t, MAV_CMD_DO_SET_RELAY, f.relay, 1.0 if speed_m_s > 0.0 else 0.0, k)
        elif self.switch == "servo":
            frac = min(max(speed_m_s / f.max_speed_m_s, 0.0), 1.0)
            pwm = round(f.pwm_off_us + frac * (f.pwm_full_us - f.pwm_off_us))
            self._send(comp, t, MAV_CMD_DO_SET_SERVO, f.servo, pwm, k)
        else:
            run = self.plan.runs[self.windows[k].run].name
            what = f"switch the fan ON at {speed_m_s:g} m/s" if speed_m_s > 0.0 else "switch the fan OFF"
            self.operator.prompt(f"run {k + 1}/{len(self.windows)} '{run}': {what}")
            self.commands.append((t, 0, 0, speed_m_s, k))

    def _shift(self, k: int, delta_s: float, on: bool) -> None:
        """The operator confirmed ``delta_s`` after the planned time: the rest of the plan later by
        that much (the window's on-time too when it was the switch-on)."""
        w = self.windows[k]
        if on:
            w.on_s += delta_s
        w.off_s += delta_s
        w.end_s += delta_s
        for later in self.windows[k + 1:]:
            later.on_s += delta_s
            later.off_s += delta_s
            later.end_s += delta_s

    def profile(self, k: int) -> AirProfile:
        r = self.plan.runs[self.windows[k].run]
        speed = self.plan.fan.max_speed_m_s if r.speed_m_s is None else r.speed_m_s
        return AirProfile(r.shape, (1.0, 0.0, 0.0), speed, 0.0, r.on_s, r.rise_s, r.amplitude_m_s, r.frequency_hz)

    def _abort(self, comp, state, t: float, tm: float, why: str, dev: float, detail: str) -> None:
        self.aborted = (tm, self._k, dev)
        self.abort_reason = why
        if self._on or self._pending is not None:
            self._switch(comp, t, self._k, 0.0)
            self._on = False
            self._pending = None
        comp.core.fail(why, t, detail, state)
        self._k = len(self.windows)

    def _operator(self, comp, state, t: float, tm: float) -> bool:
        """An operator's switch outstanding: confirmed now (True: the schedule goes on), or still
        waiting (False), or timed out (the bench lands the vehicle)."""
        prompted, planned, value, duration = self._pending
        d = comp.core.director
        if self.operator.confirmed():
            self.confirmations.append((t, self._k, value))
            self._shift(self._k, tm - planned, on=value > 0.0)
            d.duration = duration + (tm - planned)  # the mission later by as much (held so while waiting)
            self._on = value > 0.0
            self._pending = None
            return True
        # Waiting: the mission does not end under it (a lockstep flight runs its remaining seconds
        # in less wall time than an operator takes to press Enter: measured, the flight landed first).
        d.duration = max(d.duration, duration + (tm - planned))
        if tm - prompted > self.plan.fan.confirm_timeout_s:
            self._abort(comp, state, t, tm, "bench_operator_timeout", 0.0,
                        f"no confirmation of the fan's switch in run {self._k} within "
                        f"{self.plan.fan.confirm_timeout_s:g} s")  # fmt: skip
        return False

    def __call__(self, t: float, comp, state) -> None:
        self.companion = comp
        d = comp.core.director
        if d.mission_start_s is None or d.phase != "mission" or self._k >= len(self.windows):
            if self._on and d.phase != "mission":  # the mission ended (or a failsafe): the fan off
                self._switch(comp, t, self._k, 0.0)
                self._on = False
            return
        tm = t - d.mission_start_s
        if self._pending is not None and not self._operator(comp, state, t, tm):
            self._watch(comp, state, t, tm)
            return
        w = self.windows[self._k]
        if not self._on and w.on_s <= tm < w.off_s:
            self._next_servo = -math.inf
            if self.switch == "operator":
                self._switch(comp, t, self._k, self.profile(self._k).speed(0.0))
                self._pending = (tm, w.on_s, self.profile(self._k).speed(0.0), d.duration)
                return
            self._on = True
        if self._on:
            if tm >= w.off_s:
                self._switch(comp, t, self._k, 0.0)
                if self.switch == "operator":
                    self._pending = (tm, w.off_s, 0.0, d.duration)
                    return
                self._on = False
            elif self.switch == "operator":
                pass  # on, as confirmed, until the off-time's prompt
            elif self.switch == "relay":
                if not self.commands or self.commands[-1][4] != self._k:
                    self._switch(comp, t, self._k, 1.0)
            elif tm >= self._next_servo:
                self._switch(comp, t, self._k, self.profile(self._k).speed(tm - w.on_s))
                self._next_servo = tm + 1.0 / self.plan.fan.update_hz
        if self._watch(comp, state, t, tm):
            return
        if tm >= w.end_s:
            self._k += 1

    def _watch(self, comp, state, t: float, tm: float) -> bool:
        """The hard limit and the geofence, from the run's switch-on: crossed, the fan off and the
        vehicle landed (True)."""
        w = self.windows[self._k]
        hover = self.plan.hover_m
        p = state.position_m
        dev = math.sqrt(sum((p[i] - hover[i]) ** 2 for i in range(3)))
        hard = self.plan.runs[w.run].criteria.hard_deviation_m
        fence = self.plan.safety.geofence_m
        if tm >= w.on_s and (dev > hard or (fence is not None and dev > fence)):
            why = "bench_hard_limit" if dev > hard else "bench_geofence"
            self._abort(comp, state, t, tm, why, dev, f"{dev:.2f} m from the hover point in run {self._k}")
            return True
        return False


def judge(plan: BenchPlan, windows: list[Window], rec, aborted, implied: np.ndarray | None = None,
          truth_wind: bool = True) -> list[dict]:
    """Each repetition's criteria from the record (mission clock), pass or fail each; with
    ``implied`` (:func:`implied_force`) the horizontal wind force the estimate implies, beside the
    plant's unless there is no plant (``truth_wind`` False: a vehicle's record has no wind)."""
    t = rec.t
    dev = np.linalg.norm(rec.position - np.asarray(plan.hover_m), axis=1)
    c_tilt = np.cos(rec.euler[:, 0]) * np.cos(rec.euler[:, 1])
    tilt = np.degrees(np.arccos(np.clip(c_tilt, -1.0, 1.0)))
    dt = float(t[1] - t[0]) if len(t) > 1 else 0.0
    out = []
    for k, w in enumerate(windows):
        r = plan.runs[w.run]
        c = r.criteria
        row = {"window": k, "run": r.name, "repetition": w.repetition, "on_s": w.on_s, "off_s": w.off_s,
               "end_s": w.end_s}  # fmt: skip
        sel = (t >= w.on_s) & (t < w.end_s)
        if aborted is not None and k > aborted[1]:
            row.update({"flown": False, "passed": False, "failed": ["not_flown: the bench stopped before it"]})
            out.append(row)
            continue
        if not sel.any():
            row.update({"flown": False, "passed": False, "failed": ["not_flown: no record of it"]})
            out.append(row)
            continue
        after = (t >= w.off_s) & (t < w.end_s)
        inside = dev[after] <= c.recovery_band_m
        recovery = None
        if inside.size and inside[-1]:
            outside = np.nonzero(~inside)[0]
            recovery = float(t[after][outside[-1] + 1] - w.off_s) if outside.size else 0.0
        effort = float(np.sum(rec.inputs[sel, 1:4] ** 2) * dt)
        row.update({"flown": True, "max_deviation_m": float(dev[sel].max()), "recovery_s": recovery,
                    "max_tilt_deg": float(tilt[sel].max()), "effort": effort})  # fmt: skip
        if truth_wind:
            row["wind_force_max_n"] = float(np.linalg.norm(rec.disturbance[sel, :3], axis=1).max())
        if implied is not None and not truth_wind:
            row["implied_force_max_n"] = float(np.linalg.norm(implied[sel, :2], axis=1).max())
        elif implied is not None:
            true_h = np.linalg.norm(rec.disturbance[sel, :2], axis=1)
            est_h = np.linalg.norm(implied[sel, :2], axis=1)
            row["implied_force_max_n"] = float(est_h.max())
            err = implied[sel, :2] - rec.disturbance[sel, :2]
            row["implied_force_rms_error_n"] = float(np.sqrt(np.mean(err**2)))
            row["wind_force_horizontal_max_n"] = float(true_h.max())
        failed = []
        if row["max_deviation_m"] > c.max_deviation_m:
            failed.append(f"max_deviation: {row['max_deviation_m']:.3f} m > {c.max_deviation_m} m")
        if recovery is None or recovery > c.max_recovery_s:
            got = "never" if recovery is None else f"{recovery:.2f} s"
            failed.append(f"recovery: {got} into {c.recovery_band_m} m > {c.max_recovery_s} s")
        if row["max_tilt_deg"] > c.max_tilt_deg:
            failed.append(f"max_tilt: {row['max_tilt_deg']:.1f} deg > {c.max_tilt_deg} deg")
        if c.max_effort is not None and effort > c.max_effort:
            failed.append(f"effort: {effort:.4g} > {c.max_effort}")
        if aborted is not None and k == aborted[1]:
            failed.append(f"hard_limit: {aborted[2]:.2f} m > {c.hard_deviation_m} m (the bench stopped)")
        row["passed"] = not failed
        row["failed"] = failed
        out.append(row)
    return out


def implied_force(rec, mass_kg: float, gravity_m_s2: float, smooth_s: float = 0.1) -> np.ndarray:
    """The external force (world, N) the companion's own view implies, step by step: its estimated
    acceleration (the estimated velocity differenced, averaged over ``smooth_s``) against what its
    thrust along its estimated attitude gives, ``m (a + g e3) − T R e3`` — the fan's push as the
    estimator sees it, for the report beside the plant's true wind force."""
    t = rec.t
    n = len(t)
    if n < 3:
        return np.zeros((n, 3))
    dt = float(t[1] - t[0])
    a = np.gradient(rec.est_velocity, dt, axis=0)
    k = max(int(round(smooth_s / dt)), 1)
    if k > 1:
        kernel = np.ones(k) / k
        a = np.column_stack([np.convolve(a[:, i], kernel, mode="same") for i in range(3)])
    phi, theta, psi = rec.est_euler[:, 0], rec.est_euler[:, 1], rec.est_euler[:, 2]
    body_z = np.column_stack([np.cos(phi) * np.sin(theta) * np.cos(psi) + np.sin(phi) * np.sin(psi),
                              np.cos(phi) * np.sin(theta) * np.sin(psi) - np.sin(phi) * np.cos(psi),
                              np.cos(phi) * np.cos(theta)])  # fmt: skip
    gravity = np.array([0.0, 0.0, gravity_m_s2])
    return mass_kg * (a + gravity) - rec.inputs[:, :1] * body_z


def fan_timing(windows: list[Window], commands: list, events: list[dict], mission_start_s: float) -> list[dict]:
    """Each command with the board's switch of it: the commanded time (the IMU sample it was sent
    after), the board's time of the switch, both on the mission clock."""
    out = []
    ev = list(events)
    for t_cmd, command, _instance, value, k in commands:
        match = next((e for e in ev if e["t_s"] >= t_cmd - 1e-9), None)
        if match is not None:
            ev.remove(match)
        out.append({"window": k, "command": COMMAND_NAMES.get(command, str(command)),
                    "value": value, "commanded_s": t_cmd - mission_start_s,
                    "switched_s": None if match is None else match["t_s"] - mission_start_s,
                    "speed_m_s": None if match is None else match["speed_m_s"]})  # fmt: skip
    return out


COMMAND_NAMES = {MAV_CMD_DO_SET_RELAY: "relay", MAV_CMD_DO_SET_SERVO: "servo", 0: "operator"}
MAV_RESULT_ACCEPTED = 0


def confirmed_timing(commands: list, acks: list, confirmations: list, mission_start_s: float) -> list[dict]:
    """On a vehicle: each command with what confirmed it — the board's ``COMMAND_ACK`` of that
    command (its result; ``confirmed_s`` only if accepted) or the operator's Enter — both times
    on the mission clock (the IMU sample the companion saw it after)."""
    out = []
    acks, conf = list(acks), list(confirmations)
    for t_cmd, command, _instance, value, k in commands:
        row = {"window": k, "command": COMMAND_NAMES.get(command, str(command)), "value": value,
               "commanded_s": t_cmd - mission_start_s, "confirmed_s": None, "result": None}  # fmt: skip
        if command == 0:
            match = next((c for c in conf if c[1] == k and c[2] == value and c[0] >= t_cmd - 1e-9), None)
            if match is not None:
                conf.remove(match)
                row.update(confirmed_s=match[0] - mission_start_s, result="operator")
        else:
            match = next((a for a in acks if a[1] == command and a[0] >= t_cmd - 1e-9), None)
            if match is not None:
                acks.remove(match)
                row["result"] = match[2]
                if match[2] == MAV_RESULT_ACCEPTED:
                    row["confirmed_s"] = match[0] - mission_start_s
        out.append(row)
    return out


def _prepare(b: Bench, out: Path, windows: list[Window] | None) -> tuple[list[Window], Path, object]:
    """The safety check, the schedule and the scenario (written to ``out/scenario.toml``)."""
    from hil.scenario_file import parse_scenario

    plan = b.plan
    if not plan.safety.tether and plan.safety.geofence_m is None:
        raise ConfigError("bench.safety: confirm a tether (tether = true) or give a geofence (geofence_m): a bench "
                          "run pushes the vehicle by design")  # fmt: skip
    out.mkdir(parents=True, exist_ok=True)
    windows = windows if windows is not None else schedule(plan)
    data = scenario_data(plan, windows[-1].end_s + 1.0)
    path = out / "scenario.toml"
    path.write_text(dump_toml(data, f"the scenario of bench plan {b.path.name}"))
    return windows, path, parse_scenario(data, path)


def _not_flown(plan: BenchPlan, windows: list[Window]) -> list[dict]:
    return [{"window": k, "run": plan.runs[w.run].name, "repetition": w.repetition, "flown": False, "passed": False,
             "failed": ["not_flown: the flight has no record"]} for k, w in enumerate(windows)]  # fmt: skip


def _forces(rec, scenario, out: Path, truth_wind: bool) -> np.ndarray | None:
    """The force the estimate implies, and ``forces.parquet`` at 50 Hz (the plant's wind beside it in SITL)."""
    from hil.campaign import write_table

    if rec is None or not len(rec.t):
        return None
    v = scenario.plant.vehicle
    implied = implied_force(rec, v.mass_kg, v.gravity_m_s2)
    step = max(int(round(scenario.plant.rate_hz / 50.0)), 1)
    axes = tuple(enumerate("xyz"))
    write_table([{"t_s": float(rec.t[i]),
                  **({f"wind_{a}_n": float(rec.disturbance[i, j]) for j, a in axes} if truth_wind else {}),
                  **{f"implied_{a}_n": float(implied[i, j]) for j, a in axes}}
                 for i in range(0, len(rec.t), step)], out / "forces.parquet")  # fmt: skip
    return implied


def _write(b: Bench, out: Path, windows: list[Window], rec, implied, report: dict, twin_rec=None) -> dict:
    from hil.campaign import write_table

    (out / "bench.json").write_text(json.dumps(report, indent=1, default=str))
    write_table([{k: (", ".join(v) if isinstance(v, list) else v) for k, v in r.items()} for r in report["runs"]],
                out / "runs.parquet")  # fmt: skip
    (out / "bench.md").write_text(bench_markdown(report))
    figure(b.plan, windows, rec, out / "bench.png", implied, twin_rec=twin_rec)
    return report


def _sitl_bench(b: Bench, out: Path, rrd: bool, windows: list[Window] | None = None) -> tuple[dict, object]:
    from hil.sitl import run_sitl
    from hil.telemetry import TelemetryConfig

    plan = b.plan
    windows, path, scenario = _prepare(b, out, windows)
    task = FanSchedule(plan, windows)
    tel = TelemetryConfig(rrd=str(out / "metrics.rrd"), name=f"bench {plan.name}") if rrd else None
    # force: a plan flies its fans whatever the pre-flight check predicts — characterising the response
    # up to failure is what a bench is for, and its criteria judge it.
    metrics, result = run_sitl(scenario, str(path), mode="motors", companion_hook=lambda c: c.tasks.append(task),
                               telemetry=tel, tlog=str(out / "metrics.tlog"), workdir=out / "plant",
                               force=True)  # fmt: skip
    t0 = metrics["phases"]["mission_start_s"]
    rec = result.record if result is not None else None
    implied = _forces(rec, scenario, out, truth_wind=True)
    runs = judge(plan, windows, rec, task.aborted, implied) if implied is not None else _not_flown(plan, windows)
    events = metrics["plant"].get("fan", {}).get("events", [])
    acks = task.companion.command_acks if task.companion is not None else []
    report = {
        "plan": plan.name, "plan_file": str(b.path), "where": "sitl", "judged_on": "truth (the plant's record)",
        "switch": plan.fan.switch if plan.fan.switch != "operator" else "servo (the operator's stand-in)",
        "jet_factor": jet_factor(plan), "flight_ok": metrics["flight_ok"],
        "flight_failures": metrics["verdict"].get("reasons", []), "aborted": task.aborted,
        "passed": all(r["passed"] for r in runs), "runs": runs,
        "fan": fan_timing(windows, task.commands, events, t0 or 0.0),
        "acks": [{"t_s": a[0], "command": a[1], "result": a[2]} for a in acks],
        "files": {"rrd": str(out / "metrics.rrd") if rrd else None, "tlog": str(out / "metrics.tlog")},
    }  # fmt: skip
    return _write(b, out, windows, rec, implied, report), rec


def run_bench(b: Bench, out: Path, *, rrd: bool = True, windows: list[Window] | None = None) -> dict:
    """Fly the plan against the bundled plant over MAVLink (lockstep SITL) and write the report:
    ``bench.json``, ``runs.parquet``, ``forces.parquet`` (the plant's wind force and the one the
    estimate implies, 50 Hz), ``bench.md``, ``bench.png``, the scenario flown, and the flight's
    recording (``metrics.rrd``) and tlog. ``windows``: the runs' times (default: the plan's)."""
    return _sitl_bench(b, out, rrd, windows)[0]


#: What the report sets side by side, real and twin, per run.
TWIN_FIELDS = ("max_deviation_m", "recovery_s", "max_tilt_deg", "effort", "implied_force_max_n")


def run_bench_connected(b: Bench, url: str, out: Path, *, lockstep: bool = False, key: bytes | None = None,
                        baud: int = 921600, rrd: bool = True, twin: bool = True, operator: Operator | None = None,
                        rt_priority: int = 50, status=None) -> dict:  # fmt: skip
    """Fly the plan on a vehicle through the companion (``url``: its board, any pymavlink
    connection; real time unless ``lockstep``, for a simulator), the fan switched through the board
    (or by ``operator``, an :class:`Operator`; the console's by default for an operator plan), each
    switch's confirmation recorded; judge the runs on what the companion knows (a simulator's
    truth if it streams ``HIL_STATE_QUATERNION``, else its estimate), then fly the simulated twin
    (``out/twin``: the same plan in SITL at the times the fan actually switched) and put the two
    side by side. ``status``: called with the companion once it exists (a progress line)."""
    from dataclasses import replace

    from hil.session import FlightOptions, companion_result, flight_session
    from hil.telemetry import TelemetryConfig

    plan = b.plan
    windows, path, scenario = _prepare(b, out, None)
    if plan.fan.switch == "operator" and operator is None:
        operator = Operator()
    tlog = out / "metrics.tlog"
    options = FlightOptions(mode="motors", lockstep=lockstep, rt_priority=rt_priority, tlog=str(tlog),
                            scenario_arg=str(path), key=key, baud=baud, force=True)  # fmt: skip (as above)
    tel = TelemetryConfig(rrd=str(out / "metrics.rrd"), name=f"bench {plan.name} (vehicle)") if rrd else None
    task = FanSchedule(plan, windows, operator if plan.fan.switch == "operator" else None)
    with flight_session(scenario, url, options, telemetry=tel) as companion:  # (the vehicle's streams in the tlog)
        companion.tasks.append(task)
        if status is not None:
            status(companion)
        flown = companion.run()
    # An operator's waits lengthened the mission.
    flown_scenario = replace(scenario, plant=replace(scenario.plant, duration_s=companion.core.director.duration))
    result = companion_result(companion, flown, flown_scenario)
    m = result.metrics()
    rec = result.record
    implied = _forces(rec, scenario, out, truth_wind=False)
    runs = judge(plan, windows, rec, task.aborted, implied, truth_wind=False) if implied is not None else \
        _not_flown(plan, windows)  # fmt: skip
    t0 = flown["phases"]["mission_start_s"] or 0.0
    report = {
        "plan": plan.name, "plan_file": str(b.path), "where": url, "clock": "lockstep" if lockstep else "realtime",
        "judged_on": result.verdict_source, "switch": plan.fan.switch, "jet_factor": jet_factor(plan),
        "flight_ok": m["flight_ok"], "flight_failures": m["verdict"].get("reasons", []), "aborted": task.aborted,
        "abort_reason": task.abort_reason, "passed": all(r["passed"] for r in runs), "runs": runs,
        "fan": confirmed_timing(task.commands, companion.command_acks, task.confirmations, t0),
        "acks": [{"t_s": a[0], "command": a[1], "result": a[2]} for a in companion.command_acks],
        "operator": {"prompts": sum(1 for c in task.commands if c[1] == 0),
                     "early_lines": operator.early} if operator is not None else None,
        "companion": {"outcome": flown["outcome"], "failsafes": flown["failsafes"]},
        "files": {"rrd": str(out / "metrics.rrd") if rrd else None, "tlog": str(tlog)},
    }  # fmt: skip
    twin_rec = None
    if twin:
        tw, twin_rec = _sitl_bench(b, out / "twin", rrd, [dataclasses.replace(w) for w in windows])
        report["twin"] = {"folder": str(out / "twin"), "passed": tw["passed"], "flight_ok": tw["flight_ok"],
                          "runs": [{"window": r["window"], "run": r["run"], "repetition": r["repetition"],
                                    **{f"{f}_real": r.get(f) for f in TWIN_FIELDS},
                                    **{f"{f}_twin": t.get(f) for f in TWIN_FIELDS},
                                    "passed_real": r["passed"], "passed_twin": t["passed"]}
                                   for r, t in zip(runs, tw["runs"], strict=True)]}  # fmt: skip
    return _write(b, out, windows, rec, implied, report, twin_rec=twin_rec)
