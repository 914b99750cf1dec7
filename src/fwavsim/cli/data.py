"""``fwavsim export``, ``view`` and ``report`` of an episode; the ``dataset`` and ``imu``
groups. The writers, readers and generators are imported when a command runs: they pull
numpy, pyarrow, MuJoCo, matplotlib or Rerun."""

from __future__ import annotations

import shlex
import sys
import time
from pathlib import Path
from typing import Annotated

import typer
from rich.markup import escape
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)
from rich.table import Table

from fwavsim.cli.common import (
    bad_input,
    console,
    err_console,
    fail,
    guarded,
    reported,
    writing,
)
from fwavsim.cli.options import (
    ConfigArg,
    DatasetDir,
    EpisodeDir,
    Processes,
    ResumeDataset,
    out_path,
)
from fwavsim.config.loader import episode_from_dict, load_episode

dataset_app = typer.Typer(no_args_is_help=True, help="Datasets: many episodes, a manifest.")
imu_app = typer.Typer(no_args_is_help=True, help="IMU data: Allan deviation.")


def export(
    episode: EpisodeDir,
    fmt: Annotated[
        str, typer.Option("--format", help="tum | kitti | kitti-object | euroc | rosbag2")
    ] = "tum",
    out: Annotated[
        Path,
        typer.Option(parser=out_path, help="file (tum) or directory (the others); must not exist"),
    ] = Path("runs/export"),
) -> None:
    """Export EPISODE: its ground-truth trajectory as TUM, its LiDAR scans as KITTI
    odometry (velodyne, times, poses) or as KITTI 3-D objects (levelled scans, labels,
    calib, images), its IMU, camera and ground truth as EuRoC, all of it as a ROS 2 bag
    (rosbag2 directory, MCAP). Exit codes: 2 a bad or incomplete episode, an existing
    output; 4 the output cannot be written (nothing is left of it)."""
    from fwavsim.io import open_episode
    from fwavsim.io.euroc import export_euroc
    from fwavsim.io.export import export_kitti, export_tum, write_atomically
    from fwavsim.io.kitti_object import export_kitti_object
    from fwavsim.io.rosbag import export_rosbag2

    writers = {
        "tum": export_tum,
        "kitti": export_kitti,
        "kitti-object": export_kitti_object,
        "euroc": export_euroc,
        "rosbag2": export_rosbag2,
    }
    if fmt not in writers:
        fail(f"--format {fmt!r}: allowed {', '.join(writers)}")
    target = out / "trajectory.tum" if fmt == "tum" and not out.suffix else out
    with writing(out), bad_input():  # a bad episode, an existing output, a full disk
        ep = open_episode(episode)
        try:
            path = write_atomically(target, lambda tmp: writers[fmt](ep, tmp))
        except FileNotFoundError as exc:
            if not _inside(exc.filename, episode):
                raise
            missing = Path(exc.filename).resolve().relative_to(episode.resolve())
            fail(f"{episode}: {missing} is missing (removed since the episode was written?)")
    console.print(f"wrote {escape(str(path))}")


def _inside(filename, directory: Path) -> bool:
    """Whether the path ``filename`` (an OSError's, maybe None) lies within ``directory``."""
    return filename is not None and Path(filename).resolve().is_relative_to(directory.resolve())


def _derived_path(episode: Path, kind: str, suffix: str = "") -> Path:
    """Default output of a view or report of ``episode``: runs/<kind>/<run>_<episode>."""
    resolved = episode.resolve()
    return Path("runs") / kind / f"{resolved.parent.name}_{resolved.name}{suffix}"


def view(
    episode: EpisodeDir,
    out: Annotated[
        Path | None,
        typer.Option(parser=out_path, help="the .rrd file (default runs/view/<run>_<episode>.rrd)"),
    ] = None,
    open_viewer: Annotated[
        bool, typer.Option("--open", help="open it in the Rerun viewer")
    ] = False,
    max_scans: Annotated[int | None, typer.Option(min=0, help="log only the first scans")] = None,
    max_frames: Annotated[int | None, typer.Option(min=0, help="log only the first frames")] = None,
    state_stride: Annotated[
        int | None, typer.Option(min=1, help="log every n-th state row (default: ~200 Hz)")
    ] = None,
) -> None:
    """Write EPISODE as a Rerun recording (.rrd): scene, vehicle and wing poses, trajectory,
    LiDAR points by class, 3-D boxes, camera images, force and wind vectors, time series.
    Needs the viz extra (pip install 'fwavsim\\[viz]'). Exit codes: 2 bad input, 4 the
    recording cannot be written (nothing is left of it)."""
    target = out if out is not None else _derived_path(episode, "view", ".rrd")
    if target.suffix != ".rrd":  # before the imports (seconds): bad input fails at once
        fail(f"--out {target}: a Rerun recording's name ends in .rrd")
    try:
        from fwavsim.viz import rerun_view
    except ImportError:
        fail("fwavsim view needs Rerun: pip install 'fwavsim[viz]'")
    from fwavsim.io.export import write_atomically

    summary: dict = {}

    def write(path: Path) -> Path:
        summary.update(
            rerun_view.write_recording(
                episode, path, max_scans=max_scans, max_frames=max_frames, state_stride=state_stride
            )
        )
        return path

    with writing(target), bad_input():
        write_atomically(target, write, replaces=lambda p: p.is_file())
    console.print(
        f"wrote {escape(str(target))} ({summary['bytes'] / 1e6:.1f} MB): "
        f"{summary['state_rows']} poses, {summary['lidar_scans']} scans, "
        f"{summary['camera_frames']} frames, {summary['scene_objects']} objects"
    )
    if open_viewer:
        rerun_view.open_viewer(target)


def report(
    episode: EpisodeDir,
    out: Annotated[
        Path | None,
        typer.Option(parser=out_path, help="directory (default runs/report/<run>_<episode>)"),
    ] = None,
    formats: Annotated[str, typer.Option("--format", help="html, png or html,png")] = "html,png",
) -> None:
    """Write a static report of EPISODE (report.html with embedded figures, and the PNGs):
    trajectory against the reference, forces over wingbeats, wind at the vehicle, sensor
    rates."""
    from fwavsim.io.export import write_atomically

    target = out if out is not None else _derived_path(episode, "report")
    result: dict = {}

    def write(path: Path) -> Path:
        from fwavsim.viz.report import write_report  # matplotlib (seconds): once it is needed

        result.update(write_report(episode, path, formats=tuple(formats.split(","))))
        return path

    with writing(target), bad_input():  # an earlier report (its figures too) is replaced
        write_atomically(
            target,
            write,
            replaces=lambda p: (
                p.is_dir()
                and all(f.name == "report.html" or f.suffix == ".png" for f in p.iterdir())
            ),
        )
    console.print(
        f"wrote {escape(str(target))}: RMS position error "
        f"{result['position_error_rms_m'] * 100:.1f} cm, mean wind "
        f"{result['wind_speed_mean_m_s']:.2f} m/s"
    )


@dataset_app.command("generate")
def dataset_generate(
    config: ConfigArg = None,
    out: DatasetDir = Path("runs/dataset"),
    episodes: Annotated[int | None, typer.Option(min=1, help="default: the config's")] = None,
    workers: Annotated[
        int, typer.Option(min=0, help="processes (0: this one), or local Ray CPUs")
    ] = 1,
    resume: ResumeDataset = False,
    backend: Annotated[str, typer.Option(help="pool (local processes) | ray")] = "pool",
    address: Annotated[
        str | None, typer.Option(help="Ray cluster address (default: start a local Ray)")
    ] = None,
) -> None:
    """Generate a dataset: episodes of CONFIG (each with its seed and randomised
    parameters) on worker processes or as Ray tasks, with manifest.json (parameters,
    checksums, errors). The files do not depend on the backend or the worker count.

    Exit codes: 0 all episodes complete, 1 some failed (manifest.json has the errors),
    2 bad configuration or options, 3 the directory is locked by another generator,
    4 the output cannot be written (full, read-only, not a directory), 130 / 143
    interrupted by SIGINT / SIGTERM (finished episodes kept: resume with --resume).
    """
    from fwavsim.dataset import DatasetError, RunInterruptedError, check_backend, generate

    cfg = load_episode(config)  # a ConfigError is reported by main()
    if episodes is not None:  # its bounds (the manifest's size) before anything starts
        cfg = episode_from_dict({**cfg.model_dump(mode="json"), "episodes": episodes})
    with bad_input():
        check_backend(backend, workers, address)
    total = cfg.episodes
    start = time.perf_counter()
    sim_s = [0.0]
    with Progress(
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("{task.fields[rate]}"),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
        console=console,
    ) as bar:
        task = bar.add_task(f"{cfg.name}: episodes", total=total, rate="")

        def progress(entry: dict) -> None:
            sim_s[0] += entry.get("simulated_s", 0.0)
            rate = f"{sim_s[0] / (time.perf_counter() - start):.2f} sim s / wall s"
            bar.update(task, advance=1, rate=rate)

        def notice(line: str) -> None:
            bar.console.print(f"[yellow]{escape(line)}")

        try:
            manifest = generate(
                cfg,
                out,
                episodes=episodes,
                workers=workers,
                resume=resume,
                backend=backend,
                address=address,
                progress=progress,
                notice=notice,
            )
        except RunInterruptedError as exc:
            bar.stop()
            done = sum(e["status"] == "complete" for e in exc.manifest["episodes"])
            again = shlex.join(["fwavsim", *(a for a in sys.argv[1:] if a != "--resume")])
            err_console.print(
                f"{exc}: {done} of {total} episodes complete in {escape(str(out))}"
                f"; resume with: {escape(again)} --resume",
                highlight=False,
            )
            raise typer.Exit(code=exc.exit_code) from None
        except KeyboardInterrupt:  # before the run took the directory: nothing written
            bar.stop()
            err_console.print("interrupted before any episode ran", highlight=False)
            raise typer.Exit(code=130) from None
        except DatasetError as exc:
            bar.stop()
            fail(str(exc), exc.exit_code)
        except (ValueError, RuntimeError) as exc:
            fail(str(exc))
    failed = [e for e in manifest["episodes"] if e["status"] != "complete"]
    console.print(
        f"{len(manifest['episodes']) - len(failed)} of {total} episodes complete in "
        f"{escape(str(out))} (manifest.json)"
    )
    for e in failed:
        console.print(f"[red]episode {e['index']:04d} failed: {escape(e['error'])}")
    if failed:
        raise typer.Exit(code=1)


@dataset_app.command("perception")
def dataset_perception(
    config: Annotated[
        str, typer.Argument(help="episode TOML file or preset, with \\[scene.appearance]")
    ] = "perception",
    out: DatasetDir = Path("runs/perception"),
    train: Annotated[int, typer.Option(min=0, max=999_999, help="training rooms")] = 160,
    val: Annotated[int, typer.Option(min=0, max=999_999, help="validation rooms")] = 20,
    test: Annotated[int, typer.Option(min=0, max=999_999, help="test rooms")] = 40,
    test_shift: Annotated[
        int, typer.Option(min=0, max=999_999, help="test rooms in held-out textures")
    ] = 40,
    workers: Processes = 1,
    resume: ResumeDataset = False,
) -> None:
    """The perception dataset: train, val and test splits of CONFIG, one new room per
    episode and no room shared between splits, plus test_shift (the test rooms in texture
    families held out of training); DIR/<split>/ are datasets, DIR/splits.json lists
    their scene seeds (docs/perception.md). Exit codes as `fwavsim dataset generate`."""
    from fwavsim.studies.perception.data import generate_splits, plan

    cfg = load_episode(config)  # a ConfigError is reported by main()
    counts = {"train": train, "val": val, "test": test, "test_shift": test_shift}
    with bad_input():
        plan(counts)
    with guarded(out, "fwavsim dataset perception"), reported("perception dataset") as status:

        def progress(split: str, entry: dict) -> None:
            status.update(f"perception dataset: {split} episode {entry['index']} {entry['status']}")

        record = generate_splits(
            cfg, out, counts, workers=workers, resume=resume, progress=progress
        )
    failed = False
    for name, split in record["splits"].items():
        console.print(
            f"{name}: {split['complete']} of {split['episodes']} rooms, textures "
            f"{', '.join(split['families'])}"
        )
        failed |= split["complete"] < split["episodes"]
    console.print(f"wrote {escape(str(out))}/splits.json")
    if failed:
        raise typer.Exit(code=1)


@imu_app.command("allan")
def imu_allan(
    file: Annotated[Path, typer.Argument(help="imu.csv or imu.parquet of an episode")],
    out: Annotated[
        Path | None, typer.Option(parser=out_path, help="output directory (default: the file's)")
    ] = None,
) -> None:
    """Allan deviation of each IMU axis, with the fitted noise density and random walk:
    writes allan.png and allan.json. Meaningful for a record at rest only: a record that
    is not static (a flying vehicle) gets a warning, and "static": false in allan.json."""
    from fwavsim.diagnostics.imu_allan import allan_report

    if not file.is_file():
        fail(f"{file}: no such file")
    with bad_input():
        report = allan_report(file, out if out is not None else file.parent)
    table = Table(
        title=f"Allan fit: {escape(str(file))}, {report['record_s']:.1f} s at "
        f"{report['rate_hz']:g} Hz"
    )
    for col in ("axis", "noise density", "random walk"):
        table.add_column(col)
    for axis, fit in report["axes"].items():
        table.add_row(
            axis,
            f"{fit['noise_density']:.4g} {fit['noise_density_unit']}",
            f"{fit['random_walk']:.4g} {fit['random_walk_unit']}",
        )
    console.print(table)
    if not report["static"]:
        console.print(f"[yellow]warning: {escape(report['warning'])}")
    console.print(f"wrote {escape(str((out or file.parent) / 'allan.png'))} and allan.json")
