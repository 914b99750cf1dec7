"""The options and arguments that several commands share, as ``Annotated`` types: each
command gives its own default."""

import math
from pathlib import Path
from typing import Annotated

import typer


def finite(value: float | None) -> float | None:
    """A number option's check: NaN and infinity are refused (a range lets NaN through,
    since every comparison with it is false: ``--lr nan`` trained a whole study)."""
    if value is not None and not math.isfinite(value):
        raise typer.BadParameter(f"{value}: a finite number is needed")
    return value


def out_path(text: str | Path) -> Path:
    """An output path as typed; an empty one is refused (it would mean the current
    folder: ``--out=`` wrote a whole study into it). A default comes as a Path."""
    if isinstance(text, Path):
        return text
    if not text.strip():
        raise typer.BadParameter("an empty path: name the output")
    return Path(text)


ConfigArg = Annotated[
    str | None, typer.Argument(help="episode TOML file or preset; default: the embedded one")
]
RunDir = Annotated[
    Path | None, typer.Option(parser=out_path, help="output directory (default runs/<name>)")
]
VehiclePreset = Annotated[str, typer.Option(help="vehicle preset")]
SceneEpisode = Annotated[int, typer.Option(min=0, max=2**32 - 1, help="episode index (its scene)")]
EpisodeDir = Annotated[Path, typer.Argument(help="an episode directory")]

# Datasets: fwavsim dataset generate and perception.
DatasetDir = Annotated[Path, typer.Option(parser=out_path, help="dataset directory")]
ResumeDataset = Annotated[bool, typer.Option(help="complete an interrupted dataset")]
Processes = Annotated[int, typer.Option(min=0, help="processes (0: this one)")]

# The studies (fwavsim study ...).
StudyDir = Annotated[Path, typer.Option(parser=out_path, help="study directory")]
# Every --seed on the command line: 0 to 2^31 - 1, what torch, SB3 and numpy's legacy
# seeding all take (a config file's seed may go to 2^63 - 1).
MAX_SEED = 2**31 - 1
Seed = Annotated[int, typer.Option(min=0, max=MAX_SEED, help="the seed, 0 to 2^31 - 1")]
OptionalSeed = Annotated[
    int | None, typer.Option(min=0, max=MAX_SEED, help="override the seed (0 to 2^31 - 1)")
]
TorchThreads = Annotated[int, typer.Option(min=0, help="CPU threads (0: torch's default)")]
# The perception studies: segmentation and detection.
PerceptionData = Annotated[
    Path, typer.Option(help="perception dataset (fwavsim dataset perception)")
]
Epochs = Annotated[int, typer.Option(min=1, max=10000)]
AdamWRate = Annotated[
    float, typer.Option(callback=finite, min=1e-7, max=1.0, help="AdamW learning rate")
]
TorchDevice = Annotated[str, typer.Option(help="torch device: cpu, cuda, cuda:1")]
TimingRuns = Annotated[int, typer.Option(min=1, max=10000)]
KeepModels = Annotated[
    bool, typer.Option(help="keep the models an interrupted run of the same study finished")
]
