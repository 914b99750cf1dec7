"""The fault suite of ``train ppo`` and the studies (issue 32; ``dataset generate``'s is in
test_dataset_faults.py, the bridge's in test_ros2.py): Ctrl-C and SIGTERM end with 130 and
143, one line saying how to go on and no partial file; after kill -9 the same command
with --resume completes; a full disk is one line and exit 4. The studies share one guard
(``fwavsim.cli.common.guarded``); control and forces are run here, small. They wait for
files, not for wall time, so they run beside the other tests."""

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from fwavsim.io.outlock import EXIT_OUTPUT, LOCK

CLI = [sys.executable, "-m", "fwavsim.cli"]
ENV_TOML = "duration_s = 1.0\n"
TRAIN = ["train", "ppo", "--env", "fwavsim/Hover-v0", "--envs", "2", "--checkpoint-every", "1024"]
FORCES = ["study", "forces", "--models", "mlp", "--train", "3", "--val", "1", "--test", "1"]
FORCES += ["--duration", "0.5", "--steps", "2000", "--timing-runs", "10"]


def _start(args: list[str]) -> subprocess.Popen:
    return subprocess.Popen(
        [*CLI, *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )


def _wait_for(path: Path, proc: subprocess.Popen, timeout: float = 180) -> None:
    deadline = time.monotonic() + timeout
    while not path.exists():
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < deadline, f"{path} did not appear"
        time.sleep(0.1)


def _no_partial(out: Path) -> list[str]:
    return [p.name for p in out.rglob("*") if p.name.endswith(".partial")]


def test_train_ppo_sigterm_then_kill_then_resume(tmp_path):
    """SIGTERM after the first checkpoint: 143, the line, no lock or partial file left;
    kill -9 of the resumed run; --resume then trains to the budget."""
    env = tmp_path / "env.toml"
    env.write_text(ENV_TOML)
    out = tmp_path / "ppo"
    proc = _start([*TRAIN, "--config", str(env), "--timesteps", "4096", "--out", str(out)])
    _wait_for(out / "train.json", proc)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 143 and "Traceback" not in err, err
    assert "--resume goes on from it" in " ".join(err.split()), err
    assert not (out / LOCK).exists() and not _no_partial(out)
    resume = ["train", "ppo", "--timesteps", "4096", "--out", str(out), "--resume"]
    proc = _start(resume)
    time.sleep(3.0)
    proc.kill()
    proc.communicate(timeout=60)
    done = subprocess.run([*CLI, *resume], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    info = json.loads((out / "train.json").read_text())
    assert info["env_steps"] == 4096 and info["resumed"] and not _no_partial(out), info


def test_study_forces_ctrl_c_then_kill_then_resume(tmp_path):
    """Ctrl-C while the episodes fly: 130 and the line; again, kill -9 while it trains;
    --resume then completes the study, its table written."""
    out = tmp_path / "forces"
    proc = _start([*FORCES, "--out", str(out)])
    _wait_for(out / "episodes", proc)
    time.sleep(1.0)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130 and "Traceback" not in err, err
    assert "interrupted: " in err and not _no_partial(out)
    proc = _start([*FORCES, "--out", str(out), "--resume"])
    _wait_for(out / "models", proc)
    proc.kill()
    proc.communicate(timeout=60)
    done = subprocess.run(
        [*CLI, *FORCES, "--out", str(out), "--resume"], capture_output=True, text=True, timeout=600
    )
    assert done.returncode == 0, done.stderr
    assert (out / "table.md").is_file() and not _no_partial(out)


def test_study_control_sigterm_and_a_full_disk(tmp_path, small_tmpfs):
    """SIGTERM mid-study: 143 and how to go on; the resumed run killed -9, then --resume
    completes it; onto a full disk: one line, exit 4."""
    control = ["study", "control", "--controllers", "hover-pid", "--winds", "0", "--seeds", "2"]
    out = tmp_path / "control"
    proc = _start([*control, "--out", str(out)])
    _wait_for(out / "cells", proc)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 143 and "Traceback" not in err, err
    assert "--resume goes on from it" in " ".join(err.split()) and not _no_partial(out)
    proc = _start([*control, "--out", str(out), "--resume"])  # killed in turn
    time.sleep(2.0)
    proc.kill()
    proc.communicate(timeout=60)
    # Its dataset workers hold the cell's lock until they see their parent gone (about a
    # second; longer under load): until then --resume is refused with exit 3.
    deadline = time.monotonic() + 60
    while True:
        done = subprocess.run(
            [*CLI, *control, "--out", str(out), "--resume"],
            capture_output=True,
            text=True,
            timeout=300,
        )
        if done.returncode != 3 or time.monotonic() > deadline:
            break
        time.sleep(1.0)
    assert done.returncode == 0 and (out / "table.md").is_file(), done.stderr
    if small_tmpfs is None:
        pytest.skip("the full disk needs root to mount a small tmpfs")
    (small_tmpfs / "filler").write_bytes(b"\0" * (600_000 - 20_000))
    done = subprocess.run(
        [*CLI, *control, "--out", str(small_tmpfs / "control")],
        capture_output=True,
        text=True,
        timeout=300,
    )
    said = " ".join(done.stderr.split())
    assert done.returncode == EXIT_OUTPUT and "Traceback" not in done.stderr, done.stderr
    assert "No space left on device" in said, said


def test_train_ppo_onto_a_full_disk(tmp_path, small_tmpfs):
    """A checkpoint that does not fit: one line with the path and the cause, exit 4, and
    no model file that looks complete."""
    if small_tmpfs is None:
        pytest.skip("needs root to mount a small tmpfs")
    env = tmp_path / "env.toml"
    env.write_text(ENV_TOML)
    (small_tmpfs / "filler").write_bytes(b"\0" * (600_000 - 40_000))
    out = small_tmpfs / "ppo"
    done = subprocess.run(
        [*CLI, *TRAIN, "--config", str(env), "--timesteps", "2048", "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    said = " ".join(done.stderr.split())
    assert done.returncode == EXIT_OUTPUT and "Traceback" not in done.stderr, done.stderr
    assert f"{out}: cannot write there: No space left on device" in said, said
    assert not (out / "model.zip").exists() and not _no_partial(small_tmpfs)


@pytest.mark.parametrize("study", ["control", "forces", "odometry", "segmentation", "detection"])
@pytest.mark.parametrize(
    "fault, code, says",
    [
        (KeyboardInterrupt, 130, "--resume goes on from it"),
        ("sigterm", 143, "--resume goes on from it"),
        ("enospc", EXIT_OUTPUT, "No space left on device"),
    ],
    ids=["ctrl-c", "sigterm", "full-disk"],
)
def test_every_studys_faults_through_its_guard(study, fault, code, says, tmp_path, monkeypatch):
    """Every study's Ctrl-C, SIGTERM (as the handler raises it) and full disk, injected
    where the study runs (the odometry and perception studies need flights or a dataset
    to run for real; control and forces are also run for real above). Each ends through
    the studies' one guard: the exit code, one line, the lock released."""
    import errno
    import os

    from typer.testing import CliRunner

    from fwavsim.cli import app
    from fwavsim.cli.common import Terminated

    def run(*args, **kwargs):
        if fault == "sigterm":
            os.kill(os.getpid(), signal.SIGTERM)  # the handler raises Terminated here
            raise AssertionError("SIGTERM was not turned into Terminated")
        if fault == "enospc":
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        raise fault()

    module = {
        "control": "fwavsim.studies.runner.run_study",
        "forces": "fwavsim.studies.forces.study.run_forces",
        "odometry": "fwavsim.studies.odometry.study.run_odometry",
        "segmentation": "fwavsim.studies.perception.segmentation.run_segmentation",
        "detection": "fwavsim.studies.perception.detection.run_detection",
    }[study]
    monkeypatch.setattr(module, run)
    out = tmp_path / "study"
    args = ["study", study, "--out", str(out)]
    if study in ("segmentation", "detection"):
        args += ["--data", str(tmp_path)]
    result = CliRunner().invoke(app, args)
    said = " ".join(result.output.split())
    assert result.exit_code == code and says in said, said
    assert not isinstance(result.exception, Terminated | OSError), result.exception
    assert not (out / LOCK).exists()


def test_train_ppo_ctrl_c_says_what_stands(tmp_path, monkeypatch):
    """Ctrl-C (injected where the training runs): exit 130 and one line, before the first
    checkpoint and after one."""
    from typer.testing import CliRunner

    from fwavsim.cli import app

    def interrupted(env_id, timesteps, out, **kwargs):
        raise KeyboardInterrupt()

    monkeypatch.setattr("fwavsim.studies.control.rl.train_ppo", interrupted)
    out = tmp_path / "ppo"
    args = ["train", "ppo", "--out", str(out), "--timesteps", "64"]
    result = CliRunner().invoke(app, args)
    said = " ".join(result.output.split())
    assert result.exit_code == 130 and "before the first checkpoint" in said, said
    out.mkdir()
    (out / "train.json").write_text(json.dumps({"env_steps": 2048}))
    result = CliRunner().invoke(app, args)
    said = " ".join(result.output.split())
    assert result.exit_code == 130 and "checkpoint of 2,048 env-steps" in said, said
