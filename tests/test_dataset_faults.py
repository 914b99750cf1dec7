"""Dataset generation under faults: a worker killed, the parent killed, SIGINT, two
generators on one directory, a full disk, a read-only or invalid output, resume next to
files we did not write. Each test checks what is on disk afterwards: manifest entries,
checksums against an undisturbed run, no partial directories, no processes left."""

import errno
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from fwavsim import dataset
from fwavsim.config.loader import episode_from_dict, load_episode
from fwavsim.dataset import OutputError, generate
from fwavsim.io.outlock import OutputLock, OutputLockedError

from .conftest import default_episode_dict, interrupt_mid_episode

# The tests that catch a run mid-episode (signals, kills; timing on the wall clock) and
# Ray's (its processes on every core) are marked serial: they run alone, after the
# parallel tests (Makefile). The rest (locks, resume, one-line errors) run beside others.

# Long enough (about a second of wall time per episode) to be caught mid-episode.
FAULT = {
    "name": "faults",
    "seed": 11,
    "episodes": 4,
    "duration_s": 3.0,
    "reference": {"type": "hover", "position_m": [0.0, 0.0, 1.0]},
    "initial": {"position_m": [0.0, 0.0, 1.0], "position_noise_m": 0.02},
    "wind": {"type": "constant"},
    "sensors": {},
    "scene": {"type": "empty"},
}
CLI = [sys.executable, "-m", "fwavsim.cli", "dataset", "generate"]


def _config(**changes) -> dict:
    data = default_episode_dict()
    data.update(FAULT)
    data.update(changes)
    return data


def _toml(data: dict) -> str:
    def value(v):
        if isinstance(v, str):
            return json.dumps(v)
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, list):
            return "[" + ", ".join(value(x) for x in v) + "]"
        if isinstance(v, dict):
            return "{" + ", ".join(f"{k} = {value(x)}" for k, x in v.items()) + "}"
        return repr(v)

    return "\n".join(f"{k} = {value(v)}" for k, v in data.items()) + "\n"


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """The undisturbed dataset (in-process) and the TOML file of its configuration."""
    base = tmp_path_factory.mktemp("faults")
    toml = base / "faults.toml"
    toml.write_text(_toml(_config()))
    manifest = generate(episode_from_dict(_config()), base / "reference", workers=0)
    assert [e["status"] for e in manifest["episodes"]] == ["complete"] * 4
    return toml, {e["index"]: e["files"] for e in manifest["episodes"]}


def _worker_processes(parent: int) -> list[int]:
    """PIDs of the fwavsim dataset workers started by process ``parent`` (still alive,
    even if their parent is not): a worker's first argument is its parent's PID."""
    pids = []
    for cmdline in Path("/proc").glob("[0-9]*/cmdline"):
        try:
            args = cmdline.read_bytes().split(b"\0")
        except OSError:
            continue
        if any(b"_worker_main" in a for a in args) and str(parent).encode() in args:
            pids.append(int(cmdline.parent.name))
    return pids


def _sigint_default() -> None:
    """In the child before exec: SIGINT's default action. A test run started in a
    non-interactive shell's background (`make test &`) has SIGINT ignored, which children
    inherit and Python keeps; the signals these tests send are a user's Ctrl-C."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _start(toml: Path, out: Path, *args: str) -> subprocess.Popen:
    return subprocess.Popen(
        [*CLI, str(toml), "--out", str(out), *args],
        text=True,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        preexec_fn=_sigint_default,
    )


def _wait_mid_episode(proc: subprocess.Popen, out: Path, workers: int) -> list[int]:
    """Wait until ``workers`` workers run and an episode is being written; their PIDs."""
    deadline = time.time() + 120
    while time.time() < deadline and proc.poll() is None:
        try:
            pids = json.loads((out / dataset.LOCK).read_text())["workers"]
        except (OSError, ValueError, KeyError):
            pids = []
        if len(pids) == workers and any(out.glob(".episode_*.partial")):
            time.sleep(0.3)
            return pids
        time.sleep(0.05)
    pytest.fail(f"no episode in flight: {proc.communicate()}")


def _manifest(out: Path) -> dict:
    text = (out / "manifest.json").read_text()
    return json.loads(text, parse_constant=lambda c: pytest.fail(f"not JSON: {c}"))


def _check_on_disk(out: Path, reference_files: dict) -> dict[int, dict]:
    """Every listed complete episode equals the reference; no partial or temporary
    files; no worker left; returns the entries by index."""
    manifest = _manifest(out)
    entries = {e["index"]: e for e in manifest["episodes"]}
    for i, e in entries.items():
        if e["status"] == "complete":
            assert e["files"] == reference_files[i], i
            assert dataset._intact(out, e)
        else:
            assert not (out / f"episode_{i:04d}").exists()
    leftovers = [p.name for p in out.iterdir() if p.name.endswith((".partial", ".tmp", ".old"))]
    assert not leftovers
    unlisted = {p.name for p in out.glob("episode_*")} - {
        e["directory"] for e in entries.values() if e["status"] == "complete"
    }
    assert not unlisted, "complete-looking episode directories the manifest does not list"
    return entries


def _gone(parent: int, within_s: float) -> bool:
    """Whether every worker of ``parent`` has exited within ``within_s`` seconds."""
    deadline = time.time() + within_s
    while time.time() < deadline:
        if not _worker_processes(parent):
            return True
        time.sleep(0.05)
    return False


def _resume_completes(toml: Path, out: Path, reference_files: dict, *, cli: bool = False) -> str:
    """Resume ``out`` to the complete dataset; its log. By the CLI where the test reads
    what it prints, else in this process (``generate``, whose notices are the log): the
    resume's logic is the same, without a process start and workers' imports."""
    if cli:
        done = subprocess.run(
            [*CLI, str(toml), "--out", str(out), "--resume", "--workers", "2"],
            capture_output=True,
            text=True,
            timeout=300,
        )
        assert done.returncode == 0, done.stderr
        log = done.stdout + done.stderr
    else:
        notices: list[str] = []
        manifest = generate(load_episode(toml), out, workers=0, resume=True, notice=notices.append)
        assert manifest["state"] == "finished"
        log = "\n".join(notices)
    entries = _check_on_disk(out, reference_files)
    assert sorted(entries) == [0, 1, 2, 3]
    assert all(e["status"] == "complete" for e in entries.values())
    assert _manifest(out)["state"] == "finished"
    assert not (out / dataset.LOCK).exists()
    return log


@pytest.mark.serial
def test_a_killed_worker_fails_its_episode_only(reference, tmp_path):
    toml, files = reference
    out = tmp_path / "ds"
    proc = _start(toml, out, "--workers", "2")
    pids = _wait_mid_episode(proc, out, 2)
    os.kill(pids[0], signal.SIGKILL)
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == dataset.EXIT_FAILED, err
    entries = _check_on_disk(out, files)
    failed = [e for e in entries.values() if e["status"] == "failed"]
    assert sorted(entries) == [0, 1, 2, 3] and len(failed) == 1
    assert f"worker process {pids[0]} died from SIGKILL" in failed[0]["error"]
    assert _manifest(out)["state"] == "finished"
    assert _gone(proc.pid, 5.0)
    _resume_completes(toml, out, files)


@pytest.mark.serial
def test_workers_stop_when_the_parent_is_killed(reference, tmp_path):
    toml, files = reference
    out = tmp_path / "ds"
    proc = _start(toml, out, "--workers", "2")
    _wait_mid_episode(proc, out, 2)
    proc.kill()
    proc.communicate()
    assert _gone(proc.pid, 5.0), "workers outlived their parent"
    _check_on_disk(out, files)  # nothing unlisted looks complete, no partial directory
    assert json.loads((out / dataset.LOCK).read_text())["pid"] == proc.pid  # stale
    log = _resume_completes(toml, out, files, cli=True)
    assert f"took over the lock of PID {proc.pid}" in log


@pytest.mark.serial
def test_sigint_keeps_finished_episodes_and_says_how_to_resume(reference, tmp_path):
    toml, files = reference
    out = tmp_path / "ds"
    proc = _start(toml, out, "--workers", "2")
    _wait_mid_episode(proc, out, 2)
    # A second generator on the same directory is refused, naming the holder.
    second = subprocess.run(
        [*CLI, str(toml), "--out", str(out), "--resume"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert second.returncode == dataset.EXIT_LOCKED
    assert f"PID {proc.pid}" in " ".join(second.stderr.split())
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130
    lines = [line for line in err.splitlines() if line.strip()]
    assert "--resume" in " ".join(lines) and "Traceback" not in err
    assert _gone(proc.pid, 5.0)
    assert _manifest(out)["state"] == "interrupted"
    _check_on_disk(out, files)
    _resume_completes(toml, out, files)


def test_a_lock_of_a_dead_process_is_taken_over(tmp_path):
    out = tmp_path / "ds"
    out.mkdir()
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    (out / dataset.LOCK).write_text(json.dumps({"pid": dead.pid, "host": "h", "workers": []}))
    lock = OutputLock(out).acquire()
    try:
        assert lock.took_over == dead.pid
        with pytest.raises(OutputLockedError, match=f"PID {os.getpid()}"):
            OutputLock(out).acquire()
    finally:
        lock.release()
    assert not (out / dataset.LOCK).exists()


@pytest.mark.serial
def test_a_full_disk_stops_the_run_with_the_cause_recorded(
    reference, tmp_path, small_tmpfs, monkeypatch
):
    toml, _ = reference
    if small_tmpfs is not None:
        out = small_tmpfs / "ds"
        proc = _start(toml, out, "--workers", "2")
        _, err = proc.communicate(timeout=300)
        assert proc.returncode == dataset.EXIT_OUTPUT, err
        message = " ".join(err.split())
        assert str(out) in message and "No space left on device" in message
        assert "Traceback" not in err and "Exception ignored" not in err
        assert not _worker_processes(proc.pid)
    else:  # not root: the same failure injected into the sink's file writes
        from fwavsim.io import sinks

        def full(self, *args, **kwargs):
            raise OSError(errno.ENOSPC, "No space left on device")

        monkeypatch.setattr(sinks.EpisodeDirectorySink, "write", full)
        out = tmp_path / "ds"
        with pytest.raises(OutputError, match="No space left on device"):
            generate(episode_from_dict(_config()), out, workers=0)
    manifest = _manifest(out)
    assert manifest["state"] == "stopped"
    failed = [e for e in manifest["episodes"] if e["status"] == "failed"]
    assert failed and all(e["errno"] == "ENOSPC" for e in failed)
    assert len(manifest["episodes"]) < 4  # stopped, not every episode tried in vain
    assert sorted(p.name for p in out.iterdir()) == ["manifest.json"]


def test_read_only_and_invalid_outputs_are_one_line(tmp_path):
    toml = tmp_path / "faults.toml"
    toml.write_text(_toml(_config()))
    ro = tmp_path / "ro"
    ro.mkdir()
    mounted = (
        os.geteuid() == 0
        and subprocess.run(
            ["mount", "-t", "tmpfs", "-o", "ro,size=64k", "tmpfs", str(ro)], capture_output=True
        ).returncode
        == 0
    )
    if not mounted:
        ro.chmod(0o555)
    (tmp_path / "file").write_text("")
    try:
        for out, cause in (
            (ro / "ds", "Read-only file system" if mounted else "Permission"),
            (tmp_path / "file" / "ds", "is a file, not a directory"),
        ):
            done = subprocess.run(
                [*CLI, str(toml), "--out", str(out)], capture_output=True, text=True, timeout=120
            )
            assert done.returncode == dataset.EXIT_OUTPUT
            message = " ".join(done.stderr.split())
            assert str(out) in message and cause in message and "Traceback" not in message
    finally:
        if mounted:
            subprocess.run(["umount", "-l", str(ro)], check=True)
        else:
            ro.chmod(0o755)
    assert not list(ro.iterdir())


def test_bad_config_paths_are_one_line(tmp_path):
    binary = tmp_path / "binary.toml"
    binary.write_bytes(bytes(range(256)))
    for config, cause in ((tmp_path, "is a directory"), (binary, "UTF-8")):
        done = subprocess.run(
            [*CLI, str(config), "--out", str(tmp_path / "ds")],
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert done.returncode == 2 and "Traceback" not in done.stderr
        # One line, the path whole: rich broke it at 80 columns when stderr was a pipe.
        assert done.stderr.count("\n") == 1, done.stderr
        assert str(config) in done.stderr and cause in done.stderr
    assert not (tmp_path / "ds").exists()


def _tiny(episodes: int = 3):
    return episode_from_dict(_config(duration_s=0.1, episodes=episodes))


def test_resume_keeps_files_it_did_not_write(tmp_path):
    out = tmp_path / "ds"
    first = generate(_tiny(), out, workers=0)
    notes = out / "episode_0001" / "notes.txt"
    notes.write_text("mine")
    again = generate(_tiny(), out, workers=0, resume=True)
    assert again["episodes"] == first["episodes"] and notes.read_text() == "mine"
    # A listed file changed: the episode must be rerun, which would delete notes.txt.
    (out / "episode_0001" / "state.csv").write_text("damaged")
    with pytest.raises(ValueError, match=r"notes\.txt"):
        generate(_tiny(), out, workers=0, resume=True)
    assert notes.read_text() == "mine"
    notes.unlink()
    assert generate(_tiny(), out, workers=0, resume=True)["episodes"] == first["episodes"]


def test_an_unlisted_directory_with_foreign_files_is_not_replaced(tmp_path):
    out = tmp_path / "ds"
    first = generate(_tiny(), out, workers=0)
    # As if the manifest had not recorded episode 2 (a parent killed just after it).
    manifest = _manifest(out)
    manifest["episodes"] = manifest["episodes"][:2]
    (out / "manifest.json").write_text(json.dumps(manifest))
    (out / "episode_0002" / "notes.txt").write_text("mine")
    resumed = generate(_tiny(), out, workers=0, resume=True)
    entry = resumed["episodes"][2]
    assert entry["status"] == "failed" and "notes.txt" in entry["error"]
    assert (out / "episode_0002" / "notes.txt").read_text() == "mine"
    (out / "episode_0002" / "notes.txt").unlink()
    assert generate(_tiny(), out, workers=0, resume=True)["episodes"] == first["episodes"]


def test_resume_never_drops_listed_episodes(tmp_path):
    out = tmp_path / "ds"
    generate(_tiny(4), out, workers=0)
    with pytest.raises(ValueError, match="would drop 2 of them"):
        generate(_tiny(4), out, episodes=2, workers=0, resume=True)
    assert len(_manifest(out)["episodes"]) == 4


@pytest.mark.serial
def test_fwavsim_run_output_faults_and_sigint(reference, tmp_path):
    toml, _ = reference
    (tmp_path / "file").write_text("")
    run = [sys.executable, "-m", "fwavsim.cli", "run", str(toml), "--out"]
    done = subprocess.run(
        [*run, str(tmp_path / "file" / "x")], capture_output=True, text=True, timeout=120
    )
    assert done.returncode == dataset.EXIT_OUTPUT and "Traceback" not in done.stderr
    assert "is a file, not a directory" in " ".join(done.stderr.split())
    out = tmp_path / "run"
    code, err = interrupt_mid_episode([*run, str(out)], out, signal.SIGINT, _sigint_default)
    assert code == 130 and "Traceback" not in err
    assert "interrupted: " in err and "episodes complete" in " ".join(err.split())
    # No partial episode or lock is left; a folder the run made and left empty is gone.
    assert not out.exists() or not [p.name for p in out.iterdir() if p.name.startswith(".")]


def test_an_episode_published_as_it_is_abandoned_is_reported_or_removed(tmp_path, monkeypatch):
    """The instant between an episode directory's rename into place and its report: the
    entry still reaches the manifest, or, if it cannot (the parent is gone), the directory
    goes, so nothing unlisted looks complete."""
    cfg_json = _tiny(1).model_dump_json()
    real = dataset.run_one

    def published_then_abandoned(*args):
        real(*args)
        raise dataset._Abandon()

    monkeypatch.setattr(dataset, "run_one", published_then_abandoned)
    reports = []
    with pytest.raises(dataset._Abandon):
        dataset._attempt(cfg_json, tmp_path, 0, reports.append)
    assert [e["status"] for e in reports] == ["complete"]
    assert dataset._intact(tmp_path, reports[0])

    def parent_gone(entry):
        raise BrokenPipeError()

    with pytest.raises(dataset._Abandon):
        dataset._attempt(cfg_json, tmp_path, 0, parent_gone)
    assert not list(tmp_path.iterdir())


@pytest.mark.serial
def test_ray_backend_sigterm_is_an_interruption(reference, tmp_path):
    pytest.importorskip("ray")
    toml, files = reference
    out = tmp_path / "ds"
    proc = _start(toml, out, "--backend", "ray", "--workers", "2")
    deadline = time.time() + 120
    while not any(out.glob(".episode_*.partial")) and time.time() < deadline:
        time.sleep(0.05)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 143, err
    assert "--resume" in " ".join(err.split()) and "Traceback" not in err
    assert _manifest(out)["state"] == "interrupted"
    _check_on_disk(out, files)


def test_fwavsim_run_does_not_replace_a_directory_holding_foreign_files(tmp_path):
    from fwavsim.pipeline import run_config

    short = tmp_path / "short.toml"
    short.write_text(_toml(_config(duration_s=0.1, episodes=1)))
    # The first run in this process (what `fwavsim run` calls, on the same file), the
    # second by the CLI, whose refusal is what is checked.
    run_config(load_episode(short), tmp_path / "r")
    run = [sys.executable, "-m", "fwavsim.cli", "run", str(short), "--out", str(tmp_path / "r")]
    (tmp_path / "r" / "episode_0000" / "notes.txt").write_text("mine")
    done = subprocess.run(run, capture_output=True, text=True, timeout=120)
    assert done.returncode == 2 and "notes.txt" in done.stderr and "Traceback" not in done.stderr
    assert (tmp_path / "r" / "episode_0000" / "notes.txt").read_text() == "mine"
    assert not [p.name for p in (tmp_path / "r").iterdir() if p.name.startswith(".")]


def test_worker_counts_beyond_the_machine_are_refused(monkeypatch):
    cores = os.cpu_count() or 1
    dataset.check_backend("pool", dataset.MAX_WORKERS_PER_CORE * cores)
    with pytest.raises(ValueError, match="per core"):
        dataset.check_backend("pool", dataset.MAX_WORKERS_PER_CORE * cores + 1)
    dataset.check_backend("ray", 10_000, address="auto")  # a cluster's own business
    monkeypatch.setattr(dataset, "WORKER_BYTES", 2**50)
    with pytest.raises(ValueError, match=r"would need about .* GiB"):
        dataset.check_backend("pool", 1)


def test_a_worker_defers_its_abandon_out_of_a_finalizer():
    """A SIGTERM that lands in a ``__del__`` (numba's compiler frees its objects there)
    must not raise there: Python prints such an exception as "Exception ignored" with a
    traceback and drops it, which a clean-clone run of the Ctrl-C test once showed. The
    worker's handler recognises the finalizer and sends the signal again outside it."""
    from fwavsim.dataset import in_finalizer

    seen = []

    class Dying:
        def __del__(self):
            seen.append(in_finalizer(sys._getframe()))

    Dying()
    assert seen == [True]
    assert not in_finalizer(sys._getframe())
