"""Datasets: many episodes of one configuration, generated on a process pool or as Ray
tasks, with a manifest, resumable, crash-safe and deterministic.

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


BACKENDS = ("pool", "ray")


def check_backend(backend: str, workers: int) -> None:
    """Refuse an unknown backend or a worker count it cannot use (ValueError)."""
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {', '.join(BACKENDS)}, got {backend!r}")
    if workers < 0 or (workers == 0 and backend == "ray"):
        raise ValueError(f"workers must be >= 1 (>= 0 for the pool backend), got {workers}")


def generate(
    cfg: EpisodeConfig,
    out_dir: str | Path,
    *,
    episodes: int | None = None,
    workers: int = 1,
    resume: bool = False,
    backend: str = "pool",
    address: str | None = None,
    progress: Callable[[dict], None] | None = None,
) -> dict:
    """Generate ``episodes`` (default ``cfg.episodes``) episodes of ``cfg`` into
    ``out_dir``; returns the manifest. ``progress`` gets each new manifest entry.

    ``backend="pool"``: ``workers`` spawned processes on this machine (0: in this
    process). ``backend="ray"``: Ray tasks of one CPU each, on the cluster at ``address``
    (``"auto"``, ``"ray://host:10001"``, ...) or, without one, on a local Ray instance of
    ``workers`` CPUs started for this call. Ray workers write into ``out_dir``
    themselves, so on a cluster it must be a filesystem every node shares; an episode
    whose files the driver cannot see is recorded as failed.
    """
    check_backend(backend, workers)
    out_dir = Path(out_dir).resolve()  # workers elsewhere (Ray nodes) have another cwd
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
    if backend == "ray":
        _run_on_ray(cfg_json, out_dir, todo, workers, address, record)
    elif workers == 0:
        for i in todo:
            record(run_one(cfg_json, str(out_dir), i))
    else:
        # Spawned workers: a forked child would inherit GL contexts and numba state.
        ctx = multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(max_workers=workers, mp_context=ctx) as pool:
            pending = {pool.submit(run_one, cfg_json, str(out_dir), i) for i in todo}
            while pending:
                done, pending = wait(pending, return_when=FIRST_COMPLETED)
                for fut in done:
                    record(fut.result())
    return manifest


def _run_on_ray(cfg_json: str, out_dir: Path, todo: list[int], workers: int,
                address: str | None, record: Callable[[dict], None]) -> None:  # fmt: skip
    """Run the episodes ``todo`` as Ray tasks (one CPU each) and record each as it ends."""
    try:
        import ray
    except ImportError as exc:
        raise RuntimeError("the ray backend needs Ray: pip install 'fwavsim[ray]'") from exc
    started = not ray.is_initialized()
    if started and address is None:
        # A private local instance: no dashboard, a small object store (results are
        # manifest entries of a few kB; the episodes go to disk).
        ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False,
                 object_store_memory=100 * 2**20)  # fmt: skip
    elif started:
        ray.init(address=address, log_to_driver=False)
    try:
        task = ray.remote(num_cpus=1, max_retries=0)(run_one)
        pending = {task.remote(cfg_json, str(out_dir), i): i for i in todo}
        while pending:
            done, _ = ray.wait(list(pending), num_returns=1)
            for ref in done:
                index = pending.pop(ref)
                try:
                    entry = ray.get(ref)
                except Exception as exc:  # the task's process died (killed, out of memory)
                    entry = {"index": index, "status": "failed",
                             "error": f"{type(exc).__name__}: {exc}", "traceback": ""}  # fmt: skip
                if entry["status"] == "complete" and not _intact(out_dir, entry):
                    entry = {"index": index, "status": "failed", "traceback": "",
                             "error": f"episode {index} was written where the driver cannot "
                                      f"see it: {out_dir} must be shared by every node"}  # fmt: skip
                record(entry)
    finally:
        if started:
            ray.shutdown()
