"""Session-wide test setup: numba's on-disk cache in one temporary folder for the whole session
(compiled once, shared by every test and every plant/companion process they start; tests write
only to temporary folders)."""

from __future__ import annotations

import os
import tempfile

os.environ.setdefault("NUMBA_CACHE_DIR", tempfile.mkdtemp(prefix="ftfosmc-numba-"))
