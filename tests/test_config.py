import subprocess
import sys

import pytest

from fwavsim.config import ConfigError, episode_from_dict, load_episode, load_vehicle
from fwavsim.config.loader import list_presets, vehicle_preset_data

from .conftest import default_episode_dict


def test_presets_load():
    assert {"purdue-hummingbird", "colibri", "fwavsim-default"} <= set(list_presets("vehicles"))
    for name in list_presets("vehicles"):
        v = load_vehicle(name)
        assert v.sources, f"{name} must say where its parameters come from"
    purdue = load_vehicle("purdue-hummingbird")
    assert purdue.total_mass_kg == pytest.approx(0.012, rel=1e-9)
    assert purdue.wing.length_m == 0.070 and purdue.wing.mean_chord_m == 0.0212
    assert purdue.wingbeat.frequency_hz == 34.0
    colibri = load_vehicle("colibri")
    assert colibri.total_mass_kg == pytest.approx(0.022, rel=1e-9)
    assert colibri.wingbeat.frequency_hz == 22.0
    default = load_vehicle("fwavsim-default")
    assert 10.0 <= default.wingbeat.frequency_hz <= 30.0
    assert load_episode().vehicle.name == "fwavsim-default"


def _vehicle_with(path: list[str], value):
    data = vehicle_preset_data("fwavsim-default")
    node = data
    for key in path[:-1]:
        node = node[key]
    node[path[-1]] = value
    ep = default_episode_dict()
    ep["vehicle"] = data
    return ep


@pytest.mark.parametrize(
    "path,value,expected",
    [
        (
            ["fuselage", "mass_kg"],
            -0.01,
            "vehicle.fuselage.mass_kg: Input should be greater than 0",
        ),
        (
            ["wing", "mean_chord_m"],
            0.0,
            "vehicle.wing.mean_chord_m: Input should be greater than 0",
        ),
        (
            ["wingbeat", "frequency_hz"],
            0.0,
            "vehicle.wingbeat.frequency_hz: Input should be greater",
        ),
        (["wingbeat", "frequency_hz"], -5.0, "vehicle.wingbeat.frequency_hz"),
        (["aero", "model"], "magic", "vehicle.aero.model: Input should be 'fwavsim'"),
        (
            ["aero", "n_strips"],
            0,
            "vehicle.aero.n_strips: Input should be greater than or equal to 1",
        ),
    ],
)
def test_bad_values_name_field_and_range(path, value, expected):
    with pytest.raises(ConfigError) as info:
        episode_from_dict(_vehicle_with(path, value))
    assert expected in str(info.value)


def test_unknown_preset():
    ep = default_episode_dict()
    ep["vehicle"] = "no-such-bird"
    with pytest.raises(ConfigError, match=r"unknown vehicle preset .no-such-bird.; known"):
        episode_from_dict(ep)


def test_unknown_key_refused():
    ep = default_episode_dict()
    ep["sim"] = {"dt_s": 1e-4, "typo_field": 1}
    with pytest.raises(ConfigError, match=r"sim\.typo_field"):
        episode_from_dict(ep)


def test_dt_that_cannot_resolve_the_wingbeat():
    ep = default_episode_dict()
    ep["sim"] = {"dt_s": 1e-3}
    with pytest.raises(ConfigError, match=r"steps per wingbeat.*need >= 100"):
        episode_from_dict(ep)


def test_aliasing_log_rate_refused():
    ep = default_episode_dict()
    ep["logging"] = {"state_rate_hz": 50.0}
    with pytest.raises(ConfigError, match="would alias the wingbeat"):
        episode_from_dict(ep)


def test_preset_overrides_merge():
    ep = default_episode_dict()
    ep["vehicle"] = {"preset": "colibri", "aero": {"model": "wang2004"}}
    cfg = episode_from_dict(ep)
    assert cfg.vehicle.name == "colibri" and cfg.vehicle.aero.model == "wang2004"
    assert cfg.vehicle.aero.n_strips == 12  # the rest of the preset kept


def test_cli_bad_config_exits_nonzero_without_traceback(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text('duration_s = 1.0\nvehicle = "fwavsim-default"\n[sim]\ndt_s = -1.0\n')
    proc = subprocess.run([sys.executable, "-m", "fwavsim.cli", "run", str(bad), "--out",
                           str(tmp_path / "out")], capture_output=True, text=True)  # fmt: skip
    assert proc.returncode == 2
    assert "sim.dt_s: Input should be greater than 0" in proc.stderr
    assert "Traceback" not in proc.stderr + proc.stdout
    assert not (tmp_path / "out").exists()


def test_configuration_reference_is_current():
    from pathlib import Path

    from fwavsim.config.reference import reference_markdown

    doc = Path(__file__).parents[1] / "docs" / "configuration.md"
    assert doc.read_text() == reference_markdown(), (
        "docs/configuration.md is stale: python -m fwavsim.config.reference > docs/configuration.md"
    )


@pytest.mark.parametrize(
    "section,key,value,expected",
    [
        ("initial", "position_m", [float("nan"), 0.0, 1.0], "initial.position_m.0"),
        ("initial", "velocity_m_s", [float("inf"), 0.0, 0.0], "initial.velocity_m_s.0"),
        ("wind", "velocity_m_s", [0.0, float("nan"), 0.0], "wind.constant.velocity_m_s.1"),
        ("termination", "max_speed_m_s", float("inf"), "termination.max_speed_m_s"),
    ],
)
def test_nan_and_inf_refused(section, key, value, expected):
    ep = default_episode_dict()
    # The wind table is replaced (its default type is constant), the others are merged.
    ep[section] = {key: value} if section == "wind" else {**ep.get(section, {}), key: value}
    with pytest.raises(ConfigError) as info:
        episode_from_dict(ep)
    assert expected in str(info.value) and "finite" in str(info.value)


def test_nan_in_vehicle_vector_refused():
    with pytest.raises(ConfigError, match=r"vehicle\.fuselage\.com_m\.0: Input should be a finite"):
        episode_from_dict(_vehicle_with(["fuselage", "com_m"], [float("nan"), 0.0, 0.0]))


def test_negative_gain_and_inverted_altitude_window_refused():
    ep = default_episode_dict()
    ep["controller"] = {"type": "hover-pid", "attitude_kp": [-1.0, 1.0, 1.0]}
    with pytest.raises(ConfigError, match=r"controller\.hover-pid\.attitude_kp\.0"):
        episode_from_dict(ep)
    ep = default_episode_dict()
    ep["termination"] = {"min_altitude_m": 5.0, "max_altitude_m": 1.0}
    with pytest.raises(ConfigError, match="min_altitude_m < max_altitude_m"):
        episode_from_dict(ep)


def test_dt_must_be_whole_microseconds():
    ep = default_episode_dict()
    ep["sim"] = {"dt_s": 1.5e-6 * 33.3}
    with pytest.raises(ConfigError, match="whole number of microseconds"):
        episode_from_dict(ep)
