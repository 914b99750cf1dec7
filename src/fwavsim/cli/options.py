"""The options and arguments that several commands share, as ``Annotated`` types: each
command gives its own default."""

from pathlib import Path
from typing import Annotated

import typer

ConfigArg = Annotated[
    str | None, typer.Argument(help="episode TOML file or preset; default: the embedded one")
]
RunDir = Annotated[Path | None, typer.Option(help="output directory (default runs/<name>)")]
VehiclePreset = Annotated[str, typer.Option(help="vehicle preset")]
SceneEpisode = Annotated[int, typer.Option(min=0, max=2**32 - 1, help="episode index (its scene)")]
EpisodeDir = Annotated[Path, typer.Argument(help="an episode directory")]

# Datasets: fwavsim dataset generate and perception.
DatasetDir = Annotated[Path, typer.Option(help="dataset directory")]
ResumeDataset = Annotated[bool, typer.Option(help="complete an interrupted dataset")]
Processes = Annotated[int, typer.Option(min=0, help="processes (0: this one)")]

# The studies (fwavsim study ...).
StudyDir = Annotated[Path, typer.Option(help="study directory")]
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
AdamWRate = Annotated[float, typer.Option(min=1e-7, max=1.0, help="AdamW learning rate")]
TorchDevice = Annotated[str, typer.Option(help="torch device: cpu, cuda, cuda:1")]
TimingRuns = Annotated[int, typer.Option(min=1, max=10000)]
KeepModels = Annotated[
    bool, typer.Option(help="keep the models an interrupted run of the same study finished")
]
