"""What the trained studies (segmentation, detection) share: their settings, the checks and
splits they start from, the epoch loop that trains a model from its seed, the inference
timing of a trained model, and the run over the models with the files it writes.

Training (:func:`train_epochs`): AdamW with a cosine schedule over every update, the
order of the samples and their augmentation drawn from ``numpy.random.default_rng(seed)``
(the initial weights from ``torch.manual_seed(seed)``, set by the study before it builds
the model), a validation score after every epoch and the weights of the best one kept
(the last one without a validation split).

Per-epoch checkpoints: given ``checkpoint`` (a path, :func:`checkpoint_path`),
:func:`train_epochs` writes after every epoch but the last (whose weights go into the
record at once), atomically, everything the rest of the training depends on: the model's
weights and buffers, the optimiser's and the scheduler's states, the numpy and torch
random states, the epoch, the best score, its epoch and weights, the learning curve and
the training time so far. A later call with the same path continues after that epoch,
as if never cut off: on the CPU the same curve, weights and scores as an uninterrupted
run. :func:`run_trained` starts a study without ``--resume`` by removing
``OUT/checkpoints/``, and removes a model's checkpoint once its
record is in results.json.
"""

from __future__ import annotations

import copy
import shutil
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from fwavsim import _json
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


CHECKPOINTS = "checkpoints"  # OUT/checkpoints/<model>.pt: the epoch checkpoints
CHECKPOINT_FORMAT = "fwavsim-train-checkpoint-1"


def checkpoint_path(out_dir: Path, name: str) -> Path:
    """Where a trained study in ``out_dir`` keeps model ``name``'s per-epoch checkpoint
    (:func:`train_epochs`' ``checkpoint``)."""
    return Path(out_dir) / CHECKPOINTS / f"{name}.pt"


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
    checkpoint: Path | None = None,
) -> dict:
    """Train ``model`` (``name`` in progress lines) for ``s.epochs`` over ``samples``
    training samples: ``batch_losses(rng)`` yields each batch's loss (a tensor) of an
    epoch, in the order and augmentation it draws from ``rng``; the gradient norm is
    clipped to ``clip_norm`` where given. After each epoch ``validate()`` (where given) is
    the score ``val_key`` of its curve row, the best one's weights are kept (a tie: the
    later epoch) and loaded at the end; ``val_note(row)`` ends the epoch's progress line.
    ``checkpoint``: the file written after every epoch but the last, and continued from where it
    exists (the caller has built ``model`` as for a fresh start; ValueError if the file
    belongs to another model, sample count or settings). Returns the record: ``curve``
    (epoch, train_loss, wall_s [s] of training so far, the score), ``train_s`` [s] and
    ``best_epoch``."""
    import torch

    opt = torch.optim.AdamW(model.parameters(), lr=s.lr, weight_decay=weight_decay)
    steps = s.epochs * -(-samples // s.batch_size)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, max(steps, 1))
    rng = np.random.default_rng(s.seed)
    cuda = torch.device(s.device) if torch.device(s.device).type == "cuda" else None
    curve, best, best_state, best_epoch, first, earlier_s = [], -1.0, None, 0, 0, 0.0
    if checkpoint is not None and checkpoint.is_file():
        saved = _read_checkpoint(checkpoint, name, s, samples)
        model.load_state_dict(saved["model"])
        opt.load_state_dict(saved["optimizer"])
        sched.load_state_dict(saved["scheduler"])
        rng.bit_generator.state = saved["numpy_rng"]
        torch.set_rng_state(saved["torch_rng"])
        if cuda is not None and saved["cuda_rng"] is not None:
            torch.cuda.set_rng_state(saved["cuda_rng"], cuda)
        curve, best, best_epoch = saved["curve"], saved["best"], saved["best_epoch"]
        first, earlier_s = saved["epoch"], saved["train_s"]
        best_state = saved["best_state"]
        if best_state is None and best_epoch == first:  # the best is the saved weights
            best_state = copy.deepcopy(model.state_dict())
        if progress is not None:
            progress(f"{name}: resumed after epoch {first}/{s.epochs}")
    start = time.perf_counter() - earlier_s
    for epoch in range(first, s.epochs):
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
        if checkpoint is not None and epoch + 1 < s.epochs:  # the last: the record is next
            state = {
                "format": CHECKPOINT_FORMAT,
                "name": name,
                "samples": samples,
                "settings": asdict(s),
                "epoch": epoch + 1,
                "model": model.state_dict(),
                "optimizer": opt.state_dict(),
                "scheduler": sched.state_dict(),
                "numpy_rng": rng.bit_generator.state,
                "torch_rng": torch.get_rng_state(),
                "cuda_rng": None if cuda is None else torch.cuda.get_rng_state(cuda),
                "curve": curve,
                "best": best,
                "best_epoch": best_epoch,
                # The best weights, unless they are this epoch's (saved once, above).
                "best_state": None if best_epoch == epoch + 1 else best_state,
                "train_s": time.perf_counter() - start,
            }
            write_file(checkpoint, lambda p, state=state: torch.save(state, p))
        if progress is not None:
            progress(
                f"{name}: epoch {epoch + 1}/{s.epochs} loss {row['train_loss']:.3f}"
                + (val_note(row) if validate is not None else "")
            )
    train_s = time.perf_counter() - start
    if best_state is not None:
        model.load_state_dict(best_state)
    return {"curve": curve, "train_s": train_s, "best_epoch": best_epoch}


def _read_checkpoint(path: Path, name: str, s: TrainSettings, samples: int) -> dict:
    """The checkpoint ``path`` of model ``name`` trained with ``s`` on ``samples``
    samples; ValueError naming the file where it is unreadable or another run's."""
    import torch

    try:
        saved = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # a damaged file: torch raises several kinds
        raise ValueError(f"{path}: not a readable checkpoint ({exc}); remove it") from None
    if not isinstance(saved, dict) or saved.get("format") != CHECKPOINT_FORMAT:
        raise ValueError(f"{path}: not a {CHECKPOINT_FORMAT} checkpoint; remove it")
    theirs = (saved["name"], saved["samples"], saved["settings"])
    if theirs != (name, samples, asdict(s)):
        raise ValueError(
            f"{path}: the checkpoint of another run (model {saved['name']!r}, "
            f"{saved['samples']} samples, settings {saved['settings']}); remove it"
        )
    return saved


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
    train_models draws it. Without ``resume``, ``OUT/checkpoints/`` is removed and
    results.json written before the first model, so that a run cut off in its first
    model can be resumed too; a model's checkpoint (``train`` passes
    :func:`checkpoint_path` to :func:`train_epochs`) is removed once its record is in
    results.json. Returns results.json's content."""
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

    checkpoints = out_dir / CHECKPOINTS
    if not resume:  # a fresh start: an earlier run's results and checkpoints are not this one's
        shutil.rmtree(checkpoints, ignore_errors=True)
        # So that --resume finds this run's data and settings even if the first model is cut off.
        write_text(out_dir / "results.json", _json.dumps({**results, "complete": False}, indent=1))

    def written(results: dict) -> None:
        write(results)
        for name in results["models"]:  # in results.json now: its checkpoint is done with
            checkpoint_path(out_dir, name).unlink(missing_ok=True)

    train_models(out_dir, results, models, train, figure, written, resume=resume, progress=progress)
    return results
