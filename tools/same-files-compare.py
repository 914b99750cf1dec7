"""Compare two output trees of tools/same-files.sh file by file.

    python tools/same-files-compare.py A B

A file is "same" if its bytes are. Otherwise, for structured files, the values that
differ are listed by key: a JSON, npz or pickle value, a CSV column, a Markdown table
column. Values that differ between two runs of one commit by nature are counted apart:
wall-clock measurements (names matched by TIMING below: wall time, milliseconds per call,
training seconds, the source revision), and in stable-baselines3's model.zip the memory
addresses in its reprs and the spaces' generators, which gymnasium seeds from the OS when
nobody seeded them (nothing reads them). Anything else that differs is a real
difference, and the exit status is 1. Each tree's own path is replaced by a placeholder
first, since some files record where their inputs lay.
"""

import csv
import io
import json
import pickle
import re
import sys
import zipfile
from pathlib import Path

import numpy as np

TIMING = re.compile(
    r"(wall|_ms$|^ms$|_ms_|runtime|infer|revision|per_s$|_us$|_us_|^train_s$|"
    r"^generation_s$|^start_time$|seconds|throughput|\bfps\b|elapsed|^ep_info_buffer$|^_np_random$)",
    re.I,
)
TIMING_TEXT = re.compile(r"(runtime|µs|wall|ms per|per second|revision|\bms\b|\[s\]|time)", re.I)
ADDRESS = re.compile(r" at 0x[0-9a-fA-F]+")


def _json_diffs(a, b, path=""):
    if isinstance(a, dict) and isinstance(b, dict):
        for k in sorted(set(a) | set(b)):
            yield from _json_diffs(a.get(k), b.get(k), f"{path}.{k}")
    elif isinstance(a, list) and isinstance(b, list) and len(a) == len(b):
        for i, (x, y) in enumerate(zip(a, b)):
            yield from _json_diffs(x, y, f"{path}[{i}]")
    elif a != b:
        yield path


def _object_diffs(a, b, path=""):
    """Key paths where two unpickled objects differ (attributes, arrays, containers)."""
    if hasattr(a, "__dict__") and type(a) is type(b) and not isinstance(a, np.ndarray):
        yield from _object_diffs(vars(a), vars(b), path)
    elif isinstance(a, dict) and isinstance(b, dict):
        for k in sorted(set(a) | set(b), key=str):
            yield from _object_diffs(a.get(k), b.get(k), f"{path}.{k}")
    elif isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        if not np.array_equal(a, b, equal_nan=True):
            yield path
    elif isinstance(a, list | tuple) and isinstance(b, list | tuple) and len(a) == len(b):
        for i, (x, y) in enumerate(zip(a, b)):
            yield from _object_diffs(x, y, f"{path}[{i}]")
    elif a != b:
        yield path


def _keyed(paths):
    """(timing, real) key paths: a path is timing if any of its keys is."""
    timing, real = [], []
    for p in paths:
        keys = re.split(r"[.\[\]]+", p)
        (timing if any(TIMING.search(k) for k in keys if k) else real).append(p)
    return timing, real


def _text(data: bytes, root: str) -> str:
    return data.decode("utf-8", "replace").replace(root, "<OUT>")


def compare(fa: Path, fb: Path, ra: str, rb: str) -> tuple[list, list]:
    """(timing differences, real differences) of one file pair."""
    da, db = fa.read_bytes(), fb.read_bytes()
    suffix = fa.suffix
    if suffix in {".json", ".csv", ".md", ".txt", ".yaml", ".log", ".tum", ".html", ".toml"}:
        ta, tb = _text(da, ra), _text(db, rb)
        if ta == tb:
            return [], []
        if suffix == ".json":
            return _keyed(_json_diffs(json.loads(ta), json.loads(tb)))
        if suffix == ".csv":
            rows_a, rows_b = list(csv.reader(io.StringIO(ta))), list(csv.reader(io.StringIO(tb)))
            if len(rows_a) != len(rows_b) or rows_a[:1] != rows_b[:1]:
                return [], ["rows or header"]
            cols = [
                c
                for j, c in enumerate(rows_a[0])
                if any(ra_[j] != rb_[j] for ra_, rb_ in zip(rows_a[1:], rows_b[1:]))
            ]
            return _keyed(cols)
        la, lb = ta.splitlines(), tb.splitlines()
        if len(la) != len(lb):
            return [], ["line count"]
        timing, real = [], []
        header: list[str] = []
        for i, (x, y) in enumerate(zip(la, lb)):
            cells_x, cells_y = x.split("|"), y.split("|")
            if x.startswith("|") and x == y and not set(x) <= set("|-: "):
                header = header if i and la[i - 1].startswith("|") else cells_x
            if x == y:
                continue
            if suffix == ".log":
                timing.append(f"line {i + 1}")
            elif x.startswith("|") and len(cells_x) == len(cells_y) == len(header):
                row = cells_x[1]  # a row of measured times, or a column of them
                for name, cx, cy in zip(header, cells_x, cells_y):
                    if cx != cy:
                        kind = timing if TIMING_TEXT.search(name + row) else real
                        kind.append(f"line {i + 1} column {name.strip()!r}")
            elif TIMING_TEXT.search(x):
                timing.append(f"line {i + 1}: {x.strip()[:60]}")
            else:
                real.append(f"line {i + 1}: {x.strip()[:60]}")
        return timing, real
    if da == db:
        return [], []
    if suffix == ".npz":
        a, b = np.load(fa, allow_pickle=True), np.load(fb, allow_pickle=True)
        if a.files != b.files:
            return [], ["arrays"]
        diffs = []
        for k in a.files:
            x, y = a[k], b[k]
            if x.dtype.kind in "US" and x.shape == () and y.shape == () and str(x)[:1] == "{":
                diffs += [f"{k}{p}" for p in _json_diffs(json.loads(str(x)), json.loads(str(y)))]
            elif x.shape != y.shape or not np.array_equal(x, y):
                diffs.append(k)
        return _keyed(diffs)
    if suffix == ".zip":
        za, zb = zipfile.ZipFile(fa), zipfile.ZipFile(fb)
        if za.namelist() != zb.namelist():
            return [], ["members"]
        diffs = []
        for n in za.namelist():
            x, y = za.read(n), zb.read(n)
            if x == y:
                continue
            try:
                x, y = (
                    json.loads(ADDRESS.sub("", x.decode())),
                    json.loads(ADDRESS.sub("", y.decode())),
                )
            except ValueError:
                diffs.append(n)
                continue
            for space in ("observation_space", "action_space"):  # unseeded generators
                for d in (x, y):
                    d.get(space, {}).pop(":serialized:", None)
            diffs += [f"{n}{p}" for p in _json_diffs(x, y)]
        return _keyed(diffs)
    if suffix == ".pkl":
        x, y = pickle.loads(da), pickle.loads(db)
        return _keyed(_object_diffs(x, y))
    return [], ["bytes"]


def main(a: str, b: str) -> int:
    root_a, root_b = Path(a).resolve(), Path(b).resolve()
    files_a = {p.relative_to(root_a) for p in root_a.rglob("*") if p.is_file()}
    files_b = {p.relative_to(root_b) for p in root_b.rglob("*") if p.is_file()}
    files_a.discard(Path("manifest.txt"))
    files_b.discard(Path("manifest.txt"))
    status, same, timed = 0, 0, 0
    for rel in sorted(files_a ^ files_b):
        print(f"only in {'A' if rel in files_a else 'B'}: {rel}")
        status = 1
    for rel in sorted(files_a & files_b):
        timing, real = compare(root_a / rel, root_b / rel, str(root_a), str(root_b))
        if real:
            status = 1
            print(f"DIFFERS {rel}: {', '.join(real[:6])}")
        elif timing:
            timed += 1
            print(f"timing only {rel}: {', '.join(timing[:4])}")
        else:
            same += 1
    print(
        f"{same} files the same, {timed} differ only in wall-clock values, "
        f"{'no other difference' if status == 0 else 'OTHER DIFFERENCES above'}"
    )
    return status


if __name__ == "__main__":
    sys.exit(main(*sys.argv[1:3]))
