"""The shared study runner and the control benchmark's metrics: cells over seeds on the
dataset machinery, results read back, deterministic per seed, resumable."""

import csv
import json

import numpy as np
import pytest

from fwavsim.io import open_episode
from fwavsim.studies.control.study import control_metrics
from fwavsim.studies.runner import Cell, interval95, run_study, summarise

from .conftest import cli_in_process, short_episode


def _cells(controller: dict | None = None):
    extra = {} if controller is None else {"controller": controller}
    return [
        Cell(
            {
                "controller": "hover-pid" if controller is None else controller["type"],
                "wind_m_s": w,
            },
            short_episode(
                duration_s=0.4,
                seed=3,
                wind={"type": "constant", "speed_m_s": w, "direction_range_deg": [0.0, 360.0]},
                initial={"position_m": [0.0, 0.0, 1.0], "position_noise_m": 0.02},
                **extra,
            ),
        )
        for w in (0.0, 1.0)
    ]


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    out = tmp_path_factory.mktemp("study")
    return out, run_study(_cells(), out, seeds=2, metrics=control_metrics)


def test_a_study_writes_one_row_per_run_and_its_table(study):
    out, _ = study
    rows = list(csv.DictReader((out / "results.csv").open()))
    assert [(r["wind_m_s"], r["seed"]) for r in rows] == [
        ("0.0", "0"),
        ("0.0", "1"),
        ("1.0", "0"),
        ("1.0", "1"),
    ]
    assert all(r["termination"] == "duration" and r["success"] == "True" for r in rows)
    table = json.loads((out / "table.json").read_text())
    assert [(t["wind_m_s"], t["runs"]) for t in table] == [(0.0, 2), (1.0, 2)]
    for t, pair in zip(table, (rows[:2], rows[2:])):
        values = [float(r["rmse_m"]) for r in pair]
        assert t["rmse_m"]["mean"] == pytest.approx(np.mean(values))
        assert t["rmse_m"]["ci95"][0] < t["rmse_m"]["mean"] < t["rmse_m"]["ci95"][1]
        assert t["success"]["mean"] == 1.0
    # The wind adds tracking error (the still-air cell hovers within a few mm).
    assert table[1]["rmse_m"]["mean"] > table[0]["rmse_m"]["mean"]
    assert "| hover-pid | 1.0 | 2 |" in (out / "table.md").read_text()
    # Each row's metrics are the episode's, recomputed from its files.
    ep = open_episode(out / "cells" / "controller-hover-pid_wind_m_s-1.0" / "episode_0001")
    assert control_metrics(ep)["rmse_m"] == pytest.approx(float(rows[3]["rmse_m"]))
    assert ep.meta["stats"]["position_error_rms_m"] == pytest.approx(float(rows[3]["rmse_m"]))
    # The paper's success counts a run flown to the end whatever its tracking; ours
    # also bounds the error (here below anything a real flight keeps).
    strict = control_metrics(ep, max_error_m=1e-6)
    assert strict["success_paper"] and not strict["success"]


def test_a_study_is_deterministic_per_seed_and_resumes(study, tmp_path):
    out, _ = study
    again = run_study(_cells(), tmp_path, seeds=2, metrics=control_metrics)
    assert (tmp_path / "results.csv").read_text() == (out / "results.csv").read_text()
    resumed = run_study(_cells(), tmp_path, seeds=2, metrics=control_metrics, resume=True)
    assert resumed.rows == again.rows


def test_effort_is_zero_at_the_trim_and_grows_with_feedback(study, tmp_path):
    _, result = study
    assert all(r["effort"] > 0 for r in result.rows)  # the PID moves the wingbeat
    open_loop = run_study(
        _cells({"type": "open-loop"})[:1], tmp_path, seeds=1, metrics=control_metrics
    )
    assert open_loop.rows[0]["effort"] == 0.0


def test_summary_statistics():
    rows = [{"c": "a", "seed": k, "x": v, "ok": v < 3} for k, v in enumerate([1.0, 2.0, 4.0])]
    (entry,) = summarise(rows, ["c"])
    assert entry["x"]["mean"] == pytest.approx(7 / 3) and entry["x"]["n"] == 3
    assert entry["x"]["std"] == pytest.approx(np.std([1, 2, 4], ddof=1))
    assert entry["ok"]["mean"] == pytest.approx(2 / 3)
    low, high = interval95(np.array([1.0, 2.0, 4.0]))
    half = 4.302653 * np.std([1, 2, 4], ddof=1) / np.sqrt(3)  # t(0.975, 2)
    assert (low, high) == pytest.approx((7 / 3 - half, 7 / 3 + half))
    assert interval95(np.array([5.0])) == (5.0, 5.0)


def _study_cli(tmp_path, *args: str, duration_s: float = 0.4):
    """``fwavsim study control`` on a short hover episode (``tmp_path/short.toml``)."""
    toml = tmp_path / "short.toml"
    toml.write_text(
        f'name = "st"\nseed = 1\nduration_s = {duration_s}\n'
        'vehicle = "fwavsim-default"\n[reference]\ntype = "hover"\n'
        "position_m = [0.0, 0.0, 1.0]\n"
    )
    return cli_in_process("study", "control", str(toml), *args)


def test_the_control_study_runs_through_the_cli(tmp_path):
    out = tmp_path / "study"
    done = _study_cli(
        tmp_path,
        "--controllers",
        "hover-pid,open-loop",
        "--winds",
        "1",
        "--seeds",
        "1",
        "--out",
        str(out),
        "--workers",
        "0",
    )
    assert done.returncode == 0, done.stderr
    table = {t["controller"]: t for t in json.loads((out / "table.json").read_text())}
    assert set(table) == {"hover-pid", "open-loop"}
    assert (
        table["hover-pid"]["success"]["mean"] == 1.0 and table["open-loop"]["effort"]["mean"] == 0
    )
    # The figures are drawn and their paths printed.
    for name in ("paths_wind_1.png", "error_wind_1.png", "envelope.png"):
        path = out / "figures" / name
        assert path.is_file() and f"wrote {path}\n" in done.stdout
    bad = _study_cli(tmp_path, "--winds", "1,x", "--out", str(tmp_path / "b"))
    assert bad.returncode == 2 and "--winds" in bad.stderr and "Traceback" not in bad.stderr


@pytest.mark.parametrize("controller_input", ["imu-propagated", "mocap-ekf"])
def test_the_control_study_flies_another_vehicle_on_an_estimate(tmp_path, controller_input):
    out = tmp_path / "study"
    done = _study_cli(
        tmp_path,
        "--controllers",
        "hover-pid",
        "--winds",
        "0",
        "--seeds",
        "1",
        "--out",
        str(out),
        "--workers",
        "0",
        "--vehicle",
        "purdue-hummingbird",
        "--controller-input",
        controller_input,
        duration_s=0.3,
    )
    assert done.returncode == 0, done.stderr
    episode = open_episode(next((out / "cells").iterdir()) / "episode_0000")
    meta = episode.meta
    assert meta["config"]["vehicle"]["name"] == "purdue-hummingbird"
    assert meta["controller_input"] == controller_input
    assert meta["config"]["sensors"]["imu"] is not None
    assert (meta["config"]["sensors"]["mocap"] is not None) == (controller_input == "mocap-ekf")


def test_a_trained_study_resumes_the_models_it_finished(tmp_path):
    """The trained studies' loop (segmentation, detection): results.json after every
    model; --resume keeps the finished models and their figures and trains the rest, and
    refuses an earlier run of other settings or none at all."""
    from fwavsim.studies.runner import train_models

    base = {
        "study": "demo",
        "data": "d",
        "settings": {"epochs": 1},
        "models": {},
        "machine": {"host": "a"},
    }
    trained, drawn, tables = [], [], []

    def train(name):
        if name == "fail":
            raise RuntimeError("interrupted")
        trained.append(name)
        return {"score": len(name)}, name.upper()

    def draw(path, model, name):
        path.write_text(model)
        drawn.append(name)

    figure = ("fig_{}.txt", draw)
    with pytest.raises(RuntimeError):
        train_models(
            tmp_path, {**base, "models": {}}, ["a", "fail", "ccc"], train, figure, tables.append
        )
    cut = json.loads((tmp_path / "results.json").read_text())
    assert list(cut["models"]) == ["a"] and not cut["complete"] and len(tables) == 1
    # Another machine may resume; the models are trained from their own seeds.
    moved = {**base, "models": {}, "machine": {"host": "b"}}
    done = train_models(
        tmp_path, moved, ["a", "bb", "ccc"], train, figure, tables.append, resume=True
    )
    assert trained == ["a", "bb", "ccc"] and drawn == ["a", "bb", "ccc"]  # "a" not again
    assert done["resumed"] == ["a"] and done["complete"]
    assert done["models"] == {"a": {"score": 1}, "bb": {"score": 2}, "ccc": {"score": 3}}
    assert json.loads((tmp_path / "results.json").read_text())["models"] == done["models"]
    assert (tmp_path / "fig_a.txt").read_text() == "A" and done["wall_s"] >= cut["wall_s"]
    with pytest.raises(
        ValueError, match=r"another settings \(\{'epochs': 1\}, now \{'epochs': 2\}"
    ):
        train_models(
            tmp_path,
            {**base, "models": {}, "settings": {"epochs": 2}},
            ["a"],
            train,
            None,
            tables.append,
            resume=True,
        )
    with pytest.raises(ValueError, match=r"--resume: no .*results\.json"):
        train_models(
            tmp_path / "new", {**base, "models": {}}, ["a"], train, None, tables.append, resume=True
        )
