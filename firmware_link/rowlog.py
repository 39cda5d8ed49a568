"""A flight's per-step record with bounded memory: fixed-width float64 rows appended in flight.

A row goes into a small preallocated block; a full block is written to the log's file (a
temporary one, deleted when the log is closed, unless the caller gives its own — the plant's
journal does, so a killed plant's truth is on disk). :meth:`RowLog.array` reads the whole
record back after the flight. So a long flight costs disk, not memory: an hour at 250 Hz of
the companion's 40 columns is 288 MB of file and one 80 kB block resident, where a list of
tuples grew the companion by 1.29 GB an hour (``tools/soak.py``, docs/link-trust.md).

The block is written when full (``block_rows`` rows: 256, an 80 kB write of the companion's
rows, well under a period) or on :meth:`flush`; a block write happens after the cycle's
setpoint is out, never on the latency path.
"""

from __future__ import annotations

import os
import tempfile

import numpy as np


class RowLog:
    """Rows of ``width`` float64 values. ``file``: an open binary file to append to (None: a
    temporary file, removed at :meth:`close`)."""

    def __init__(self, width: int, file=None, block_rows: int = 256) -> None:
        if width < 1 or block_rows < 1:
            raise ValueError(f"RowLog: width {width} and block_rows {block_rows} must be at least 1")
        self.width = int(width)
        self._own = file is None
        self._file = tempfile.TemporaryFile() if file is None else file  # noqa: SIM115 - closed in close()
        self._block = np.empty((int(block_rows), self.width), dtype=np.float64)
        self._n = 0  # rows in the block
        self._written = 0  # rows in the file

    def append(self, row) -> None:
        """One row (any sequence of ``width`` numbers)."""
        self._block[self._n] = row
        self._n += 1
        if self._n == len(self._block):
            self.flush()

    def flush(self) -> None:
        """The block to the file (and the file to the OS)."""
        if self._n:
            self._block[: self._n].tofile(self._file)
            self._written += self._n
            self._n = 0
        self._file.flush()

    def __len__(self) -> int:
        return self._written + self._n

    def __bool__(self) -> bool:
        return len(self) > 0

    def __getitem__(self, i: int) -> np.ndarray:
        """One row (a copy), negative indices from the end. Safe to call from another thread
        (a monitor): the counts are read once."""
        written, in_block = self._written, self._n
        n = written + in_block
        if not -n <= i < n:
            raise IndexError(f"row {i} of {n}")
        i %= n
        if i >= written:
            return self._block[i - written].copy()
        size = self.width * 8
        data = os.pread(self._file.fileno(), size, i * size)
        return np.frombuffer(data, dtype=np.float64).copy()

    def array(self) -> np.ndarray:
        """The whole record, ``(len, width)`` (read back from the file)."""
        self.flush()
        self._file.seek(0)
        a = np.fromfile(self._file, dtype=np.float64, count=self._written * self.width)
        self._file.seek(0, os.SEEK_END)
        return a.reshape(-1, self.width)

    def column(self, j: int) -> np.ndarray:
        return self.array()[:, j]

    def close(self) -> None:
        """Closes the file if the log made it (a given file is the caller's)."""
        if self._own and not self._file.closed:
            self._file.close()
