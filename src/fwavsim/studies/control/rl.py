"""PPO training on the threaded vector env (``fwavsim train ppo``, docs/rl.md).

stable-baselines3's PPO on :func:`fwavsim.envs.vector.make_vector` (through its VecEnv
adapter), observations normalised by ``VecNormalize``. ``OUT`` receives, each written
atomically:

- ``model.zip`` and ``vecnormalize.pkl``: the checkpoint, rewritten every
  ``checkpoint_every`` env-steps and at the end; ``--resume`` continues from it to the
  total budget;
- ``policy.npz``: the policy for ``controller.type = "ppo"`` (numpy, no torch);
- ``curve.csv`` / ``curve.png``: the learning curve, one row per rollout (env-steps,
  wall seconds, episodes, mean return and length of the last 100 episodes);
- ``train.json``: the command, seed, revision, budget, env config, hyperparameters,
  env-steps done and wall time.
"""

from __future__ import annotations

import csv
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from fwavsim.config.schema import FlightEnvConfig
from fwavsim.control.ppo import MlpPolicy
from fwavsim.io.outlock import locked_output
from fwavsim.io.png import PNG_METADATA
from fwavsim.studies.runner import write_file

# PPO's settings (stable-baselines3 names). A small MLP (64-64 tanh): it flies in an
# episode at a few microseconds per action with numpy. log_std_init -1.5 (an action noise
# of 0.22): the default 0 makes a residual's exploration as large as its authority. A
# cautious update (lr 1e-4, clip 0.1, a KL stop): with lr 3e-4, clip 0.2 and 256-step
# rollouts our first residual run peaked at 97k env-steps and then fell (docs/rl.md).
HYPERPARAMETERS = {
    "n_steps": 512,
    "batch_size": 512,
    "n_epochs": 4,
    "learning_rate": 1e-4,
    "gamma": 0.99,
    "gae_lambda": 0.95,
    "clip_range": 0.1,
    "target_kl": 0.02,
    "ent_coef": 0.0,
    "net_arch": [64, 64],
    "log_std_init": -1.5,
}
# On the batched averaged env (fwavsim.envs.batched: hundreds of vehicles a call) the
# rollouts are large: 256 vehicles x 64 steps = 16k samples a rollout, four minibatches,
# five epochs, the usual learning rate and clip of many-env PPO (as in rsl-rl's
# locomotion and drone setups); the action noise starts at 0.37.
BATCHED_HYPERPARAMETERS = {
    "n_steps": 64,
    "batch_size": 4096,
    "n_epochs": 5,
    "learning_rate": 3e-4,
    "gamma": 0.99,
    "gae_lambda": 0.95,
    "clip_range": 0.2,
    "target_kl": 0.03,
    "ent_coef": 0.0,
    "net_arch": [64, 64],
    "log_std_init": -1.0,
}
BATCHED_ENVS = 256  # the batched env's default number of vehicles
CURVE_COLUMNS = ["env_steps", "wall_s", "episodes", "return_mean", "length_mean"]


def revision() -> str:
    """The git revision of the source tree (with ``-dirty``), else the package version."""
    import fwavsim

    here = Path(__file__).resolve().parent
    try:
        out = subprocess.run(
            ["git", "describe", "--always", "--dirty", "--abbrev=12"],
            cwd=here,
            capture_output=True,
            text=True,
            timeout=10,
        )
        if out.returncode == 0 and out.stdout.strip():
            return out.stdout.strip()
    except OSError:
        pass
    return f"fwavsim {fwavsim.__version__}"


def export_policy(model, vecnormalize, meta: dict) -> MlpPolicy:
    """The numpy :class:`~fwavsim.control.ppo.MlpPolicy` of an SB3 PPO ``model`` (its
    deterministic action) and its ``VecNormalize`` statistics."""
    import torch

    layers = [m for m in model.policy.mlp_extractor.policy_net if isinstance(m, torch.nn.Linear)]
    layers.append(model.policy.action_net)
    weights = [
        (
            layer.weight.detach().numpy().astype(float).copy(),
            layer.bias.detach().numpy().astype(float).copy(),
        )
        for layer in layers
    ]
    rms = vecnormalize.obs_rms
    meta = {**meta, "epsilon": float(vecnormalize.epsilon)}
    return MlpPolicy(
        weights,
        np.asarray(rms.mean, float),
        np.asarray(rms.var, float),
        float(vecnormalize.clip_obs),
        float(vecnormalize.epsilon),
        meta,
    )


def draw_curve(curve_csv: Path, png: Path, title: str = "") -> None:
    """The learning curve PNG: mean episode return and mean episode length [env-steps]
    against env-steps, titled ``title`` (the env id)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    with open(curve_csv) as f:
        rows = [r for r in csv.DictReader(f) if r["return_mean"] not in ("", "nan")]
    fig, (ax, ax_len) = plt.subplots(2, 1, figsize=(6, 5), dpi=100, sharex=True)
    if rows:
        steps = [int(r["env_steps"]) for r in rows]
        ax.plot(steps, [float(r["return_mean"]) for r in rows])
        ax_len.plot(steps, [float(r["length_mean"]) for r in rows])
    ax.set_ylabel("mean episode return (last 100)")
    ax_len.set_ylabel("mean episode length")
    ax_len.set_xlabel("env-steps")
    for a in (ax, ax_len):
        a.grid(alpha=0.3)
    if title:
        ax.set_title(title)
    fig.tight_layout()
    write_file(png, lambda p: fig.savefig(p, format="png", metadata=PNG_METADATA))
    plt.close(fig)


def _previous_run(state_path: Path) -> dict:
    """The train.json a resumed run goes on from; ValueError where it is not one."""
    try:
        previous = json.loads(state_path.read_text())
    except (OSError, ValueError) as exc:
        raise ValueError(f"--resume: {state_path} cannot be read: {exc}") from None
    needed = ("env_id", "env_config", "seed", "n_envs")
    if not isinstance(previous, dict) or any(k not in previous for k in needed):
        raise ValueError(f"--resume: {state_path} is not a training's record ({', '.join(needed)})")
    return previous


def train_ppo(
    env_id: str | None,
    timesteps: int,
    out: Path,
    *,
    seed: int | None = None,
    n_envs: int | None = None,
    threads: int | None = None,
    config: FlightEnvConfig | None = None,
    resume: bool = False,
    checkpoint_every: int = 20_000,
    command: str = "",
    progress=None,
) -> dict:
    """Train (or resume) PPO to ``timesteps`` env-steps in total; returns train.json's
    content. ``progress(done, total)`` is called after every rollout. A policy on
    the averaged model (alone or a residual on pid-gs) trains on the batched env (``n_envs`` default
    :data:`BATCHED_ENVS`, :data:`BATCHED_HYPERPARAMETERS`), anything else on the
    threaded vector env (default 4 envs, :data:`HYPERPARAMETERS`). ``env_id`` None:
    ``fwavsim/FigureEight-v0``, or on ``resume`` the run's own; ``seed`` None: 0.

    ``resume`` goes on with the run's env, env config, seed and env count: giving another
    raises ValueError, as does another process training into ``out`` (its lock,
    :class:`~fwavsim.io.outlock.OutputLockedError`)."""
    out = Path(out)
    with locked_output(out, "fwavsim train ppo"):
        import torch
        from stable_baselines3 import PPO
        from stable_baselines3.common.callbacks import BaseCallback
        from stable_baselines3.common.logger import Logger
        from stable_baselines3.common.vec_env import VecMonitor, VecNormalize

        from fwavsim.envs.vector import make_vector, sb3_vec_env

        torch.set_num_threads(1)  # the env threads use the cores; one is enough for a 64-64 MLP
        model_path, norm_path = out / "model.zip", out / "vecnormalize.pkl"
        state_path = out / "train.json"
        if resume and not (model_path.is_file() and norm_path.is_file() and state_path.is_file()):
            raise ValueError(f"--resume: no checkpoint in {out} (model.zip, vecnormalize.pkl)")
        if not resume and model_path.exists():
            raise ValueError(f"{out} has a model already: --resume, or another --out")
        previous = _previous_run(state_path) if resume else {}
        if resume:
            if config is not None:
                raise ValueError("--resume goes on with the run's own env config: drop --config")
            for option, given, own in (
                ("--env", env_id, previous["env_id"]),
                ("--seed", seed, previous["seed"]),
                ("--envs", n_envs, previous["n_envs"]),
            ):
                if given is not None and given != own:
                    raise ValueError(
                        f"--resume: {out} trains with {option} {own}, not {given} (drop {option})"
                    )
            env_id = previous["env_id"]
            config = FlightEnvConfig.model_validate(previous["env_config"])
            seed, n_envs = previous["seed"], previous["n_envs"]
        env_id = env_id or "fwavsim/FigureEight-v0"
        seed = 0 if seed is None else seed
        config = config or FlightEnvConfig()
        env_kwargs = config.model_dump(mode="json")
        env_kwargs.pop("task")
        batched = config.fidelity == "averaged"
        hyperparameters = BATCHED_HYPERPARAMETERS if batched else HYPERPARAMETERS
        if batched:
            from fwavsim.envs.batched import AveragedVectorEnv, sb3_batched

            n_envs = n_envs or BATCHED_ENVS
            venv = AveragedVectorEnv(env_id, n_envs, config=env_kwargs, threads=threads)
            vec = VecMonitor(sb3_batched(venv))
            env_config = venv.config
        else:
            n_envs = n_envs or 4
            venv = make_vector(
                env_id, n_envs, threads=threads, autoreset_mode="SameStep", config=env_kwargs
            )
            vec = VecMonitor(sb3_vec_env(venv))
            env_config = venv.envs[0].unwrapped.config
        if resume:
            vec = VecNormalize.load(str(norm_path), vec)
            model = PPO.load(str(model_path), env=vec, device="cpu")
            vec.seed(seed + int(model.num_timesteps))  # the resumed episodes, from the seed too
        else:
            vec.seed(seed)
            vec = VecNormalize(vec, norm_obs=True, norm_reward=True, gamma=hyperparameters["gamma"])
            hp = dict(hyperparameters)
            policy_kwargs = {"net_arch": hp.pop("net_arch"), "log_std_init": hp.pop("log_std_init")}
            model = PPO(
                "MlpPolicy",
                vec,
                seed=seed,
                device="cpu",
                policy_kwargs=policy_kwargs,
                verbose=0,
                **hp,
            )
        curve_csv = out / "curve.csv"
        kept = []
        if resume:  # rows past the checkpoint belong to steps the resumed run does again
            with open(curve_csv, newline="") as f:
                kept = list(csv.reader(f))[1:]
            kept = [r for r in kept if int(r[0]) <= model.num_timesteps]

        def write_curve(p):
            with open(p, "w", newline="") as f:
                csv.writer(f).writerows([CURVE_COLUMNS, *kept])

        write_file(curve_csv, write_curve)
        wall0 = float(previous.get("wall_s", 0.0))
        started = time.perf_counter()
        meta = {
            "env_id": env_id,
            "env_config": env_config.model_dump(mode="json"),
            "env": "batched averaged" if batched else "threaded vector",
            "seed": seed,
            "n_envs": n_envs,
            "threads": venv.threads,
            "timesteps": timesteps,
            "hyperparameters": hyperparameters,
            "command": previous.get("command") or command or " ".join(sys.argv),
            "revision": revision(),
            "cpu_count": os.cpu_count(),
            "episodes": int(previous.get("episodes", 0)),
        }
        if resume:  # the command that made the run stays; each resume is added
            meta["resumed"] = [*previous.get("resumed", []), command or " ".join(sys.argv)]

        def save() -> dict:
            done = int(model.num_timesteps)
            info = {**meta, "env_steps": done, "wall_s": wall0 + time.perf_counter() - started}
            write_file(model_path, lambda p: model.save(str(p)))
            write_file(norm_path, lambda p: vec.save(str(p)))
            export_policy(model, vec, info).save(out / "policy.npz")  # atomic itself
            write_file(state_path, lambda p: Path(p).write_text(json.dumps(info, indent=2) + "\n"))
            draw_curve(curve_csv, out / "curve.png", env_id)
            return info

        class Curve(BaseCallback):
            def __init__(self):
                super().__init__()
                self.last_checkpoint = model.num_timesteps
                self.episodes = int(previous.get("episodes", 0))

            def _on_step(self) -> bool:
                self.episodes += int(np.sum(self.locals["dones"]))
                return True

            def _on_rollout_start(self) -> None:
                # Here, after the update on the last rollout (SB3 trains after its rollout_end).
                if self.model.num_timesteps - self.last_checkpoint >= checkpoint_every:
                    save()
                    self.last_checkpoint = self.model.num_timesteps

            def _on_rollout_end(self) -> None:
                buf = list(self.model.ep_info_buffer)
                ret = float(np.mean([e["r"] for e in buf])) if buf else float("nan")
                length = float(np.mean([e["l"] for e in buf])) if buf else float("nan")
                with open(curve_csv, "a", newline="") as f:
                    csv.writer(f).writerow(
                        [
                            self.model.num_timesteps,
                            f"{wall0 + time.perf_counter() - started:.1f}",
                            self.episodes,
                            f"{ret:.4f}",
                            f"{length:.1f}",
                        ]
                    )
                meta["episodes"] = self.episodes
                if progress is not None:
                    progress(self.model.num_timesteps, timesteps)

        # SB3's default logger writes nothing here but makes an empty /tmp/SB3-<time> folder
        # per run; the curve and train.json are ours.
        model.set_logger(Logger(folder=None, output_formats=[]))
        remaining = timesteps - int(model.num_timesteps)
        if remaining > 0:
            model.learn(total_timesteps=remaining, callback=Curve(), reset_num_timesteps=not resume)
        info = save()
        vec.close()
        return info
