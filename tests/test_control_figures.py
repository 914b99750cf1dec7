"""The control benchmark's figures: drawn from a study's files, one per mean wind and the
envelope, failed and missing runs skipped and noted, byte-identical when redrawn."""

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

import fwavsim.pipeline as pipeline
from fwavsim.config.loader import load_episode
from fwavsim.io.reader import Episode
from fwavsim.studies.control.figures import (
    DPI,
    ENVELOPE_SIZE_IN,
    ERROR_SIZE_IN,
    PATHS_SIZE_IN,
    _load,
    _track,
    control_figures,
)
from fwavsim.studies.control.study import control_cells, control_metrics
from fwavsim.studies.runner import run_study

# Runs that raise instead of flying: (cell directory, seed).
INJECTED = {("controller-hover-pid_wind_m_s-1.0", 1), ("controller-open-loop_wind_m_s-1.0", 0)}
NAMES = [
    "paths_wind_0.png",
    "error_wind_0.png",
    "paths_wind_1.png",
    "error_wind_1.png",
    "envelope.png",
]


def _pixels(size_in: tuple[float, float]) -> tuple[int, int]:
    return round(size_in[0] * DPI), round(size_in[1] * DPI)


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    """hover-pid and open-loop (which tips over within a second) in 0 and 1 m/s, 2 seeds,
    3 s, with the INJECTED runs failed."""
    out = tmp_path_factory.mktemp("control-study")
    base = load_episode("control-figure-eight").model_dump(mode="json")
    base["duration_s"] = 3.0
    real = pipeline.run_episode_to

    def flaky(cfg, out_dir, index, *args, **kwargs):
        if (Path(out_dir).name, index) in INJECTED:
            raise RuntimeError("injected failure")
        return real(cfg, out_dir, index, *args, **kwargs)

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(pipeline, "run_episode_to", flaky)
        result = run_study(
            control_cells(base, ["hover-pid", "open-loop"], [0.0, 1.0]),
            out,
            seeds=2,
            metrics=control_metrics,
            workers=0,
        )
    failed = {
        (r["controller"], r["wind_m_s"], r["seed"])
        for r in result.rows
        if r["termination"] == "failed"
    }
    assert failed == {("hover-pid", 1.0, 1), ("open-loop", 1.0, 0)}
    return out, control_figures(out)


def test_one_paths_and_one_error_figure_per_wind_and_the_envelope(study):
    out, paths = study
    assert paths == [out / "figures" / n for n in NAMES]
    sizes = {"paths": PATHS_SIZE_IN, "error": ERROR_SIZE_IN, "envelope": ENVELOPE_SIZE_IN}
    for path in paths:
        with Image.open(path) as im:
            im.verify()
        with Image.open(path) as im:
            assert im.format == "PNG"
            assert im.size == _pixels(sizes[path.name.split("_")[0].removesuffix(".png")])
            assert "Software" not in im.info  # no matplotlib version
            assert len(np.unique(np.asarray(im.convert("L")))) > 10  # something was drawn
    assert not list((out / "figures").glob(".*"))  # no staging leftovers
    # Different winds, different flights, different pictures.
    assert paths[0].read_bytes() != paths[2].read_bytes()


def test_redrawing_a_study_gives_the_same_bytes(study):
    out, paths = study
    before = [p.read_bytes() for p in paths]
    assert control_figures(out) == paths
    assert [p.read_bytes() for p in paths] == before


def test_failed_and_early_ended_runs_are_noted_and_the_rest_drawn(study):
    out, _ = study
    controllers, winds, cells = _load(out)
    assert controllers == ["hover-pid", "open-loop"] and winds == [0.0, 1.0]
    hover, open_loop = cells["hover-pid", 1.0], cells["open-loop", 1.0]
    assert [r.drawn for r in hover.runs] == [True, False] and hover.note() == ", 1 failed"
    assert [r.drawn for r in open_loop.runs] == [False, True]  # no seed-0 path to draw
    assert open_loop.runs[1].termination == "tilt_limit"  # drawn up to its end
    assert cells["hover-pid", 0.0].note() == ""


def test_positions_are_the_state_rows_at_the_control_updates(study):
    out, _ = study
    ep = Episode(out / "cells" / "controller-hover-pid_wind_m_s-1.0" / "episode_0000")
    t_s, ref, pos = _track(ep)
    control, state = ep.table("control"), ep.table("state")
    assert len(t_s) == len(control["t_us"]) < len(state["t_us"])  # at the control rate
    rows = np.flatnonzero(np.isin(state["t_us"], control["t_us"]))
    assert np.array_equal(pos, np.column_stack([state[a][rows] for a in ("px", "py", "pz")]))
    # The episode's own RMS error is taken at the same instants.
    rms = np.sqrt(np.mean(np.sum((ref - pos) ** 2, axis=1)))
    assert rms == pytest.approx(ep.meta["stats"]["position_error_rms_m"], rel=1e-12)


def test_a_missing_episode_directory_is_skipped_and_noted(study, tmp_path):
    out, paths = study
    copy = tmp_path / "study"
    shutil.copytree(out, copy)
    shutil.rmtree(copy / "cells" / "controller-hover-pid_wind_m_s-0.0" / "episode_0001")
    redrawn = control_figures(copy)
    assert [p.name for p in redrawn] == NAMES
    _, _, cells = _load(copy)
    assert cells["hover-pid", 0.0].note() == ", 1 missing"
    # The error band over seeds lost a run; the seed-0 paths did not change.
    assert redrawn[1].read_bytes() != paths[1].read_bytes()
    assert redrawn[0].read_bytes() == paths[0].read_bytes()


def test_a_directory_without_a_finished_study_is_refused(tmp_path):
    (tmp_path / "study.json").write_text(json.dumps({"cells": []}))
    with pytest.raises(FileNotFoundError, match=r"results\.csv: missing"):
        control_figures(tmp_path)
