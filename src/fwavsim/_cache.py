"""A disk cache for slow, deterministic results (the pid-gs trim sweeps, ~20 s each), so
that the processes of a study, its workers and later runs compute each once.

An entry is keyed by what it was computed from *and* by the code: the SHA-256 of every
``.py`` file of the package and the NumPy and MuJoCo versions, so an edit or an upgrade
misses the cache and recomputes; a hit returns exactly what the computation returned.
Entries are pickles written atomically (a unique temporary file, then a rename), so
processes filling the same entry at once are safe. ``FWAVSIM_CACHE_DIR`` sets the
directory (default ``$XDG_CACHE_HOME/fwavsim`` or ``~/.cache/fwavsim``); set it to an
empty string to switch the cache off. An entry that cannot be read is recomputed; a
directory that cannot be written leaves the result uncached.
"""

from __future__ import annotations

import functools
import hashlib
import json
import os
import pickle
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

T = TypeVar("T")


@functools.lru_cache(maxsize=1)
def code_hash() -> str:
    """SHA-256 of the package's Python sources and the NumPy and MuJoCo versions."""
    import mujoco
    import numpy

    versions = f"numpy {numpy.__version__} mujoco {mujoco.__version__}"
    return sources_hash(Path(__file__).parent, versions)


def sources_hash(root: Path, salt: str = "") -> str:
    """SHA-256 of ``salt`` and each ``.py`` file under ``root`` (its relative path and
    bytes, sorted by path)."""
    h = hashlib.sha256(salt.encode())
    for path in sorted(root.rglob("*.py")):
        h.update(str(path.relative_to(root)).encode() + b"\0")
        h.update(path.read_bytes() + b"\0")
    return h.hexdigest()


def cache_dir() -> Path | None:
    """The cache directory, or None where ``FWAVSIM_CACHE_DIR`` is set empty."""
    value = os.environ.get("FWAVSIM_CACHE_DIR")
    if value is not None:
        return Path(value) if value else None
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "fwavsim"


def cached(kind: str, key: Any, compute: Callable[[], T]) -> T:
    """``compute()``, or the result an earlier call with the same ``kind``, JSON-able
    ``key`` and code stored."""
    directory = cache_dir()
    if directory is None:
        return compute()
    digest = hashlib.sha256(json.dumps([code_hash(), key], sort_keys=True).encode())
    path = directory / kind / f"{digest.hexdigest()}.pickle"
    try:
        with path.open("rb") as f:
            return pickle.load(f)  # our own file, written below
    except Exception:  # missing, truncated by a crash, or unreadable: recompute
        pass
    value = compute()
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=".tmp-")
    except OSError:  # not writable: the result stands, uncached
        return value
    try:
        with os.fdopen(fd, "wb") as f:
            pickle.dump(value, f, protocol=pickle.HIGHEST_PROTOCOL)
        os.replace(tmp, path)
    except OSError:  # full
        Path(tmp).unlink(missing_ok=True)
    return value
