"""``fwavsim bench``: the simulator's speed against bare MuJoCo, part by part. The
benchmarks are imported when it runs: they pull MuJoCo, numba and the sensors."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Annotated

import typer
from rich.table import Table

from fwavsim.cli.common import console, fail
from fwavsim.cli.options import VehiclePreset, finite


def bench(
    vehicle: VehiclePreset = "fwavsim-default",
    seconds: Annotated[
        float, typer.Option(callback=finite, min=0.05, max=600.0, help="seconds per measurement")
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
            "AsyncVectorEnv, and the batched averaged env at N = 64, 256, 1024 (needs the "
            "rl extra)"
        ),
    ] = False,
    averaged: Annotated[
        bool,
        typer.Option(
            help="also the flight env on the wingbeat-averaged model against the "
            "blade-element one, and the averaged fleet for N vehicles (needs the rl extra)"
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
    --dataset, dataset generation with 1 and 2 workers; with --averaged, the flight env
    on the wingbeat-averaged model against the blade-element one."""
    from fwavsim.diagnostics.bench import (
        bench_camera,
        bench_controllers,
        bench_dataset,
        bench_profile,
        bench_sensors,
        bench_step,
    )

    if figure is not None:  # refused now, not after minutes of measuring
        if not scaling:
            fail("--figure draws the --scaling curves: give --scaling too")
        try:
            figure.parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            fail(f"--figure {figure}: cannot create its directory: {exc}")
        if figure.is_dir() or not os.access(figure.parent, os.W_OK):
            fail(f"--figure {figure}: not a writable file path")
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
            fail("fwavsim bench --vector needs the rl extra: pip install 'fwavsim[rl]'")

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
        from fwavsim.diagnostics.bench_vector import bench_batched

        with console.status("batched averaged env") as status:
            rows = bench_batched(seconds=max(seconds, 2.0), progress=status.update)
        full = max((r for r in v.rows if r.mode == "alone"), key=lambda r: r.n_envs)
        table = Table(
            title=f"batched env on the averaged model (fwavsim.envs.batched), {v.threads} "
            f"threads, still air, policy alone, zero action; against the blade-element "
            f"vector env above (alone, N = {full.n_envs})"
        )
        for col in ("N", "env-steps/s", "/blade-element", "resets per call"):
            table.add_column(col)
        for row in rows:
            table.add_row(
                str(row.n_envs),
                f"{row.env_steps_per_s:,.0f}",
                f"{row.env_steps_per_s / full.env_steps_per_s:,.0f}",
                f"{row.resets_per_step:.1f}",
            )
        console.print(table)

    if averaged:
        _print_averaged(seconds)

    if bridge:
        try:
            import rclpy  # noqa: F401

            from fwavsim.diagnostics.bench_bridge import bench_bridge
        except ImportError as exc:
            fail(f"fwavsim bench --bridge needs the ros and ros-test extras: {exc}")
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


def _print_averaged(seconds: float) -> None:
    """``--averaged``: the tables of :mod:`fwavsim.diagnostics.bench_averaged`."""
    try:
        import gymnasium  # noqa: F401
    except ImportError:
        fail("fwavsim bench --averaged needs the rl extra: pip install 'fwavsim[rl]'")
    from fwavsim.diagnostics.bench_averaged import bench_averaged

    with console.status("averaged model") as status:
        b = bench_averaged(seconds=max(seconds, 2.0), progress=status.update)
    table = Table(title=f"fwavsim/FigureEight-v0, {b.vehicle}: env-steps/s by fidelity")
    for col in ("mode", "blade-element", "averaged", "ratio", "averaged, resets aside"):
        table.add_column(col)
    for row in b.envs:
        table.add_row(
            row.mode,
            f"{row.blade_element:,.0f}",
            f"{row.averaged:,.0f}",
            f"{row.ratio:.1f}",
            f"{row.averaged_without_resets:,.0f}",
        )
    console.print(table)
    base = b.envs[0].blade_element
    table = Table(
        title=f"averaged fleet, one call for N vehicles, RK4 steps of {b.fleet_step_s * 1e3:g} ms"
    )
    for col in ("N", "vehicle-steps/s", f"env-steps/s at {b.control_rate_hz:g} Hz", "/blade env"):
        table.add_column(col)
    for row in b.fleet:
        table.add_row(
            str(row.n),
            f"{row.vehicle_steps_per_s:,.0f}",
            f"{row.env_steps_per_s:,.0f}",
            f"{row.env_steps_per_s / base:.0f}",
        )
    console.print(table)
    console.print(
        "alone: the policy alone, zero action (falls within ~1 s: resets included); "
        "residual: on pid-gs, zero action; /blade env: the fleet's env-step equivalent over "
        "the first row's blade-element env (physics only: no observation, reward or reset)"
    )
