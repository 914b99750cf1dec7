"""fwavsim: a simulation platform for flapping-wing aerial vehicles on MuJoCo."""

import os
from importlib.metadata import PackageNotFoundError, version

# Offscreen rendering (scene previews, cameras) without a display: EGL unless the user
# chose another backend (set before anything imports mujoco's GL context).
os.environ.setdefault("MUJOCO_GL", "egl")

try:
    __version__ = version("fwavsim")
except PackageNotFoundError:  # running from a source tree without installation
    __version__ = "0.0.0+local"
