import importlib.util
from pathlib import Path

EXAMPLE = Path(__file__).parents[1] / "examples" / "extend.py"


def test_extension_example_runs():
    spec = importlib.util.spec_from_file_location("extend_example", EXAMPLE)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    result = module.main(duration_s=0.5)
    assert result["termination"] == "duration"
    assert result["commands"] == 250  # 0.5 s at 500 Hz
    assert result["peak_aero_force_n"] > 0.0
    assert "altimeter" in result["streams"]  # the example sensor got its stream
    # The shear profile gives a wind that depends on height, sampled where each part is.
    assert 0.45 < result["wind_body_m_s"][0] < 0.55
    assert result["wind_left_m_s"][0] != result["wind_body_m_s"][0]


def test_own_controller_in_the_study(tmp_path):
    """examples/study_controller.py: a user's controller named by its factory runs in the
    study beside hover-pid (in worker processes too: the factory is loaded from its file)."""
    spec = importlib.util.spec_from_file_location(
        "study_controller_example", EXAMPLE.parent / "study_controller.py"
    )
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    table = module.main(tmp_path / "study", duration_s=2.0, seeds=1, workers=1)
    assert set(table) == {(c, w) for c in ("hover-pid", "position-pd") for w in (0.0, 1.0)}
    assert table[("position-pd", 0.0)]["success"]["mean"] == 1.0
    assert table[("position-pd", 0.0)]["rmse_m"]["mean"] < 0.1


def test_a_bad_controller_factory_is_one_clear_error(tmp_path):
    import pytest

    from fwavsim.config.loader import ConfigError
    from fwavsim.pipeline import build_episode

    from .conftest import short_episode

    with pytest.raises(ConfigError, match="controller"):
        short_episode(controller={"type": "custom", "factory": "no colon"})
    cfg = short_episode(controller={"type": "custom", "factory": f"{tmp_path}/none.py:make"})
    with pytest.raises(ValueError, match="no file"):
        build_episode(cfg, 0)


def test_own_reward_example_trains(tmp_path):
    """examples/rl_custom_reward.py: a user's reward on fwavsim/Hover-v0 trains with PPO
    on the threaded vector env (a few rollouts here)."""
    import warnings

    warnings.filterwarnings("ignore", message="pid-gs: schedule stops")
    spec = importlib.util.spec_from_file_location(
        "rl_example", EXAMPLE.parent / "rl_custom_reward.py"
    )
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    model = module.main(timesteps=512)
    assert model.num_timesteps == 512
    env = module.MyReward(module.gym.make("fwavsim/Hover-v0", duration_s=1.0))
    env.reset(seed=0)
    _, reward, *_ = env.step(module.np.zeros(4, module.np.float32))
    assert 0.0 < reward < 0.02  # 1/s for 0.02 s, less the error


def test_the_configs_own_controller_is_a_row_through_the_cli(tmp_path):
    """`fwavsim study control custom.toml --controllers custom` ran into "factory: Field
    required", and a config's controller was silently replaced by the named rows. Now
    the config's controller (a custom one here) is a row named by the user (``NAME=config``,
    or ``custom``), a study without it says so, and an edit of the controller's source
    file makes ``--resume`` refuse the old runs instead of keeping them."""
    import shutil

    from typer.testing import CliRunner

    from fwavsim.cli import app

    source = Path(__file__).parents[1] / "src/fwavsim/control/controller_template.py"
    mine = tmp_path / "mine.py"
    shutil.copy(source, mine)
    config = tmp_path / "custom.toml"
    preset = Path(__file__).parents[1] / "src/fwavsim/config/presets/episodes"
    text = (preset / "control-figure-eight.toml").read_text()
    text = text.replace("duration_s = 18.0", "duration_s = 1.0")
    text = text.replace('type = "hover-pid"', f'type = "custom"\nfactory = "{mine}:make"')
    config.write_text(text)
    out = tmp_path / "study"
    args = ["study", "control", str(config), "--winds", "0", "--seeds", "1", "--workers", "0"]
    run = CliRunner().invoke(
        app, [*args, "--controllers", "hover-pid,mine=config", "--out", str(out)]
    )
    assert run.exit_code == 0, run.output
    rows = (out / "results.csv").read_text().splitlines()
    assert [r.split(",")[0] for r in rows[1:]] == ["hover-pid", "mine"]
    alone = CliRunner().invoke(
        app, [*args, "--controllers", "custom", "--out", str(tmp_path / "b")]
    )
    assert alone.exit_code == 0, alone.output
    assert (tmp_path / "b" / "results.csv").read_text().splitlines()[1].startswith("custom,")
    other = CliRunner().invoke(
        app, [*args, "--controllers", "hover-pid", "--out", str(tmp_path / "c")]
    )
    assert other.exit_code == 0 and "add NAME=config to --controllers" in " ".join(
        other.output.split()
    )
    mine.write_text(mine.read_text() + "\n# tuned\n")
    again = CliRunner().invoke(
        app, [*args, "--controllers", "hover-pid,mine=config", "--out", str(out), "--resume"]
    )
    assert again.exit_code == 2 and "another configuration" in " ".join(again.output.split())
    assert "Traceback" not in again.output
