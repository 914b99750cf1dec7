"""The ``fwavsim`` command: run episodes, trim vehicles, list presets, validate, benchmark."""

from __future__ import annotations

import math
import os
import shlex
import sys
import time
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console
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

from fwavsim._json import dumps as strict_json
from fwavsim.config.loader import (
    ConfigError,
    episode_from_dict,
    list_presets,
    load_episode,
    load_vehicle,
    vehicle_with,
)

app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    help="fwavsim: flapping-wing vehicle simulation on MuJoCo.",
    pretty_exceptions_enable=False,
)
console = Console()
err_console = Console(stderr=True)


ConfigArg = Annotated[
    str | None, typer.Argument(help="episode TOML file or preset; default: the embedded one")
]


def _fail(message: str, code: int = 2) -> None:
    """One error line on stderr, then exit with ``code`` (2: usage or configuration)."""
    err_console.print(f"[bold red]error:[/] {escape(message)}")
    raise typer.Exit(code=code)


@app.command()
def run(
    config: Annotated[
        str | None,
        typer.Argument(help="episode TOML file or preset name; default: the embedded episode"),
    ] = None,
    out: Annotated[Path | None, typer.Option(help="output directory (default runs/<name>)")] = None,
    episodes: Annotated[int | None, typer.Option(min=1, help="override the episode count")] = None,
    seed: Annotated[int | None, typer.Option(min=0, help="override the seed")] = None,
) -> None:
    """Run the episodes of CONFIG and write one directory per episode.

    Exit codes: 0 every episode ran (an early end at a termination limit included), 2 bad
    configuration or options, 4 the output cannot be written, 5 an episode diverged, 6 an
    episode ended with no state row, 130 interrupted (Ctrl-C).
    """
    from fwavsim.dataset import EXIT_OUTPUT
    from fwavsim.io.sinks import ForeignFilesError, os_error_cause
    from fwavsim.pipeline import episode_dir, run_config

    try:
        cfg = load_episode(config)
        updates = {k: v for k, v in (("episodes", episodes), ("seed", seed)) if v is not None}
        if updates:  # validated as if they were in the file (bounds, strict types)
            cfg = episode_from_dict({**cfg.model_dump(mode="json"), **updates})
    except ConfigError as exc:
        _fail(str(exc))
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
            summaries = run_config(cfg, out_dir, progress=progress)
        except ValueError as exc:
            _fail(str(exc))
        except RuntimeError as exc:  # e.g. the trim's tethered wingbeats did not complete
            _fail(f"could not simulate {cfg.vehicle.name}: {exc}")
        except ForeignFilesError as exc:
            _fail(str(exc))
        except OSError as exc:  # the episode was abandoned, its partial directory removed
            bar.stop()
            _fail(f"{out_dir}: cannot write the episodes there: {os_error_cause(exc)}", EXIT_OUTPUT)
        except KeyboardInterrupt:  # the episode in flight was abandoned cleanly
            bar.stop()
            done = sum(
                episode_dir(out_dir, i).joinpath("meta.json").is_file() for i in range(cfg.episodes)
            )
            err_console.print(
                f"interrupted: {done} of {cfg.episodes} episodes complete in "
                f"{escape(str(out_dir))}; rerun the same command to complete it",
                highlight=False,
            )
            raise typer.Exit(code=130) from None
    wall = time.perf_counter() - start

    console.print(_run_table(cfg, out_dir, summaries))
    sim_time = sum(s.duration_s for s in summaries)
    console.print(
        f"wall time {wall:.1f} s, simulated {sim_time:.2f} s "
        f"(real-time factor {sim_time / wall:.2f} incl. trim and file output)"
    )
    for s in summaries:
        message = escape(s.termination_message)
        if s.termination_reason == "diverged":
            console.print(
                f"[bold red]episode {s.index:04d} diverged at t = {s.duration_s:.4f} s: "
                f"{message}; rows after the last sound state dropped"
            )
        elif s.state_rows == 0:
            console.print(
                f"[bold red]episode {s.index:04d} ended at t = {s.duration_s:g} s "
                f"with no rows: {message}"
            )
        elif not s.completed:
            console.print(f"[yellow]episode {s.index:04d} ended early: {message}")
    code = run_exit_code(summaries)
    if code:
        raise typer.Exit(code=code)


# Exit codes of ``fwavsim run`` besides 0 (every episode ran; an early end by a termination
# limit, such as ground contact or tilt, with rows recorded is not a failure) and 2 (a
# usage or configuration error, as for every command; see README.md). 1, 3 and 4 mean
# other things for ``dataset generate`` (an episode failed, locked, output unwritable).
EXIT_DIVERGED = 5  # an episode's state diverged (its files end at the last sound state)
EXIT_NO_ROWS = 6  # an episode ended with no state row (e.g. it started outside a limit)


def run_exit_code(summaries) -> int:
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


def _run_table(cfg, out_dir: Path, summaries) -> Table:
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


def _ended_cell(s) -> str:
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
        _fail(f"--sweep {text!r}: start:stop:step [m/s] expected, e.g. 0:5:1")
    if not 0.0 <= start <= stop <= MAX_TRIM_SPEED_M_S or not step > 0.0:
        _fail(f"--sweep {text!r}: need 0 <= start <= stop <= {MAX_TRIM_SPEED_M_S:g}, step > 0")
    n = math.floor((stop - start) / step + 1e-9) + 1
    if n > MAX_SWEEP_SPEEDS:
        _fail(f"--sweep {text!r}: {n} speeds, at most {MAX_SWEEP_SPEEDS}")
    return [round(start + k * step, 9) for k in range(n)]


def _forward_table(results) -> Table:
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


@app.command()
def trim(
    vehicle: Annotated[str, typer.Argument(help="vehicle preset name or TOML file")],
    dt: Annotated[float, typer.Option(min=1e-6, max=0.01, help="physics step \\[s]")] = 1e-4,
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
        float, typer.Option(help="forward flight: largest body tilt \\[deg], 1-85")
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
        _fail("give --speed or --sweep, not both")
    if speed is not None and not 0.0 <= speed <= MAX_TRIM_SPEED_M_S:
        _fail(f"--speed {speed:g}: need 0 <= speed <= {MAX_TRIM_SPEED_M_S:g} m/s")
    if not 1.0 <= max_tilt <= 85.0:
        _fail(f"--max-tilt {max_tilt:g}: need 1 <= max_tilt <= 85 deg")
    if tilt_target is not None and not 1.0 <= tilt_target <= max_tilt:
        _fail(f"--tilt-target {tilt_target:g}: need 1 <= tilt_target <= --max-tilt ({max_tilt:g})")
    speeds = _sweep_speeds(sweep) if sweep is not None else None
    from fwavsim.sim.trim import trim as solve  # after the checks: it takes seconds
    from fwavsim.sim.trim import trim_forward, trim_sweep

    try:
        cfg = load_vehicle(vehicle)
        if added_mass_model is not None:
            cfg = vehicle_with(cfg, {"aero": {"added_mass_model": added_mass_model}})
    except ConfigError as exc:
        _fail(str(exc))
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
        _fail(str(exc))
    except RuntimeError as exc:  # the tethered wingbeats did not complete (a diverging model)
        _fail(f"could not simulate {cfg.name}: {exc}")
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


@app.command()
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


@app.command()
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


@app.command()
def bench(
    vehicle: Annotated[str, typer.Option(help="vehicle preset")] = "fwavsim-default",
    seconds: Annotated[
        float, typer.Option(min=0.05, max=600.0, help="seconds per measurement")
    ] = 1.0,
    rounds: Annotated[
        int, typer.Option(min=1, max=100, help="interleaved rounds (best kept, spread = noise)")
    ] = 3,
    profile: Annotated[
        bool, typer.Option(help="also where the full step's time goes, part by part")
    ] = False,
    sensors: Annotated[
        bool, typer.Option(help="also the LiDAR and sensor-episode figures")
    ] = False,
    scaling: Annotated[
        bool,
        typer.Option(
            help="also how cost grows: steps/s by strips per wing, rays/s by rays per scan "
            "and by geoms, frames/s by resolution, each against bare MuJoCo"
        ),
    ] = False,
    figure: Annotated[
        Path | None, typer.Option(help="with --scaling, write its curves to this PNG")
    ] = None,
    dataset: Annotated[bool, typer.Option(help="also dataset generation, 1 and 2 workers")] = False,
    control: Annotated[
        bool, typer.Option(help="also each controller's update cost and its episode's speed")
    ] = False,
    vector: Annotated[
        bool,
        typer.Option(
            help="also the vector env: N = 1, 2, 8, 64 vs bare mujoco.rollout and "
            "AsyncVectorEnv (needs the rl extra)"
        ),
    ] = False,
    bridge: Annotated[
        bool,
        typer.Option(
            help="also the ROS 2 bridge: real-time factor on and off, IMU 1 kHz latency to "
            "an rclpy subscriber (needs the ros and ros-test extras)"
        ),
    ] = False,
) -> None:
    """Physics steps per second: bare mj_step vs the full fwavsim step (still air, and
    turbulence per wind sampling), their ratios and the wind's share of the step; with
    --sensors, LiDAR rays/s vs bare mj_multiRay, camera frames/s vs a bare render, and
    the real-time factor of an episode with IMU and LiDAR in a furnished room; with
    --profile, where the full step's time goes part by part; with --scaling, steps/s,
    rays/s and frames/s as the work grows (--figure: a PNG of the curves); with
    --dataset, dataset generation with 1 and 2 workers."""
    from fwavsim.diagnostics.bench import bench_camera, bench_dataset, bench_sensors, bench_step

    if figure is not None:  # refused now, not after minutes of measuring
        if not scaling:
            _fail("--figure draws the --scaling curves: give --scaling too")
        try:
            figure.parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            _fail(f"--figure {figure}: cannot create its directory: {exc}")
        if figure.is_dir() or not os.access(figure.parent, os.W_OK):
            _fail(f"--figure {figure}: not a writable file path")
    r = bench_step(vehicle, seconds, rounds)
    table = Table(title=f"fwavsim bench: {r.vehicle}, dt = {r.dt_s:g} s, {r.n_strips} strips/wing")
    for col in ("variant", "steps/s", "ratio to bare mj_step", "real-time factor"):
        table.add_column(col)
    table.add_row(
        "(a) bare mj_step",
        f"{r.bare_steps_per_s:,.0f}",
        "1.00",
        f"{r.bare_steps_per_s * r.dt_s:.1f}",
    )
    table.add_row(
        "(b) full step, constant wind",
        f"{r.full_steps_per_s:,.0f}",
        f"{r.ratio:.2f}",
        f"{r.real_time_factor:.1f}",
    )
    table.add_row(
        "(b') full step, wind sampled at every strip",
        f"{r.full_sampled_wind_steps_per_s:,.0f}",
        f"{r.ratio_sampled_wind:.2f}",
        f"{r.full_sampled_wind_steps_per_s * r.dt_s:.1f}",
    )
    for label, rate in (
        ("(c) fractal turbulence, every strip (compiled)", r.fractal_strips_steps_per_s),
        (
            "(c') fractal, span_quadratic (compiled; the auto default)",
            r.fractal_quadratic_steps_per_s,
        ),
        ("(c'') fractal, per wing CP (compiled)", r.fractal_cp_steps_per_s),
    ):
        table.add_row(
            label, f"{rate:,.0f}", f"{rate / r.bare_steps_per_s:.2f}", f"{rate * r.dt_s:.1f}"
        )
    console.print(table)
    console.print(
        f"wind share of the full step: (c) {r.wind_share_text('strips')}, "
        f"(c') {r.wind_share_text('quadratic')}, (c'') {r.wind_share_text('cp')} "
        "(default fractal field, 6 octaves)"
    )
    console.print(f"default fractal field: {r.fractal_points_per_s:,.0f} points sampled per second")
    if profile:
        from fwavsim.diagnostics.bench import bench_profile

        with console.status("step profile"):
            p = bench_profile(vehicle, seconds, rounds)
        table = Table(
            title="where the full step (b) goes, per step (CPU cycle counter, "
            f"{p.cycles_per_us:,.0f} cycles/us)"
        )
        for col in ("part", "us/step", "share of the profiled step"):
            table.add_column(col)
        for name, us in [
            *p.parts_us.items(),
            ("Python of each advance call, per step", p.python_us),
        ]:
            table.add_row(name, f"{us:.3f}", f"{us / p.profiled_us:.0%}")
        table.add_row("profiled step (wall)", f"{p.profiled_us:.3f}", "100%")
        console.print(table)
        console.print(
            f"full step unprofiled {p.full_us:.3f} us; bare mj_step {p.bare_us:.3f} us from "
            f"Python, {p.bare_batched_us:.3f} us in calls of 100; the step's own work beyond "
            f"its mj_step1 + mj_step2: {p.overhead_us:.3f} us"
        )
    if sensors:
        with console.status("sensor benchmarks"):
            b = bench_sensors(seconds, rounds)
        console.print(
            f"LiDAR 16 x 1024 scan in a furnished room: {b.lidar_rays_per_s:,.0f} rays/s vs bare "
            f"mj_multiRay {b.bare_rays_per_s:,.0f} rays/s: ratio {b.ray_ratio:.2f}"
        )
        with console.status("camera benchmarks"):
            cam = bench_camera(seconds, max(1, rounds - 1))
        table = Table(title=f"camera {cam.width} x {cam.height}, furnished room: frames/s")
        for col in ("variant", "frames/s", "ratio to bare mujoco.Renderer RGB"):
            table.add_column(col)
        table.add_row("bare mujoco.Renderer RGB", f"{cam.bare_fps:.1f}", "1.00")
        for name, fps in cam.variants.items():
            table.add_row(name, f"{fps:.1f}", f"{cam.ratio(name):.2f}")
        console.print(table)
        console.print(
            f"episode ({b.episode_s:g} s hover in the room): real-time factor "
            f"{b.sensors_rtf:.2f} with IMU 1 kHz + LiDAR 10 Hz, {b.plain_rtf:.2f} without "
            f"sensors (ratio {b.sensors_rtf / b.plain_rtf:.2f})"
        )
    if scaling:
        from fwavsim.diagnostics.bench_scaling import bench_scaling, plot_scaling

        with console.status("scaling") as status:
            sc = bench_scaling(vehicle, seconds, rounds, progress=status.update)
        for title, rows, unit in (
            ("steps/s by strips per wing", sc.strips, "steps/s"),
            ("LiDAR rays/s by rays per scan (room)", sc.rays, "rays/s"),
            ("LiDAR rays/s by geoms in the model", sc.geoms, "rays/s"),
            ("camera frames/s by resolution (room)", sc.frames, "frames/s"),
        ):
            table = Table(title=title)
            for col in (
                "work",
                f"fwavsim {unit}",
                f"bare {unit}",
                "ratio",
                *(("+ noise, AE", "ratio") if rows is sc.frames else ()),
            ):
                table.add_column(col)
            for row in rows:
                extra = (f"{row[3]:,.1f}", f"{row[3] / row[2]:.2f}") if len(row) > 3 else ()
                table.add_row(
                    str(row[0]),
                    f"{row[1]:,.0f}" if row[1] > 100 else f"{row[1]:.1f}",
                    f"{row[2]:,.0f}" if row[2] > 100 else f"{row[2]:.1f}",
                    f"{row[1] / row[2]:.2f}",
                    *extra,
                )
            console.print(table)
        if figure is not None:
            console.print(
                f"figure: {plot_scaling(sc, figure, f'fwavsim bench --scaling, {vehicle}')}"
            )
    if dataset:
        with console.status("dataset generation, 1 and 2 workers"):
            d = bench_dataset()
        r = d["sim_s_per_wall_s"]
        console.print(
            f"dataset generation (all sensors, room): {r[1]:.2f} sim s / wall s with 1 "
            f"worker, {r[2]:.2f} with 2: scaling efficiency {d['efficiency']:.2f}"
        )
        sizes = ", ".join(f"{k} {v / 1e6:.2f}" for k, v in d["bytes_per_sim_s"].items())
        console.print(f"MB per simulated second: {sizes}")
    if control:
        from fwavsim.diagnostics.bench import bench_controllers

        with console.status("controllers on the control benchmark's figure-eight"):
            c = bench_controllers(seconds=seconds)
        table = Table(title="controllers, control-figure-eight episode (still air, 4 s)")
        for col in ("controller", "update \\[us]", "in bare mj_steps", "sim s / wall s"):
            table.add_column(col)
        for name, cost in c.update_s.items():
            table.add_row(
                name,
                f"{cost * 1e6:,.0f}",
                f"{cost / c.bare_step_s:,.1f}",
                f"{c.sim_s_per_wall_s[name]:.2f}",
            )
        console.print(table)
    if vector:
        from fwavsim.diagnostics.bench_vector import bench_vector

        try:
            import gymnasium  # noqa: F401
        except ImportError:
            _fail("fwavsim bench --vector needs the rl extra: pip install 'fwavsim[rl]'")

        with console.status("vector env") as status:
            v = bench_vector(seconds=max(seconds, 2.0), progress=status.update)
        table = Table(
            title=f"fwavsim/FigureEight-v0 vector env, {v.threads} threads, still "
            f"air, {v.physics_steps_per_env_step} physics steps per env step"
        )
        # Short headers: rich fits the table to 80 columns when not on a terminal.
        for col in (
            "mode",
            "N",
            "env-steps/s",
            "/N=1",
            "physics steps/s",
            "bare rollout",
            "/bare",
            "async env-steps/s",
            "/async",
        ):
            table.add_column(col)
        for row in v.rows:
            a = row.async_env_steps_per_s
            table.add_row(
                row.mode,
                str(row.n_envs),
                f"{row.env_steps_per_s:,.0f}",
                f"{v.speedup(row):.2f}",
                f"{row.physics_steps_per_s:,.0f}",
                f"{row.bare_steps_per_s:,.0f}",
                f"{row.physics_steps_per_s / row.bare_steps_per_s:.2f}",
                "-" if a is None else f"{a:,.0f}",
                "-" if a is None else f"{row.env_steps_per_s / a:.2f}",
            )
        console.print(table)
        console.print(
            "alone: the policy alone, zero action (the vehicle falls in ~0.7 s: resets "
            "included); residual: on pid-gs, zero action (flies throughout); bare rollout: "
            "mujoco.rollout of the bare model [steps/s], same threads; async: gymnasium's "
            "AsyncVectorEnv, one process per env"
        )

    if bridge:
        try:
            import rclpy  # noqa: F401

            from fwavsim.diagnostics.bench_bridge import bench_bridge
        except ImportError as exc:
            _fail(f"fwavsim bench --bridge needs the ros and ros-test extras: {exc}")
        with console.status("ROS 2 bridge") as status:
            br = bench_bridge(duration_s=max(2.0, seconds), rounds=rounds, progress=status.update)
        table = Table(
            title=f"ROS 2 bridge: {br.episode_s:g} s hover, IMU {br.imu_rate_hz:g} Hz, "
            f"ground truth {br.ground_truth_rate_hz:g} Hz, fast mode"
        )
        for col in ("variant", "real-time factor", "ratio to off"):
            table.add_column(col)
        for name, value in br.rtf.items():
            table.add_row(name, f"{value:.2f}", f"{value / br.rtf['off']:.2f}")
        console.print(table)
        lat = br.latency_s
        console.print(
            f"IMU publish -> rclpy callback latency: p50 {lat['p50'] * 1e3:.2f} ms, "
            f"p99 {lat['p99'] * 1e3:.2f} ms, max {lat['max'] * 1e3:.2f} ms; "
            f"{lat['received']:.1%} of the best-effort samples received "
            f"(best of {br.rounds} rounds for the factors)"
        )
        lock = br.lockstep_s
        console.print(
            f"lockstep round trip, /clock -> the rclpy node's command: p50 "
            f"{lock['p50'] * 1e3:.2f} ms, p99 {lock['p99'] * 1e3:.2f} ms, max "
            f"{lock['max'] * 1e3:.2f} ms (the median round)"
        )


wind_app = typer.Typer(no_args_is_help=True, help="Wind fields: pictures, sampling study.")
app.add_typer(wind_app, name="wind")


@wind_app.command("plot")
def wind_plot(
    config: ConfigArg = None,
    out: Annotated[Path, typer.Option(help="output directory")] = Path("runs/wind"),
    episode: Annotated[
        int, typer.Option(min=0, max=2**32 - 1, help="episode index (its wind stream)")
    ] = 0,
) -> None:
    """Write PNGs of CONFIG's wind: a horizontal slice, a time series, the spectrum."""
    from fwavsim.diagnostics.wind_plots import plot_wind

    try:
        cfg = load_episode(config)
    except ConfigError as exc:
        _fail(str(exc))
    with console.status("plotting wind"):
        paths = plot_wind(cfg, out, episode=episode)
    for path in paths:
        console.print(f"wrote {escape(str(path))}", soft_wrap=True)  # one line per path


@wind_app.command("sampling")
def wind_sampling(
    vehicle: Annotated[str, typer.Option(help="vehicle preset")] = "fwavsim-default",
    sigma: Annotated[float, typer.Option(min=0.0, max=20.0, help="turbulence sigma \\[m/s]")] = 0.5,
    largest_scale: Annotated[float, typer.Option(min=1e-3, max=1e4, help="lambda_0 \\[m]")] = 4.0,
    mean: Annotated[
        float, typer.Option(min=-50.0, max=50.0, help="mean wind along x \\[m/s]")
    ] = 2.0,
    wingbeats: Annotated[int, typer.Option(min=1, max=10000, help="wingbeats compared")] = 30,
    seed: Annotated[int, typer.Option(min=0, max=2**63 - 1, help="field seed")] = 0,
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


scene_app = typer.Typer(no_args_is_help=True, help="Procedural scenes: preview, MJCF export.")
app.add_typer(scene_app, name="scene")


@scene_app.command("preview")
def scene_preview(
    config: ConfigArg = None,
    out: Annotated[Path, typer.Option(help="PNG to write")] = Path("runs/scene.png"),
    episode: Annotated[
        int, typer.Option(min=0, max=2**32 - 1, help="episode index (its scene)")
    ] = 0,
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
    out: Annotated[Path, typer.Option(help="MJCF file to write")] = Path("runs/scene.xml"),
    episode: Annotated[
        int, typer.Option(min=0, max=2**32 - 1, help="episode index (its scene)")
    ] = 0,
) -> None:
    """Write CONFIG's model (vehicle and scene) as MJCF."""
    from fwavsim.diagnostics.scene_preview import export_scene

    cfg = load_episode(config)  # a ConfigError is reported by main()
    console.print(f"wrote {escape(str(export_scene(cfg, out, episode=episode)))}")


dataset_app = typer.Typer(no_args_is_help=True, help="Datasets: many episodes, a manifest.")
app.add_typer(dataset_app, name="dataset")


@dataset_app.command("generate")
def dataset_generate(
    config: ConfigArg = None,
    out: Annotated[Path, typer.Option(help="dataset directory")] = Path("runs/dataset"),
    episodes: Annotated[int | None, typer.Option(min=1, help="default: the config's")] = None,
    workers: Annotated[
        int, typer.Option(min=0, help="processes (0: this one), or local Ray CPUs")
    ] = 1,
    resume: Annotated[bool, typer.Option(help="complete an interrupted dataset")] = False,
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
    try:
        check_backend(backend, workers, address)
    except ValueError as exc:
        _fail(str(exc))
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
            _fail(str(exc), exc.exit_code)
        except (ValueError, RuntimeError) as exc:
            _fail(str(exc))
    failed = [e for e in manifest["episodes"] if e["status"] != "complete"]
    console.print(
        f"{len(manifest['episodes']) - len(failed)} of {total} episodes complete in "
        f"{escape(str(out))} (manifest.json)"
    )
    for e in failed:
        console.print(f"[red]episode {e['index']:04d} failed: {escape(e['error'])}")
    if failed:
        raise typer.Exit(code=1)


@app.command("bridge")
def bridge(
    config: ConfigArg = None,
    mode: Annotated[
        str | None, typer.Option(help="paced | fast | lockstep (default: the bridge table's)")
    ] = None,
    input_: Annotated[
        str | None,
        typer.Option("--input", help="none | wingbeat | setpoint: what a ROS node commands"),
    ] = None,
    rtf: Annotated[
        float | None, typer.Option("--rtf", help="paced: sim seconds per wall second")
    ] = None,
    domain_id: Annotated[int | None, typer.Option(help="DDS domain (ROS_DOMAIN_ID)")] = None,
    loopback: Annotated[
        bool | None, typer.Option("--loopback/--no-loopback", help="DDS on 127.0.0.1 only")
    ] = None,
    foxglove: Annotated[
        int | None,
        typer.Option("--foxglove", help="also serve Foxglove on ws://localhost:PORT (0: any)"),
    ] = None,
    out: Annotated[Path | None, typer.Option(help="output directory (default runs/<name>)")] = None,
    topics: Annotated[
        bool, typer.Option("--topics", help="print the topic table of CONFIG and exit")
    ] = False,
) -> None:
    """Run CONFIG live on ROS 2: every sensor topic and the ground truth published over
    DDS as the episode runs (docs/ros2.md), commands taken in; the episode's files are
    written as by ``fwavsim run``, plus bridge.json (lateness, command latency, failsafe).

    Exit codes as ``fwavsim run``'s; 3 the ROS 2 extra is missing.
    """
    try:
        cfg = load_episode(config)
        updates = {
            k: v
            for k, v in (
                ("mode", mode),
                ("input", input_),
                ("real_time_factor", rtf),
                ("domain_id", domain_id),
                ("loopback", loopback),
                ("foxglove_port", foxglove),
            )
            if v is not None
        }
        if updates:  # validated as if they were in the file's [bridge] table
            data = cfg.model_dump(mode="json")
            cfg = episode_from_dict({**data, "bridge": {**data["bridge"], **updates}})
    except ConfigError as exc:
        _fail(str(exc))
    from fwavsim.bridge.messages import topics_for

    if topics:
        from fwavsim.bridge.messages import QOS_WORDS, TOPICS, topic_rates

        data = cfg.model_dump(mode="json")
        outgoing, rates = {t.name for t in topics_for({"config": data})}, topic_rates(data)
        table = Table(title=f"fwavsim bridge: {cfg.name} (docs/ros2.md)")
        for col in ("topic", "type", "frame", "QoS", "rate [Hz]"):
            table.add_column(escape(col), no_wrap=col in ("topic", "type"), overflow="fold")
        for t in TOPICS:
            if t.name in outgoing:
                rate = rates[t.name]
                table.add_row(
                    t.name,
                    t.msgtype.replace("/msg/", "/"),
                    t.frame.split(",")[0],
                    QOS_WORDS[t.qos],
                    "latched" if rate is None else f"{rate:g}",
                )
            elif t.direction == "in" and cfg.bridge.input in t.needs:
                table.add_row(
                    t.name, t.msgtype.replace("/msg/", "/"), t.frame or "-", QOS_WORDS[t.qos], "in"
                )
        console.print(table)
        return
    try:
        from fwavsim.bridge.live import run_bridge

        if cfg.bridge.foxglove_port is not None:
            import foxglove
    except ImportError as exc:
        _fail(f"the ROS 2 bridge needs the 'ros' extra (pip install 'fwavsim[ros]'): {exc}", 3)
    from fwavsim.dataset import EXIT_OUTPUT
    from fwavsim.io.sinks import ForeignFilesError, os_error_cause

    out_dir = out if out is not None else Path("runs") / cfg.name
    b = cfg.bridge
    console.print(
        f"fwavsim bridge: {cfg.name}, {b.mode}, input {b.input}, DDS domain "
        f"{b.domain_id}{' (loopback)' if b.loopback else ''}; Ctrl-C stops"
    )

    def started(bridge) -> None:
        if bridge.view is not None:
            console.print(f"Foxglove: open ws://localhost:{bridge.view.port}")

    try:
        results = run_bridge(cfg, out_dir, on_start=started)
    except (ValueError, ForeignFilesError) as exc:
        _fail(str(exc))
    except RuntimeError as exc:
        _fail(f"could not simulate {cfg.vehicle.name}: {exc}")
    except OSError as exc:
        _fail(f"{out_dir}: cannot write the episodes there: {os_error_cause(exc)}", EXIT_OUTPUT)
    except KeyboardInterrupt:
        err_console.print("interrupted: the episode in flight was abandoned", highlight=False)
        raise typer.Exit(code=130) from None
    summaries = [s for s, _ in results]
    console.print(_run_table(cfg, out_dir, summaries))
    for s, stats in results:
        console.print(_bridge_line(s.index, stats))
    code = run_exit_code(summaries)
    if code:
        raise typer.Exit(code=code)


def _bridge_line(index: int, stats: dict) -> str:
    """One episode's bridge figures, in words."""

    def ms(d: dict) -> str:
        return f"p50 {d['p50'] * 1e3:.2f} ms, p99 {d['p99'] * 1e3:.2f} ms" if d["n"] else "none"

    rtf = stats["real_time_factor"]
    text = f"episode {index:04d}: real-time factor {rtf:.2f}" if rtf else f"episode {index:04d}:"
    if stats["mode"] == "paced":
        late = stats["lateness_s"]
        text += f"; lateness {ms(late)} ({late['late_over_1ms']} updates over 1 ms)"
    if stats["input"] != "none":
        ticks = ", ".join(f"{k} {v}" for k, v in stats["input_ticks"].items())
        text += (
            f"; input ticks: {ticks}; command latency {ms(stats['command_latency_s'])}; "
            f"{stats['timeouts']} timeouts, failsafe engaged {stats['failsafe_engaged']}x"
        )
    return escape(text)


@app.command("export")
def export(
    episode: Annotated[Path, typer.Argument(help="an episode directory")],
    fmt: Annotated[
        str, typer.Option("--format", help="tum | kitti | kitti-object | euroc | rosbag2")
    ] = "tum",
    out: Annotated[
        Path, typer.Option(help="file (tum) or directory (the others); must not exist")
    ] = Path("runs/export"),
) -> None:
    """Export EPISODE: its ground-truth trajectory as TUM, its LiDAR scans as KITTI
    odometry (velodyne, times, poses) or as KITTI 3-D objects (levelled scans, labels,
    calib, images), its IMU, camera and ground truth as EuRoC, all of it as a ROS 2 bag
    (rosbag2 directory, MCAP)."""
    from fwavsim.io import EpisodeError, open_episode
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
        _fail(f"--format {fmt!r}: allowed {', '.join(writers)}")
    target = out / "trajectory.tum" if fmt == "tum" and not out.suffix else out
    try:
        ep = open_episode(episode)
        path = write_atomically(target, lambda tmp: writers[fmt](ep, tmp))
    except (EpisodeError, ValueError) as exc:
        _fail(str(exc))
    console.print(f"wrote {escape(str(path))}")


def _derived_path(episode: Path, kind: str, suffix: str = "") -> Path:
    """Default output of a view or report of ``episode``: runs/<kind>/<run>_<episode>."""
    resolved = episode.resolve()
    return Path("runs") / kind / f"{resolved.parent.name}_{resolved.name}{suffix}"


@app.command("view")
def view(
    episode: Annotated[Path, typer.Argument(help="an episode directory")],
    out: Annotated[
        Path | None, typer.Option(help="the .rrd file (default runs/view/<run>_<episode>.rrd)")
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
    Needs the viz extra (pip install 'fwavsim\\[viz]')."""
    target = out if out is not None else _derived_path(episode, "view", ".rrd")
    if target.suffix != ".rrd":  # before the imports (seconds): bad input fails at once
        _fail(f"--out {target}: a Rerun recording's name ends in .rrd")
    try:
        from fwavsim.viz import rerun_view
    except ImportError:
        _fail("fwavsim view needs Rerun: pip install 'fwavsim[viz]'")
    from fwavsim.io import EpisodeError
    from fwavsim.io.export import write_atomically

    summary: dict = {}

    def write(path: Path) -> Path:
        summary.update(
            rerun_view.write_recording(
                episode, path, max_scans=max_scans, max_frames=max_frames, state_stride=state_stride
            )
        )
        return path

    try:
        write_atomically(target, write, replaces=lambda p: p.is_file())
    except (EpisodeError, ValueError) as exc:
        _fail(str(exc))
    console.print(
        f"wrote {escape(str(target))} ({summary['bytes'] / 1e6:.1f} MB): "
        f"{summary['state_rows']} poses, {summary['lidar_scans']} scans, "
        f"{summary['camera_frames']} frames, {summary['scene_objects']} objects"
    )
    if open_viewer:
        rerun_view.open_viewer(target)


@app.command("report")
def report(
    episode: Annotated[Path, typer.Argument(help="an episode directory")],
    out: Annotated[
        Path | None, typer.Option(help="directory (default runs/report/<run>_<episode>)")
    ] = None,
    formats: Annotated[str, typer.Option("--format", help="html, png or html,png")] = "html,png",
) -> None:
    """Write a static report of EPISODE (report.html with embedded figures, and the PNGs):
    trajectory against the reference, forces over wingbeats, wind at the vehicle, sensor
    rates."""
    from fwavsim.io import EpisodeError
    from fwavsim.io.export import write_atomically

    target = out if out is not None else _derived_path(episode, "report")
    result: dict = {}

    def write(path: Path) -> Path:
        from fwavsim.viz.report import write_report  # matplotlib (seconds): once it is needed

        result.update(write_report(episode, path, formats=tuple(formats.split(","))))
        return path

    try:  # an earlier report (its report.html or figures) is replaced
        write_atomically(
            target,
            write,
            replaces=lambda p: (
                p.is_dir()
                and all(f.name == "report.html" or f.suffix == ".png" for f in p.iterdir())
            ),
        )
    except (EpisodeError, ValueError) as exc:
        _fail(str(exc))
    console.print(
        f"wrote {escape(str(target))}: RMS position error "
        f"{result['position_error_rms_m'] * 100:.1f} cm, mean wind "
        f"{result['wind_speed_mean_m_s']:.2f} m/s"
    )


@dataset_app.command("perception")
def dataset_perception(
    config: Annotated[
        str, typer.Argument(help="episode TOML file or preset, with \\[scene.appearance]")
    ] = "perception",
    out: Annotated[Path, typer.Option(help="dataset directory")] = Path("runs/perception"),
    train: Annotated[int, typer.Option(min=0, max=999_999, help="training rooms")] = 160,
    val: Annotated[int, typer.Option(min=0, max=999_999, help="validation rooms")] = 20,
    test: Annotated[int, typer.Option(min=0, max=999_999, help="test rooms")] = 40,
    test_shift: Annotated[
        int, typer.Option(min=0, max=999_999, help="test rooms in held-out textures")
    ] = 40,
    workers: Annotated[int, typer.Option(min=0, help="processes (0: this one)")] = 1,
    resume: Annotated[bool, typer.Option(help="complete an interrupted dataset")] = False,
) -> None:
    """The perception dataset: train, val and test splits of CONFIG, one new room per
    episode and no room shared between splits, plus test_shift (the test rooms in texture
    families held out of training); DIR/<split>/ are datasets, DIR/splits.json lists
    their scene seeds (docs/perception.md). Exit codes as `fwavsim dataset generate`."""
    from fwavsim.dataset import DatasetError
    from fwavsim.studies.perception.data import generate_splits, plan

    cfg = load_episode(config)  # a ConfigError is reported by main()
    counts = {"train": train, "val": val, "test": test, "test_shift": test_shift}
    try:
        plan(counts)
    except ValueError as exc:
        _fail(str(exc))
    with console.status("perception dataset") as status:

        def progress(split: str, entry: dict) -> None:
            status.update(f"perception dataset: {split} episode {entry['index']} {entry['status']}")

        try:
            record = generate_splits(
                cfg, out, counts, workers=workers, resume=resume, progress=progress
            )
        except DatasetError as exc:
            _fail(str(exc), exc.exit_code)
        except ValueError as exc:
            _fail(str(exc))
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


study_app = typer.Typer(no_args_is_help=True, help="The paper's experiments as studies.")
app.add_typer(study_app, name="study")


def _floats(text: str, option: str, low: float, high: float) -> list[float]:
    try:
        values = [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        _fail(f"{option} {text!r}: comma-separated numbers expected")
    if not values or any(not low <= v <= high for v in values):
        _fail(f"{option} {text!r}: each value must lie in [{low:g}, {high:g}]")
    return values


@study_app.command("control")
def study_control(
    config: Annotated[
        str, typer.Argument(help="the episode (TOML file or preset): reference, vehicle, duration")
    ] = "control-figure-eight",
    controllers: Annotated[
        str, typer.Option(help="comma-separated controller types, or l1-pid-gs")
    ] = "hover-pid,pid-gs,l1,l1-pid-gs,nmpc,ppo",
    winds: Annotated[
        str, typer.Option(help="comma-separated mean wind speeds \\[m/s], 0-20")
    ] = "0,3,5",
    seeds: Annotated[int, typer.Option(min=1, max=10000, help="runs per cell")] = 10,
    out: Annotated[Path, typer.Option(help="study directory")] = Path("runs/study-control"),
    workers: Annotated[int, typer.Option(min=0, help="processes (0: this one)")] = 1,
    backend: Annotated[str, typer.Option(help="pool | ray")] = "pool",
    resume: Annotated[bool, typer.Option(help="complete an interrupted study")] = False,
    vehicle: Annotated[
        str | None, typer.Option(help="fly this vehicle preset or TOML instead of CONFIG's")
    ] = None,
    controller_input: Annotated[
        str, typer.Option(help="true-state | imu-propagated (adds CONFIG's IMU or the default)")
    ] = "true-state",
) -> None:
    """The control benchmark: each controller tracks CONFIG's reference in each mean wind
    (from a random direction, with turbulence and a gust), SEEDS runs per cell; writes
    results.csv, table.json and table.md, and the figures under figures/ (docs/control.md).
    Exit codes: 0 done, 2 bad input, 3 locked, 4 output not writable, 130/143 interrupted
    (resume with --resume)."""
    from fwavsim.dataset import DatasetError, check_backend
    from fwavsim.studies.control.figures import control_figures
    from fwavsim.studies.control.study import control_cells, control_metrics
    from fwavsim.studies.runner import run_study, table_markdown

    cfg = load_episode(config)  # a ConfigError is reported by main()
    base = cfg.model_dump(mode="json")
    if vehicle is not None:
        base["vehicle"] = load_vehicle(vehicle).model_dump(mode="json")
    base["controller_input"] = controller_input
    if controller_input == "imu-propagated" and base["sensors"]["imu"] is None:
        base["sensors"]["imu"] = {}
    names = [c.strip() for c in controllers.split(",") if c.strip()]
    wind_speeds = _floats(winds, "--winds", 0.0, 20.0)
    try:
        check_backend(backend, workers)
        cells = control_cells(base, names, wind_speeds)
    except ValueError as exc:  # ConfigError included: an unknown controller type
        _fail(str(exc))
    with console.status(f"control study: {len(cells)} cells x {seeds} seeds") as status:

        def progress(entry: dict) -> None:
            status.update(f"control study: episode {entry['index']} {entry['status']}")

        try:
            result = run_study(
                cells,
                out,
                seeds=seeds,
                metrics=control_metrics,
                workers=workers,
                backend=backend,
                resume=resume,
                progress=progress,
            )
        except DatasetError as exc:
            _fail(str(exc), exc.exit_code)
        except ValueError as exc:
            _fail(str(exc))
    console.print(
        table_markdown(
            result.table, ["controller", "wind_m_s"], ["rmse_m", "effort", "power_w", "success"]
        ),
        markup=False,
        highlight=False,
    )
    console.print(f"wrote {escape(str(out))}/results.csv, table.json, table.md")
    for path in control_figures(out):
        console.print(f"wrote {escape(str(path))}", soft_wrap=True)  # one line per path


@study_app.command("segmentation")
def study_segmentation(
    data: Annotated[Path, typer.Option(help="perception dataset (fwavsim dataset perception)")],
    out: Annotated[Path, typer.Option(help="study directory")] = Path("runs/study-segmentation"),
    models: Annotated[
        str, typer.Option(help="comma-separated: unet, deeplabv3plus, pspnet, segformer-b2")
    ] = "unet,deeplabv3plus,pspnet,segformer-b2",
    epochs: Annotated[int, typer.Option(min=1, max=10000)] = 20,
    batch_size: Annotated[int, typer.Option(min=2, max=1024, help="2 at least (batch norm)")] = 8,
    lr: Annotated[float, typer.Option(min=1e-7, max=1.0, help="AdamW learning rate")] = 1e-3,
    seed: Annotated[int, typer.Option(min=0)] = 0,
    device: Annotated[str, typer.Option(help="torch device: cpu, cuda, cuda:1")] = "cpu",
    threads: Annotated[int, typer.Option(min=0, help="CPU threads (0: torch's default)")] = 0,
    max_images: Annotated[
        int | None, typer.Option(min=1, help="images per split at most (default: all)")
    ] = None,
    timing_runs: Annotated[int, typer.Option(min=1, max=10000)] = 20,
    resume: Annotated[
        bool, typer.Option(help="keep the models an interrupted run of the same study finished")
    ] = False,
) -> None:
    """Table I: train each segmentation model on DATA's train split, keep the best by
    validation mIoU, score it on test and test_shift (per-class IoU, mIoU, pixel accuracy,
    mAP), with parameters, GFLOPs and CPU ms per image; writes results.json, table.md,
    learning_curves.png and panel_<model>.png (docs/perception.md), results.json after
    every model (--resume keeps those an interrupted run finished). Exit code 2: bad
    input."""
    names = [m.strip() for m in models.split(",") if m.strip()]
    _need_perception("torch", *(["transformers"] if "segformer-b2" in names else []))
    from fwavsim.io import EpisodeError
    from fwavsim.studies.perception.segmentation import SegSettings, run_segmentation

    settings = SegSettings(
        epochs=epochs,
        batch_size=batch_size,
        lr=lr,
        seed=seed,
        device=_torch_device(device),
        threads=threads,
        max_images=max_images,
        timing_runs=timing_runs,
    )
    with console.status("segmentation study") as status:
        try:
            results = run_segmentation(
                data, out, names, settings, progress=status.update, resume=resume
            )
        except (ValueError, EpisodeError) as exc:
            _fail(str(exc))
    console.print(Path(out / "table.md").read_text(), markup=False, highlight=False)
    console.print(
        f"wrote {escape(str(out))}/results.json, table.md, learning_curves.png and "
        f"{len(results['models'])} panels"
    )


@study_app.command("detection")
def study_detection(
    data: Annotated[Path, typer.Option(help="perception dataset (fwavsim dataset perception)")],
    out: Annotated[Path, typer.Option(help="study directory")] = Path("runs/study-detection"),
    models: Annotated[
        str, typer.Option(help="comma-separated: pointpillars, second, centerpoint")
    ] = "pointpillars,second,centerpoint",
    epochs: Annotated[int, typer.Option(min=1, max=10000)] = 20,
    batch_size: Annotated[int, typer.Option(min=1, max=256)] = 4,
    lr: Annotated[float, typer.Option(min=1e-7, max=1.0, help="AdamW learning rate")] = 2e-3,
    seed: Annotated[int, typer.Option(min=0)] = 0,
    device: Annotated[str, typer.Option(help="torch device: cpu, cuda, cuda:1")] = "cpu",
    threads: Annotated[int, typer.Option(min=0, help="CPU threads (0: torch's default)")] = 0,
    max_scans: Annotated[
        int | None, typer.Option(min=1, help="scans per split at most (default: all)")
    ] = None,
    timing_runs: Annotated[int, typer.Option(min=1, max=10000)] = 10,
    resume: Annotated[
        bool, typer.Option(help="keep the models an interrupted run of the same study finished")
    ] = False,
) -> None:
    """Table II: export DATA's scans to KITTI object format, train each detector on the
    train split, keep the best by validation mean AP, score it on test and test_shift
    (AP|R40 at 3-D IoU 0.5 for furniture, dynamic objects and obstacles, their mean, BEV
    mean AP); writes results.json, table.md, learning_curves.png and bev_<model>.png
    (docs/perception.md), results.json after every model (--resume keeps those an
    interrupted run finished). Exit code 2: bad input."""
    _need_perception("torch", "shapely")
    from fwavsim.io import EpisodeError
    from fwavsim.studies.perception.detection import DetSettings, run_detection

    names = [m.strip() for m in models.split(",") if m.strip()]
    settings = DetSettings(
        epochs=epochs,
        batch_size=batch_size,
        lr=lr,
        seed=seed,
        device=_torch_device(device),
        threads=threads,
        max_scans=max_scans,
        timing_runs=timing_runs,
    )
    with console.status("detection study") as status:
        try:
            results = run_detection(
                data, out, names, settings, progress=status.update, resume=resume
            )
        except (ValueError, EpisodeError) as exc:
            _fail(str(exc))
    console.print(Path(out / "table.md").read_text(), markup=False, highlight=False)
    console.print(
        f"wrote {escape(str(out))}/results.json, table.md, learning_curves.png and "
        f"{len(results['models'])} BEV figures"
    )


@study_app.command("forces")
def study_forces(
    config: Annotated[
        str, typer.Argument(help="the episode (TOML file or preset): vehicle, controller, wind")
    ] = "forces",
    out: Annotated[Path, typer.Option(help="study directory")] = Path("runs/study-forces"),
    models: Annotated[
        str, typer.Option(help="comma-separated: pinn, mlp, quasi-steady, residual")
    ] = "pinn,mlp,quasi-steady,residual",
    train_episodes: Annotated[
        int, typer.Option("--train", min=2, max=10000, help="episodes per training cell")
    ] = 24,
    val_episodes: Annotated[
        int, typer.Option("--val", min=1, max=9999, help="of them held out for validation")
    ] = 4,
    test_episodes: Annotated[
        int, typer.Option("--test", min=1, max=10000, help="episodes per test cell")
    ] = 10,
    duration: Annotated[float, typer.Option(min=0.5, max=600.0, help="episode \\[s]")] = 4.0,
    steps: Annotated[int, typer.Option(min=1, max=10_000_000, help="training updates")] = 20_000,
    batch_size: Annotated[int, typer.Option(min=2, max=65536, help="even")] = 256,
    lr: Annotated[float, typer.Option(min=1e-7, max=1.0, help="Adam learning rate")] = 1e-4,
    seed: Annotated[int, typer.Option(min=0)] = 0,
    threads: Annotated[int, typer.Option(min=0, help="CPU threads (0: torch's default)")] = 0,
    workers: Annotated[int, typer.Option(min=0, help="episode processes (0: this one)")] = 1,
    resume: Annotated[
        bool, typer.Option(help="reuse the episodes flown and the networks trained so far")
    ] = False,
    timing_runs: Annotated[int, typer.Option(min=1, max=1_000_000)] = 2000,
) -> None:
    """Section IV-C: fly CONFIG's episodes at drawn wingbeat frequencies (10-30 Hz) and mean
    winds (0-5 m/s; 17-23 Hz and 4-5 m/s held out for testing), sample each wing's
    kinematics, local wind and forces at the logged rate and at the paper's 50 Hz, train
    the paper's PINN and the baselines on each and score them on the held-out splits (R²,
    RMSE over the weight, µs per prediction against the blade-element kernel); writes
    results.json, table.md and figures (docs/studies.md). Exit codes: 0 done, 2 bad input,
    3 locked, 4 output not writable, 130/143 interrupted (rerun with --resume)."""
    _need_perception("torch")
    from fwavsim.dataset import DatasetError
    from fwavsim.io import EpisodeError
    from fwavsim.studies.forces.study import MODELS, ForceData, ForceSettings, run_forces

    names = [m.strip() for m in models.split(",") if m.strip()]
    unknown = [m for m in names if m not in MODELS]
    if unknown or not names:
        _fail(f"--models {models!r}: choose from {', '.join(MODELS)}")
    if val_episodes >= train_episodes:
        _fail(f"--val {val_episodes} must be below --train {train_episodes} (some must train)")
    if batch_size % 2:
        _fail(f"--batch-size {batch_size}: must be even (pairs of successive samples)")
    base = load_episode(config).model_dump(mode="json")  # a ConfigError is reported by main()
    data = ForceData(
        train=train_episodes, val=val_episodes, test=test_episodes, duration_s=duration
    )
    settings = ForceSettings(
        steps=steps,
        batch_size=batch_size,
        lr=lr,
        seed=seed,
        threads=threads,
        timing_runs=timing_runs,
    )
    with console.status("force study") as status:
        try:
            run_forces(
                base,
                out,
                data,
                settings,
                models=names,
                workers=workers,
                resume=resume,
                progress=status.update,
            )
        except DatasetError as exc:
            _fail(str(exc), exc.exit_code)
        except (ValueError, EpisodeError) as exc:
            _fail(str(exc))
    console.print(Path(out / "table.md").read_text(), markup=False, highlight=False)
    console.print(f"wrote {escape(str(out))}/results.json, table.md and 4 figures")


@study_app.command("odometry")
def study_odometry(
    config: Annotated[
        str, typer.Argument(help="the episode (TOML file or preset): vehicle, sensors, scene")
    ] = "odometry",
    out: Annotated[Path, typer.Option(help="study directory")] = Path("runs/study-odometry"),
    scenes: Annotated[str, typer.Option(help="comma-separated: room, outdoor")] = "room,outdoor",
    motions: Annotated[str, typer.Option(help="comma-separated: low, high")] = "low,high",
    pipelines: Annotated[
        str, typer.Option(help="comma-separated: kiss-icp, genz-icp, rko-lio, vio")
    ] = "kiss-icp,genz-icp,rko-lio,vio",
    seeds: Annotated[int, typer.Option(min=1, max=1000, help="flights per cell")] = 3,
    duration: Annotated[float, typer.Option(min=2.0, max=600.0, help="flight \\[s]")] = 20.0,
    ablations: Annotated[
        bool, typer.Option(help="the high-motion flights without distortion, shutter, vibration")
    ] = True,
    workers: Annotated[int, typer.Option(min=1, help="processes for flights and pipelines")] = 1,
    resume: Annotated[bool, typer.Option(help="reuse the flights and estimates so far")] = False,
) -> None:
    """Section IV-D: fly CONFIG's figure-eight in each scene at each motion level (SEEDS
    flights a cell), run the LiDAR pipelines on the scans and the VIO on the EuRoC export,
    score them with evo (ATE, drift, ms per frame, failures); with ablations, the same
    high-motion flights without LiDAR motion distortion, without the rolling shutter and
    blur, and without the wingbeat vibration in the IMU. Writes results.json, table.md
    (Tables IV and V beside the paper's) and figures/ (docs/studies.md). Exit codes: 0
    done, 2 bad input, 3 locked, 4 output not writable, 130/143 interrupted (rerun with
    --resume)."""
    _need_extra(
        "odometry",
        "the odometry study's pipelines",
        "kiss_icp",
        "genz_icp",
        "rko_lio",
        "gtsam",
        "cv2",
        "evo",
    )
    from fwavsim.dataset import DatasetError
    from fwavsim.io import EpisodeError
    from fwavsim.studies.odometry.study import (
        MOTIONS,
        PIPELINES,
        SCENES,
        OdometrySettings,
        run_odometry,
    )

    picked = {}
    for option, text, allowed in (
        ("--scenes", scenes, SCENES),
        ("--motions", motions, MOTIONS),
        ("--pipelines", pipelines, PIPELINES),
    ):
        names = tuple(dict.fromkeys(v.strip() for v in text.split(",") if v.strip()))
        if not names or any(n not in allowed for n in names):
            _fail(f"{option} {text!r}: choose from {', '.join(allowed)}")
        picked[option] = names
    base = load_episode(config).model_dump(mode="json")  # a ConfigError is reported by main()
    if base["reference"]["type"] != "figure-eight":
        _fail(f"{config}: reference.type must be figure-eight (the study sets its size and lap)")
    missing = [s for s in ("imu", "lidar", "camera") if base["sensors"].get(s) is None]
    if missing:
        _fail(f"{config}: the study needs sensors.{', sensors.'.join(missing)}")
    settings = OdometrySettings(
        scenes=picked["--scenes"],
        motions=picked["--motions"],
        seeds=seeds,
        duration_s=duration,
        ablations=ablations,
        pipelines=picked["--pipelines"],
        workers=workers,
    )
    with console.status("odometry study") as status:
        try:
            run_odometry(base, out, settings, resume=resume, progress=status.update)
        except DatasetError as exc:
            _fail(str(exc), exc.exit_code)
        except (ValueError, EpisodeError) as exc:
            _fail(str(exc))
    console.print(Path(out / "table.md").read_text(), markup=False, highlight=False)
    console.print(f"wrote {escape(str(out))}/results.json, table.md and figures/")


def _need_extra(extra: str, who: str, *modules: str) -> None:
    """A one-line error where optional extra ``extra`` (its ``modules``) is missing."""
    import importlib.util

    missing = [m for m in modules if importlib.util.find_spec(m) is None]
    if missing:
        _fail(f"{who} need {', '.join(missing)}: pip install 'fwavsim[{extra}]' (make installs it)")


def _need_perception(*modules: str) -> None:
    """A one-line error where the perception extra is missing."""
    _need_extra("perception", "the perception studies", *modules)


def _torch_device(device: str) -> str:
    """``device`` if torch has it, else a clear error."""
    import torch

    try:
        dev = torch.device(device)
    except RuntimeError as exc:
        _fail(f"--device {device!r}: {exc}")
    if dev.type == "cuda" and not torch.cuda.is_available():
        _fail(f"--device {device!r}: this torch has no CUDA device (use cpu)")
    return device


train_app = typer.Typer(no_args_is_help=True, help="Train policies on the gymnasium envs.")
app.add_typer(train_app, name="train")


@train_app.command("ppo")
def train_ppo_command(
    env: Annotated[
        str, typer.Option(help="fwavsim/FigureEight-v0 or fwavsim/Hover-v0")
    ] = "fwavsim/FigureEight-v0",
    timesteps: Annotated[int, typer.Option(min=1, max=10**9, help="env-steps in total")] = 100_000,
    out: Annotated[Path, typer.Option(help="training directory")] = Path("runs/ppo"),
    seed: Annotated[int, typer.Option(min=0, max=2**31 - 1, help="the run's seed")] = 0,
    config: Annotated[
        Path | None, typer.Option(help="env config TOML (FlightEnvConfig fields, docs/rl.md)")
    ] = None,
    envs: Annotated[int, typer.Option(min=1, max=1024, help="vehicles stepped together")] = 4,
    threads: Annotated[int, typer.Option(min=0, max=1024, help="env threads (0: CPUs)")] = 0,
    resume: Annotated[bool, typer.Option(help="continue from OUT's checkpoint")] = False,
    checkpoint_every: Annotated[
        int, typer.Option(min=1, help="env-steps between checkpoints")
    ] = 20_000,
) -> None:
    """PPO (stable-baselines3) on the threaded vector env: writes OUT/model.zip,
    vecnormalize.pkl, policy.npz (for controller.type = "ppo"), curve.csv, curve.png and
    train.json (command, seed, revision, budget, env-steps, wall time); --resume continues
    an interrupted run to TIMESTEPS (docs/rl.md). Needs the rl extra."""
    from fwavsim.config.loader import load_env_config

    try:
        import stable_baselines3  # noqa: F401
        import torch  # noqa: F401

        from fwavsim.envs import ENV_IDS
    except ImportError as exc:
        _fail(f"fwavsim train ppo needs the rl extra: pip install 'fwavsim[rl]' ({exc})")

    if env not in ENV_IDS:
        _fail(f"--env {env!r}: one of {sorted(ENV_IDS)}")
    env_config = None if config is None else load_env_config(config)
    from fwavsim.studies.control.rl import train_ppo

    # The command as it reproduces this run (its options spelled out, defaults included).
    command = (
        f"fwavsim train ppo --env {env} --timesteps {timesteps} --out {out} --seed {seed} "
        f"--envs {envs} --threads {threads} --checkpoint-every {checkpoint_every}"
        + (f" --config {config}" if config is not None else "")
        + (" --resume" if resume else "")
    )
    with Progress(console=console, transient=False) as bar:
        task = bar.add_task("PPO", total=timesteps)
        try:
            info = train_ppo(
                env,
                timesteps,
                out,
                seed=seed,
                n_envs=envs,
                threads=threads or None,
                config=env_config,
                resume=resume,
                checkpoint_every=checkpoint_every,
                command=command,
                progress=lambda done, total: bar.update(task, completed=done),
            )
        except ValueError as exc:
            _fail(str(exc))
    console.print(
        f"{info['env_steps']:,} env-steps in {info['wall_s']:.0f} s; wrote "
        f"{escape(str(out))}/model.zip, policy.npz, curve.csv, curve.png, train.json"
    )


imu_app = typer.Typer(no_args_is_help=True, help="IMU data: Allan deviation.")
app.add_typer(imu_app, name="imu")


@imu_app.command("allan")
def imu_allan(
    file: Annotated[Path, typer.Argument(help="imu.csv or imu.parquet of an episode")],
    out: Annotated[Path | None, typer.Option(help="output directory (default: the file's)")] = None,
) -> None:
    """Allan deviation of each IMU axis, with the fitted noise density and random walk:
    writes allan.png and allan.json. Meaningful for a record at rest only: a record that
    is not static (a flying vehicle) gets a warning, and "static": false in allan.json."""
    from fwavsim.diagnostics.imu_allan import allan_report

    if not file.is_file():
        _fail(f"{file}: no such file")
    try:
        report = allan_report(file, out if out is not None else file.parent)
    except ValueError as exc:
        _fail(str(exc))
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


def main() -> None:
    try:
        app()
    except ConfigError as exc:  # any config error that escaped a command
        err_console.print(f"[bold red]error:[/] {escape(str(exc))}")
        sys.exit(2)


if __name__ == "__main__":
    main()
