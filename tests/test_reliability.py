"""Issue 32's defects, each as the user met it: a second writer into one output folder, a
path that cannot be written, bad input that gave a traceback or was accepted silently."""

import json
import os
import signal
import subprocess
import sys
import time

import pytest
from typer.testing import CliRunner

from fwavsim.cli import app
from fwavsim.io.outlock import EXIT_LOCKED, EXIT_OUTPUT, LOCK, OutputLock

from .conftest import interrupt_mid_episode

SHORT = """
name = "short"
vehicle = "fwavsim-default"
duration_s = {duration}
reference = {{ type = "hover", position_m = [0.0, 0.0, 1.0] }}
wind = {{ type = "constant" }}
"""


def _cli(*args: str):
    return CliRunner().invoke(app, list(args))


def _one_line(result) -> str:
    """The command's output as one line, once it is known to hold no traceback."""
    assert "Traceback" not in result.output, result.output
    assert result.exception is None or isinstance(result.exception, SystemExit), result.output
    return " ".join(result.output.split())


@pytest.fixture
def short_toml(tmp_path):
    path = tmp_path / "short.toml"
    path.write_text(SHORT.format(duration=0.2))
    return path


@pytest.mark.parametrize(
    "command",
    [
        ["run", "{toml}"],
        ["train", "ppo", "--env", "fwavsim/Hover-v0", "--timesteps", "64"],
        ["study", "control", "--controllers", "hover-pid", "--winds", "0", "--seeds", "1"],
        ["study", "forces", "--models", "mlp"],
        ["bridge", "{toml}", "--mode", "paced", "--input", "none", "--loopback"],
        ["study", "segmentation", "--data", "{toml}"],
        ["study", "detection", "--data", "{toml}"],
        ["study", "odometry"],
        ["dataset", "generate", "{toml}"],
    ],
    ids=[
        "run",
        "train-ppo",
        "study-control",
        "study-forces",
        "bridge",
        "study-segmentation",
        "study-detection",
        "study-odometry",
        "dataset-generate",
    ],
)
def test_a_second_writer_is_refused_naming_the_holder(command, tmp_path, short_toml):
    """Every command that writes an output folder takes its lock: while another process
    holds it, the command ends with exit 3 and the holder's PID and command, and writes
    nothing there."""
    out = tmp_path / "out"
    out.mkdir()
    holder = subprocess.Popen(
        [
            sys.executable,
            "-c",
            "import sys, time; from fwavsim.io.outlock import OutputLock; "
            "OutputLock(sys.argv[1], 'fwavsim run').acquire(); print('held', flush=True); "
            "time.sleep(120)",
            str(out),
        ],
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert holder.stdout.readline().strip() == "held"
        args = [a.format(toml=short_toml) for a in command]
        result = _cli(*args, "--out", str(out))
        text = _one_line(result)
        assert result.exit_code == EXIT_LOCKED, result.output
        assert f"PID {holder.pid}" in text and "another fwavsim run" in text, text
        assert sorted(p.name for p in out.iterdir()) == [LOCK]  # nothing of its own
    finally:
        holder.kill()
        holder.wait()


def test_two_runs_into_one_folder_never_mix_their_files(tmp_path):
    """The issue's reproduction: two ``fwavsim run`` with other seeds into one --out at
    once. One is refused (exit 3, naming the other) or, having started after the first
    ended, refused as another run's folder (exit 2); the folder holds the other's episode
    whole, equal to a lone run's."""
    toml = tmp_path / "short.toml"
    toml.write_text(SHORT.format(duration=0.5))
    same = tmp_path / "same"
    cmd = [sys.executable, "-m", "fwavsim.cli", "run", str(toml), "--out", str(same)]
    first = subprocess.Popen([*cmd, "--seed", "0"], stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 120
    while not (same / LOCK).exists() and first.poll() is None and time.monotonic() < deadline:
        time.sleep(0.02)
    second = subprocess.run([*cmd, "--seed", "1"], capture_output=True, text=True, timeout=300)
    first.communicate(timeout=300)
    assert first.returncode == 0
    assert second.returncode in (EXIT_LOCKED, 2) and "Traceback" not in second.stderr
    if second.returncode == EXIT_LOCKED:
        assert f"PID {first.pid}" in " ".join(second.stderr.split())
    lone = tmp_path / "lone"
    subprocess.run([*cmd[:-1], str(lone), "--seed", "0"], check=True, capture_output=True)
    episode, alone = same / "episode_0000", lone / "episode_0000"
    assert sorted(p.name for p in same.iterdir()) == ["episode_0000"]
    for name in ("state.csv", "cycles.csv", "control.csv"):
        if (alone / name).exists():
            assert (episode / name).read_bytes() == (alone / name).read_bytes(), name
    assert json.loads((episode / "meta.json").read_text())["seed"] == 0


@pytest.mark.parametrize("where", ["/proc/fwavsim-no/ppo", "{file}/sub"])
@pytest.mark.parametrize(
    "command",
    [
        ["run", "{toml}"],
        ["train", "ppo", "--env", "fwavsim/Hover-v0", "--timesteps", "64"],
        ["study", "control", "--controllers", "hover-pid", "--winds", "0", "--seeds", "1"],
    ],
    ids=["run", "train-ppo", "study-control"],
)
def test_an_output_that_cannot_be_made_is_one_line(command, where, tmp_path, short_toml):
    """An --out under /proc or under a file: exit 4 and one line naming the path, no
    traceback."""
    a_file = tmp_path / "afile"
    a_file.write_text("a file")
    out = where.format(file=a_file)
    result = _cli(*[a.format(toml=short_toml) for a in command], "--out", out)
    text = _one_line(result)
    assert result.exit_code == EXIT_OUTPUT, result.output
    assert "error:" in text and out in text and "cannot write" in text, text


def test_a_lock_left_by_a_killed_writer_does_not_block(tmp_path, short_toml):
    """kill -9 leaves the lock file; the kernel dropped its lock, so the next run takes
    it over and completes."""
    out = tmp_path / "out"
    out.mkdir()
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    (out / LOCK).write_text(json.dumps({"pid": dead.pid, "command": "fwavsim run"}))
    result = _cli("run", str(short_toml), "--out", str(out))
    assert result.exit_code == 0, result.output
    assert not (out / LOCK).exists() and (out / "episode_0000" / "meta.json").is_file()


def test_a_lock_records_its_holder(tmp_path):
    lock = OutputLock(tmp_path, "fwavsim study control").acquire()
    try:
        record = json.loads((tmp_path / LOCK).read_text())
        assert record["pid"] == os.getpid() and record["command"] == "fwavsim study control"
    finally:
        lock.release()
    assert not (tmp_path / LOCK).exists()


@pytest.mark.parametrize(
    "text",
    [
        "x = " + "[" * 100_000 + "]" * 100_000,
        "x = " + "{a=" * 5000 + "1" + "}" * 5000,
        "[" + ".".join(["a"] * 5000) + "]\nb = 1",
    ],
    ids=["arrays-100000", "inline-tables-5000", "dotted-header-5000"],
)
@pytest.mark.parametrize(
    "command",
    [["run", "{toml}"], ["dataset", "generate", "{toml}"], ["train", "ppo", "--config", "{toml}"]],
    ids=["run", "dataset", "train-ppo"],
)
def test_a_config_nested_too_deeply_is_one_line(command, text, tmp_path):
    toml = tmp_path / "deep.toml"
    toml.write_text(text + "\n")
    out = tmp_path / "out"
    args = [a.format(toml=toml) for a in command]
    # A subprocess: the ConfigError is reported by the entry point, which CliRunner skips.
    done = subprocess.run(
        [sys.executable, "-m", "fwavsim.cli", *args, "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    said = " ".join(done.stderr.split())
    assert done.returncode == 2 and "Traceback" not in done.stderr, done.stderr
    assert "nested too deeply" in said and str(toml) in said, said
    assert not out.exists()


@pytest.mark.parametrize(
    "args, says",
    [
        (["study", "control", "--controllers", ""], "none of them empty"),
        (["study", "control", "--controllers", ","], "none of them empty"),
        (["study", "control", "--winds", "0,,3"], "none of them empty"),
        (["study", "control", "--winds", "3,3.0"], "given twice"),
        (["study", "control", "--controllers", "pid-gs,pid-gs"], "pid-gs given twice"),
        (["study", "odometry", "--scenes", "room,room"], "room given twice"),
        (["study", "forces", "--models", "mlp,"], "none of them empty"),
        (["study", "forces", "--seed", "99999999999999999999999"], "2147483647"),
        (["run", "--seed", str(2**31)], "2147483647"),
        (["train", "ppo", "--seed", str(2**31)], "2147483647"),
    ],
)
def test_lists_and_seeds_are_checked_not_trimmed(args, says, tmp_path):
    """An empty or repeated item in a comma-separated option, and a seed past 2^31 - 1 (one
    rule for every --seed), end with exit 2 and a line saying why; nothing is written."""
    out = tmp_path / "out"
    result = _cli(*args, "--out", str(out))
    assert result.exit_code == 2 and says in " ".join(result.output.split()), result.output
    assert not out.exists()


def test_success_intervals_stay_within_zero_and_one():
    """A Boolean metric's 95 % interval is Wilson's: within [0, 1], not the interval of a
    t-distribution on 0s and 1s (which gave [-0.77, 2.10]); the studies' table.md prints
    a rate with that interval, not "± std"."""
    from fwavsim.studies.runner import summarise, table_markdown

    rows = [{"cell": "a", "success": k < 1, "rmse_m": 0.1 + 0.01 * k} for k in range(3)]
    rows += [{"cell": "b", "success": True, "rmse_m": 0.1} for _ in range(10)]
    a, b = summarise(rows, ["cell"])
    low, high = a["success"]["ci95"]
    assert 0.0 <= low < 1 / 3 < high <= 1.0 and (low, high) == pytest.approx(
        (0.0615, 0.7923), abs=1e-3
    )
    assert b["success"]["ci95"][1] == pytest.approx(1.0) and b["success"]["ci95"][0] > 0.7
    t_low, t_high = a["rmse_m"]["ci95"]  # a real-valued metric keeps Student t
    assert t_low < 0.11 < t_high
    lines = table_markdown([a, b], ["cell"], ["rmse_m", "success"]).splitlines()
    assert lines[2] == "| a | 3 | 0.11 ± 0.01 | 0.333 [0.06, 0.79] |", lines
    assert lines[3].endswith("| 1 [0.72, 1.00] |"), lines


def test_sigterm_cleans_up_as_ctrl_c_does(tmp_path):
    """SIGTERM to ``fwavsim run`` mid-episode: exit 143, the partial episode and the lock
    removed (it left ``.episode_0000.partial/`` before), as SIGINT does."""
    toml = tmp_path / "long.toml"
    toml.write_text(SHORT.format(duration=5.0))
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "fwavsim.cli", "run", str(toml), "--out", str(out)]
    code, err = interrupt_mid_episode(cmd, out, signal.SIGTERM)
    assert code == 143 and "Traceback" not in err, err
    assert "interrupted: 0 of 1 episodes complete" in " ".join(err.split())
    assert not out.exists() or not list(out.iterdir())


def test_the_build_takes_an_spdx_license_and_a_bounded_backend():
    """The license as an SPDX string (the TOML table is deprecated: setuptools stops
    building it in 2027) and a setuptools range with an upper bound, so that a future
    major release cannot break ``make`` on a fresh machine."""
    import tomllib
    from pathlib import Path

    from packaging.requirements import Requirement

    data = tomllib.loads((Path(__file__).parents[1] / "pyproject.toml").read_text())
    assert isinstance(data["project"]["license"], str)
    (backend,) = [Requirement(r) for r in data["build-system"]["requires"]]
    assert backend.name == "setuptools" and "77" in backend.specifier
    assert any(s.operator == "<" for s in backend.specifier)


def test_an_export_of_an_episode_missing_a_file_and_a_run_folder_as_episode(tmp_path):
    """``export --format euroc`` after the episode's camera/ was deleted, and ``report``
    of a run folder: one line each, exit 2, naming what is wrong; no output is left."""
    toml = tmp_path / "cam.toml"
    toml.write_text(
        SHORT.format(duration=0.2)
        + 'scene = { type = "room" }\n[sensors]\nimu = { rate_hz = 1000.0 }\n'
        + 'camera = { preset = "ov7251", width = 80, height = 60, rate_hz = 10.0 }\n'
    )
    run = tmp_path / "run"
    assert _cli("run", str(toml), "--out", str(run)).exit_code == 0
    episode = run / "episode_0000"
    for path in sorted((episode / "camera").rglob("*"), reverse=True):
        path.rmdir() if path.is_dir() else path.unlink()
    (episode / "camera").rmdir()
    out = tmp_path / "euroc"
    result = _cli("export", str(episode), "--format", "euroc", "--out", str(out))
    said = _one_line(result)
    assert result.exit_code == 2 and "camera/camera_info.json is missing" in said, said
    assert not out.exists()
    result = _cli("report", str(run), "--out", str(tmp_path / "report.html"))
    said = _one_line(result)
    assert result.exit_code == 2 and "a run or dataset folder" in said, said
    assert "episode_0000" in said


def test_a_perception_dataset_record_of_another_shape_is_one_line(tmp_path):
    """``splits.json`` = {"splits": 3} gave a TypeError deep in the study."""
    from fwavsim.studies.perception.data import read_splits

    for text in ('{"splits": 3}', "[1, 2]", '{"splits": {"train": 1}}', "{not json"):
        (tmp_path / "splits.json").write_text(text)
        with pytest.raises(ValueError, match=r"splits\.json"):
            read_splits(tmp_path)


SENSORS = (
    'scene = { type = "room" }\n[sensors]\nimu = { rate_hz = 1000.0 }\n'
    "lidar = { columns = 180 }\n"
    'camera = { preset = "ov7251", width = 80, height = 60, rate_hz = 10.0 }\n'
)


@pytest.mark.parametrize(
    "command",
    [
        ["export", "{ep}", "--format", "euroc"],
        ["export", "{ep}", "--format", "kitti-object"],
        ["export", "{ep}", "--format", "rosbag2"],
        ["export", "{ep}", "--format", "kitti"],
        ["view", "{ep}"],
    ],
    ids=["euroc", "kitti-object", "rosbag2", "kitti", "view"],
)
def test_an_export_onto_a_full_disk_is_one_line_and_leaves_nothing(command, tmp_path, small_tmpfs):
    """Each export and ``view --out`` onto a disk with a few kB left: exit 4 and one line
    with the path and the cause (OSError tracebacks before; ``view`` wrote a truncated
    recording, or waited for ever where the disk was full from the start)."""
    if small_tmpfs is None:
        pytest.skip("needs root to mount a small tmpfs")
    toml = tmp_path / "sensors.toml"
    toml.write_text(SHORT.format(duration=0.3) + SENSORS)
    assert _cli("run", str(toml), "--out", str(tmp_path / "run")).exit_code == 0
    episode = tmp_path / "run" / "episode_0000"
    filler = small_tmpfs / "filler"
    filler.write_bytes(b"\0" * (600_000 - 40_000))
    out = small_tmpfs / ("ep.rrd" if command[0] == "view" else "export")
    result = _cli(*[a.format(ep=episode) for a in command], "--out", str(out))
    said = _one_line(result)
    assert result.exit_code == EXIT_OUTPUT, result.output
    assert str(out) in said and "No space left on device" in said, said
    assert sorted(p.name for p in small_tmpfs.iterdir()) == ["filler"]


def test_the_topic_table_is_readable_at_80_columns():
    """``bridge room-sensors --topics`` piped (80 columns) folded every cell into a
    column of letters: it is now two lines a topic, none over 80 characters, each topic
    and type whole."""
    done = subprocess.run(
        [sys.executable, "-m", "fwavsim.cli", "bridge", "room-sensors", "--topics"],
        capture_output=True,
        text=True,
        timeout=120,
        env={**os.environ, "COLUMNS": "80"},
    )
    lines = done.stdout.splitlines()
    assert done.returncode == 0 and max(len(line) for line in lines) <= 80, done.stdout
    assert "/camera/segmentation/instance  sensor_msgs/Image" in lines
    assert "    10 Hz, frame camera_optical, best effort" in lines
    assert "/tf_static  tf2_msgs/TFMessage" in lines


@pytest.mark.parametrize(
    "command, options", [(["run"], []), (["dataset", "generate"], ["--workers", "1"])]
)
def test_a_python_warning_is_one_line_once(command, options, tmp_path):
    """pid-gs's schedule warning (its sweep stops short of the envelope) came as raw
    ``UserWarning`` lines with the source path, once per process: now one line, once,
    also from a dataset's worker processes."""
    toml = tmp_path / "pidgs.toml"
    toml.write_text(SHORT.format(duration=0.1) + 'episodes = 2\ncontroller = { type = "pid-gs" }\n')
    done = subprocess.run(
        [
            sys.executable,
            "-m",
            "fwavsim.cli",
            *command,
            str(toml),
            *options,
            "--out",
            str(tmp_path / "out"),
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert done.returncode == 0, done.stderr
    lines = [line for line in done.stderr.splitlines() if "pid-gs: schedule stops" in line]
    assert len(lines) == 1 and lines[0].startswith("warning: pid-gs"), done.stderr
    assert "UserWarning" not in done.stderr and ".py:" not in done.stderr


@pytest.mark.parametrize(
    "args, says",
    [
        (["run", "--out="], "an empty path"),
        (["study", "forces", "--out", " "], "an empty path"),
        (["study", "forces", "--lr", "nan"], "a finite number"),
        (["bridge", "--rtf", "inf"], "a finite number"),
        (["wind", "sampling", "--sigma", "nan"], "a finite number"),
        (["dataset", "generate", "--address", "auto"], "for backend ray only"),
        (["dataset", "generate", "--backend", "ray", "--address", "a,,b"], "HOST:PORT"),
    ],
)
def test_what_the_fuzz_found_is_refused(args, says, tmp_path, monkeypatch):
    """The CLI fuzz's finds: an empty --out meant the current folder (``study forces
    --out=`` wrote a whole study there); NaN passed every number range (``--lr nan``
    trained a study for minutes); --address was ignored without Ray."""
    monkeypatch.chdir(tmp_path)
    result = _cli(*args)
    said = _one_line(result)
    assert result.exit_code == 2 and says in said, said
    assert not list(tmp_path.iterdir())


def test_train_ppo_refuses_a_bad_env_before_importing_torch():
    """``train ppo --env fwavsim/Nope-v0`` took 19-32 s to refuse: it imported torch and
    SB3 first. Now the options are checked before (timing is not asserted; the imports
    are)."""
    code = (
        "import sys\n"
        "from fwavsim.cli import main\n"
        "sys.argv = ['fwavsim', 'train', 'ppo', '--env', 'fwavsim/Nope-v0']\n"
        "try:\n    main()\nexcept SystemExit as e:\n    print('exit', e.code)\n"
        "print('torch' in sys.modules, 'stable_baselines3' in sys.modules)\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert done.stdout.split()[-3:] == ["2", "False", "False"], done.stdout + done.stderr
    assert "--env 'fwavsim/Nope-v0'" in done.stderr
