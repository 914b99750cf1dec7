"""Datasets: many episodes of one configuration, generated on a process pool, with a
manifest, resumable, crash-safe and deterministic.

Each episode depends only on the configuration and its index (its seed is spawned from
the run seed), so the files do not depend on the number of workers or on the order in
which episodes finish. Workers write their episode directories themselves (atomically:
a directory appears only when complete); the parent keeps ``manifest.json`` (episodes,
their drawn parameters, termination, file sizes and SHA-256 checksums, or the error of a
failed episode), rewritten atomically after every episode. ``resume`` skips episodes the
manifest records as complete whose files still match their checksums, and refuses a
directory made by another configuration.
"""

from __future__ import annotations

import hashlib
import json
import multiprocessing
import os
import traceback
from collections.abc import Callable
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from pathlib import Path

from fwavsim.config.schema import EpisodeConfig
from fwavsim.io.reader import file_table

MANIFEST = "manifest.json"
FORMAT = "fwavsim-dataset-1"


def config_hash(cfg: EpisodeConfig) -> str:
    """SHA-256 of the resolved configuration without the episode count (a dataset may
    grow by resuming with more episodes)."""
    data = cfg.model_dump(mode="json")
    data.pop("episodes")
    return hashlib.sha256(json.dumps(data, sort_keys=True).encode()).hexdigest()


def run_one(cfg_json: str, out_dir: str, index: int) -> dict:
    """Run episode ``index`` of the configuration ``cfg_json`` into ``out_dir`` (in a
    worker process); its manifest entry, with the error instead if it failed."""
    from fwavsim.pipeline import episode_dir, run_episode_to

    cfg = EpisodeConfig.model_validate_json(cfg_json)
    try:
        summary, parameters = run_episode_to(cfg, Path(out_dir), index)
    except Exception as exc:  # recorded; the other episodes go on
        return {"index": index, "status": "failed", "error": f"{type(exc).__name__}: {exc}",
                "traceback": traceback.format_exc()}  # fmt: skip
    directory = episode_dir(Path(out_dir), index)
    return {
        "index": index, "status": "complete", "directory": directory.name,
        "parameters": parameters, "termination": summary.termination_reason,
        "simulated_s": summary.duration_s, "files": file_table(directory),
    }  # fmt: skip


def _write_manifest(out_dir: Path, manifest: dict) -> None:
    tmp = out_dir / f".{MANIFEST}.tmp"
    tmp.write_text(json.dumps(manifest, indent=1, sort_keys=True))
    with tmp.open("rb") as fh:
        os.fsync(fh.fileno())
    os.replace(tmp, out_dir / MANIFEST)


def _intact(out_dir: Path, entry: dict) -> bool:
    directory = out_dir / entry["directory"]
    return directory.is_dir() and file_table(directory) == entry["files"]


def generate(
    cfg: EpisodeConfig,
    out_dir: str | Path,
    *,
    episodes: int | None = None,
    workers: int = 1,
    resume: bool = False,
    progress: Callable[[dict], None] | None = None,
) -> dict:
    """Generate ``episodes`` (default ``cfg.episodes``) episodes of ``cfg`` into
    ``out_dir`` on ``workers`` processes (0: in this process); returns the manifest.
    ``progress`` gets each new manifest entry."""
    out_dir = Path(out_dir)
    n = cfg.episodes if episodes is None else episodes
    cfg = cfg.model_copy(update={"episodes": n})
    out_dir.mkdir(parents=True, exist_ok=True)
    digest = config_hash(cfg)
    old = out_dir / MANIFEST
    entries: dict[int, dict] = {}
    if old.exists() or any(out_dir.glob("episode_*")):
        if not resume:
            raise ValueError(f"{out_dir} already holds a dataset: pass resume to complete it, "
                             "or choose another directory")  # fmt: skip
        manifest = json.loads(old.read_text()) if old.exists() else {}
        if manifest.get("config_sha256") != digest:
            raise ValueError(f"{out_dir} holds a dataset of another configuration "
                             "(config_sha256 differs): refusing to mix datasets")  # fmt: skip
        for e in manifest.get("episodes", []):
            if e["status"] == "complete" and e["index"] < n and _intact(out_dir, e):
                entries[e["index"]] = e
    todo = [i for i in range(n) if i not in entries]
    manifest = {"format": FORMAT, "config_sha256": digest, "config": cfg.model_dump(mode="json"),
                "episodes": []}  # fmt: skip

    def record(entry: dict) -> None:
        entries[entry["index"]] = entry
        manifest["episodes"] = [entries[i] for i in sorted(entries)]
        _write_manifest(out_dir, manifest)
        if progress is not None:
            progress(entry)

    manifest["episodes"] = [entries[i] for i in sorted(entries)]
    _write_manifest(out_dir, manifest)
    cfg_json = cfg.model_dump_json()
    if workers == 0:
        for i in todo:
            record(run_one(cfg_json, str(out_dir), i))
        return manifest
    # Spawned workers: a forked child would inherit GL contexts and numba state.
    ctx = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=workers, mp_context=ctx) as pool:
        pending = {pool.submit(run_one, cfg_json, str(out_dir), i) for i in todo}
        while pending:
            done, pending = wait(pending, return_when=FIRST_COMPLETED)
            for fut in done:
                record(fut.result())
    return manifest
