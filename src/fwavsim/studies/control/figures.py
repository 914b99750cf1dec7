"""The control benchmark's figures (docs/control.md; the paper's Figs. 6-7), drawn from the
files a control study wrote (``study.json``, ``results.csv``, the cells' datasets), so an
existing study can be redrawn. :func:`control_figures` writes into ``DIR/figures/``:

- ``paths_wind_<w>.png`` per mean wind ``w`` [m/s]: the reference and each controller's
  flown path (seed 0) in the x-y plane;
- ``error_wind_<w>.png`` per mean wind: the tracking error |reference - position| over
  time per controller, the mean over its seeds with their min-max band;
- ``envelope.png``: the success rate and the RMSE against the mean wind per controller.

Positions are taken at the controller's updates (the state row at or before each control
row's ``t_us``), so the figures cost the control rate, not the state rate. The same study
gives byte-identical PNGs (fixed size and dpi, no metadata).
"""

from __future__ import annotations

import csv
import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure

from fwavsim.io.png import PNG_METADATA
from fwavsim.io.reader import Episode, open_dataset
from fwavsim.studies.control.study import SUCCESS_MAX_ERROR_M
from fwavsim.studies.runner import write_file

DPI = 110
PATHS_SIZE_IN = (8.0, 5.0)  # figure sizes [in]: 880 x 550 px at DPI
ERROR_SIZE_IN = (8.0, 5.0)
ENVELOPE_SIZE_IN = (11.0, 4.2)
VIEW_MARGIN = 1.0  # the path view: the reference's box grown by this times its larger side
MIN_VIEW_MARGIN_M = 0.5  # ... and by at least this [m] (a hover reference has no extent)
ERROR_FLOOR_M = 1e-3  # errors below are drawn at this [m] (log axis; 0 at the start)


@dataclass
class _Run:
    """One run of a cell: its seed, termination (``"failed"``: no episode) and, where its
    episode could be read, times [s], reference and position [m] (n, 3) at the updates."""

    seed: int
    termination: str
    t_s: np.ndarray | None = None
    ref: np.ndarray | None = None
    pos: np.ndarray | None = None

    @property
    def drawn(self) -> bool:
        """Whether the run has a track to draw (a complete episode with samples)."""
        return self.t_s is not None and len(self.t_s) > 0

    @property
    def error(self) -> np.ndarray:
        """|reference - position| at the updates [m]."""
        return np.linalg.norm(self.ref - self.pos, axis=1)


@dataclass
class _Cell:
    """A cell's runs (in seed order) and its results.csv rows."""

    runs: list[_Run]
    rows: list[dict]

    def undrawn(self) -> dict[str, int]:
        """How many of its runs have nothing to draw: failed, or missing (complete in
        results.csv, but its episode directory gone or without rows)."""
        failed = sum(r.termination == "failed" for r in self.runs)
        return {"failed": failed, "missing": sum(not r.drawn for r in self.runs) - failed}

    def note(self) -> str:
        """:meth:`undrawn` for a legend: ", 1 failed", ", 2 missing" or ""."""
        return _note(self.undrawn())


def _note(undrawn: dict[str, int]) -> str:
    return "".join(f", {n} {word}" for word, n in undrawn.items() if n)


def control_figures(out_dir: str | Path) -> list[Path]:
    """Draw the figures of the control study in ``out_dir`` into ``out_dir/figures/``
    (see the module docstring); returns the PNGs' paths. Raises FileNotFoundError if the
    study's ``study.json`` or ``results.csv`` is missing (an unfinished study)."""
    out_dir = Path(out_dir)
    controllers, winds, cells = _load(out_dir)
    figures = out_dir / "figures"
    figures.mkdir(exist_ok=True)
    written = []
    for w in winds:
        at_wind = [(i, c, cells[c, w]) for i, c in enumerate(controllers) if (c, w) in cells]
        written.append(_save(_paths_figure(w, at_wind), figures / f"paths_wind_{w:g}.png"))
        written.append(_save(_error_figure(w, at_wind), figures / f"error_wind_{w:g}.png"))
    written.append(_save(_envelope_figure(controllers, winds, cells), figures / "envelope.png"))
    return written


# --- reading the study -----------------------------------------------------------------


def _load(out_dir: Path) -> tuple[list[str], list[float], dict[tuple[str, float], _Cell]]:
    """The controllers (study order), the mean winds (ascending) and every cell."""
    for name in ("study.json", "results.csv"):
        if not (out_dir / name).is_file():
            raise FileNotFoundError(f"{out_dir / name}: missing (not a finished control study)")
    study = json.loads((out_dir / "study.json").read_text())
    with (out_dir / "results.csv").open(newline="") as fh:
        rows = list(csv.DictReader(fh))
    controllers: list[str] = []
    cells = {}
    for entry in study["cells"]:
        c, w = entry["labels"]["controller"], float(entry["labels"]["wind_m_s"])
        if c not in controllers:
            controllers.append(c)
        mine = [r for r in rows if r["controller"] == c and float(r["wind_m_s"]) == w]
        cells[c, w] = _Cell(_runs(out_dir / entry["directory"], mine), mine)
    winds = sorted({w for _, w in cells})
    return controllers, winds, cells


def _runs(directory: Path, rows: list[dict]) -> list[_Run]:
    """The runs of the cell dataset ``directory`` listed in its results.csv ``rows``."""
    entries = {e["index"]: e for e in open_dataset(directory).manifest["episodes"]}
    runs = []
    for row in sorted(rows, key=lambda r: int(r["seed"])):
        run = _Run(int(row["seed"]), row["termination"])
        entry = entries.get(run.seed, {})
        path = directory / entry.get("directory", "")
        if entry.get("status") == "complete" and path.is_dir():
            run.t_s, run.ref, run.pos = _track(Episode(path))
        runs.append(run)
    return runs


def _track(ep: Episode) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Times [s], reference and position [m] (n, 3) at the controller's updates within
    the state record: each control row with the state row at or before its ``t_us``."""
    control = ep.require("control", ["t_us", "ref_px", "ref_py", "ref_pz"])
    state = ep.require("state", ["t_us", "px", "py", "pz"])
    ts, tc = state["t_us"], control["t_us"]
    keep = (tc >= ts[0]) & (tc <= ts[-1]) if len(ts) else np.zeros(len(tc), dtype=bool)
    rows = np.searchsorted(ts, tc[keep], side="right") - 1
    ref = np.column_stack([control[f"ref_p{a}"][keep] for a in "xyz"])
    pos = np.column_stack([state[f"p{a}"][rows] for a in "xyz"])
    return tc[keep] / 1e6, ref, pos


# --- figures ---------------------------------------------------------------------------


def _save(fig: Figure, path: Path) -> Path:
    return write_file(path, lambda p: fig.savefig(p, format="png", dpi=DPI, metadata=PNG_METADATA))


def _no_data(ax: Axes, text: str) -> None:
    ax.text(0.5, 0.5, text, ha="center", va="center", transform=ax.transAxes)


def _ended_early(run: _Run) -> bool:
    return run.termination != "duration"


def _paths_figure(w: float, at_wind: list[tuple[int, str, _Cell]]) -> Figure:
    """Fig. 6 at mean wind ``w`` [m/s]: the reference and each controller's seed-0 path,
    the view limited to VIEW_MARGIN times the reference's extent around it."""
    fig = Figure(figsize=PATHS_SIZE_IN, layout="constrained")
    ax = fig.subplots()
    ax.set(xlabel="x [m]", ylabel="y [m]", title=f"Flown paths (seed 0), mean wind {w:g} m/s")
    drawn = [r for _, _, cell in at_wind for r in cell.runs if r.drawn]
    if not drawn:
        _no_data(ax, "no episodes to draw")
        return fig
    ref = max(drawn, key=lambda r: len(r.t_s)).ref  # the longest run's: the whole reference
    low, high = ref[:, :2].min(axis=0), ref[:, :2].max(axis=0)
    margin = max(VIEW_MARGIN * float(np.max(high - low)), MIN_VIEW_MARGIN_M)
    view_low, view_high = low - margin, high + margin
    ax.plot(ref[:, 0], ref[:, 1], color="k", lw=1.0, label="reference")
    seen_low, seen_high = low.copy(), high.copy()
    marks = set()  # the markers used, for the legend
    for i, name, cell in at_wind:
        color = f"C{i % 10}"
        run = cell.runs[0] if cell.runs and cell.runs[0].seed == 0 else None
        if run is None or not run.drawn:
            ax.plot([], [], color=color, label=f"{name}: no seed-0 episode{cell.note()}")
            continue
        xy = run.pos[:, :2]
        label = f"{name}: {run.termination} at {run.t_s[-1]:.2f} s" if _ended_early(run) else name
        outside = np.flatnonzero(np.any((xy < view_low) | (xy > view_high), axis=1))
        inside = xy if not len(outside) else xy[: outside[0]]
        if len(outside):  # drawn up to where it leaves the view, on the view's edge
            label += (
                f", out of view from {run.t_s[outside[0]]:.2f} s, ends {run.error[-1]:.3g} m off"
            )
            exit_xy = np.clip(xy[outside[0]], view_low, view_high)
            inside = np.vstack([inside, exit_xy])
        seen_low = np.minimum(seen_low, inside.min(axis=0))
        seen_high = np.maximum(seen_high, inside.max(axis=0))
        ax.plot(
            inside[:, 0],
            inside[:, 1],
            "--" if _ended_early(run) else "-",
            color=color,
            lw=1.1,
            label=label,
        )
        if len(outside):
            ax.plot(*exit_xy, "D", color=color, ms=6, mec="k", mew=0.6, clip_on=False)
            marks.add("D")
        elif _ended_early(run):
            ax.plot(*xy[-1], "x", color=color, ms=9, mew=2, clip_on=False)
            marks.add("x")
    for mark, text in (("x", "run ended early"), ("D", "leaves the view")):
        if mark in marks:
            ax.plot([], [], mark, color="0.3", label=text)
    pad = max(0.05 * float(np.max(seen_high - seen_low)), 0.05)
    # auto=None keeps autoscaling on, so that the equal aspect may widen these limits.
    ax.set_xlim(
        max(seen_low[0] - pad, view_low[0]), min(seen_high[0] + pad, view_high[0]), auto=None
    )
    ax.set_ylim(
        max(seen_low[1] - pad, view_low[1]), min(seen_high[1] + pad, view_high[1]), auto=None
    )
    ax.set_aspect("equal", adjustable="datalim")  # fills the layout's box
    ax.grid(alpha=0.3)
    fig.legend(loc="outside lower center", ncols=2, fontsize="small")
    return fig


def _error_figure(w: float, at_wind: list[tuple[int, str, _Cell]]) -> Figure:
    """Fig. 7 at mean wind ``w`` [m/s]: per controller the tracking error over time, the
    mean over the seeds still flying with the min-max band, each early end marked."""
    fig = Figure(figsize=ERROR_SIZE_IN, layout="constrained")
    ax = fig.subplots()
    ax.set(
        xlabel="time [s]",
        ylabel="|reference - position| [m]",
        yscale="log",
        title=f"Tracking error, mean wind {w:g} m/s (mean over seeds, min-max band)",
    )
    if not any(r.drawn for _, _, cell in at_wind for r in cell.runs):
        _no_data(ax, "no episodes to draw")
        return fig
    for i, name, cell in at_wind:
        color = f"C{i % 10}"
        runs = [r for r in cell.runs if r.drawn]
        if not runs:
            ax.plot([], [], color=color, label=f"{name}: no episodes{cell.note()}")
            continue
        t = np.unique(np.concatenate([r.t_s for r in runs]))
        err = np.full((len(runs), len(t)), np.nan)
        for k, r in enumerate(runs):
            err[k, np.searchsorted(t, r.t_s)] = np.maximum(r.error, ERROR_FLOOR_M)
        label = f"{name} ({len(runs)} run{'s' if len(runs) > 1 else ''}{cell.note()})"
        ax.fill_between(
            t, np.nanmin(err, axis=0), np.nanmax(err, axis=0), color=color, alpha=0.2, lw=0
        )
        ax.plot(t, np.nanmean(err, axis=0), color=color, lw=1.1, label=label)
        ended = [r for r in runs if _ended_early(r)]
        ax.plot(
            [r.t_s[-1] for r in ended],
            [max(r.error[-1], ERROR_FLOOR_M) for r in ended],
            "x",
            color=color,
            ms=8,
            mew=2,
        )
    if any(_ended_early(r) for _, _, cell in at_wind for r in cell.runs if r.drawn):
        ax.plot([], [], "x", color="0.3", label="run ended early")
    ax.axhline(
        SUCCESS_MAX_ERROR_M,
        color="0.4",
        ls=":",
        lw=1.0,
        label=f"success bound {SUCCESS_MAX_ERROR_M:g} m",
    )
    ax.set_ylim(bottom=ERROR_FLOOR_M)
    ax.grid(alpha=0.3, which="both")
    fig.legend(loc="outside lower center", ncols=2, fontsize="small")
    return fig


def _envelope_figure(
    controllers: list[str], winds: list[float], cells: dict[tuple[str, float], _Cell]
) -> Figure:
    """Success rate (failed runs count as unsuccessful) and RMSE (mean over the runs
    with one, min-max bars) against the mean wind, per controller."""
    fig = Figure(figsize=ENVELOPE_SIZE_IN, layout="constrained")
    rate_ax, rmse_ax = fig.subplots(1, 2)
    rate_ax.set(
        xlabel="mean wind [m/s]", ylabel="success rate", ylim=(-0.05, 1.05), title="Success rate"
    )
    rmse_ax.set(
        xlabel="mean wind [m/s]",
        ylabel="RMSE [m]",
        yscale="log",
        title="Tracking RMSE (mean, min-max)",
    )
    for i, name in enumerate(controllers):
        color = f"C{i % 10}"
        ws, rates, rmse = [], [], []
        undrawn = {"failed": 0, "missing": 0}
        for w in winds:
            cell = cells.get((name, w))
            if cell is None or not cell.rows:
                continue
            ws.append(w)
            rates.append(np.mean([r.get("success") == "True" for r in cell.rows]))
            values = [float(r["rmse_m"]) for r in cell.rows if r.get("rmse_m")]
            rmse.append(
                [float(np.mean(values)), min(values), max(values)] if values else [math.nan] * 3
            )
            for word, n in cell.undrawn().items():
                undrawn[word] += n
        rate_ax.plot(ws, rates, "o-", color=color, label=name + _note(undrawn))
        if rmse:
            mean, low, high = np.array(rmse).T
            # The mean of equal values may round a hair past them: no negative bar.
            bars = [np.maximum(mean - low, 0.0), np.maximum(high - mean, 0.0)]
            rmse_ax.errorbar(ws, mean, yerr=bars, fmt="o-", color=color, capsize=3, label=name)
    for ax in (rate_ax, rmse_ax):
        ax.set_xticks(winds)
        ax.grid(alpha=0.3, which="both")
    rate_ax.legend(fontsize="small")
    return fig
