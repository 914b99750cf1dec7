"""What the trained studies (segmentation, detection) share: their settings, the checks and
splits they start from, the epoch loop that trains a model from its seed, the inference
timing of a trained model, and the run over the models with the files it writes.

Training (:func:`train_epochs`): AdamW with a cosine schedule over every update, the
order of the samples and their augmentation drawn from ``numpy.random.default_rng(seed)``
(the initial weights from ``torch.manual_seed(seed)``, set by the study before it builds
the model), a validation score after every epoch and the checkpoint of the best one kept
(the last one without a validation split).
"""

from __future__ import annotations

import copy
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from fwavsim.studies.perception.data import read_splits
from fwavsim.studies.runner import (
    learning_curves,
    machine_info,
    median_ms,
    train_models,
    write_file,
    write_text,
)


@dataclass(frozen=True)
class TrainSettings:
    """A trained study's settings (its subclass adds its own): epochs, batch size, AdamW
    learning rate, seed, torch device and CPU threads (0: torch's default)."""

    epochs: int = 20
    batch_size: int = 8
    lr: float = 1e-3
    seed: int = 0
    device: str = "cpu"
    threads: int = 0


def study_splits(
    data_dir: Path, models: Sequence[str], known: Sequence[str], s: TrainSettings, note: str = ""
) -> dict[str, dict]:
    """The splits (splits.json's entries) of the perception dataset ``data_dir``, once
    ``models`` are among ``known`` (a ValueError names the others, then ``note``) and there
    is a train split; sets torch's CPU threads to ``s.threads`` where given."""
    import torch

    unknown = [m for m in models if m not in known]
    if unknown:
        raise ValueError(f"unknown model(s) {unknown}: choose from {', '.join(known)}{note}")
    splits = read_splits(data_dir)["splits"]
    if "train" not in splits:
        raise ValueError(f"{data_dir}: no train split")
    if s.threads:
        torch.set_num_threads(s.threads)
    return splits


def train_epochs(
    name: str,
    model,
    s: TrainSettings,
    samples: int,
    batch_losses: Callable[[np.random.Generator], Iterator],
    *,
    weight_decay: float,
    clip_norm: float | None = None,
    validate: Callable[[], float | None] | None = None,
    val_key: str = "",
    val_note: Callable[[dict], str] = lambda row: "",
    progress: Callable[[str], None] | None = None,
) -> dict:
    """Train ``model`` (``name`` in progress lines) for ``s.epochs`` over ``samples``
    training samples: ``batch_losses(rng)`` yields each batch's loss (a tensor) of an
    epoch, in the order and augmentation it draws from ``rng``; the gradient norm is
    clipped to ``clip_norm`` where given. After each epoch ``validate()`` (where given) is
    the score ``val_key`` of its curve row, the best one's weights are kept (a tie: the
    later epoch) and loaded at the end; ``val_note(row)`` ends the epoch's progress line.
    Returns the record: ``curve`` (epoch, train_loss, wall_s [s], the score), ``train_s``
    [s] and ``best_epoch``."""
    import torch

    opt = torch.optim.AdamW(model.parameters(), lr=s.lr, weight_decay=weight_decay)
    steps = s.epochs * -(-samples // s.batch_size)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, max(steps, 1))
    rng = np.random.default_rng(s.seed)
    curve, best, best_state, best_epoch = [], -1.0, None, 0
    start = time.perf_counter()
    for epoch in range(s.epochs):
        model.train()
        losses = []
        for loss in batch_losses(rng):
            opt.zero_grad()
            loss.backward()
            if clip_norm is not None:
                torch.nn.utils.clip_grad_norm_(model.parameters(), clip_norm)
            opt.step()
            sched.step()
            losses.append(loss.item())
        row = {
            "epoch": epoch + 1,
            "train_loss": float(np.mean(losses)),
            "wall_s": time.perf_counter() - start,
        }
        if validate is not None:
            row[val_key] = validate()
        curve.append(row)
        score = row.get(val_key) or 0.0
        if validate is None or score >= best:  # a tie: the later, more trained epoch
            best, best_state, best_epoch = score, copy.deepcopy(model.state_dict()), epoch + 1
        if progress is not None:
            progress(
                f"{name}: epoch {epoch + 1}/{s.epochs} loss {row['train_loss']:.3f}"
                + (val_note(row) if validate is not None else "")
            )
    train_s = time.perf_counter() - start
    if best_state is not None:
        model.load_state_dict(best_state)
    return {"curve": curve, "train_s": train_s, "best_epoch": best_epoch}


def inference_ms(
    model, call: Callable[[object, str], Callable[[], object]], runs: int, device: str
) -> dict[str, float]:
    """The inference time [ms] of ``call(model, device)()`` (one input through the model):
    ``infer_ms`` on the CPU whatever ``device`` trained the model (a copy moved there),
    and on another device ``device_ms`` there too; each the median of ``runs`` after two
    warm-up runs (:func:`~fwavsim.studies.runner.median_ms`)."""
    import torch

    cpu = torch.device(device).type == "cpu"
    on_cpu = model if cpu else copy.deepcopy(model).cpu()
    times = {"infer_ms": median_ms(call(on_cpu, "cpu"), runs, "cpu")}
    if not cpu:
        times["device_ms"] = median_ms(call(model, device), runs, device)
    return times


def run_trained(
    study: str,
    data_dir: Path,
    out_dir: Path,
    facts: dict,
    s: TrainSettings,
    models: Sequence[str],
    train: Callable[[str], tuple[dict, object]],
    table: Callable[[dict], str],
    curves: tuple[str, str, str],
    figure: tuple[str, Callable[[Path, object, str], None]] | None,
    *,
    resume: bool = False,
    progress: Callable[[str], None] | None = None,
) -> dict:
    """Train each of ``models`` (``train(name)`` -> record, model) into ``out_dir`` by
    :func:`~fwavsim.studies.runner.train_models`; results.json holds the study's name,
    ``data_dir``, its ``facts`` (data sizes), the settings, the models and the machine.
    After each model: ``table.md`` (``table(results)``) and ``learning_curves.png``
    (``curves``: the validation key, its axis label and the loss's); ``figure`` as
    train_models draws it. Returns results.json's content."""
    out_dir.mkdir(parents=True, exist_ok=True)
    results = {
        "study": study,
        "data": str(data_dir),
        **facts,
        "settings": asdict(s),
        "models": {},
        "machine": machine_info(s.device),
    }

    def write(results: dict) -> None:
        write_text(out_dir / "table.md", table(results))
        write_file(out_dir / "learning_curves.png", lambda p: learning_curves(p, results, *curves))

    train_models(out_dir, results, models, train, figure, write, resume=resume, progress=progress)
    return results
