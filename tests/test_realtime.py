"""Real-time scheduling of the companion's loop (issue 12): what it asks for, and that the report
says what it got — checked against the kernel's own answer, in a process of its own."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from firmware_link import realtime
from firmware_link.companion import CompanionConfig

PROBE = """
import json, os
from firmware_link import realtime
got = realtime.apply({priority}, {cpu}, True)
got["policy_now"] = os.sched_getscheduler(0)
got["priority_now"] = os.sched_getparam(0).sched_priority
got["affinity_now"] = sorted(os.sched_getaffinity(0))
realtime.release()
got["policy_after"] = os.sched_getscheduler(0)
print(json.dumps(got))
"""


def _probe(priority, cpu):
    out = subprocess.run([sys.executable, "-c", PROBE.format(priority=priority, cpu=cpu)], capture_output=True,
                         text=True, timeout=60, cwd=os.getcwd(), check=True)  # fmt: skip
    return json.loads(out.stdout)


def test_the_report_says_what_the_scheduler_gave():
    got = _probe(10, 0)
    if got["scheduler"] == "SCHED_FIFO 10":
        assert got["policy_now"] == os.SCHED_FIFO and got["priority_now"] == 10
    else:  # no permission here: said so, and the loop runs as before
        assert got["scheduler"] == "SCHED_OTHER" and got["scheduler_error"]
        assert got["policy_now"] == os.SCHED_OTHER
    assert got["cpu"] == [0] == got["affinity_now"]
    assert isinstance(got["memory_locked"], bool) and (got["memory_locked"] or got["memory_lock_error"])
    assert got["policy_after"] == os.SCHED_OTHER  # released after the loop


def test_off_means_the_default_scheduler_and_bad_priorities_are_refused():
    got = _probe(0, None)
    assert got["scheduler"] == "SCHED_OTHER" and "scheduler_error" not in got and got["policy_now"] == os.SCHED_OTHER
    with pytest.raises(ValueError, match="rt priority"):
        realtime.apply(120, None, False)
    with pytest.raises(ValueError, match="rt_priority"):
        CompanionConfig(rt_priority=-1)


def test_the_process_age_counts_from_the_process_start():
    """What the companion's start-up figures (first IMU, first setpoint) are measured from: this
    process's age from the OS, imports included — positive, growing with the wall clock."""
    import time

    from firmware_link.realtime import process_age_s

    a = process_age_s()
    if a is None:
        pytest.skip("the OS does not give this process's start time (not Linux)")
    time.sleep(0.05)
    b = process_age_s()
    assert 0.0 < a < b and b - a >= 0.04  # the clock tick is 10 ms
