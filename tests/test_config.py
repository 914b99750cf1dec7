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
    proc = subprocess.run(
        [sys.executable, "-m", "fwavsim.cli", "run", str(bad), "--out", str(tmp_path / "out")],
        capture_output=True,
        text=True,
    )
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


# ---------------------------------------------------------------- strict types
def _toml_episode(tmp_path, text: str):
    path = tmp_path / "ep.toml"
    path.write_text('vehicle = "fwavsim-default"\n' + text)
    return load_episode(path)


@pytest.mark.parametrize(
    "line,expected",
    [
        ("duration_s = true", "duration_s: Input should be a valid number"),
        ('duration_s = "0.2"', "duration_s: Input should be a valid number"),
        ("duration_s = nan", "duration_s: Input should be a finite number"),
        ("duration_s = inf", "duration_s: Input should be a finite number"),
        ("duration_s = -inf", "duration_s: Input should be a finite number"),
        ("duration_s = 1979-05-27", "duration_s: a TOML date/time (1979-05-27)"),
        ("duration_s = 07:32:00", "duration_s: a TOML date/time"),
        ("duration_s = 1.0\nseed = 1.0", "seed: Input should be a valid integer"),
        ("duration_s = 1.0\nseed = true", "seed: Input should be a valid integer"),
        ("duration_s = 1.0\n[initial]\nposition_m = [0.0, nan, 1.0]", "initial.position_m.1"),
        (
            "duration_s = 1.0\n[initial]\nposition_m = [0.0, 1979-05-27T07:32:00, 1.0]",
            "initial.position_m.1: a TOML date/time",
        ),
        ("duration_s = 1.0\n[initial]\nposition_m = [0.0, true, 1.0]", "initial.position_m.1"),
    ],
)
def test_toml_types_are_strict(tmp_path, line, expected):
    with pytest.raises(ConfigError) as info:
        _toml_episode(tmp_path, line)
    assert expected in str(info.value)


def test_int_for_float_accepted_float_for_int_refused(tmp_path):
    assert _toml_episode(tmp_path, "duration_s = 1").duration_s == 1.0
    for value in ("12.5", "12.0", "true", '"12"'):
        with pytest.raises(
            ConfigError, match=r"vehicle\.aero\.n_strips: Input should be a valid int"
        ):
            episode_from_dict(
                _vehicle_with(
                    ["aero", "n_strips"],
                    float(value) if "." in value else {"true": True, '"12"': "12"}[value],
                )
            )
    with pytest.raises(ConfigError, match=r"vehicle\.wingbeat\.elevation_harmonic"):
        episode_from_dict(_vehicle_with(["wingbeat", "elevation_harmonic"], True))


def test_vehicle_loaders_are_strict_and_own_dumps_still_validate(default_vehicle):
    from fwavsim.config import EpisodeConfig, vehicle_with

    with pytest.raises(ConfigError, match=r"vehicle\.aero\.n_strips: Input should be a valid int"):
        vehicle_with(default_vehicle, {"aero": {"n_strips": 12.0}})
    assert vehicle_with(default_vehicle, {"aero": {"n_strips": 8}}).aero.n_strips == 8
    cfg = load_episode()  # python-mode validation of its own dump (cli run --episodes)
    again = cfg.model_validate({**cfg.model_dump(), "episodes": 3})
    assert again.episodes == 3 and again.vehicle == cfg.vehicle
    assert EpisodeConfig.model_validate_json(cfg.model_dump_json()) == cfg


# ---------------------------------------------------------------- config files
def test_unreadable_config_files_are_named(tmp_path, monkeypatch):
    with pytest.raises(ConfigError, match=r"is a directory, not a config file") as info:
        load_episode(tmp_path)
    assert str(tmp_path) in str(info.value)
    binary = tmp_path / "bin.toml"
    binary.write_bytes(b"duration_s = 1\n\xff\xfe\x00garbage")
    with pytest.raises(ConfigError, match=r"bin\.toml: not a text \(UTF-8\) TOML file: byte 15"):
        load_episode(binary)
    locked = tmp_path / "locked.toml"
    locked.write_text("duration_s = 1.0\n")

    def denied(self):
        raise PermissionError(13, "Permission denied", str(self))

    monkeypatch.setattr(type(locked), "read_bytes", denied)  # also when the tests run as root
    with pytest.raises(ConfigError, match=r"locked\.toml: cannot read the config file: permission"):
        load_episode(locked)
    with pytest.raises(ConfigError, match=r"cannot read the config file: permission"):
        load_vehicle(str(locked))


def test_cli_directory_config_is_one_line_exit_2(tmp_path):
    proc = subprocess.run(
        [sys.executable, "-m", "fwavsim.cli", "run", str(tmp_path)], capture_output=True, text=True
    )
    assert proc.returncode == 2
    assert "is a directory, not a config file" in " ".join(proc.stderr.split())
    assert "Traceback" not in proc.stderr + proc.stdout


# ---------------------------------------------------------------- names
@pytest.mark.parametrize(
    "name", ["..", ".", ".hidden", "a/b", "../x", "a\\b", "", "x" * 101, "a b", "/abs"]
)
def test_unsafe_episode_names_refused(name):
    ep = default_episode_dict()
    ep["name"] = name
    with pytest.raises(ConfigError, match=r"(?m)^  name: "):
        episode_from_dict(ep)


def test_safe_episode_names_accepted():
    for name in ("default", "run-1.v2", "a..b", "x" * 100, "_x"):
        ep = default_episode_dict()
        ep["name"] = name
        assert episode_from_dict(ep).name == name


# ---------------------------------------------------------------- the start
def test_start_below_the_ground_refused():
    ep = default_episode_dict()
    ep["initial"] = {"position_m": [0.0, 0.0, 0.0]}
    with pytest.raises(
        ConfigError,
        match=r"initial\.position_m z=0\.0 is below the ground "
        r"\(scene\.ground_height_m=0\.0 \+ the fuselage",
    ):
        episode_from_dict(ep)
    ep["scene"] = {"ground_height_m": 2.0}
    ep["initial"] = {"position_m": [0.0, 0.0, 1.5]}
    with pytest.raises(ConfigError, match=r"initial\.position_m z=1\.5 is below the ground"):
        episode_from_dict(ep)
    ep["scene"] = {"ground": False}  # no ground: only the altitude window applies
    ep["initial"] = {"position_m": [0.0, 0.0, -0.5]}
    ep["reference"] = {"type": "hover", "position_m": [0.0, 0.0, -0.5]}
    assert episode_from_dict(ep).initial.position_m[2] == -0.5


def test_start_outside_the_altitude_window_refused():
    ep = default_episode_dict()
    ep["termination"] = {"max_altitude_m": 0.5}
    with pytest.raises(
        ConfigError,
        match=r"initial\.position_m z=1\.0 lies outside the "
        r"termination altitude window.*end at t=0",
    ):
        episode_from_dict(ep)
    ep = default_episode_dict()
    ep["scene"] = {"ground": False}
    ep["initial"] = {"position_m": [0.0, 0.0, -3.0]}
    with pytest.raises(ConfigError, match=r"termination\.min_altitude_m.*\[-1\.0, 100\.0\]"):
        episode_from_dict(ep)


def test_reference_below_the_ground_refused():
    ep = default_episode_dict()
    ep["reference"]["waypoints"][2]["position_m"] = [0.3, 0.0, -0.2]
    with pytest.raises(ConfigError, match=r"reference\.waypoints\.2\.position_m z=-0\.2 is below"):
        episode_from_dict(ep)
    ep["reference"] = {"type": "hover", "position_m": [0.0, 0.0, 0.0]}
    with pytest.raises(ConfigError, match=r"reference\.position_m z=0\.0 is below the ground"):
        episode_from_dict(ep)


# ---------------------------------------------------------------- magnitudes
@pytest.mark.parametrize(
    "section,value,expected",
    [
        (
            "initial",
            {"position_m": [1e300, 0.0, 1.0]},
            "initial.position_m.0: Input should be less than or equal to 100000",
        ),
        (
            "initial",
            {"velocity_m_s": [0.0, 0.0, -1e6]},
            "initial.velocity_m_s.2: Input should be greater than or equal to -100",
        ),
        (
            "initial",
            {"angular_velocity_rad_s": [0.0, 5e3, 0.0]},
            "initial.angular_velocity_rad_s.1: Input should be less than or equal to 1000",
        ),
        (
            "wind",
            {"type": "gusts", "gusts": [{"start_s": 1.0, "amplitude_m_s": 1e6, "duration_s": 0.5}]},
            "wind.gusts.gusts.0.amplitude_m_s: Input should be less than or equal to 100",
        ),
        (
            "wind",
            {"type": "constant", "velocity_m_s": [0.0, 1e4, 0.0]},
            "wind.constant.velocity_m_s.1: Input should be less than or equal to 100",
        ),
        (
            "wind",
            {"type": "fractal", "sigma_m_s": 0.1, "drift_m_s": [1e9, 0.0, 0.0]},
            "wind.fractal.drift_m_s.0: Input should be less than or equal to 100",
        ),
        (
            "termination",
            {"min_altitude_m": -1e300},
            "termination.min_altitude_m: Input should be greater than or equal to -1000000000000",
        ),
        (
            "wind",
            {
                "type": "gusts",
                "gusts": [{"start_s": 1.0, "amplitude_m_s": 1.0, "duration_s": 5e-324}],
            },
            "wind.gusts.gusts.0.duration_s: Input should be greater than or equal to 0.000001",
        ),
    ],
)
def test_absurd_magnitudes_refused(section, value, expected):
    ep = default_episode_dict()
    ep[section] = value
    with pytest.raises(ConfigError) as info:
        episode_from_dict(ep)
    assert expected in str(info.value)


# ---------------------------------------------------------------- sizes
def _sensors(**sensors):
    ep = default_episode_dict()
    ep["sensors"] = sensors
    return ep


def test_huge_lidar_refused_with_its_memory():
    ep = _sensors(lidar={"preset": "vlp-16", "channels": 512, "columns": 100000})
    with pytest.raises(ConfigError) as info:
        episode_from_dict(ep)
    msg = str(info.value)
    assert "sensors.lidar" in msg and "51,200,000 rays per scan" in msg
    assert "~12.2 GiB of memory per scan" in msg and "at most 4,194,304 rays" in msg
    with pytest.raises(ConfigError, match=r"240,000,000 rays per scan"):
        episode_from_dict(_sensors(lidar={"preset": "livox-avia", "rate_hz": 0.001}))
    with pytest.raises(ConfigError, match=r"0 rays per scan: need at least one"):
        episode_from_dict(_sensors(lidar={"preset": "livox-avia", "points_per_s": 5}))


def test_realistic_lidars_accepted():
    from fwavsim.config.schema import MAX_LIDAR_RAYS, lidar_rays_per_scan

    for lidar, rays in [
        ({"preset": "vlp-16"}, 16 * 1800),
        ({"preset": "os1-64"}, 64 * 1024),
        ({"preset": "os-128"}, 128 * 2048),
        ({"preset": "livox-avia", "rate_hz": 1.0}, 240_000),
        ({"preset": "user", "azimuth_deg": [0.0, 1.0], "elevation_deg": [0.0, 0.0]}, 2),
    ]:
        cfg = episode_from_dict(_sensors(lidar=lidar))
        assert lidar_rays_per_scan(cfg.sensors.lidar) == rays <= MAX_LIDAR_RAYS / 16


def test_lidar_preset_sizes_match_the_sensor():
    from fwavsim.config.schema import LIDAR_PRESET_SIZES
    from fwavsim.sensors.lidar import LIDAR_PRESETS

    for name, sizes in LIDAR_PRESET_SIZES.items():
        assert {k: LIDAR_PRESETS[name][k] for k in sizes} == sizes
    assert set(LIDAR_PRESET_SIZES) == set(LIDAR_PRESETS)


def test_huge_camera_refused_with_its_memory():
    from fwavsim.config.schema import camera_frame_bytes, camera_subframe_pixels

    cam = {
        "preset": "custom",
        "width": 1280,
        "height": 720,
        "hfov_deg": 90.0,
        "rate_hz": 10.0,
        "max_subframes": 256,
    }
    with pytest.raises(ConfigError) as info:
        episode_from_dict(_sensors(camera=cam))
    msg = str(info.value)
    assert "camera.width x height x max_subframes = 1280 x 720 x 256 = 235,929,600" in msg
    assert "~225 MiB of memory" in msg
    assert episode_from_dict(_sensors(camera={**cam, "max_subframes": 32})).sensors.camera
    assert episode_from_dict(_sensors(camera={**cam, "blur": "kernel"})).sensors.camera
    imx = {"preset": "imx219", "rate_hz": 10.0}
    assert episode_from_dict(_sensors(camera=imx)).sensors.camera.max_subframes == 8
    assert camera_subframe_pixels(820, 616, 8) == 4_040_960
    assert camera_frame_bytes(640, 480) < 100 * 2**20


def test_dataset_manifest_size_bounded():
    from fwavsim.config.schema import MAX_MANIFEST_ENTRIES, episode_file_count, manifest_bytes

    cfg = load_episode("room-sensors")
    files = episode_file_count(cfg)
    assert files == 18 + 5 * 61 + 4 * 61  # streams + 61 scans and 61 frames of 6 s at 10 Hz
    data = cfg.model_dump(mode="json")
    data["episodes"] = 100000
    with pytest.raises(ConfigError) as info:
        episode_from_dict(data)
    msg = str(info.value)
    assert "episodes x files per episode = 100000 x 567 = 56,700,000" in msg
    assert "~31.7 GiB of memory" in msg and "at most 4,000,000" in msg
    data["episodes"] = MAX_MANIFEST_ENTRIES // files
    assert episode_from_dict(data).episodes == 7054
    assert episode_from_dict({**default_episode_dict(), "episodes": 100000}).episodes == 100000
    assert manifest_bytes(1000) == 600_000


def test_every_preset_and_example_loads():
    """Every shipped episode preset loads as an episode, every vehicle preset as a vehicle,
    and every other TOML we ship (examples/, tools/, the shipped policy's environment) as
    what it is: a vehicle (it has a fuselage), a flight environment (it names its episode)
    or an episode."""
    import tomllib
    from pathlib import Path

    from fwavsim.config.loader import load_env_config

    episodes, vehicles = list_presets("episodes"), list_presets("vehicles")
    assert episodes and vehicles
    for name in episodes:
        load_episode(name)
    for name in vehicles:
        load_vehicle(name)
    root = Path(__file__).parents[1]
    others = sorted(
        [
            *root.glob("examples/**/*.toml"),
            *root.glob("tools/*.toml"),
            *root.glob("src/fwavsim/control/policies/*.toml"),
        ]
    )
    assert others
    for path in others:
        data = tomllib.loads(path.read_text())
        if "fuselage" in data:
            load_vehicle(str(path))
        elif "episode" in data:
            load_env_config(path)
        else:
            load_episode(path)


def test_schema_package_exports_and_pickles():
    """``fwavsim.config.schema`` re-exports every public name of its domain modules, and
    a loaded episode survives pickling (the dataset pool sends configs to its workers)."""
    import importlib
    import pickle
    import pkgutil

    from fwavsim.config import schema

    for info in pkgutil.iter_modules(schema.__path__):
        module = importlib.import_module(f"{schema.__name__}.{info.name}")
        for name, value in vars(module).items():
            if not name.startswith("_") and getattr(value, "__module__", None) == module.__name__:
                assert name in schema.__all__, f"{module.__name__}.{name} is not re-exported"
    assert all(hasattr(schema, name) for name in schema.__all__)
    cfg = load_episode("room-sensors")
    assert pickle.loads(pickle.dumps(cfg)) == cfg
