"""The flight record's bounded-memory log: every row back exactly, in order, across blocks."""

import os

import numpy as np
import pytest

from firmware_link.rowlog import RowLog


@pytest.mark.parametrize("block_rows", [1, 7, 256])
def test_rows_come_back_bit_for_bit_across_blocks(block_rows):
    rng = np.random.default_rng(3)
    rows = rng.standard_normal((1000, 5))
    rows[17] = [np.nan, np.inf, -np.inf, -0.0, 5e-324]  # the IEEE corners, as they were
    log = RowLog(5, block_rows=block_rows)
    for r in rows:
        log.append(tuple(r))
    assert len(log) == 1000 and log
    a = log.array()
    assert a.shape == (1000, 5) and a.tobytes() == rows.tobytes()
    assert log[-1].tobytes() == rows[-1].tobytes() and log[0].tobytes() == rows[0].tobytes()
    assert log[17].tobytes() == rows[17].tobytes()
    log.append(rows[0])  # appending goes on after a read-back
    assert len(log) == 1001 and log.array()[-1].tobytes() == rows[0].tobytes()
    with pytest.raises(IndexError):
        log[1001]
    log.close()


def test_a_given_file_holds_every_flushed_row(tmp_path):
    """The plant's journal: its file is the log's, so what is flushed is on disk."""
    path = tmp_path / "x.rows"
    with open(path, "w+b") as f:
        log = RowLog(3, file=f, block_rows=4)
        for k in range(10):
            log.append((k, 2.0 * k, -k))
        assert len(np.fromfile(path)) == 8 * 3  # two full blocks written, two rows still in memory
        log.flush()
        assert np.array_equal(np.fromfile(path).reshape(-1, 3)[:, 0], np.arange(10))
        log.close()
        assert not f.closed  # the caller's file


def test_a_long_record_costs_disk_not_memory():
    """An hour of the companion's rows at 250 Hz is 900 000 rows of 40 columns (288 MB): a
    quarter of that through the log moves the resident set by far less than the data."""
    log = RowLog(40)
    row = tuple(float(k) for k in range(40))
    before = _resident_kb()
    for _ in range(225_000):
        log.append(row)
    grown_kb = _resident_kb() - before
    assert len(log) == 225_000
    assert grown_kb < 10_000, grown_kb  # the data is 72 000 kB
    log.close()


def _resident_kb() -> int:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") // 1024


def test_bad_widths_are_refused():
    with pytest.raises(ValueError, match="width"):
        RowLog(0)
    log = RowLog(3)
    with pytest.raises(ValueError):
        log.append((1.0, 2.0))  # a short row is an error, never a silently padded one
    log.close()
