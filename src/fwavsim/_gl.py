"""The process's offscreen GL backend, decided before anything imports mujoco (whose
``import`` binds PyOpenGL to ``MUJOCO_GL``): ``FWAVSIM_GL`` (egl or osmesa) if set, else
``MUJOCO_GL`` if set, else EGL if its library is installed, else OSMesa."""

from __future__ import annotations

import ctypes.util
import os


def default_backend() -> str | None:
    """The backend name, or None if neither library is installed."""
    for var in ("FWAVSIM_GL", "MUJOCO_GL"):
        value = os.environ.get(var, "").lower()
        if value in ("egl", "osmesa"):
            return value
    for name, lib in (("egl", "EGL"), ("osmesa", "OSMesa")):
        if ctypes.util.find_library(lib):
            return name
    return None
