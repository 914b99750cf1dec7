import json
import subprocess
import sys

import pytest


def fwavsim(*args):
    return subprocess.run(
        [sys.executable, "-m", "fwavsim.cli", *args], capture_output=True, text=True, timeout=600
    )


def test_help():
    """Every command and sub-command has its --help, and the groups list them in this
    order. In-process (each subprocess would pay the imports, ~2 s): the entry point
    itself is run by the other tests here."""
    import typer.main
    from typer.testing import CliRunner

    from fwavsim.cli import app

    def paths(cmd, path):
        yield path
        for name, sub in getattr(cmd, "commands", {}).items():
            yield from paths(sub, [*path, name])

    root = typer.main.get_command(app)
    assert list(root.commands) == [
        *("run", "trim", "presets", "validate", "bench", "bridge", "export", "view", "report"),
        *("wind", "scene", "dataset", "study", "train", "imu"),
    ]
    every = list(paths(root, []))
    assert len(every) == 29
    for path in every:
        result = CliRunner().invoke(app, [*path, "--help"])
        assert result.exit_code == 0 and "Usage" in result.output, (path, result.output)


def test_a_config_error_escaping_a_command_is_one_line():
    """main() reports a ConfigError that a command leaves to it: one line, exit 2."""
    proc = fwavsim("scene", "export", "nosuch")
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert proc.stderr == "error: config file not found: nosuch\n"


def test_trim_json():
    proc = fwavsim("trim", "purdue-hummingbird")
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    assert out["hover_possible"] is True
    assert abs(out["residuals"]["vertical_force_rel"]) < 0.02


def test_trim_cannot_hover():
    proc = fwavsim("trim", "tests/data/heavy.toml")
    assert proc.returncode == 1
    out = json.loads(proc.stdout)
    assert out["hover_possible"] is False and "cannot hover" in out["message"]
    assert 0 < out["lift_to_weight"] < 1


def test_unknown_preset_message():
    proc = fwavsim("trim", "nosuch")
    assert proc.returncode == 2 and "unknown vehicle preset 'nosuch'" in proc.stderr
    assert "Traceback" not in proc.stderr


def test_presets_lists_all():
    proc = fwavsim("presets")
    assert proc.returncode == 0, proc.stderr
    for name in ("purdue-hummingbird", "colibri", "fwavsim-default"):
        assert name in proc.stdout


def test_wind_plot_cli(tmp_path):
    proc = fwavsim("wind", "plot", "--out", str(tmp_path))
    assert proc.returncode == 0, proc.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["series.png", "slice.png", "spectrum.png"]


def test_wind_sampling_cli():
    proc = fwavsim("wind", "sampling", "--wingbeats", "4")
    assert proc.returncode == 0, proc.stderr
    assert "span_quadratic" in proc.stdout and "centre_of_pressure" in proc.stdout


def test_scene_preview_and_export(tmp_path):
    cfg = tmp_path / "room.toml"
    cfg.write_text(
        'name = "room"\nduration_s = 1.0\nvehicle = "fwavsim-default"\n[scene]\ntype = "room"\n'
    )
    png, xml = tmp_path / "scene.png", tmp_path / "scene.xml"
    proc = fwavsim("scene", "preview", str(cfg), "--out", str(png))
    assert proc.returncode == 0, proc.stderr
    assert png.stat().st_size > 50_000  # three rendered panels
    proc = fwavsim("scene", "export", str(cfg), "--out", str(xml))
    assert proc.returncode == 0, proc.stderr
    import mujoco

    model = mujoco.MjModel.from_xml_path(str(xml))
    assert (
        model.nmocap == 3 and mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "obj/ceiling") >= 0
    )


SHORT_SENSOR_EPISODE = """
name = "short"
vehicle = "fwavsim-default"
duration_s = 0.3
reference = { type = "hover", position_m = [0.0, 0.0, 1.0] }
scene = { type = "room" }
[sensors]
imu = { rate_hz = 1000.0 }
lidar = { columns = 180 }
camera = { preset = "ov7251", width = 80, height = 60, rate_hz = 10.0 }
"""


def test_view_report_and_exports_of_an_episode(tmp_path):
    """An episode with every sensor through view, report and export as a user runs them:
    outputs appear whole, an existing output is refused (an earlier report or recording
    is replaced)."""
    pytest.importorskip("rerun")
    cfg = tmp_path / "short.toml"
    cfg.write_text(SHORT_SENSOR_EPISODE)
    assert fwavsim("run", str(cfg), "--out", str(tmp_path / "run")).returncode == 0
    episode = str(tmp_path / "run" / "episode_0000")
    # Earlier outputs of the same kind stand in place, to be replaced (one run each: a
    # second real run would cost its imports and figures again).
    rrd = tmp_path / "ep.rrd"
    rrd.write_bytes(b"an earlier recording")
    proc = fwavsim("view", episode, "--out", str(rrd))
    said = " ".join(proc.stdout.split())  # rich wraps long lines
    assert proc.returncode == 0 and "2 scans, 2 frames" in said, proc.stderr
    assert rrd.stat().st_size > 10_000
    assert "ends in .rrd" in fwavsim("view", episode, "--out", str(tmp_path / "x.txt")).stderr
    report = tmp_path / "report"
    report.mkdir()
    (report / "report.html").write_text("an earlier report")
    (report / "old.png").write_bytes(b"an earlier figure")
    proc = fwavsim("report", episode, "--out", str(report))
    assert proc.returncode == 0, proc.stderr
    assert {p.name for p in report.iterdir()} >= {"report.html", "trajectory.png"}
    assert "old.png" not in {p.name for p in report.iterdir()}
    assert (report / "report.html").read_text() != "an earlier report"
    proc = fwavsim("report", episode, "--out", str(tmp_path / "run"))  # not a report
    assert proc.returncode != 0 and "exists" in proc.stderr
    out = tmp_path / "objects"
    assert fwavsim("export", episode, "--format", "kitti-object", "--out", str(out)).returncode == 0
    assert len(list((out / "training" / "label_2").iterdir())) == 2  # scans at 0.1, 0.2 s
    proc = fwavsim("export", episode, "--format", "kitti-object", "--out", str(out))
    assert proc.returncode != 0 and "exists" in proc.stderr
    assert not [p for p in tmp_path.iterdir() if p.name.endswith(".partial")]


def test_atomic_writes_replace_only_what_they_may(tmp_path):
    """write_atomically: a new output appears whole; an earlier one of the same kind is
    replaced (whatever its name, "old" included); anything else is refused, untouched."""
    from fwavsim.io.export import write_atomically

    def report(path):
        path.mkdir()
        (path / "report.html").write_text(str(len(list(tmp_path.iterdir()))))
        return path

    def is_report(path):
        return (path / "report.html").is_file()

    for name in ("old", "partial", "r"):
        out = tmp_path / name
        write_atomically(out, report, replaces=is_report)
        write_atomically(out, report, replaces=is_report)
        assert [p.name for p in out.iterdir()] == ["report.html"]
    other = tmp_path / "data"
    other.mkdir()
    (other / "keep.txt").write_text("x")
    with pytest.raises(ValueError, match="exists"):
        write_atomically(other, report, replaces=is_report)
    assert (other / "keep.txt").read_text() == "x"

    def failing(path):
        raise RuntimeError("disk full")

    with pytest.raises(RuntimeError):
        write_atomically(tmp_path / "r", failing, replaces=is_report)
    assert (tmp_path / "r" / "report.html").is_file()  # the earlier one is kept
    assert sorted(p.name for p in tmp_path.iterdir()) == ["data", "old", "partial", "r"]


UNSTABLE_EPISODE = """
name = "unstable"
duration_s = 0.2
controller = { type = "open-loop", trim = false }
[vehicle]
preset = "fwavsim-default"
servo = { natural_frequency_hz = 5000.0, damping_ratio = 0.05 }  # in bounds, unstable
"""


@pytest.mark.parametrize(
    ("episode", "code", "line"),
    [
        (UNSTABLE_EPISODE, 5, "episode 0000 diverged at t = "),
        (
            'name = "tipped"\nduration_s = 0.2\nvehicle = "fwavsim-default"\n'
            'controller = { type = "open-loop", trim = false }\n'
            "initial = { rpy_deg = [0.0, 120.0, 0.0] }\n",
            6,
            "ended at t = 0 s with no rows",
        ),
    ],
)
def test_run_exit_status_of_a_failed_episode(tmp_path, episode, code, line):
    """``fwavsim run``: 5 when an episode diverged, 6 when one recorded no row; the table
    and a line say so, and the episode directory is written."""
    cfg = tmp_path / "episode.toml"
    cfg.write_text(episode)
    proc = fwavsim("run", str(cfg), "--out", str(tmp_path / "out"))
    assert proc.returncode == code, proc.stdout + proc.stderr
    assert line in " ".join(proc.stdout.split())
    assert ("DIVERGED" if code == 5 else "TILT_LIMIT") in proc.stdout
    assert (tmp_path / "out" / "episode_0000" / "meta.json").is_file()


@pytest.mark.parametrize(
    ("args", "field"),
    [
        (["run", "--seed", str(2**70)], "0<=x<=2147483647"),
        (["run", "--episodes", "200000"], "episodes: Input should be less than or equal"),
        (["dataset", "generate", "--episodes", "200000"], "episodes: Input should be less"),
        (["wind", "sampling", "--wingbeats", "100000000"], "--wingbeats"),
        (["trim", "fwavsim-default", "--dt", "1"], "--dt"),
    ],
)
def test_command_line_overrides_are_bounded(args, field, tmp_path):
    """Options a user types get the config's bounds: one message naming them, exit 2."""
    done = subprocess.run(
        [sys.executable, "-m", "fwavsim.cli", *args],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=tmp_path,
    )
    assert done.returncode == 2 and "Traceback" not in done.stderr
    assert field in " ".join(done.stderr.split())
    assert not list(tmp_path.iterdir())
