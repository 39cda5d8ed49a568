"""Real-time scheduling for the companion's loop, as flight stacks on Linux take it.

PX4 on Linux runs its control tasks under ``SCHED_FIFO`` with the process memory locked; the
companion does the same when permitted: ``SCHED_FIFO`` at ``priority`` (1–99), pinned to ``cpu``
if given, and memory locked (``mlockall(MCL_CURRENT | MCL_FUTURE)``) only when asked — measured
here, a Python loop allocates pages all the time and ``MCL_FUTURE`` pre-faults every one: a
real-time hover missed 485 deadlines instead of 46 and failed its tracking. Each step is tried
on its own; what was got, and why not, is returned for the report. Without permission (no
root, no ``CAP_SYS_NICE``/``CAP_IPC_LOCK``, an ``RLIMIT_RTPRIO`` of 0) the loop runs as before,
under the default scheduler, and the report says so.

Only for a real-time flight: in lockstep the board waits for each answer, and a ``SCHED_FIFO``
process busy-polling its socket would only take the core the simulator needs. Linux's RT
throttling (``kernel.sched_rt_runtime_us``, 95 % by default) keeps a runaway loop from
locking the machine.
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import gc
import os
import signal
import threading

MCL_CURRENT, MCL_FUTURE = 1, 2


def _mlockall() -> tuple[bool, str]:
    name = ctypes.util.find_library("c")
    if name is None:
        return False, "no libc"
    libc = ctypes.CDLL(name, use_errno=True)
    if libc.mlockall(MCL_CURRENT | MCL_FUTURE) != 0:
        err = ctypes.get_errno()
        return False, os.strerror(err)
    return True, ""


def apply(priority: int | None = 50, cpu: int | None = None, lock_memory: bool = False) -> dict:
    """Ask for real-time scheduling for this process; returns what it got, step by step."""
    got: dict = {"requested": {"priority": priority, "cpu": cpu, "lock_memory": lock_memory}}
    if cpu is not None:
        try:
            os.sched_setaffinity(0, {cpu})
            got["cpu"] = sorted(os.sched_getaffinity(0))
        except (OSError, ValueError) as exc:
            got["cpu"] = None
            got["cpu_error"] = str(exc)
    if priority:
        if not 1 <= priority <= 99:
            raise ValueError(f"rt priority: {priority}; expected 1..99 (SCHED_FIFO) or 0 (off)")
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
            got["scheduler"] = f"SCHED_FIFO {priority}"
        except (OSError, AttributeError) as exc:
            got["scheduler"] = "SCHED_OTHER"
            got["scheduler_error"] = str(exc)
    else:
        got["scheduler"] = "SCHED_OTHER"
    if lock_memory:
        ok, why = _mlockall()
        got["memory_locked"] = ok
        if not ok:
            got["memory_lock_error"] = why
    else:
        got["memory_locked"] = False
    return got


def release() -> None:
    """Back to the default scheduler (the loop is over: writing reports needs no priority)."""
    try:
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    except (OSError, AttributeError):
        pass


def process_age_s() -> float | None:
    """Seconds since this process started (Linux: ``/proc/self/stat`` against ``/proc/uptime``),
    None where that is not known: what the start-up figures (first setpoint) are measured from,
    interpreter start and imports included."""
    try:
        with open("/proc/self/stat") as f:
            start_ticks = int(f.read().rsplit(")", 1)[1].split()[19])
        with open("/proc/uptime") as f:
            uptime_s = float(f.read().split()[0])
        return uptime_s - start_ticks / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, IndexError):
        return None


@contextlib.contextmanager
def flight_loop(link, *, lockstep: bool, priority: int, cpu: int | None, lock_memory: bool, on_stop=None):
    """The conditions a flight's loop runs under, for its length: real-time scheduling (real time
    only: in lockstep the board waits for each answer), no busy-polling of ``link`` under
    ``SCHED_FIFO`` (a spinning real-time task uses its whole RT budget and the kernel's throttling
    then stops it for 50 ms — measured, a 52 ms cycle and a crash), the garbage collector off (the
    loop collects the young generations at its heartbeat: a full collection mid-cycle was the largest
    single cause of deadline misses — 20 s at 1 kHz real time, 707 with it on, 331 off), and
    SIGINT/SIGTERM to ``on_stop`` (main thread only). Yields what the scheduler gave (the report's)."""
    if lockstep:
        got = {"scheduler": "SCHED_OTHER", "why": "lockstep: the board waits for each answer"}
    else:
        got = apply(priority, cpu, lock_memory)
    spin = link.spin_s
    if got.get("scheduler", "").startswith("SCHED_FIFO") and spin:
        link.spin_s = 0.0
        got["busy_poll"] = "off (SCHED_FIFO)"
    gc.collect()
    gc.freeze()
    was_enabled = gc.isenabled()
    gc.disable()
    handlers = {}
    if on_stop is not None and threading.current_thread() is threading.main_thread():
        handlers = {sig: signal.signal(sig, on_stop) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield got
    finally:
        for sig, old in handlers.items():
            signal.signal(sig, old)
        if not lockstep:
            release()
        link.spin_s = spin
        gc.unfreeze()
        if was_enabled:
            gc.enable()
