"""fwavsim: a simulation platform for flapping-wing aerial vehicles on MuJoCo."""

import os
import sys
from importlib.metadata import PackageNotFoundError, version

from fwavsim._gl import default_backend

# Offscreen rendering (scene previews, cameras) without a display: the backend is set
# before anything imports mujoco, which binds PyOpenGL to MUJOCO_GL (fwavsim._gl).
if (_backend := default_backend()) is not None:
    os.environ["MUJOCO_GL"] = _backend
    if "OpenGL" not in sys.modules:  # an inherited PYOPENGL_PLATFORM would contradict it
        os.environ["PYOPENGL_PLATFORM"] = _backend

try:
    __version__ = version("fwavsim")
except PackageNotFoundError:  # running from a source tree without installation
    __version__ = "0.0.0+local"
