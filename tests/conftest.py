import os
import subprocess
import tomllib
from importlib import resources
from pathlib import Path

import pytest

from fwavsim.config import episode_from_dict, load_vehicle

# The pid-gs trim sweeps (~20 s each, fwavsim._cache) are computed once for the whole run,
# its workers and the CLI processes they start: in this checkout, not the user's cache.
os.environ.setdefault(
    "FWAVSIM_CACHE_DIR", str(Path(__file__).resolve().parent.parent / ".pytest_cache" / "fwavsim")
)


@pytest.fixture(scope="session")
def default_vehicle():
    return load_vehicle("fwavsim-default")


@pytest.fixture(scope="session")
def purdue():
    return load_vehicle("purdue-hummingbird")


def default_episode_dict() -> dict:
    path = resources.files("fwavsim.config") / "presets" / "episodes" / "default.toml"
    return tomllib.loads(path.read_text())


def short_episode(**overrides):
    """The default episode cut to 0.5 s of hover at 1 m, in still air unless ``wind`` is
    given (the default episode's breeze would blur the controller and logging checks)."""
    data = default_episode_dict()
    data.update(
        duration_s=0.5,
        reference={"type": "hover", "position_m": [0.0, 0.0, 1.0]},
        wind={"type": "constant"},
    )
    data.update(overrides)
    return episode_from_dict(data)


def episode_with(*layers: dict):
    """The default episode with each of ``layers`` (top-level keys) laid over it in turn."""
    data = default_episode_dict()
    for layer in layers:
        data.update(layer)
    return episode_from_dict(data)


def cli_in_process(*args: str) -> subprocess.CompletedProcess:
    """``fwavsim ARGS`` run in this process (typer's CliRunner) rather than in a new
    interpreter, which would import torch and the rest again (seconds each): its exit code,
    stdout and stderr as a finished process's. An exception that escapes the command is
    raised here (``fwavsim.cli.main`` would print it as a one-line error): the tests that
    use this expect none."""
    from typer.testing import CliRunner

    from fwavsim.cli import app

    result = CliRunner().invoke(app, list(args))
    if result.exception is not None and not isinstance(result.exception, SystemExit):
        raise result.exception
    return subprocess.CompletedProcess(
        ["fwavsim", *args], result.exit_code, result.stdout, result.stderr
    )


def seeded_rollout(seed: int, steps: int, **env_kwargs):
    """``fwavsim/Hover-v0`` (``env_kwargs``) reset with ``seed`` and stepped ``steps``
    times (or to its end) with actions uniform in +-0.2 from a fixed generator: the
    observations (steps + 1, n) and the reset's info."""
    import gymnasium as gym
    import numpy as np

    import fwavsim.envs  # noqa: F401  (registers the ids)

    env = gym.make("fwavsim/Hover-v0", **env_kwargs)
    obs, info = env.reset(seed=seed)
    rng = np.random.default_rng(0)
    seq = [obs]
    for _ in range(steps):
        obs, _, terminated, truncated, _ = env.step(rng.uniform(-0.2, 0.2, 4).astype(np.float32))
        seq.append(obs)
        if terminated or truncated:
            break
    return np.array(seq), info


@pytest.fixture
def small_tmpfs(tmp_path):
    """A 600 kB tmpfs where the tests run as root (None elsewhere): a disk that fills."""
    mnt = tmp_path / "mnt"
    mnt.mkdir()
    if os.geteuid() != 0:
        yield None
        return
    done = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", "size=600k", "tmpfs", str(mnt)], capture_output=True
    )
    if done.returncode != 0:
        yield None
        return
    yield mnt
    subprocess.run(["umount", "-l", str(mnt)], check=True)


def interrupt_mid_episode(cmd: list[str], out: Path, sig: int, preexec_fn=None):
    """Start ``cmd`` (a ``fwavsim run`` into ``out``), send ``sig`` once its first
    episode is being written (its partial directory exists); its (exit status, stderr)."""
    import time

    proc = subprocess.Popen(
        cmd, text=True, stdout=subprocess.PIPE, stderr=subprocess.PIPE, preexec_fn=preexec_fn
    )
    deadline = time.monotonic() + 120
    while not any(out.glob(".episode_*.partial")) and time.monotonic() < deadline:
        time.sleep(0.05)
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=60)
    return proc.returncode, err
