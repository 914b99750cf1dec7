"""``fwavsim run``, ``trim``, ``presets`` and ``validate``; the ``wind`` and ``scene``
groups. Our own modules are imported in the commands that use them: numpy, MuJoCo and
numba would slow ``fwavsim --help`` and ``fwavsim presets``."""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterable, Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer
from rich.console import Console
from rich.markup import escape
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from fwavsim._json import dumps as strict_json
from fwavsim.cli.common import console, err_console, fail, sigterm_as_interrupt
from fwavsim.cli.options import (
    ConfigArg,
    OptionalSeed,
    RunDir,
    SceneEpisode,
    Seed,
    VehiclePreset,
    finite,
    out_path,
)
from fwavsim.config.loader import (
    ConfigError,
    episode_from_dict,
    list_presets,
    load_episode,
    load_vehicle,
    vehicle_with,
)
from fwavsim.config.schema import EpisodeConfig

if TYPE_CHECKING:
    from fwavsim.sim.episode import EpisodeSummary
    from fwavsim.sim.trim import ForwardTrimResult

wind_app = typer.Typer(no_args_is_help=True, help="Wind fields: pictures, sampling study.")
scene_app = typer.Typer(no_args_is_help=True, help="Procedural scenes: preview, MJCF export.")


def run(
    config: Annotated[
        str | None,
        typer.Argument(help="episode TOML file or preset name; default: the embedded episode"),
    ] = None,
    out: RunDir = None,
    episodes: Annotated[int | None, typer.Option(min=1, help="override the episode count")] = None,
    seed: OptionalSeed = None,
) -> None:
    """Run the episodes of CONFIG and write one directory per episode.

    Exit codes: 0 every episode ran (an early end at a termination limit included), 2 bad
    configuration or options, 3 another command writes OUT, 4 the output cannot be
    written, 5 an episode diverged, 6 an episode ended with no state row, 130 interrupted
    (Ctrl-C), 143 terminated (SIGTERM; cleaned up as Ctrl-C).
    """
    from fwavsim.pipeline import episode_dir, run_config

    cfg = load_with(config, {"episodes": episodes, "seed": seed})
    out_dir = out if out is not None else Path("runs") / cfg.name
    start = time.perf_counter()
    with Progress(
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        TextColumn("{task.percentage:>5.1f}%"),
        TimeElapsedColumn(),
        console=console,
        transient=True,
    ) as bar:
        task = bar.add_task(f"{cfg.name}: trim + episode 1/{cfg.episodes}", total=cfg.episodes)

        def progress(index: int, fraction: float) -> None:
            bar.update(
                task,
                completed=index + fraction,
                description=f"{cfg.name}: episode {index + 1}/{cfg.episodes}",
            )

        try:
            with sigterm_as_interrupt(), episode_errors(cfg, out_dir, stop=bar.stop):
                summaries = run_config(cfg, out_dir, progress=progress)
        except KeyboardInterrupt as exc:  # the episode in flight was abandoned cleanly
            bar.stop()
            done = sum(
                episode_dir(out_dir, i).joinpath("meta.json").is_file() for i in range(cfg.episodes)
            )
            err_console.print(
                f"interrupted: {done} of {cfg.episodes} episodes complete in "
                f"{escape(str(out_dir))}; rerun the same command to complete it",
                highlight=False,
            )
            raise typer.Exit(code=getattr(exc, "exit_code", 130)) from None
    wall = time.perf_counter() - start
    sim_time = sum(s.duration_s for s in summaries)
    rate = (
        f"wall time {wall:.1f} s, simulated {sim_time:.2f} s "
        f"(real-time factor {sim_time / wall:.2f} incl. trim and file output)"
    )
    print_run(cfg, out_dir, summaries, [rate, *early_ends(summaries)])


def load_with(config: str | None, updates: dict, table: str | None = None) -> EpisodeConfig:
    """CONFIG's episode with the options given (those not None) in place of its values, at
    the top level or in ``table``, validated as if they were in the file (bounds, strict
    types); a ConfigError ends the command."""
    updates = {k: v for k, v in updates.items() if v is not None}
    try:
        cfg = load_episode(config)
        if updates:
            data = cfg.model_dump(mode="json")
            if table is not None:
                updates = {table: {**data[table], **updates}}
            cfg = episode_from_dict({**data, **updates})
    except ConfigError as exc:
        fail(str(exc))
    return cfg


@contextmanager
def episode_errors(
    cfg: EpisodeConfig, out_dir: Path, stop: Callable[[], None] = lambda: None
) -> Iterator[None]:
    """Running CONFIG's episodes into ``out_dir``: a bad input, a model that cannot be
    simulated or an output that cannot be written ends the command with one error line
    (exit 2, 3 where another command writes ``out_dir``, 4 for the output); ``stop`` (a
    progress bar's) is called before that one."""
    from fwavsim.io.outlock import EXIT_LOCKED, EXIT_OUTPUT, OutputLockedError
    from fwavsim.io.sinks import ForeignFilesError, os_error_cause

    try:
        yield
    except OutputLockedError as exc:
        stop()
        fail(str(exc), EXIT_LOCKED)
    except (ValueError, ForeignFilesError) as exc:
        fail(str(exc))
    except RuntimeError as exc:  # e.g. the trim's tethered wingbeats did not complete
        fail(f"could not simulate {cfg.vehicle.name}: {exc}")
    except OSError as exc:  # the episode was abandoned, its partial directory removed
        stop()
        fail(f"{out_dir}: cannot write the episodes there: {os_error_cause(exc)}", EXIT_OUTPUT)


def print_run(
    cfg: EpisodeConfig, out_dir: Path, summaries: Sequence[EpisodeSummary], lines: Iterable[str]
) -> None:
    """The run table, then ``lines``; exit with :func:`run_exit_code`'s status if not 0."""
    console.print(_run_table(cfg, out_dir, summaries))
    for line in lines:
        console.print(line)
    code = run_exit_code(summaries)
    if code:
        raise typer.Exit(code=code)


def early_ends(summaries: Sequence[EpisodeSummary]) -> Iterator[str]:
    """A line for each episode that diverged, recorded no row or ended early."""
    for s in summaries:
        message = escape(s.termination_message)
        if s.termination_reason == "diverged":
            yield (
                f"[bold red]episode {s.index:04d} diverged at t = {s.duration_s:.4f} s: "
                f"{message}; rows after the last sound state dropped"
            )
        elif s.state_rows == 0:
            yield (
                f"[bold red]episode {s.index:04d} ended at t = {s.duration_s:g} s "
                f"with no rows: {message}"
            )
        elif not s.completed:
            yield f"[yellow]episode {s.index:04d} ended early: {message}"


# Exit codes of ``fwavsim run`` besides 0 (every episode ran; an early end by a termination
# limit, such as ground contact or tilt, with rows recorded is not a failure) and 2 (a
# usage or configuration error, as for every command; see README.md); 3 (locked) and 4
# (output unwritable) as for ``dataset generate``, whose 1 means an episode failed.
EXIT_DIVERGED = 5  # an episode's state diverged (its files end at the last sound state)
EXIT_NO_ROWS = 6  # an episode ended with no state row (e.g. it started outside a limit)


def run_exit_code(summaries: Sequence[EpisodeSummary]) -> int:
    """``fwavsim run``'s exit status for these episode summaries: 5 if any diverged, else
    6 if any recorded no state row, else 0."""
    if any(s.termination_reason == "diverged" for s in summaries):
        return EXIT_DIVERGED
    if any(s.state_rows == 0 for s in summaries):
        return EXIT_NO_ROWS
    return 0


# Short headers, units on their own lines: all of them fit 80 columns.
RUN_COLUMNS = (
    "episode",
    "ended",
    "t [s]",
    "rows",
    "wing-\nbeats",
    "turb.\nsigma\n[m/s]",
    "pos. err\nrms [m]",
    "pos. err\nmax [m]",
)


def _run_table(cfg: EpisodeConfig, out_dir: Path, summaries: Sequence[EpisodeSummary]) -> Table:
    """The summary table of ``fwavsim run``: one row per episode; a diverged episode, or
    one with no rows, in bold red capitals, another early end in yellow."""
    table = Table(
        title=f"fwavsim run: {cfg.name} ({cfg.vehicle.name}, {cfg.wind.type} wind, "
        f"seed {cfg.seed}) -> {escape(str(out_dir))}"
    )
    for col in RUN_COLUMNS:  # "[s]" is a unit, not markup; only a long reason folds
        table.add_column(
            escape(col),
            no_wrap=col != "ended",
            overflow="fold",
            min_width=8 if col == "ended" else None,
        )
    for s in summaries:
        table.add_row(
            f"{s.index:04d}",
            _ended_cell(s),
            f"{s.duration_s:.3f}",
            str(s.state_rows),
            str(s.cycles),
            f"{s.stats['turbulence_sigma_m_s']:.2f}",
            f"{s.stats['position_error_rms_m']:.3f}",
            f"{s.stats['position_error_max_m']:.3f}",
        )
    return table


def _ended_cell(s: EpisodeSummary) -> str:
    """The run table's "ended" cell: the termination reason, marked as in the table."""
    if s.termination_reason == "diverged" or s.state_rows == 0:
        return f"[bold red]{s.termination_reason.upper()}"
    return s.termination_reason if s.completed else f"[yellow]{s.termination_reason}"


MAX_TRIM_SPEED_M_S = 30.0
MAX_SWEEP_SPEEDS = 301


def _sweep_speeds(text: str) -> list[float]:
    """The airspeeds [m/s] of ``--sweep start:stop:step``, stop included."""
    try:
        start, stop, step = (float(v) for v in text.split(":"))
    except ValueError:
        fail(f"--sweep {text!r}: start:stop:step [m/s] expected, e.g. 0:5:1")
    if not 0.0 <= start <= stop <= MAX_TRIM_SPEED_M_S or not step > 0.0:
        fail(f"--sweep {text!r}: need 0 <= start <= stop <= {MAX_TRIM_SPEED_M_S:g}, step > 0")
    n = math.floor((stop - start) / step + 1e-9) + 1
    if n > MAX_SWEEP_SPEEDS:
        fail(f"--sweep {text!r}: {n} speeds, at most {MAX_SWEEP_SPEEDS}")
    return [round(start + k * step, 9) for k in range(n)]


def _forward_table(results: Sequence[ForwardTrimResult]) -> Table:
    """The forward-flight trims of a sweep: one row per airspeed, a failed trim in yellow."""
    table = Table(title=f"{results[0].vehicle}: forward-flight trim")
    for col in (
        "speed\n[m/s]",
        "tilt\n[deg]",
        "amplitude\n[deg]",
        "bias\n[deg]",
        "pitch bias\n[deg]",
        "frequency\n[Hz]",
        "servo power\n[W]",
        "status",
    ):
        table.add_column(escape(col), justify="left" if col == "status" else "right")
    for r in results:
        table.add_row(
            f"{r.airspeed_m_s:g}",
            f"{math.degrees(r.tilt_rad):.2f}",
            f"{math.degrees(r.command.amplitude_rad):.2f}",
            f"{math.degrees(r.command.bias_rad):.2f}",
            f"{math.degrees(r.command.pitch_bias_rad):.2f}",
            f"{r.command.frequency_hz:.2f}",
            f"{r.power.servo_w:.3f}",
            r.status if r.trimmed else f"[yellow]{r.status}",
        )
    return table


def trim(
    vehicle: Annotated[str, typer.Argument(help="vehicle preset name or TOML file")],
    dt: Annotated[
        float, typer.Option(callback=finite, min=1e-6, max=0.01, help="physics step \\[s]")
    ] = 1e-4,
    added_mass_model: Annotated[
        str | None,
        typer.Option(help="override aero.added_mass_model: impulse or normal-only"),
    ] = None,
    speed: Annotated[
        float | None,
        typer.Option(help="forward-flight trim at this airspeed \\[m/s], 0-30"),
    ] = None,
    sweep: Annotated[
        str | None,
        typer.Option(help="forward-flight trims at start:stop:step \\[m/s] (stop included)"),
    ] = None,
    max_tilt: Annotated[
        float, typer.Option(callback=finite, help="forward flight: largest body tilt \\[deg], 1-85")
    ] = 60.0,
    tilt_target: Annotated[
        float | None,
        typer.Option(
            help="forward flight: hold the tilt here \\[deg] (1-85, at most --max-tilt) and "
            "let the wing-pitch bias take the rest"
        ),
    ] = None,
    sideways: Annotated[
        bool, typer.Option(help="forward flight: along body +y (the tilt a roll)")
    ] = False,
) -> None:
    """Find the hover wingbeat of VEHICLE; print it, the residuals, the wings' pitch and the
    hover power as JSON, and a summary line.

    With --speed, trim in level forward flight instead (body tilt, nose-down positive,
    wingbeat, power, control and airspeed derivatives); with --sweep, at each speed (a
    table, and the JSON list); with --tilt-target, the wing-pitch bias holds the tilt
    there; with --sideways, flight along body +y. Exit 1 if a trim fails (the JSON says why).
    """
    if speed is not None and sweep is not None:
        fail("give --speed or --sweep, not both")
    if speed is not None and not 0.0 <= speed <= MAX_TRIM_SPEED_M_S:
        fail(f"--speed {speed:g}: need 0 <= speed <= {MAX_TRIM_SPEED_M_S:g} m/s")
    if not 1.0 <= max_tilt <= 85.0:
        fail(f"--max-tilt {max_tilt:g}: need 1 <= max_tilt <= 85 deg")
    if tilt_target is not None and not 1.0 <= tilt_target <= max_tilt:
        fail(f"--tilt-target {tilt_target:g}: need 1 <= tilt_target <= --max-tilt ({max_tilt:g})")
    speeds = _sweep_speeds(sweep) if sweep is not None else None
    from fwavsim.sim.trim import trim as solve  # after the checks: it takes seconds
    from fwavsim.sim.trim import trim_forward, trim_sweep

    try:
        cfg = load_vehicle(vehicle)
        if added_mass_model is not None:
            cfg = vehicle_with(cfg, {"aero": {"added_mass_model": added_mass_model}})
    except ConfigError as exc:
        fail(str(exc))
    try:
        if speeds is not None:
            results = trim_sweep(
                cfg,
                speeds,
                dt_s=dt,
                max_tilt_deg=max_tilt,
                tilt_target_deg=tilt_target,
                sideways=sideways,
            )
        elif speed is not None:
            results = [
                trim_forward(
                    cfg,
                    speed,
                    dt_s=dt,
                    max_tilt_deg=max_tilt,
                    tilt_target_deg=tilt_target,
                    sideways=sideways,
                )
            ]
        else:
            result = solve(cfg, dt_s=dt)
    except ValueError as exc:
        fail(str(exc))
    except RuntimeError as exc:  # the tethered wingbeats did not complete (a diverging model)
        fail(f"could not simulate {cfg.name}: {exc}")
    if speeds is not None:
        print(strict_json([r.to_dict() for r in results], indent=2))
        err_console.print(_forward_table(results))
        wall = sum(r.wall_s for r in results)
        err_console.print(f"{len(results)} trims in {wall:.1f} s (max tilt {max_tilt:g} deg)")
    elif speed is not None:
        r = results[0]
        print(strict_json(r.to_dict(), indent=2))
        err_console.print(
            f"{cfg.name} at {r.airspeed_m_s:g} m/s{' sideways' if sideways else ''}: tilt "
            f"{math.degrees(r.tilt_rad):.2f} deg {'left side' if sideways else 'nose'}-down, "
            f"stroke amplitude {math.degrees(r.command.amplitude_rad):.2f} deg, "
            f"bias {math.degrees(r.command.bias_rad):.2f} deg, differential "
            f"{math.degrees(r.command.differential_amplitude_rad):.2f} deg, pitch bias "
            f"{math.degrees(r.command.pitch_bias_rad):.2f} deg at {r.command.frequency_hz:.2f} "
            f"Hz; servo power {r.power.servo_w:.3f} W ({r.power.specific_power_w_kg:.1f} W/kg)"
        )
    if speeds is not None or speed is not None:
        failed = [r for r in results if not r.trimmed]
        for r in failed:
            err_console.print(f"[yellow]{escape(r.message)}")
        if failed:
            raise typer.Exit(code=1)
        return
    print(strict_json(result.to_dict(), indent=2))  # null for an undefined figure
    if result.power is not None and result.wing is not None:
        p, w = result.power, result.wing
        err_console.print(
            f"{cfg.name}: stroke amplitude {math.degrees(result.command.amplitude_rad):.2f} deg "
            f"at {result.command.frequency_hz:.2f} Hz, mid-stroke pitch "
            f"{w.pitch_midstroke_deg:.1f} deg; servo power {p.servo_w:.3f} W "
            f"({p.specific_power_w_kg:.1f} W/kg), aerodynamic {p.aero_w:.3f} W, induced "
            f"(actuator disc) {p.induced_w:.3f} W, figure of merit {p.figure_of_merit:.2f}"
        )
    if not result.hover_possible:
        err_console.print(f"[yellow]{escape(result.message)}")
        raise typer.Exit(code=1)


def presets() -> None:
    """List the shipped vehicle and episode presets."""
    table = Table(title="vehicle presets")
    # Units on their own header lines ("[g]" escaped: rich would take it for a tag); the
    # descriptions follow the table, where they need not squeeze into a narrow column.
    for col in ("name", "mass\n[g]", "wing length\n[mm]", "mean chord\n[mm]", "frequency\n[Hz]"):
        table.add_column(escape(col), no_wrap=True, justify="left" if col == "name" else "right")
    vehicles = {name: load_vehicle(name) for name in list_presets("vehicles")}
    for name, v in vehicles.items():
        table.add_row(
            name,
            f"{v.total_mass_kg * 1e3:.1f}",
            f"{v.wing.length_m * 1e3:.1f}",
            f"{v.wing.mean_chord_m * 1e3:.1f}",
            f"{v.wingbeat.frequency_hz:g}",
        )
    console.print(table)
    for name, v in vehicles.items():
        console.print(f"[bold]{name}[/]: {escape(v.description)}")
    console.print("episode presets: " + ", ".join(list_presets("episodes")))


def validate() -> None:
    """Run the physics validation checks and print them against their references."""
    from fwavsim.diagnostics.validation import run_all

    with console.status("validating") as status:
        checks = run_all(progress=lambda name: status.update(f"validating: {name}"))
    wide = Console(width=max(console.width, 160))
    table = Table(title="fwavsim validate")
    for col in ("check", "measured", "reference", "error", "tolerance", "result", "source"):
        table.add_column(col)
    for c in checks:
        unit = "rel" if c.kind == "rel" else "abs"
        table.add_row(
            escape(c.name),
            f"{c.measured:.6g}",
            f"{c.reference:.6g}",
            f"{c.error:.2e}",
            f"{c.tolerance:.0e} {unit}",
            "[green]pass" if c.passed else "[red]FAIL",
            escape(c.source),
        )
    wide.print(table)
    failed = [c for c in checks if not c.passed]
    console.print(f"{len(checks) - len(failed)} passed, {len(failed)} failed")
    if failed:
        raise typer.Exit(code=1)


@wind_app.command("plot")
def wind_plot(
    config: ConfigArg = None,
    out: Annotated[Path, typer.Option(parser=out_path, help="output directory")] = Path(
        "runs/wind"
    ),
    episode: Annotated[
        int, typer.Option(min=0, max=2**32 - 1, help="episode index (its wind stream)")
    ] = 0,
) -> None:
    """Write PNGs of CONFIG's wind: a horizontal slice, a time series, the spectrum."""
    from fwavsim.diagnostics.wind_plots import plot_wind

    cfg = load_with(config, {})
    with console.status("plotting wind"):
        paths = plot_wind(cfg, out, episode=episode)
    for path in paths:
        console.print(f"wrote {escape(str(path))}", soft_wrap=True)  # one line per path


@wind_app.command("sampling")
def wind_sampling(
    vehicle: VehiclePreset = "fwavsim-default",
    sigma: Annotated[
        float, typer.Option(callback=finite, min=0.0, max=20.0, help="turbulence sigma \\[m/s]")
    ] = 0.5,
    largest_scale: Annotated[
        float, typer.Option(callback=finite, min=1e-3, max=1e4, help="lambda_0 \\[m]")
    ] = 4.0,
    mean: Annotated[
        float, typer.Option(callback=finite, min=-50.0, max=50.0, help="mean wind along x \\[m/s]")
    ] = 2.0,
    wingbeats: Annotated[int, typer.Option(min=1, max=10000, help="wingbeats compared")] = 30,
    seed: Seed = 0,
) -> None:
    """Cycle-mean load change of each wind sampling shortcut against per-strip sampling
    (tethered vehicle at trim in fractal turbulence)."""
    from fwavsim.diagnostics.wind_sampling import sampling_study

    with console.status("tethered flights in turbulence"):
        results = sampling_study(
            vehicle,
            sigma_m_s=sigma,
            largest_scale_m=largest_scale,
            mean_m_s=(mean, 0.0, 0.0),
            wingbeats=wingbeats,
            seed=seed,
        )
    table = Table(
        title=f"wind sampling vs strips: {vehicle}, sigma {sigma:g} m/s, "
        f"lambda_0 {largest_scale:g} m, {wingbeats} wingbeats"
    )
    for col in ("sampling", "max |dF| / W", "max |dM| / (W R)"):
        table.add_column(col)
    for r in results:
        table.add_row(r.sampling, f"{r.force_rel:.3%}", f"{r.moment_rel:.3%}")
    console.print(table)
    spread = ", ".join(f"{s:.1%}" for s in results[0].force_spread_rel)
    console.print(f"cycle-to-cycle std of the per-strip force / W (x, y, z): {spread}")


@scene_app.command("preview")
def scene_preview(
    config: ConfigArg = None,
    out: Annotated[Path, typer.Option(parser=out_path, help="PNG to write")] = Path(
        "runs/scene.png"
    ),
    episode: SceneEpisode = 0,
) -> None:
    """Render CONFIG's scene offscreen: top view, perspective, semantic classes."""
    from fwavsim.diagnostics.scene_preview import preview_scene

    cfg = load_episode(config)  # a ConfigError is reported by main()
    with console.status("rendering"):
        path = preview_scene(cfg, out, episode=episode)
    console.print(f"wrote {escape(str(path))}")


@scene_app.command("export")
def scene_export(
    config: ConfigArg = None,
    out: Annotated[Path, typer.Option(parser=out_path, help="MJCF file to write")] = Path(
        "runs/scene.xml"
    ),
    episode: SceneEpisode = 0,
) -> None:
    """Write CONFIG's model (vehicle and scene) as MJCF."""
    from fwavsim.diagnostics.scene_preview import export_scene

    cfg = load_episode(config)  # a ConfigError is reported by main()
    console.print(f"wrote {escape(str(export_scene(cfg, out, episode=episode)))}")
