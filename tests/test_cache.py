"""The disk cache of slow deterministic results (fwavsim._cache)."""

import pytest

from fwavsim import _cache


@pytest.fixture()
def calls(tmp_path, monkeypatch):
    monkeypatch.setenv("FWAVSIM_CACHE_DIR", str(tmp_path / "cache"))
    made = []

    def compute(value):
        def f():
            made.append(value)
            return {"value": value, "array": [value] * 3}

        return f

    return made, compute


def test_a_hit_returns_what_the_computation_returned(calls):
    made, compute = calls
    first = _cache.cached("kind", ["key", 1.5], compute(1))
    second = _cache.cached("kind", ["key", 1.5], compute(2))
    assert first == second == {"value": 1, "array": [1, 1, 1]} and made == [1]
    assert _cache.cached("kind", ["key", 2.5], compute(3))["value"] == 3  # another key
    assert _cache.cached("other", ["key", 1.5], compute(4))["value"] == 4  # another kind
    assert made == [1, 3, 4]


def test_other_code_misses(calls, monkeypatch):
    made, compute = calls
    _cache.cached("kind", "k", compute(1))
    monkeypatch.setattr(_cache, "code_hash", lambda: "edited")
    assert _cache.cached("kind", "k", compute(2))["value"] == 2 and made == [1, 2]


def test_a_broken_entry_is_recomputed_and_replaced(calls, tmp_path):
    made, compute = calls
    _cache.cached("kind", "k", compute(1))
    (entry,) = (tmp_path / "cache" / "kind").iterdir()
    entry.write_bytes(entry.read_bytes()[:10])  # a crash mid-write (not a rename)
    assert _cache.cached("kind", "k", compute(2))["value"] == 2
    assert _cache.cached("kind", "k", compute(3))["value"] == 2 and made == [1, 2]
    assert [p.name for p in entry.parent.iterdir()] == [entry.name]  # no temporary left


def test_switched_off_or_unwritable_computes_every_time(calls, tmp_path, monkeypatch):
    made, compute = calls
    monkeypatch.setenv("FWAVSIM_CACHE_DIR", "")
    assert _cache.cache_dir() is None
    _cache.cached("kind", "k", compute(1))
    _cache.cached("kind", "k", compute(2))
    blocker = tmp_path / "file"
    blocker.write_text("not a directory")
    monkeypatch.setenv("FWAVSIM_CACHE_DIR", str(blocker))
    assert _cache.cached("kind", "k", compute(3))["value"] == 3
    assert made == [1, 2, 3]


def test_the_sources_hash_follows_every_python_file(tmp_path):
    (tmp_path / "sub").mkdir()
    (tmp_path / "a.py").write_text("x = 1\n")
    (tmp_path / "sub" / "b.py").write_text("y = 2\n")
    h = _cache.sources_hash(tmp_path, "v1")
    (tmp_path / "notes.txt").write_text("not code")
    assert _cache.sources_hash(tmp_path, "v1") == h
    assert _cache.sources_hash(tmp_path, "v2") != h  # another NumPy or MuJoCo
    (tmp_path / "sub" / "b.py").write_text("y = 3\n")
    assert _cache.sources_hash(tmp_path, "v1") != h
    assert len(_cache.code_hash()) == 64
