"""The force-learning study (fwavsim.studies.forces.study, docs/studies.md): its samples against
the episodes' logged forces, the PINN's loss terms and output layer, and the CI version of
the study through the CLI (which checks the pipeline, not the models)."""

import json

import mujoco
import numpy as np
import pytest

torch = pytest.importorskip("torch")

from fwavsim.io.reader import Episode  # noqa: E402
from fwavsim.studies.forces.data import INPUTS, TARGETS, episode_samples  # noqa: E402
from fwavsim.studies.forces.study import (  # noqa: E402
    MODELS,
    _network,
    constraint_penalty,
    smoothness_penalty,
)

from .conftest import cli_in_process  # noqa: E402

TINY = [
    "--train",
    "2",
    "--val",
    "1",
    "--test",
    "1",
    "--duration",
    "0.5",
    "--steps",
    "30",
    "--timing-runs",
    "20",
    "--threads",
    "1",
    "--workers",
    "0",
]


def cli(*args):
    # In this process: a new interpreter per study would import torch and the rest again.
    return cli_in_process(*args)


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    out = tmp_path_factory.mktemp("forces") / "study"
    done = cli("study", "forces", "--out", str(out), *TINY)
    assert done.returncode == 0, done.stderr + done.stdout
    return out


def test_the_samples_are_the_logged_forces_and_kinematics(study):
    """Every column against the episode's state stream, the wind turned into the body
    frame independently (MuJoCo's quaternion to matrix)."""
    (path,) = sorted((study / "episodes" / "test" / "cells" / "cell-test-frequency").glob("ep*"))
    ep = Episode(path)
    state = ep.table("state")
    s = episode_samples(ep, 0.25)
    keep = state["t_us"] >= 250_000
    weight = ep.meta["config"]["sim"]["gravity_m_s2"] * sum(
        [
            ep.meta["config"]["vehicle"]["fuselage"]["mass_kg"],
            2 * ep.meta["config"]["vehicle"]["wing"]["mass_kg"],
            2 * ep.meta["config"]["vehicle"]["wing"]["root_link_mass_kg"],
        ]
    )
    assert s["weight_n"] == pytest.approx(weight)
    assert np.array_equal(s["t_us"], state["t_us"][keep])
    for k, (lift, w) in enumerate((("signed_lift_l", "l"), ("signed_lift_r", "r"))):
        assert np.allclose(s["y"][:, 2 * k], state[lift][keep] / weight, rtol=0, atol=1e-15)
        drag = np.sqrt(sum(state[f"drag_{w}_{i}"][keep] ** 2 for i in "xyz"))
        assert np.allclose(s["y"][:, 2 * k + 1], drag / weight, rtol=1e-12, atol=0)
    for name in INPUTS[:12]:
        assert np.array_equal(s["x"][:, INPUTS.index(name)], state[name][keep]), name
    for row in (0, len(s["y"]) // 2, len(s["y"]) - 1):
        i = np.flatnonzero(keep)[row]
        m = np.zeros(9)
        mujoco.mju_quat2Mat(m, np.array([state[c][i] for c in ("qw", "qx", "qy", "qz")]))
        v = np.array([state[c][i] for c in ("vx", "vy", "vz")])
        for w in "lr":
            wind = np.array([state[f"wind_{w}_{c}"][i] for c in "xyz"])
            got = s["x"][row, INPUTS.index(f"air_{w}_x") : INPUTS.index(f"air_{w}_z") + 1]
            assert np.allclose(got, m.reshape(3, 3).T @ (wind - v), atol=1e-12)
    drawn = ep.meta["parameters"]["wingbeat_frequency_hz"]
    assert 17.0 <= drawn <= 23.0  # the held-out band
    assert np.median(s["x"][:, -1]) == pytest.approx(drawn, rel=1e-6)  # the phase's rate
    assert np.abs(s["y"][:, 0]).max() > 0.3  # the wings carry the weight


def test_the_pinn_loss_terms_on_constructed_inputs():
    env = torch.tensor([[1.0, 1.0], [2.0, 0.5]])
    inside = torch.tensor([[0.6, 0.6, -0.3, 0.2], [1.0, 1.0, 0.0, 0.5]])
    assert constraint_penalty(inside, env) == 0.0
    outside = torch.tensor([[0.9, 0.9, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0]])  # |(L, D)| = 1.27
    assert constraint_penalty(outside, env) == pytest.approx((0.9 * 2**0.5 - 1.0) ** 2 / 4)
    negative_drag = torch.tensor([[0.0, -0.1, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0]])
    assert constraint_penalty(negative_drag, env) == pytest.approx(0.01 / 4)
    constant = torch.full((5, 4), 0.7)
    assert smoothness_penalty(constant, constant) == 0.0
    ramp = torch.arange(6.0).reshape(6, 1).repeat(1, 4)
    assert smoothness_penalty(ramp[:-1], ramp[1:]) == pytest.approx(4.0)  # 1 per target


def test_the_pinn_output_layer_keeps_each_wing_in_its_envelope():
    torch.manual_seed(0)
    net = _network(len(INPUTS), physics=True)
    x = 100.0 * torch.randn(500, len(INPUTS))  # far outside the training range
    env = torch.rand(500, 2) * 3.0
    out = net(x, env).detach()
    for k in range(2):
        assert torch.all(out[:, 2 * k].abs() <= env[:, k]) and torch.all(out[:, 2 * k + 1] >= 0)
        assert torch.all(out[:, 2 * k + 1] <= env[:, k])


def test_tiny_force_study_through_the_cli(study, tmp_path):
    """The CI version (2 + 2 training episodes of 0.5 s, 30 updates): the pipeline and its
    files, read back. The full study is in docs/studies.md."""
    results = json.loads((study / "results.json").read_text())
    assert results["complete"] is True
    data = results["data"]
    assert data["episodes"] == {"train": 2, "val": 2, "test_frequency": 1, "test_wind": 2}
    assert data["dense_rate_hz"] == 1000.0 and data["paper_rate_hz"] == 50.0
    for split, n in data["samples"]["dense"].items():
        assert abs(data["samples"]["50hz"][split] * 20 - n) <= 20 * data["episodes"][split]
    lo, hi = data["frequency_hz"]["test_frequency"]
    assert 17.0 <= lo <= hi <= 23.0
    train_f = data["frequency_hz"]["train"]
    assert train_f[0] < 17.0 and train_f[1] > 23.0
    assert all(v == 0.0 for v in data["outside_envelope"].values())  # the bound holds
    # Independent draws: no two cells share a seed (turbulence, directions, frequencies).
    seeds = [
        json.loads(p.read_text())["seed"] for p in study.glob("episodes/*/cells/*/ep*/meta.json")
    ]
    assert len(seeds) == 7 and len(set(seeds)) == 5
    assert set(results["models"]) == {f"{m}@{r}" for m in MODELS for r in ("dense", "50hz")}
    for r in results["models"].values():
        for split in ("test_frequency", "test_wind"):
            scores = r["scores"][split]
            assert set(scores) == {*TARGETS, "mean"}
            assert all(np.isfinite(scores[t]["rmse"]) and scores[t]["rmse"] >= 0 for t in TARGETS)
        assert r["cost"]["torch_batch1_us"] > 0 and r["cost"]["torch_per_sample_us"] > 0
        assert (len(r["curve"]) > 0) == (r["model"] != "quasi-steady")
    # The fitted formula needs few samples: it already explains most of the variance.
    for rate in ("dense", "50hz"):
        assert (
            results["models"][f"quasi-steady@{rate}"]["scores"]["test_frequency"]["mean"]["r2"]
            > 0.8
        )
    a = results["aliasing"]
    assert a["coarse_rate_hz"] == 50.0 and a["power_above_nyquist"] > 0.3
    assert a["dominant_hz"] > 25.0 > a["apparent_hz"]  # 2 x the wingbeat folds below Nyquist
    # Measured, not compared: which is faster is a benchmark's question, and the
    # ratio flips on a loaded machine.
    assert results["kernel_us"]["compiled_us"] > 0 and results["kernel_us"]["python_call_us"] > 0
    table = (study / "table.md").read_text()
    assert "PINN (paper)" in table and "quasi-steady formula, fitted" in table
    rows = [line for line in table.splitlines() if line.startswith("| ")]
    assert len(rows) == 1 + 2 * len(MODELS)  # the header and a row per model and rate
    for name in ("fig8_forces", "aliasing", "predictions", "learning_curves"):
        assert (study / f"{name}.png").stat().st_size > 10_000, name


def test_resume_keeps_the_trained_networks(study, tmp_path):
    """--resume after an interruption that lost the last network: the five saved ones are
    kept and score as before from their weights; the last is trained again and gives what
    the uninterrupted run gave. Another run's settings keep no network."""
    import shutil

    from fwavsim.studies.forces.study import _trained_before

    out = tmp_path / "study"
    shutil.copytree(study, out)
    first = json.loads((out / "results.json").read_text())
    cut = {
        **first,
        "complete": False,
        "models": {k: v for k, v in first["models"].items() if k != "residual@50hz"},
    }
    (out / "results.json").write_text(json.dumps(cut))
    (out / "models" / "residual@50hz.pt").unlink()
    done = cli("study", "forces", "--out", str(out), *TINY, "--resume")
    assert done.returncode == 0, done.stderr + done.stdout
    again = json.loads((out / "results.json").read_text())
    networks = [f"{m}@{r}" for r in ("dense", "50hz") for m in MODELS if m != "quasi-steady"]
    assert again["complete"] and again["resumed"] == networks[:-1]
    assert list(again["models"]) == list(first["models"])
    for key, record in again["models"].items():
        assert record["scores"] == first["models"][key]["scores"], key
        assert record["val"] == first["models"][key]["val"], key
    assert again["models"]["residual@50hz"]["curve"] == first["models"]["residual@50hz"]["curve"]
    assert (out / "models" / "residual@50hz.pt").is_file()
    said = []
    other = {**again, "settings": {**again["settings"], "steps": 31}}
    assert _trained_before(out, other, said.append) == ({}, 0.0)
    assert said == ["every model trained again: the earlier run had other settings"]


def test_bad_study_input_is_refused_by_name(tmp_path):
    from typer.testing import CliRunner

    from fwavsim.cli import app

    def run(*args):
        return CliRunner().invoke(app, ["study", "forces", "--out", str(tmp_path / "x"), *args])

    bad = run("--models", "pinn,gpr")
    assert bad.exit_code == 2 and "--models" in bad.output and "quasi-steady" in bad.output
    bad = run("--train", "3", "--val", "3")
    assert bad.exit_code == 2 and "--val 3 must be below --train 3" in bad.output
    assert not (tmp_path / "x").exists()
