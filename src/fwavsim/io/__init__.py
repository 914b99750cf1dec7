"""Record sinks and file formats. Nothing here imports the simulator."""

from fwavsim.io.sinks import EpisodeDirectorySink, MemorySink, Sink

__all__ = ["EpisodeDirectorySink", "MemorySink", "Sink"]
