"""The shared study runner: cells (labelled episode configurations) run over seeds on the
dataset machinery, a metric per episode, a results table and its summary.

A study is a list of :class:`Cell`: each holds labels (``{"controller": "pid-gs",
"wind_m_s": 3.0}``) and an episode configuration. Every cell is a dataset
(:func:`fwavsim.dataset.generate`) under ``DIR/cells/<slug>/``, one episode per seed, so
cells run in parallel workers, survive faults, resume, and are deterministic per seed:
seed ``k`` of a cell is its dataset's episode ``k`` (the seed spawned from the cell's
``seed`` and ``k``). ``metrics(episode)`` turns each episode directory into a row;
``DIR/results.csv`` has one row per episode (labels, seed, metrics, termination) and
``DIR/table.json`` / ``DIR/table.md`` the mean, standard deviation and 95 % interval of
each metric per cell. ``DIR/study.json`` records the cells, their directories and the
configuration hashes.
"""

from __future__ import annotations

import csv
import io
import math
import os
import platform
import re
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy import stats

from fwavsim import _json
from fwavsim.config.schema import EpisodeConfig
from fwavsim.dataset import config_hash, generate
from fwavsim.io.export import write_atomically
from fwavsim.io.reader import Episode, open_dataset


@dataclass(frozen=True)
class Cell:
    """One configuration of a study: its labels (column -> value) and episode config."""

    labels: dict[str, str | float | int]
    config: EpisodeConfig

    @property
    def slug(self) -> str:
        """Its directory name: the labels, filesystem-safe."""
        text = "_".join(f"{k}-{v}" for k, v in self.labels.items())
        return re.sub(r"[^A-Za-z0-9_.-]+", "-", text)


@dataclass
class StudyResult:
    """Rows of ``results.csv`` (dicts) and the per-cell summary of ``table.json``."""

    rows: list[dict]
    table: list[dict]
    out_dir: Path


def run_study(
    cells: Sequence[Cell],
    out_dir: str | Path,
    *,
    seeds: int,
    metrics: Callable[[Episode], dict],
    workers: int = 1,
    backend: str = "pool",
    resume: bool = False,
    progress: Callable[[dict], None] | None = None,
) -> StudyResult:
    """Run ``seeds`` episodes of every cell into ``out_dir`` and tabulate ``metrics``.

    A failed episode gets a row with its error and no metrics; ``resume`` completes an
    interrupted study (each cell's dataset resumes). Raises what
    :func:`fwavsim.dataset.generate` raises.
    """
    out_dir = Path(out_dir)
    slugs = [c.slug for c in cells]
    if len(set(slugs)) != len(slugs):
        raise ValueError(f"two cells share the labels of {sorted(slugs)}")
    rows: list[dict] = []
    for cell in cells:
        directory = out_dir / "cells" / cell.slug
        generate(
            cell.config,
            directory,
            episodes=seeds,
            workers=workers,
            resume=resume,
            backend=backend,
            progress=progress,
        )
        dataset = open_dataset(directory)
        by_index = {e["index"]: e for e in dataset.manifest["episodes"]}
        for k in range(seeds):
            entry = by_index[k]
            row = {**cell.labels, "seed": k}
            if entry["status"] == "complete":
                row.update(termination=entry["termination"], error="")
                row.update(metrics(Episode(directory / entry["directory"])))
            else:
                row.update(termination="failed", error=entry["error"])
            rows.append(row)
    table = summarise(rows, list(cells[0].labels) if cells else [])
    _write(out_dir, cells, rows, table)
    return StudyResult(rows, table, out_dir)


def interval95(values: np.ndarray) -> tuple[float, float]:
    """The 95 % confidence interval of the mean of ``values`` (Student t; for one value,
    the value itself twice)."""
    n = len(values)
    mean = float(np.mean(values))
    if n < 2:
        return mean, mean
    half = float(stats.t.ppf(0.975, n - 1) * np.std(values, ddof=1) / math.sqrt(n))
    return mean - half, mean + half


def rate_interval95(successes: int, n: int) -> tuple[float, float]:
    """The 95 % Wilson score interval of a rate, ``successes`` of ``n`` (within [0, 1],
    unlike Student t on Booleans, and sound at 0 and n)."""
    ci = stats.binomtest(successes, n).proportion_ci(confidence_level=0.95, method="wilson")
    return float(ci.low), float(ci.high)


def summarise(rows: list[dict], labels: list[str]) -> list[dict]:
    """Per cell (rows with the same ``labels``): count, and for every numeric metric its
    mean, standard deviation (ddof 1) and 95 % interval over the rows that have it; a
    boolean metric (success) gives its rate, with a Wilson interval."""
    groups: dict[tuple, list[dict]] = {}
    for row in rows:
        groups.setdefault(tuple(row[k] for k in labels), []).append(row)
    skip = {*labels, "seed", "termination", "error"}
    table = []
    for key, members in groups.items():
        entry: dict = {**dict(zip(labels, key)), "runs": len(members)}
        names = [k for k in members[0] if k not in skip]
        for row in members[1:]:
            names += [k for k in row if k not in skip and k not in names]
        for name in names:
            values = [r[name] for r in members if r.get(name) is not None]
            values = [v for v in values if isinstance(v, bool | int | float) and math.isfinite(v)]
            if not values:
                continue
            x = np.asarray(values, dtype=float)
            rate = all(isinstance(v, bool) for v in values)
            if rate:
                low, high = rate_interval95(int(x.sum()), len(x))
            else:
                low, high = interval95(x)
            entry[name] = {
                "mean": float(x.mean()),
                "std": float(x.std(ddof=1)) if len(x) > 1 else 0.0,
                "ci95": [low, high],
                "n": len(x),
                "rate": rate,
            }
        table.append(entry)
    return table


def table_markdown(table: list[dict], labels: list[str], metrics: list[str]) -> str:
    """``table`` as a Markdown table: the labels, runs, and for each metric its mean ± std,
    or for a rate (a Boolean metric such as success) the rate and its 95 % Wilson
    interval, ``0.9 [0.60, 0.98]``."""
    rows = []
    for entry in table:
        cells = [str(entry[k]) for k in labels] + [str(entry["runs"])]
        for m in metrics:
            s = entry.get(m)
            if s is None:
                cells.append("—")
            elif s.get("rate"):
                low, high = s["ci95"]
                cells.append(f"{s['mean']:.3g} [{low:.2f}, {high:.2f}]")
            else:
                cells.append(f"{s['mean']:.3g} ± {s['std']:.2g}")
        rows.append(cells)
    return "\n".join(markdown_rows([*labels, "runs", *metrics], rows)) + "\n"


def markdown_rows(head: Sequence[str], rows: Iterable[Sequence[str]]) -> list[str]:
    """The lines of a Markdown table: the ``head`` cells, the rule, then one line per row
    of cells (the studies' tables)."""
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    return lines + ["| " + " | ".join(cells) + " |" for cells in rows]


def _write(out_dir: Path, cells: Sequence[Cell], rows: list[dict], table: list[dict]) -> None:
    labels = list(cells[0].labels) if cells else []
    columns = [*labels, "seed"]
    for row in rows:
        columns += [k for k in row if k not in columns]
    text = io.StringIO()
    writer = csv.DictWriter(text, columns, lineterminator="\n")
    writer.writeheader()
    writer.writerows(rows)
    metrics = [c for c in columns if c not in {*labels, "seed", "termination", "error"}]
    study = {
        "cells": [
            {
                "labels": c.labels,
                "directory": f"cells/{c.slug}",
                "config_sha256": config_hash(c.config),
            }
            for c in cells
        ]
    }
    for name, data in (
        ("results.csv", text.getvalue()),
        ("table.json", _json.dumps(table, indent=1)),
        ("table.md", table_markdown(table, labels, metrics)),
        ("study.json", _json.dumps(study, indent=1)),
    ):
        write_text(out_dir / name, data)


def write_file(path: Path, make: Callable[[Path], object]) -> Path:
    """``make(tmp)`` writes a file, which replaces ``path`` atomically once complete;
    returns ``path``."""
    return write_atomically(path, lambda p: (make(p), p)[1], replaces=lambda p: p.is_file())


def write_text(path: Path, text: str) -> None:
    """``text`` into the file ``path``, replacing it atomically (:func:`write_file`)."""
    write_file(path, lambda p: p.write_text(text))


# Shared by the trained studies (segmentation, detection): their loop over the models.


# Keys of a trained study's results.json that its run does not set before training: the
# rest (study, data, split sizes, settings) must match for --resume.
_RUN_KEYS = {"machine", "models", "complete", "resumed", "wall_s"}


def train_models(
    out_dir: Path,
    results: dict,
    models: Sequence[str],
    train: Callable[[str], tuple[dict, object]],
    figure: tuple[str, Callable[[Path, object, str], None]] | None,
    write: Callable[[dict], None],
    *,
    resume: bool = False,
    progress: Callable[[str], None] | None = None,
) -> dict:
    """The trained studies' loop (segmentation, detection): each of ``models`` trained by
    ``train(name)`` -> (record, model) into ``results["models"]``, its figure written by
    ``figure = (file name pattern, draw(path, model, name))``, then ``results.json`` and
    the study's other files (``write(results)``) after every model, so an interrupted
    study keeps the models it finished. ``resume``: the models that an earlier run of the
    same study (same data, split sizes and settings) recorded in ``out_dir/results.json``
    are kept, figures included, not trained again; each trains from its own seed, so the
    records are those of an uninterrupted run. ValueError: nothing to resume, or an
    earlier run of other settings. Returns ``results``."""
    kept, earlier_s = _finished_models(out_dir, results) if resume else ({}, 0.0)
    pattern, draw = figure if figure is not None else ("", None)
    start = time.perf_counter()
    results.update(complete=False, resumed=[])
    for name in models:
        if name in kept:
            results["models"][name] = kept[name]
            results["resumed"].append(name)
            if progress is not None:
                progress(f"{name}: kept from the earlier run")
        else:
            record, model = train(name)
            results["models"][name] = record
            if figure is not None:
                write_file(out_dir / pattern.format(name), lambda p, m=model, n=name: draw(p, m, n))
        results["wall_s"] = earlier_s + time.perf_counter() - start
        results["complete"] = name == models[-1]
        write_text(out_dir / "results.json", _json.dumps(results, indent=1))
        write(results)
    return results


def _finished_models(out_dir: Path, results: dict) -> tuple[dict[str, dict], float]:
    """The model records and wall time [s] of the earlier run in ``out_dir`` (--resume)."""
    import json

    path = out_dir / "results.json"
    if not path.is_file():
        raise ValueError(f"--resume: no {path} of an earlier run")
    try:
        earlier = json.loads(path.read_text())
    except ValueError as exc:
        raise ValueError(f"--resume: {path} is not JSON ({exc})") from None
    now = {k: v for k, v in results.items() if k not in _RUN_KEYS}
    changed = changed_keys(earlier, now)
    if changed:
        key = changed[0]
        raise ValueError(
            f"--resume: {path} was written with another {key} "
            f"({earlier.get(key)!r}, now {now[key]!r}): choose another --out"
        )
    return earlier.get("models", {}), float(earlier.get("wall_s", 0.0))


def changed_keys(earlier: dict, now: dict) -> list[str]:
    """The keys of ``now`` whose values, as results.json holds them, differ in ``earlier``
    (a study's earlier run): what makes that run another one for ``--resume``."""
    import json

    plain = json.loads(_json.dumps(now))
    return [k for k, v in plain.items() if earlier.get(k) != v]


def percent(x) -> str:
    """A fraction as a percentage with one decimal, or a dash for None."""
    return "—" if x is None else f"{100 * x:.1f}"


def median_ms(call: Callable[[], object], runs: int, device) -> float:
    """The median wall time [ms] of ``call()`` over ``runs``, after two warm-up calls,
    waiting for ``device`` around each where it is a GPU (inference timings)."""
    import statistics

    import torch

    cuda = torch.device(device).type == "cuda"
    times = []
    with torch.inference_mode():
        for k in range(runs + 2):
            if cuda:
                torch.cuda.synchronize(device)
            t = time.perf_counter()
            call()
            if cuda:
                torch.cuda.synchronize(device)
            if k >= 2:
                times.append(time.perf_counter() - t)
    return 1e3 * statistics.median(times)


def machine_info(device: str = "cpu", torch_used: bool = True) -> dict:
    """The machine a study ran on: platform, processor, CPUs and, for a study that
    ``torch_used``, torch and its threads, and the GPU where ``device`` is one."""
    info = {
        "platform": platform.platform(),
        "processor": platform.processor(),
        "cpus": os.cpu_count(),
    }
    if not torch_used:
        return info
    import torch

    info.update(torch=torch.__version__, threads=torch.get_num_threads())
    if torch.device(device).type == "cuda":
        info["gpu"] = torch.cuda.get_device_name(device)
    return info


def learning_curves(
    path: Path, results: dict, val_key: str, val_label: str, loss_label: str
) -> None:
    """Each model's training loss and validation metric ``val_key`` (a fraction, drawn
    in %) per epoch, from ``results["models"]`` (those with a curve: not a no-learning
    baseline), as a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import MaxNLocator

    from fwavsim.io.png import PNG_METADATA

    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 3.5))
    for r in results["models"].values():
        if not r["curve"]:
            continue
        epochs = [c["epoch"] for c in r["curve"]]
        a.plot(epochs, [c["train_loss"] for c in r["curve"]], marker="o", label=r["label"])
        if all(val_key in c for c in r["curve"]):
            b.plot(
                epochs,
                [100 * (c[val_key] or 0.0) for c in r["curve"]],
                marker="o",
                label=r["label"],
            )
    a.set(xlabel="epoch", ylabel=loss_label, yscale="log")
    b.set(xlabel="epoch", ylabel=val_label)
    for ax in (a, b):
        ax.grid(alpha=0.3)
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))  # whole epochs
    if a.lines:  # not before the first trained model
        a.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110, metadata=PNG_METADATA)
    plt.close(fig)
