"""Record sinks and file formats. Nothing here imports the simulator."""

from fwavsim.io.reader import Dataset, Episode, EpisodeError, open_dataset, open_episode
from fwavsim.io.sinks import EpisodeDirectorySink, MemorySink, Sink

__all__ = [
    "Dataset",
    "Episode",
    "EpisodeDirectorySink",
    "EpisodeError",
    "MemorySink",
    "Sink",
    "open_dataset",
    "open_episode",
]
