"""The kernels' cache: one per user, filled once, said when it is being filled (hil.kernel_cache)."""

from __future__ import annotations

import json

from hil import kernel_cache


def test_the_user_cache_is_numbas_unless_told_otherwise(tmp_path, monkeypatch):
    monkeypatch.delenv("NUMBA_CACHE_DIR", raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    kernel_cache.use_user_cache()
    assert kernel_cache.cache_dir() == tmp_path / "ftfosmc" / "numba" and (tmp_path / "ftfosmc" / "numba").is_dir()
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path / "mine"))  # the tests', a user's own: kept
    kernel_cache.use_user_cache()
    assert kernel_cache.cache_dir() == tmp_path / "mine"


def test_a_cold_cache_is_said_with_what_to_expect_and_a_warm_one_is_silent(tmp_path, monkeypatch):
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path))
    said: list[str] = []
    assert kernel_cache.ensure_compiled(said.append) is not None
    assert said[0] == f"compiling the kernels into {tmp_path}, once (a minute or two on a small machine)"
    assert said[1].startswith("kernels compiled in ")
    said.clear()
    assert kernel_cache.ensure_compiled(said.append) is None and said == []
    record = tmp_path / kernel_cache.RECORD
    old = json.loads(record.read_text())
    record.write_text(json.dumps({**old, "stamp": "another version", "seconds": 73.4}))
    kernel_cache.ensure_compiled(said.append)
    assert said[0].endswith("once (about 73 s last time)")
