"""``fwavsim train``: policies trained on the gymnasium envs. The rl extra (torch,
stable-baselines3) is imported when it runs."""

from __future__ import annotations

from enum import StrEnum
from pathlib import Path
from typing import Annotated

import typer
from rich.markup import escape
from rich.progress import Progress

from fwavsim.cli.common import bad_input, console, fail
from fwavsim.config.loader import load_env_config


class Fidelity(StrEnum):
    """``FlightEnvConfig.fidelity``'s values."""

    blade_element = "blade-element"
    averaged = "averaged"


train_app = typer.Typer(no_args_is_help=True, help="Train policies on the gymnasium envs.")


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
    fidelity: Annotated[
        Fidelity | None,
        typer.Option(
            help="the flight model (overrides the config's): blade-element, or the "
            "wingbeat-averaged model fitted from it (docs/averaged.md)"
        ),
    ] = None,
    envs: Annotated[
        int,
        typer.Option(
            min=0,
            max=8192,
            help="vehicles stepped together (0: 256 on the batched averaged env, else 4)",
        ),
    ] = 0,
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
    try:
        import stable_baselines3  # noqa: F401
        import torch  # noqa: F401

        from fwavsim.envs import ENV_IDS
    except ImportError as exc:
        fail(f"fwavsim train ppo needs the rl extra: pip install 'fwavsim[rl]' ({exc})")

    if env not in ENV_IDS:
        fail(f"--env {env!r}: one of {sorted(ENV_IDS)}")
    env_config = None if config is None else load_env_config(config)
    if fidelity is not None:
        if resume:
            fail("--resume goes on with the run's own env config: drop --fidelity")
        with bad_input():
            env_config = load_env_config(env_config, {"fidelity": fidelity.value})
    from fwavsim.studies.control.rl import train_ppo

    # The command as it reproduces this run (its options spelled out, defaults included).
    command = (
        f"fwavsim train ppo --env {env} --timesteps {timesteps} --out {out} --seed {seed} "
        f"--envs {envs} --threads {threads} --checkpoint-every {checkpoint_every}"
        + (f" --config {config}" if config is not None else "")
        + (f" --fidelity {fidelity.value}" if fidelity is not None else "")
        + (" --resume" if resume else "")
    )
    with Progress(console=console, transient=False) as bar:
        task = bar.add_task("PPO", total=timesteps)
        with bad_input():
            info = train_ppo(
                env,
                timesteps,
                out,
                seed=seed,
                n_envs=envs or None,
                threads=threads or None,
                config=env_config,
                resume=resume,
                checkpoint_every=checkpoint_every,
                command=command,
                progress=lambda done, total: bar.update(task, completed=done),
            )
    console.print(
        f"{info['env_steps']:,} env-steps in {info['wall_s']:.0f} s; wrote "
        f"{escape(str(out))}/model.zip, policy.npz, curve.csv, curve.png, train.json"
    )
