"""The odometry study (fwavsim.studies.odometry.study, docs/studies.md): its metrics on
constructed trajectories, its ablation variants and smooth IMU, and the CI version of the
study through the CLI (which checks the pipeline: every run scored against the right
ground truth, the tables and figure written; not the study's result)."""

import json
import tomllib

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

pytest.importorskip("evo")
pytest.importorskip("kiss_icp")
pytest.importorskip("gtsam")

from fwavsim.config.loader import _preset_dir
from fwavsim.io.reader import Episode
from fwavsim.studies.odometry.eval import FAIL_ATE_M, score
from fwavsim.studies.odometry.study import (
    SMOOTH,
    episode_runs,
    smooth_imu,
    variant_sensors,
)

from .conftest import cli_in_process


def _path(t_s: np.ndarray) -> np.ndarray:
    """A curved, turning 3-D path (4 x 4 poses)."""
    poses = np.tile(np.eye(4), (len(t_s), 1, 1))
    poses[:, :3, :3] = Rotation.from_euler(
        "xyz", np.column_stack([0.1 * np.sin(t_s), 0.05 * np.cos(2 * t_s), 0.3 * t_s])
    ).as_matrix()
    poses[:, :3, 3] = np.column_stack([np.sin(t_s), 0.5 * np.sin(2 * t_s), 1 + 0.1 * t_s])
    return poses


def _moved(poses: np.ndarray, rotvec, shift, scale: float = 1.0) -> np.ndarray:
    """``poses`` seen from another frame (a rigid motion, and a scale of positions)."""
    m = np.eye(4)
    m[:3, :3] = Rotation.from_rotvec(rotvec).as_matrix()
    m[:3, 3] = shift
    out = m @ poses
    out[:, :3, 3] *= scale
    return out


T_S = np.arange(0.0, 10.0, 0.1)
T_US = np.round(T_S * 1e6).astype(np.int64)
TRUTH = _path(T_S)
MS = np.full(len(T_S), 5.0)


def test_the_metrics_of_a_perfect_estimate_in_another_frame_are_zero():
    s = score(
        _moved(TRUTH, [0.1, -0.2, 0.7], [3.0, -1.0, 0.5]),
        TRUTH,
        T_US,
        frames=len(T_S),
        ms=MS,
        scale=True,
    )
    assert not s["failed"] and s["ms"] == 5.0
    for key in ("ate_m", "ate_sim3_m", "drift_m_s", "rot_drift_deg_s"):
        assert s[key] == pytest.approx(0.0, abs=1e-9), key


def test_ate_is_the_rms_position_error_and_drift_the_error_per_second():
    """A constant offset is aligned away; an error growing at 0.05 m/s along x is not: its
    drift is 0.05 m/s and its ATE the RMS of the residual after the best alignment."""
    est = TRUTH.copy()
    est[:, 0, 3] += 0.05 * T_S + 0.3
    s = score(est, TRUTH, T_US, frames=len(T_S), ms=MS)
    assert s["drift_m_s"] == pytest.approx(0.05, rel=1e-6)
    # The least-squares line through a ramp leaves nothing of it: a rigid alignment can't
    # (it would have to stretch), so the ATE is between 0 and the ramp's own spread.
    assert 0.0 < s["ate_m"] < 0.05 * np.std(T_S) * 1.01
    assert s["rot_drift_deg_s"] == pytest.approx(0.0, abs=1e-9)


def test_a_scaled_estimate_has_an_se3_error_and_no_sim3_error():
    s = score(
        _moved(TRUTH, [0, 0, 0.3], [1, 2, 3], scale=0.7),
        TRUTH,
        T_US,
        frames=len(T_S),
        ms=MS,
        scale=True,
    )
    assert s["ate_m"] > 0.05
    assert s["ate_sim3_m"] == pytest.approx(0.0, abs=1e-9)


def test_failures_are_counted_and_kept_out_of_the_means():
    far = TRUTH.copy()
    far[:, :3, 3] += np.random.default_rng(0).normal(0, 2 * FAIL_ATE_M, (len(T_S), 3))
    lost = score(TRUTH, TRUTH, T_US, frames=len(T_S), ms=MS, lost=True)
    short = score(TRUTH[:50], TRUTH[:50], T_US[:50], frames=len(T_S), ms=MS[:50])
    diverged = score(far, TRUTH, T_US, frames=len(T_S), ms=MS)
    nan = TRUTH.copy()
    nan[10, 0, 3] = np.nan
    for s in (lost, short, diverged, score(nan, TRUTH, T_US, frames=len(T_S), ms=MS)):
        assert s["failed"] and s["ate_m"] is None and s["drift_m_s"] is None
    assert diverged["ate_any_m"] > FAIL_ATE_M  # still recorded, beside the count
    assert lost["ate_any_m"] == pytest.approx(0.0, abs=1e-9)


def test_the_ablation_variants_change_one_sensor_and_drop_the_other():
    sensors = tomllib.loads((_preset_dir("episodes") / "odometry.toml").read_text())["sensors"]
    instant = variant_sensors(sensors, "lidar-instant")
    assert instant["lidar"]["mode"] == "instantaneous" and instant["camera"] is None
    assert instant["imu"] == sensors["imu"]
    glob = variant_sensors(sensors, "camera-global")
    assert glob["lidar"] is None and glob["imu"] == sensors["imu"]
    assert (glob["camera"]["readout_s"], glob["camera"]["bands"], glob["camera"]["blur"]) == (
        0.0,
        1,
        "off",
    )
    assert sensors["lidar"]["mode"] == "sweep"  # the input is left as it was
    assert variant_sensors(sensors, "nominal") == sensors
    with pytest.raises(ValueError, match="unknown variant"):
        variant_sensors(sensors, "fisheye")


def cli(*args):
    # In this process: a new interpreter would import the pipelines and the rest again.
    return cli_in_process(*args)


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    """A 2.5 s room flight at low motion with small sensors under hover-pid, every
    pipeline on it."""
    tmp = tmp_path_factory.mktemp("odometry")
    text = (_preset_dir("episodes") / "odometry.toml").read_text()
    text = text.replace("columns = 1024", "columns = 256")
    text = text.replace("width = 320\nheight = 240", "width = 160\nheight = 120")
    text = text.replace('type = "pid-gs"', 'type = "hover-pid"')  # no trim sweeps to compute
    (tmp / "tiny.toml").write_text(text)
    out = tmp / "study"
    done = cli(*tiny_study(tmp / "tiny.toml", out))
    assert done.returncode == 0, done.stderr + done.stdout
    return out


def tiny_study(config, out) -> list[str]:
    """The CI study's command line: one low-motion room flight, no ablations."""
    return [
        *("study", "odometry", str(config), "--out", str(out), "--scenes", "room"),
        *("--motions", "low", "--seeds", "1", "--duration", "2.5", "--no-ablations"),
        *("--workers", "2"),
    ]


def test_the_ci_study_scores_every_pipeline_and_writes_its_tables(study):
    results = json.loads((study / "results.json").read_text())
    (row,) = results["rows"]
    assert (row["scene"], row["motion"], row["variant"], row["termination"]) == (
        "room",
        "low",
        "nominal",
        "duration",
    )
    runs = ["kiss-icp", "genz-icp", "rko-lio", "vio", "rko-lio" + SMOOTH, "vio" + SMOOTH]
    (cell,) = sorted((study / "cells").iterdir())
    ep = Episode(next(cell.glob("episode_*")))
    assert episode_runs(ep, results["settings"]["pipelines"]) == runs
    where = study / "estimates" / cell.name / ep.path.name
    for run in runs:
        assert row[f"{run}_ms"] > 0, run
        tum = np.loadtxt(where / f"{run}.tum", ndmin=2)
        assert tum.shape[1] == 8 and len(tum) >= 3, run
    # The LiDAR pipelines track a slow 2.5 s room flight: scored against the wrong frame or
    # times, they would be off by decimetres (the LiDAR rides 2 cm above the CoM and
    # moves 4 cm between scans).
    for run in ("kiss-icp", "genz-icp", "rko-lio"):
        assert not row[f"{run}_failed"] and row[f"{run}_ate_m"] < 0.15, (run, row[f"{run}_ate_m"])
    table = (study / "table.md").read_text()
    for text in (
        "Table IV",
        "Table V",
        "0.28 ± 0.05",
        "0.15 ± 0.03",
        "KISS-ICP 1.3.0",
        "room, low",
        "failed",
    ):
        assert text in table, text
    assert (study / "figures" / "fig9_trajectories.png").stat().st_size > 10_000


def test_the_smooth_imu_keeps_the_slow_signal_and_drops_the_wingbeat(study):
    (cell,) = sorted((study / "cells").iterdir())
    ep = Episode(next(cell.glob("episode_*")))
    imu, smooth = ep.table("imu"), smooth_imu(ep)
    f = ep.meta["trim"]["command"]["frequency_hz"]
    freq = np.fft.rfftfreq(len(imu["t_us"]), 1e-3)
    at_f = np.argmin(np.abs(freq - f))
    low = freq < 0.2 * f
    hann = np.hanning(len(imu["t_us"]))  # else the wingbeat line leaks into every bin
    for c in ("ax", "gy"):
        recorded, out = (np.abs(np.fft.rfft(hann * x)) for x in (imu[c], smooth[c]))
        assert out[at_f] < 0.05 * recorded[at_f], c  # the wingbeat line is gone
        assert np.allclose(out[low], recorded[low], rtol=0.05, atol=0.05 * recorded[low].max())
        # What is taken away is the noise-free signal's wingbeat: the noise stays.
        removed = np.abs(np.fft.rfft(hann * (imu[c] - smooth[c])))
        true = np.abs(np.fft.rfft(hann * imu[f"true_{c}"]))
        assert removed[at_f] == pytest.approx(true[at_f], rel=0.02), c


@pytest.mark.parametrize(
    ("option", "value"), [("--scenes", "moon"), ("--motions", "fast"), ("--pipelines", "orb-slam")]
)
def test_bad_study_options_are_refused_with_the_allowed_values(option, value, tmp_path):
    from typer.testing import CliRunner

    from fwavsim.cli import app

    done = CliRunner().invoke(
        app, ["study", "odometry", "--out", str(tmp_path / "s"), option, value]
    )
    assert done.exit_code == 2
    assert option in done.output and "choose from" in done.output
    assert not (tmp_path / "s").exists()


def test_resume_after_a_study_killed_mid_pipelines_reuses_what_it_had(study):
    """kill -9 while the pipelines run leaves the flights and the estimates written so
    far (each written whole, under a temporary name until then), and no table: --resume
    runs only the missing pipeline, reuses the rest, and writes the tables. Last in this
    file: it rewrites the module's study."""
    (cell,) = sorted((study / "cells").iterdir())
    episode = next(cell.glob("episode_*"))
    where = study / "estimates" / cell.name / episode.name
    kept = {p.name: p.stat().st_mtime_ns for p in where.glob("*.npz") if p.stem != "kiss-icp"}
    (where / "kiss-icp.npz").unlink()
    for name in ("results.json", "table.md"):
        (study / name).unlink()
    flown = (episode / "meta.json").stat().st_mtime_ns
    done = cli(*tiny_study(study.parent / "tiny.toml", study), "--resume")
    assert done.returncode == 0, done.stderr + done.stdout
    assert (where / "kiss-icp.npz").is_file() and (study / "table.md").is_file()
    assert {p: (where / p).stat().st_mtime_ns for p in kept} == kept  # reused, not rerun
    assert (episode / "meta.json").stat().st_mtime_ns == flown  # the flight too
