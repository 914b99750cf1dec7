"""fwavsim: a simulation platform for flapping-wing aerial vehicles on MuJoCo."""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("fwavsim")
except PackageNotFoundError:  # running from a source tree without installation
    __version__ = "0.0.0+local"
