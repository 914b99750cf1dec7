"""``fwavsim study``: the paper's experiments. Each study, and torch, is imported when its
command runs, after the options are checked."""

from __future__ import annotations

import dataclasses
import importlib.util
from collections.abc import Callable
from pathlib import Path
from typing import Annotated, TypeVar

import typer
from rich.markup import escape

from fwavsim.cli.common import (
    bad_input,
    console,
    err_console,
    fail,
    guarded,
    reported,
)
from fwavsim.cli.options import (
    AdamWRate,
    Epochs,
    KeepModels,
    PerceptionData,
    Processes,
    Seed,
    StudyDir,
    TimingRuns,
    TorchDevice,
    TorchThreads,
    finite,
)
from fwavsim.config.loader import load_episode, load_vehicle

T = TypeVar("T")  # a trained study's settings dataclass

study_app = typer.Typer(no_args_is_help=True, help="The paper's experiments as studies.")


def _names(text: str, option: str) -> list[str]:
    """The items of a comma-separated ``option``, stripped; one line and exit 2 for none,
    an empty item (``a,,b``) or an item given twice."""
    items = [m.strip() for m in text.split(",")]
    if not text.strip() or "" in items:
        fail(f"{option} {text!r}: comma-separated items expected, none of them empty")
    twice = sorted({m for m in items if items.count(m) > 1})
    if twice:
        fail(f"{option} {text!r}: {', '.join(twice)} given twice")
    return items


def _floats(text: str, option: str, low: float, high: float) -> list[float]:
    """The numbers of a comma-separated ``option``, each in [low, high] (as :func:`_names`
    for empty and repeated items); else one line and exit 2."""
    try:
        values = [float(v) for v in _names(text, option)]
    except ValueError:
        fail(f"{option} {text!r}: comma-separated numbers expected")
    if any(not low <= v <= high for v in values):
        fail(f"{option} {text!r}: each value must lie in [{low:g}, {high:g}]")
    if len(set(values)) < len(values):
        fail(f"{option} {text!r}: a value given twice")
    return values


@study_app.command("control")
def study_control(
    config: Annotated[
        str, typer.Argument(help="the episode (TOML file or preset): reference, vehicle, duration")
    ] = "control-figure-eight",
    controllers: Annotated[
        str,
        typer.Option(
            help="comma-separated controller types, l1-pid-gs, LABEL=config (CONFIG's own "
            "controller, custom included, as a row named LABEL) or LABEL=POLICY.npz (a ppo "
            "row flying that policy)"
        ),
    ] = "hover-pid,pid-gs,l1,l1-pid-gs,nmpc,ppo",
    winds: Annotated[
        str, typer.Option(help="comma-separated mean wind speeds \\[m/s], 0-20")
    ] = "0,3,5",
    seeds: Annotated[int, typer.Option(min=1, max=10000, help="runs per cell")] = 10,
    out: StudyDir = Path("runs/study-control"),
    workers: Processes = 1,
    backend: Annotated[str, typer.Option(help="pool | ray")] = "pool",
    resume: Annotated[bool, typer.Option(help="complete an interrupted study")] = False,
    vehicle: Annotated[
        str | None, typer.Option(help="fly this vehicle preset or TOML instead of CONFIG's")
    ] = None,
    controller_input: Annotated[
        str,
        typer.Option(
            help="true-state | imu-propagated | mocap-ekf (adds CONFIG's IMU and motion "
            "capture, or the defaults)"
        ),
    ] = "true-state",
) -> None:
    """The control benchmark: each controller tracks CONFIG's reference in each mean wind
    (from a random direction, with turbulence and a gust), SEEDS runs per cell; writes
    results.csv, table.json and table.md, and the figures under figures/ (docs/control.md).
    Exit codes: 0 done, 2 bad input, 3 locked, 4 output not writable, 130/143 interrupted
    (resume with --resume)."""
    from fwavsim.dataset import check_backend
    from fwavsim.studies.control.figures import control_figures
    from fwavsim.studies.control.study import control_cells, control_metrics, unflown_controller
    from fwavsim.studies.runner import run_study, table_markdown

    cfg = load_episode(config)  # a ConfigError is reported by main()
    base = cfg.model_dump(mode="json")
    if vehicle is not None:
        base["vehicle"] = load_vehicle(vehicle).model_dump(mode="json")
    base["controller_input"] = controller_input
    if controller_input != "true-state" and base["sensors"]["imu"] is None:
        base["sensors"]["imu"] = {}
    if controller_input == "mocap-ekf" and base["sensors"].get("mocap") is None:
        base["sensors"]["mocap"] = {}
    names = _names(controllers, "--controllers")
    wind_speeds = _floats(winds, "--winds", 0.0, 20.0)
    with bad_input():  # a ConfigError among them: an unknown controller type
        check_backend(backend, workers)
        cells = control_cells(base, names, wind_speeds)
    notice = unflown_controller(base, names)
    if notice is not None:
        err_console.print(notice, markup=False, highlight=False)
    with (
        guarded(out, "fwavsim study control"),
        reported(f"control study: {len(cells)} cells x {seeds} seeds") as status,
    ):

        def progress(entry: dict) -> None:
            status.update(f"control study: episode {entry['index']} {entry['status']}")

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
    console.print(
        table_markdown(
            result.table,
            ["controller", "wind_m_s"],
            ["rmse_m", "effort", "power_w", "success", "success_paper"],
        ),
        markup=False,
        highlight=False,
    )
    console.print(f"wrote {escape(str(out))}/results.csv, table.json, table.md")
    for path in control_figures(out):
        console.print(f"wrote {escape(str(path))}", soft_wrap=True)  # one line per path


@study_app.command("segmentation")
def study_segmentation(
    data: PerceptionData,
    out: StudyDir = Path("runs/study-segmentation"),
    models: Annotated[
        str, typer.Option(help="comma-separated: unet, deeplabv3plus, pspnet, segformer-b2")
    ] = "unet,deeplabv3plus,pspnet,segformer-b2",
    epochs: Epochs = 20,
    batch_size: Annotated[int, typer.Option(min=2, max=1024, help="2 at least (batch norm)")] = 8,
    lr: AdamWRate = 1e-3,
    seed: Seed = 0,
    device: TorchDevice = "cpu",
    threads: TorchThreads = 0,
    max_images: Annotated[
        int | None, typer.Option(min=1, help="images per split at most (default: all)")
    ] = None,
    timing_runs: TimingRuns = 20,
    class_weights: Annotated[
        str, typer.Option(help="the loss's class weights: inverse-sqrt, median-frequency, none")
    ] = "inverse-sqrt",
    resume: KeepModels = False,
) -> None:
    """Table I: train each segmentation model on DATA's train split (a head class per
    class with training pixels, a class-weighted loss), keep the best by validation mIoU,
    score it and the constant most-frequent-class baseline on test and test_shift
    (per-class IoU, mIoU, pixel accuracy, mAP), with parameters, GFLOPs and CPU ms per
    image; writes results.json, table.md, learning_curves.png and panel_<model>.png
    (docs/perception.md), results.json after every model and a checkpoint after every
    epoch (--resume keeps the models an interrupted run finished and continues the one it
    was training). Exit codes: 2 bad input, 3 locked, 4 output not writable."""
    names = _names(models, "--models")
    _need_perception("torch", *(["transformers"] if "segformer-b2" in names else []))
    from fwavsim.studies.perception.segmentation import (
        WEIGHTINGS,
        SegSettings,
        run_segmentation,
    )

    if class_weights not in WEIGHTINGS:
        fail(f"--class-weights {class_weights!r}: choose from {', '.join(WEIGHTINGS)}")

    settings = _train_settings(SegSettings, locals())
    _perception_study(
        "segmentation", run_segmentation, data, out, names, settings, resume, "panels"
    )


@study_app.command("detection")
def study_detection(
    data: PerceptionData,
    out: StudyDir = Path("runs/study-detection"),
    models: Annotated[
        str,
        typer.Option(
            help="comma-separated: cluster-fit (the no-learning baseline), pointpillars, "
            "second, centerpoint"
        ),
    ] = "cluster-fit,pointpillars,second,centerpoint",
    epochs: Epochs = 20,
    batch_size: Annotated[int, typer.Option(min=1, max=256)] = 4,
    lr: AdamWRate = 2e-3,
    seed: Seed = 0,
    device: TorchDevice = "cpu",
    threads: TorchThreads = 0,
    max_scans: Annotated[
        int | None, typer.Option(min=1, help="scans per split at most (default: all)")
    ] = None,
    scans_per_room: Annotated[
        int | None,
        typer.Option(min=1, help="scans per room (episode) at most, evenly spaced (default: all)"),
    ] = None,
    timing_runs: TimingRuns = 10,
    gt_paste: Annotated[
        int,
        typer.Option(
            min=0,
            max=1000,
            help="ground-truth copy-paste: fill each class up to this many objects per "
            "training scan (0: off)",
        ),
    ] = 10,
    resume: KeepModels = False,
) -> None:
    """Table II: export DATA's scans to KITTI object format, train each detector on the
    train split, keep the best by validation mean AP, score it and the no-learning
    cluster-and-fit baseline on test and test_shift (AP|R40 at 3-D IoU 0.5 for furniture,
    dynamic objects and obstacles and their mean; mean AP at BEV IoU 0.5 and 0.25 and by
    centre distance); writes results.json, table.md, learning_curves.png and bev_<model>.png
    (docs/perception.md), results.json after every model and a checkpoint after every
    epoch (--resume keeps the models an interrupted run finished and continues the one it
    was training). Exit codes: 2 bad input, 3 locked, 4 output not writable."""
    _need_perception("torch", "shapely")
    from fwavsim.studies.perception.detection import DetSettings, run_detection

    names = _names(models, "--models")
    settings = _train_settings(DetSettings, locals())
    _perception_study("detection", run_detection, data, out, names, settings, resume, "BEV figures")


@study_app.command("forces")
def study_forces(
    config: Annotated[
        str, typer.Argument(help="the episode (TOML file or preset): vehicle, controller, wind")
    ] = "forces",
    out: StudyDir = Path("runs/study-forces"),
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
    duration: Annotated[
        float, typer.Option(callback=finite, min=0.5, max=600.0, help="episode \\[s]")
    ] = 4.0,
    steps: Annotated[int, typer.Option(min=1, max=10_000_000, help="training updates")] = 20_000,
    batch_size: Annotated[int, typer.Option(min=2, max=65536, help="even")] = 256,
    lr: Annotated[
        float, typer.Option(callback=finite, min=1e-7, max=1.0, help="Adam learning rate")
    ] = 1e-4,
    seed: Seed = 0,
    threads: TorchThreads = 0,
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
    from fwavsim.studies.forces.study import MODELS, ForceData, ForceSettings, run_forces

    names = _names(models, "--models")
    unknown = [m for m in names if m not in MODELS]
    if unknown or not names:
        fail(f"--models {models!r}: choose from {', '.join(MODELS)}")
    if val_episodes >= train_episodes:
        fail(f"--val {val_episodes} must be below --train {train_episodes} (some must train)")
    if batch_size % 2:
        fail(f"--batch-size {batch_size}: must be even (pairs of successive samples)")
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
    with guarded(out, "fwavsim study forces"), reported("force study") as status:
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
    _print_table(out, "results.json, table.md and 4 figures")


@study_app.command("odometry")
def study_odometry(
    config: Annotated[
        str, typer.Argument(help="the episode (TOML file or preset): vehicle, sensors, scene")
    ] = "odometry",
    out: StudyDir = Path("runs/study-odometry"),
    scenes: Annotated[str, typer.Option(help="comma-separated: room, outdoor")] = "room,outdoor",
    motions: Annotated[str, typer.Option(help="comma-separated: low, high")] = "low,high",
    pipelines: Annotated[
        str, typer.Option(help="comma-separated: kiss-icp, genz-icp, rko-lio, vio")
    ] = "kiss-icp,genz-icp,rko-lio,vio",
    seeds: Annotated[int, typer.Option(min=1, max=1000, help="flights per cell")] = 3,
    duration: Annotated[
        float, typer.Option(callback=finite, min=2.0, max=600.0, help="flight \\[s]")
    ] = 20.0,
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
        names = tuple(_names(text, option))
        if any(n not in allowed for n in names):
            fail(f"{option} {text!r}: choose from {', '.join(allowed)}")
        picked[option] = names
    base = load_episode(config).model_dump(mode="json")  # a ConfigError is reported by main()
    if base["reference"]["type"] != "figure-eight":
        fail(f"{config}: reference.type must be figure-eight (the study sets its size and lap)")
    missing = [s for s in ("imu", "lidar", "camera") if base["sensors"].get(s) is None]
    if missing:
        fail(f"{config}: the study needs sensors.{', sensors.'.join(missing)}")
    settings = OdometrySettings(
        scenes=picked["--scenes"],
        motions=picked["--motions"],
        seeds=seeds,
        duration_s=duration,
        ablations=ablations,
        pipelines=picked["--pipelines"],
        workers=workers,
    )
    with guarded(out, "fwavsim study odometry"), reported("odometry study") as status:
        run_odometry(base, out, settings, resume=resume, progress=status.update)
    _print_table(out, "results.json, table.md and figures/")


def _perception_study(
    kind: str,
    run: Callable[..., dict],
    data: Path,
    out: Path,
    names: list[str],
    settings: object,
    resume: bool,
    figures: str,
) -> None:
    """``run`` (run_segmentation or run_detection) of the models ``names`` under a status
    line, then the study's table and what it wrote; ``figures``: its per-model figures."""
    with guarded(out, f"fwavsim study {kind}"), reported(f"{kind} study") as status:
        results = run(data, out, names, settings, progress=status.update, resume=resume)
    n = len(results["models"])
    _print_table(out, f"results.json, table.md, learning_curves.png and {n} {figures}")


def _train_settings(cls: type[T], options: dict[str, object]) -> T:
    """A trained study's settings ``cls`` (a :class:`TrainSettings` dataclass) from its
    command's ``options`` (``locals()``): each option is named as the field it sets, and
    a field without an option keeps its default; the device is checked."""
    names = {f.name for f in dataclasses.fields(cls)} & options.keys()
    values = {name: options[name] for name in names}
    values["device"] = _torch_device(values["device"])
    return cls(**values)


def _print_table(out: Path, files: str) -> None:
    """A study's closing lines: OUT/table.md as it is, then the ``files`` it wrote in OUT."""
    console.print(Path(out / "table.md").read_text(), markup=False, highlight=False)
    console.print(f"wrote {escape(str(out))}/{files}")


def _need_extra(extra: str, who: str, *modules: str) -> None:
    """A one-line error where optional extra ``extra`` (its ``modules``) is missing."""
    missing = [m for m in modules if importlib.util.find_spec(m) is None]
    if missing:
        fail(f"{who} need {', '.join(missing)}: pip install 'fwavsim[{extra}]' (make installs it)")


def _need_perception(*modules: str) -> None:
    """A one-line error where the perception extra is missing."""
    _need_extra("perception", "the perception studies", *modules)


def _torch_device(device: str) -> str:
    """``device`` if torch has it, else a clear error."""
    import torch

    try:
        dev = torch.device(device)
    except RuntimeError as exc:
        fail(f"--device {device!r}: {exc}")
    if dev.type == "cuda" and not torch.cuda.is_available():
        fail(f"--device {device!r}: this torch has no CUDA device (use cpu)")
    return device
