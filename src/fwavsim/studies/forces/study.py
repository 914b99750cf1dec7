"""The force-learning study (the seed paper's section IV-C): ``fwavsim study forces``.

The data (:mod:`fwavsim.studies.forces.data`) are our own blade-element model's forces in
simulated flight, so the study measures how learnable they are and what a surrogate
trades for its cost, not how well anything predicts a real wing.

Models, each trained on the ``dense`` and on the ``50hz`` samples of the training split:

* ``pinn``: the paper's network. Three fully connected layers of 64 with Swish (SiLU),
  then a physics-informed output layer: each wing's lift is ``E tanh(z_L)`` and its drag
  ``E sigmoid(z_D)``, with ``E`` the wing's force envelope at that sample
  (:func:`fwavsim.studies.forces.data.envelope`), so ``|L| <= E`` and ``0 <= D <= E``.
  Loss: MSE + 0.1 x constraint violation (:func:`constraint_penalty`: the mean squared
  excess of each wing's ``|(L, D)|`` over ``E``, which the layer alone does not prevent)
  + 0.01 x temporal smoothness (:func:`smoothness_penalty`: the mean squared change of
  the prediction between a sample and its successor in the same episode; each batch is
  128 such pairs).
* ``mlp``: the same network with a linear output layer and the MSE alone.
* ``quasi-steady``: :class:`fwavsim.studies.forces.data.QuasiSteady`, least squares.
* ``residual``: the ``mlp`` on the inputs and the formula's prediction, trained on the
  formula's error; it predicts formula + network.

Training: Adam, learning rate 1e-4, batch 256 (the paper's), ``steps`` updates, inputs
standardised with the training split's statistics; the weights of the best validation MSE
(checked ``evaluations`` times) are kept. Scores per test split and target: R^2 and RMSE
over the weight (:func:`fwavsim.studies.forces.data.r2_rmse`), on the ``dense`` test
samples whatever the training rate. Cost: microseconds per prediction on the CPU (batch 1
through torch and through NumPy, and per sample in a batch of 4096) against one
evaluation of our blade-element kernel for both wings (:func:`kernel_cost_us`: compiled,
as the simulator runs it, and called from Python).
"""

from __future__ import annotations

import copy
import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from fwavsim import _json
from fwavsim.studies.forces.data import (
    INPUTS,
    PAPER_RATE_HZ,
    TARGETS,
    TEST_SETS,
    ForceSet,
    QuasiSteady,
    WingGeometry,
    aliasing,
    envelope,
    outside_envelope,
    r2_rmse,
)
from fwavsim.studies.runner import (
    changed_keys,
    machine_info,
    markdown_rows,
    median_ms,
    write_file,
    write_text,
)

MODELS = ("pinn", "mlp", "quasi-steady", "residual")
LABELS = {
    "pinn": "PINN (paper)",
    "mlp": "MLP, no physics terms",
    "quasi-steady": "quasi-steady formula, fitted",
    "residual": "formula + residual MLP",
}
CONSTRAINT_WEIGHT = 0.1
SMOOTHNESS_WEIGHT = 0.01


@dataclass(frozen=True)
class ForceSettings:
    """Training settings: updates, batch size, learning rate, seed, CPU threads (0:
    torch's default), validation checks per training, and the timing runs."""

    steps: int = 20_000
    batch_size: int = 256
    lr: float = 1e-4
    seed: int = 0
    threads: int = 0
    evaluations: int = 40
    timing_runs: int = 2000


def constraint_penalty(prediction, env):
    """Mean over samples and wings of ``relu(|(L, D)| - E)^2`` (torch; ``prediction``
    (n, 4) in TARGETS order, ``env`` (n, 2)): zero inside the envelope."""
    import torch

    force = torch.stack(
        [
            torch.hypot(prediction[:, 0], prediction[:, 1]),
            torch.hypot(prediction[:, 2], prediction[:, 3]),
        ],
        1,
    )
    drag = torch.relu(-prediction[:, 1::2])  # a negative drag violates the envelope too
    return (torch.relu(force - env) ** 2 + drag**2).mean()


def smoothness_penalty(prediction, successor):
    """Mean squared change between each prediction and its successor's (torch): zero for
    a constant prediction."""
    return ((successor - prediction) ** 2).sum(1).mean()


def _network(inputs: int, physics: bool):
    import torch
    from torch import nn

    class ForceNet(nn.Module):
        """3 x 64 Swish; the envelope output layer where ``physics``."""

        def __init__(self):
            super().__init__()
            self.body = nn.Sequential(
                nn.Linear(inputs, 64),
                nn.SiLU(),
                nn.Linear(64, 64),
                nn.SiLU(),
                nn.Linear(64, 64),
                nn.SiLU(),
                nn.Linear(64, 4),
            )
            self.physics = physics

        def forward(self, x, env=None):
            z = self.body(x)
            if not self.physics:
                return z
            e = env.repeat_interleave(2, dim=1)
            lift = e[:, 0::2] * torch.tanh(z[:, 0::2])
            drag = e[:, 1::2] * torch.sigmoid(z[:, 1::2])
            return torch.stack([lift[:, 0], drag[:, 0], lift[:, 1], drag[:, 1]], 1)

    return ForceNet()


class Standardiser:
    """Input scaling by the training split's mean and standard deviation."""

    def __init__(self, x: np.ndarray):
        self.mean = x.mean(0)
        self.std = np.where(x.std(0) > 1e-12, x.std(0), 1.0)

    def __call__(self, x: np.ndarray) -> np.ndarray:
        return ((x - self.mean) / self.std).astype(np.float32)


@dataclass
class Surrogate:
    """A trained model and what it needs to predict from raw inputs (n, 19) -> (n, 4)
    over the weight."""

    name: str
    geometry: WingGeometry
    scale: Standardiser
    net: object | None = None  # torch module
    formula: QuasiSteady | None = None

    def _inputs(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        """The network's inputs, and the formula's prediction they include (residual)."""
        z = self.scale(x)
        if self.name != "residual":
            return z, None
        base = self.formula.predict(x)
        return np.hstack([z, base.astype(np.float32)]), base

    def features(self, x: np.ndarray) -> np.ndarray:
        """The network's inputs at ``x`` (n, 19): standardised (and the formula's, residual)."""
        return self._inputs(x)[0]

    def predict(self, x: np.ndarray) -> np.ndarray:
        """The (n, 4) lift and drag of both wings over the weight at raw inputs ``x`` (n, 19)."""
        import torch

        if self.net is None:
            return self.formula.predict(x)
        z, base = self._inputs(x)
        env = envelope(x, self.geometry).astype(np.float32) if self.name == "pinn" else None
        with torch.inference_mode():
            out = self.net(torch.from_numpy(z), None if env is None else torch.from_numpy(env))
            out = out.numpy().astype(np.float64)
        return out if base is None else out + base


def train(
    name: str,
    data: ForceSet,
    val: ForceSet,
    geometry: WingGeometry,
    formula: QuasiSteady,
    settings: ForceSettings,
    progress: Callable[[str], None] | None = None,
) -> tuple[Surrogate, list[dict]]:
    """Train model ``name`` (pinn, mlp or residual) on ``data``; the surrogate of the best
    validation MSE and its learning curve (``step``, ``train_loss``, ``val_rmse``)."""
    import torch

    torch.manual_seed(settings.seed)
    rng = np.random.default_rng(settings.seed)
    scale = Standardiser(data.x)
    model = Surrogate(name, geometry, scale, formula=formula)
    physics = name == "pinn"
    model.net = _network(len(INPUTS) + (4 if name == "residual" else 0), physics)
    opt = torch.optim.Adam(model.net.parameters(), lr=settings.lr)
    x = torch.from_numpy(model.features(data.x))
    target = data.y - (formula.predict(data.x) if name == "residual" else 0.0)
    y = torch.from_numpy(target.astype(np.float32))
    env = torch.from_numpy(envelope(data.x, geometry).astype(np.float32))
    anchors = np.flatnonzero(data.next >= 0)
    successor = data.next
    pairs = settings.batch_size // 2
    every = max(1, settings.steps // settings.evaluations)
    best, best_state, curve, losses = math.inf, None, [], []
    for step in range(1, settings.steps + 1):
        a = anchors[rng.integers(0, len(anchors), pairs)]
        idx = torch.from_numpy(np.concatenate([a, successor[a]]))
        out = model.net(x[idx], env[idx])
        loss = torch.mean((out - y[idx]) ** 2)
        if physics:
            loss = (
                loss
                + CONSTRAINT_WEIGHT * constraint_penalty(out, env[idx])
                + SMOOTHNESS_WEIGHT * smoothness_penalty(out[:pairs], out[pairs:])
            )
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
        if step % every == 0 or step == settings.steps:
            model.net.eval()
            rmse = float(np.sqrt(np.mean((model.predict(val.x) - val.y) ** 2)))
            model.net.train()
            curve.append({"step": step, "train_loss": float(np.mean(losses)), "val_rmse": rmse})
            losses = []
            if rmse < best:
                best, best_state = rmse, copy.deepcopy(model.net.state_dict())
            if progress:
                progress(f"{name}: step {step}/{settings.steps}, val RMSE {rmse:.4f} W")
    model.net.load_state_dict(best_state)
    model.net.eval()
    return model, curve


def _median_us(call: Callable[[], object], runs: int) -> float:
    return 1e3 * median_ms(call, runs, "cpu")


def _numpy_mlp(net) -> Callable[[np.ndarray], np.ndarray]:
    """The network's linear layers as a NumPy forward pass (SiLU between them)."""
    layers = [
        (m.weight.detach().numpy().astype(np.float64), m.bias.detach().numpy().astype(np.float64))
        for m in net.body
        if hasattr(m, "weight")
    ]

    def forward(z: np.ndarray) -> np.ndarray:
        for k, (w, b) in enumerate(layers):
            z = z @ w.T + b
            if k < len(layers) - 1:
                z = z / (1.0 + np.exp(-z))
        return z

    return forward


def surrogate_cost_us(model: Surrogate, x: np.ndarray, runs: int) -> dict:
    """Microseconds per prediction of ``model`` from raw inputs: batch 1 through torch
    (``torch_batch1_us``), per sample of a batch of 4096 (``torch_per_sample_us``), and
    the bare network in NumPy at batch 1 (``numpy_net_batch1_us``)."""
    one, many = x[:1], x[np.arange(4096) % len(x)]
    cost = {
        "torch_batch1_us": _median_us(lambda: model.predict(one), runs),
        "torch_per_sample_us": _median_us(lambda: model.predict(many), max(3, runs // 200))
        / len(many),
    }
    if model.net is not None:
        forward, z = _numpy_mlp(model.net), model.features(one).astype(np.float64)
        cost["numpy_net_batch1_us"] = _median_us(lambda: forward(z), runs)
        cost["params"] = sum(p.numel() for p in model.net.parameters())
    return cost


def kernel_cost_us(vehicle_cfg, runs: int) -> dict:
    """Microseconds per evaluation of our blade-element kernel
    (:func:`fwavsim.aero.blade_element.wing_forces` with the vehicle's strips, rotational
    and added-mass terms) for both wings: ``compiled_us`` in a compiled loop, as the
    simulator calls it each step, and ``python_call_us`` called from Python (with the
    call's overhead, as a Python caller of the kernel pays it)."""
    from numba import njit

    from fwavsim.aero import blade_element as B
    from fwavsim.aero.isolated_wing import strip_kernel_args
    from fwavsim.aero.planform import wing_planform

    wing, aero = vehicle_cfg.wing, vehicle_cfg.aero
    planform = wing_planform(wing)
    args = strip_kernel_args(
        planform,
        aero.n_strips,
        np.eye(3),
        (0.0, 0.0, 120.0),
        (0.0, 0.0, 0.0),
        (1.0, 0.0, 0.0),
        aero.model,
        rotational=aero.rotational,
        added_mass=aero.added_mass_model if aero.added_mass else None,
        prev=np.zeros(B.history_size(aero.n_strips)),
        pitch_axis=wing.pitch_axis_chord_fraction,
        cp_fraction=vehicle_cfg.cp_chord_fraction,
        coefficients=(aero.cl_max, aero.cd_min, aero.cd_max),
    )

    @njit(cache=True)
    def evaluations(n, a):
        for _ in range(2 * n):  # both wings
            B.wing_forces(*a)

    def both_wings():
        B.wing_forces(*args)
        B.wing_forces(*args)

    n = 100 * runs
    evaluations(1, args)  # compile (or load from the cache)
    t = time.perf_counter()
    evaluations(n, args)
    return {
        "compiled_us": 1e6 * (time.perf_counter() - t) / n,
        "python_call_us": _median_us(both_wings, runs),
    }


@dataclass(frozen=True)
class ForceData:
    """Episodes per cell: ``train`` per training cell (the last ``val`` of them are the
    validation split), ``test`` per test cell; their duration [s] and the start-up
    skipped [s]."""

    train: int = 24
    val: int = 4
    test: int = 10
    duration_s: float = 4.0
    skip_s: float = 0.25


def episode_metrics(ep) -> dict:
    """A force-study episode's row of results.csv: its median wingbeat frequency [Hz],
    mean local air speed at the left wing [m/s] and samples."""
    from fwavsim.studies.forces.data import episode_samples

    s = episode_samples(ep, 0.0)
    return {
        "frequency_hz": float(np.median(s["x"][:, -1])),
        "air_speed_m_s": float(np.mean(np.linalg.norm(s["x"][:, 12:15], axis=1))),
        "samples": len(s["y"]),
    }


def generate_force_data(
    base: dict, out: Path, data: ForceData, *, workers: int = 1, resume: bool = False, progress=None
) -> dict[str, list]:
    """Fly the study's episodes into ``out/episodes/{train,test}`` (study cells, so they
    run in parallel, resume and are deterministic per seed); the complete episodes of
    each split as ``{split: [(cell, episode directory), ...]}`` and the runs' rows."""
    from fwavsim.io.reader import open_dataset
    from fwavsim.studies.forces.data import force_cells
    from fwavsim.studies.runner import run_study

    base = {**base, "duration_s": data.duration_s}
    cells = force_cells(base)
    splits: dict[str, list] = {"train": [], "val": [], "test_frequency": [], "test_wind": []}
    rows = []
    for group, count in (("train", data.train), ("test", data.test)):
        chosen = [
            (spec, cell) for spec, cell in cells if (spec.split == "train") == (group == "train")
        ]
        result = run_study(
            [c for _, c in chosen],
            out / "episodes" / group,
            seeds=count,
            metrics=episode_metrics,
            workers=workers,
            resume=resume,
            progress=progress,
        )
        rows += result.rows
        for spec, cell in chosen:
            dataset = open_dataset(out / "episodes" / group / "cells" / cell.slug)
            done = sorted(
                (e["index"], e["directory"])
                for e in dataset.manifest["episodes"]
                if e["status"] == "complete"
            )
            for index, directory in done:
                split = spec.split
                if split == "train" and index >= count - data.val:
                    split = "val"
                splits[split].append((spec.name, dataset.path / directory))
    return {"splits": splits, "rows": rows}


def run_forces(
    base: dict,
    out: str | Path,
    data: ForceData,
    settings: ForceSettings,
    *,
    models=MODELS,
    workers: int = 1,
    resume: bool = False,
    progress: Callable[[str], None] | None = None,
) -> dict:
    """The whole study into ``out`` (module docstring): episodes, samples at both rates,
    the aliasing analysis, every model trained at both rates and scored on the dense test
    splits, costs; ``results.json``, ``table.md`` and the figures. Returns the results.

    Each network's weights go to ``out/models/<model>@<rate>.pt`` and results.json is
    written after every model. ``resume``: the finished episodes are kept, and so are the
    networks an earlier run of the same data, settings and geometry trained (scored again
    from their saved weights); the rest are trained from the seed, as without resume."""
    import torch

    from fwavsim.config.schema import VehicleConfig
    from fwavsim.io.reader import Episode
    from fwavsim.studies.forces.data import build_set, episode_samples
    from fwavsim.studies.forces.figures import force_figures

    out = Path(out)
    say = progress or (lambda _: None)
    if settings.threads:
        torch.set_num_threads(settings.threads)
    started = time.perf_counter()
    flown = generate_force_data(
        base,
        out,
        data,
        workers=workers,
        resume=resume,
        progress=lambda e: say(f"episode {e['index']} {e['status']}"),
    )
    splits = flown["splits"]
    for name in ("train", "val", *TEST_SETS):
        if not splits[name]:
            raise ValueError(
                f"no complete episode in the {name} split (see {out / 'episodes'}/*/results.csv)"
            )
    first = Episode(splits["train"][0][1])
    vehicle = VehicleConfig.model_validate(first.meta["config"]["vehicle"])
    sim = first.meta["config"]["sim"]
    geometry = WingGeometry.of(vehicle, sim["air_density_kg_m3"], sim["gravity_m_s2"])
    rate_hz = float(first.meta["config"]["logging"]["state_rate_hz"])
    every = round(rate_hz / PAPER_RATE_HZ)
    samples = {
        name: [
            (f"{cell}/{path.name}", episode_samples(Episode(path), data.skip_s))
            for cell, path in splits[name]
        ]
        for name in splits
    }
    generation_s = time.perf_counter() - started
    sets = {
        rate: {name: build_set(samples[name], step) for name in splits}
        for rate, step in (("dense", 1), ("50hz", every))
    }
    results: dict = {
        "complete": False,
        "data": {
            "vehicle": vehicle.name,
            "weight_n": geometry.weight_n,
            "dense_rate_hz": rate_hz,
            "paper_rate_hz": rate_hz / every,
            "episodes": {k: len(v) for k, v in splits.items()},
            "samples": {rate: {k: len(v) for k, v in s.items()} for rate, s in sets.items()},
            "frequency_hz": {k: _range(v.x[:, -1]) for k, v in sets["dense"].items()},
            "air_speed_m_s": {
                k: _range(np.linalg.norm(v.x[:, 12:15], axis=1)) for k, v in sets["dense"].items()
            },
            "outside_envelope": {
                k: outside_envelope(v.y, envelope(v.x, geometry)) for k, v in sets["dense"].items()
            },
            "settings": asdict(data),
            "generation_s": generation_s,
        },
        "settings": asdict(settings),
        "machine": machine_info(),
        "geometry": asdict(geometry),
        "aliasing": aliasing(
            [s for _, s in samples["test_frequency"] + samples["test_wind"]], every, rate_hz
        ),
        "kernel_us": kernel_cost_us(vehicle, settings.timing_runs),
        "models": {},
    }
    kept, earlier_s = _trained_before(out, results, say) if resume else ({}, 0.0)
    results["resumed"] = []
    trained: dict = {}
    for rate in ("dense", "50hz"):
        train_set, val_set = sets[rate]["train"], sets[rate]["val"]
        formula = QuasiSteady(geometry).fit(train_set.x, train_set.y)
        for name in models:
            key = f"{name}@{rate}"
            t0 = time.perf_counter()
            if name == "quasi-steady":
                model, curve = (
                    Surrogate(name, geometry, Standardiser(train_set.x), formula=formula),
                    [],
                )
            elif key in kept:
                model = _load_network(out, key, name, geometry, Standardiser(train_set.x), formula)
                results["resumed"].append(key)
                say(f"{key}: kept from the earlier run")
            else:
                model, curve = train(
                    name,
                    train_set,
                    val_set,
                    geometry,
                    formula,
                    settings,
                    lambda m, r=rate: say(f"{r} {m}"),
                )
                write_file(
                    out / "models" / f"{key}.pt",
                    lambda p, m=model: torch.save(m.net.state_dict(), p),
                )
            train_s = time.perf_counter() - t0
            # Scored from the model in hand, a kept one too (its weights as saved).
            scores = {
                t: r2_rmse(sets["dense"][t].y, model.predict(sets["dense"][t].x)) for t in TEST_SETS
            }
            val_score = r2_rmse(sets["dense"]["val"].y, model.predict(sets["dense"]["val"].x))
            if key in kept:  # its training: the earlier run's curve, time and cost
                record = {**kept[key], "scores": scores, "val": val_score}
            else:
                record = {
                    "model": name,
                    "label": LABELS[name],
                    "rate": rate,
                    "scores": scores,
                    "val": val_score,
                    "curve": curve,
                    "train_s": train_s,
                    "cost": surrogate_cost_us(
                        model, sets["dense"]["train"].x, settings.timing_runs
                    ),
                    **({"coefficients": formula.coefficients} if name == "quasi-steady" else {}),
                }
            results["models"][key] = record
            trained[key] = model
            results["wall_s"] = earlier_s + time.perf_counter() - started
            _write_results(out, results)
    results["complete"] = True
    results["wall_s"] = earlier_s + time.perf_counter() - started
    _write_results(out, results)
    force_figures(out, results, sets, trained, samples)
    return results


def _trained_before(
    out: Path, results: dict, say: Callable[[str], None]
) -> tuple[dict[str, dict], float]:
    """For --resume: the records of the networks an earlier run into ``out`` trained and
    saved (``models/<model>@<rate>.pt``), and its wall time [s]; none where that run had
    other data, settings or geometry (its flights are still reused, its models not)."""
    import json

    path = out / "results.json"
    try:
        earlier = json.loads(path.read_text())
    except (OSError, ValueError):
        return {}, 0.0

    def compared(r: dict) -> dict:  # the data less its flying time
        data = {k: v for k, v in (r.get("data") or {}).items() if k != "generation_s"}
        return {"settings": r.get("settings"), "geometry": r.get("geometry"), "data": data}

    changed = changed_keys(compared(earlier), compared(results))
    if changed:
        say(f"every model trained again: the earlier run had other {', '.join(changed)}")
        return {}, 0.0
    kept = {
        key: r
        for key, r in earlier.get("models", {}).items()
        if r.get("model") != "quasi-steady" and (out / "models" / f"{key}.pt").is_file()
    }
    return kept, float(earlier.get("wall_s", 0.0))


def _load_network(
    out: Path,
    key: str,
    name: str,
    geometry: WingGeometry,
    scale: Standardiser,
    formula: QuasiSteady,
) -> Surrogate:
    """The surrogate ``key`` (``<model>@<rate>``) from the weights an earlier run saved."""
    import torch

    net = _network(len(INPUTS) + (4 if name == "residual" else 0), name == "pinn")
    net.load_state_dict(torch.load(out / "models" / f"{key}.pt", weights_only=True))
    net.eval()
    return Surrogate(name, geometry, scale, net=net, formula=formula)


def _range(values: np.ndarray) -> list[float]:
    return [float(values.min()), float(values.max())] if len(values) else []


def _write_results(out: Path, results: dict) -> None:
    out.mkdir(parents=True, exist_ok=True)
    write_text(out / "results.json", _json.dumps(results, indent=1))
    write_text(out / "table.md", table_markdown(results))


def table_markdown(results: dict) -> str:
    """The results as Markdown: per model and training rate, the mean and per-target R^2
    and the mean RMSE (% of the weight) on each test split, and the cost per prediction."""
    head = ["model", "trained on"]
    for t in TEST_SETS:
        head += [f"{t} R² (mean)", *(f"{t} R² {n}" for n in TARGETS), f"{t} RMSE %W"]
    head += ["µs/prediction (batch 1)", "µs/sample (batch 4096)"]
    rows = []
    for r in results["models"].values():
        cells = [r["label"], r["rate"]]
        for t in TEST_SETS:
            s = r["scores"][t]
            cells += [
                f"{s['mean']['r2']:.3f}",
                *(f"{s[n]['r2']:.3f}" for n in TARGETS),
                f"{100 * s['mean']['rmse']:.1f}",
            ]
        cells += [f"{r['cost']['torch_batch1_us']:.1f}", f"{r['cost']['torch_per_sample_us']:.3f}"]
        rows.append(cells)
    lines = markdown_rows(head, rows)
    a = results.get("aliasing") or {}
    k = results["kernel_us"]
    notes = [
        f"\nBlade-element kernel, both wings: {k['compiled_us']:.2f} µs per evaluation "
        f"in compiled code, {k['python_call_us']:.1f} µs called from Python."
    ]
    if a:
        notes.append(
            f"At {a['coarse_rate_hz']:g} Hz, {100 * a['power_above_nyquist']:.0f} % of the "
            f"signed lift's variance lies above the {a['nyquist_hz']:g} Hz Nyquist frequency; "
            f"linear interpolation of those samples misses the dense signal by "
            f"{100 * a['reconstruction_rmse']:.0f} % of the weight RMS (the signal's RMS: "
            f"{100 * a['signal_rms']:.0f} %), and the lift's dominant frequency (mean "
            f"{a['dominant_hz']:.1f} Hz) appears at {a['apparent_hz']:.1f} Hz ("
            f"{a['apparent_error_hz']:.1f} Hz off on average)."
        )
    return "\n".join(lines) + "\n" + "\n".join(notes) + "\n"
