"""``fwavsim train``: policies trained on the gymnasium envs. The rl extra (torch,
stable-baselines3) is imported when it runs."""

from __future__ import annotations

import importlib.util
from enum import StrEnum
from pathlib import Path
from typing import Annotated

import typer
from rich.markup import escape
from rich.progress import Progress

from fwavsim.cli.common import (
    bad_input,
    console,
    err_console,
    fail,
    sigterm_as_interrupt,
    writing,
)
from fwavsim.cli.options import OptionalSeed, out_path
from fwavsim.config.loader import load_env_config


class Fidelity(StrEnum):
    """``FlightEnvConfig.fidelity``'s values."""

    blade_element = "blade-element"
    averaged = "averaged"


train_app = typer.Typer(no_args_is_help=True, help="Train policies on the gymnasium envs.")


@train_app.command("ppo")
def train_ppo_command(
    env: Annotated[
        str | None,
        typer.Option(
            help="fwavsim/FigureEight-v0 (the default) or fwavsim/Hover-v0; --resume: the run's"
        ),
    ] = None,
    timesteps: Annotated[int, typer.Option(min=1, max=10**9, help="env-steps in total")] = 100_000,
    out: Annotated[Path, typer.Option(parser=out_path, help="training directory")] = Path(
        "runs/ppo"
    ),
    seed: OptionalSeed = None,
    config: Annotated[
        Path | None, typer.Option(help="env config TOML (FlightEnvConfig fields, docs/rl.md)")
    ] = None,
    fidelity: Annotated[
        Fidelity | None,
        typer.Option(
            help="the flight model (overrides the config's): blade-element, or the "
            "wingbeat-averaged model fitted from it (docs/averaged.md)"
        ),
    ] = None,
    envs: Annotated[
        int | None,
        typer.Option(
            min=1,
            max=8192,
            help="vehicles stepped together (default 256 on the batched averaged env, else 4)",
        ),
    ] = None,
    threads: Annotated[int, typer.Option(min=0, max=1024, help="env threads (0: CPUs)")] = 0,
    resume: Annotated[bool, typer.Option(help="continue from OUT's checkpoint")] = False,
    checkpoint_every: Annotated[
        int, typer.Option(min=1, help="env-steps between checkpoints")
    ] = 20_000,
) -> None:
    """PPO (stable-baselines3) on the threaded vector env, or on the averaged model on the
    batched env (fwavsim.envs.batched): writes OUT/model.zip,
    vecnormalize.pkl, policy.npz (for controller.type = "ppo"), curve.csv, curve.png and
    train.json (command, seed, revision, budget, env-steps, wall time); --resume continues
    an interrupted run to TIMESTEPS (docs/rl.md). Needs the rl extra."""
    # The options are checked before torch and SB3 are imported (seconds).
    missing = [m for m in ("stable_baselines3", "torch") if importlib.util.find_spec(m) is None]
    if missing:
        fail(f"fwavsim train ppo needs the rl extra: pip install 'fwavsim[rl]' ({missing})")
    from fwavsim.envs import ENV_IDS

    if env is not None and env not in ENV_IDS:
        fail(f"--env {env!r}: one of {sorted(ENV_IDS)}")
    env_config = None if config is None else load_env_config(config)
    if fidelity is not None:
        if resume:
            fail("--resume goes on with the run's own env config: drop --fidelity")
        with bad_input():
            env_config = load_env_config(env_config, {"fidelity": fidelity.value})
    from fwavsim.studies.control.rl import train_ppo

    # The command as it reproduces this run (a new run's defaults spelled out; a resume's
    # options as given, the rest being the run's own).
    command = (
        f"fwavsim train ppo --timesteps {timesteps} --out {out}"
        + (f" --env {env or 'fwavsim/FigureEight-v0'}" if env is not None or not resume else "")
        + (f" --seed {seed or 0}" if seed is not None or not resume else "")
        + (f" --envs {envs}" if envs is not None else "")
        + f" --threads {threads} --checkpoint-every {checkpoint_every}"
        + (f" --config {config}" if config is not None else "")
        + (f" --fidelity {fidelity.value}" if fidelity is not None else "")
        + (" --resume" if resume else "")
    )
    with Progress(console=console, transient=False) as bar:
        task = bar.add_task("PPO", total=timesteps)
        try:
            with sigterm_as_interrupt(), writing(out), bad_input():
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
        except KeyboardInterrupt as exc:  # Ctrl-C or SIGTERM: the last checkpoint stands
            bar.stop()
            err_console.print(_interrupted(out), highlight=False, soft_wrap=True)
            raise typer.Exit(code=getattr(exc, "exit_code", 130)) from None
    console.print(
        f"{info['env_steps']:,} env-steps in {info['wall_s']:.0f} s; wrote "
        f"{escape(str(out))}/model.zip, policy.npz, curve.csv, curve.png, train.json"
    )


def _interrupted(out: Path) -> str:
    """What an interrupted training left in ``out``, and how to go on."""
    import json

    try:
        steps = json.loads((out / "train.json").read_text())["env_steps"]
    except (OSError, ValueError, KeyError, TypeError):
        return f"interrupted before the first checkpoint: nothing to resume in {escape(str(out))}"
    return (
        f"interrupted: {escape(str(out))} holds the checkpoint of {steps:,} env-steps; "
        "the same command with --resume goes on from it"
    )
