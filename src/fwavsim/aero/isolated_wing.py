"""One wing alone, outside the simulator: the blade-element kernel
(:func:`fwavsim.aero.blade_element.wing_forces`) called on a left-type wing with its hinge
at the origin, for unit tests, physics validation and the force study's kernel timing.

Units: SI (m, s, rad, kg/m^3; forces N, moments N m).
"""

from __future__ import annotations

import numpy as np

from fwavsim.aero import blade_element as B
from fwavsim.aero.coefficients import COEFFICIENT_MODELS
from fwavsim.aero.planform import Planform

RHO = 1.225  # air density [kg/m^3] of these evaluations (sea level, ISA)


def strip_kernel_args(
    planform: Planform,
    n: int,
    rot: np.ndarray,
    ang_vel,
    lin_vel,
    wind,
    model: str = "fwavsim",
    *,
    rotational: bool = False,
    added_mass: str | None = None,
    prev: np.ndarray | None = None,
    dt: float = 1e-4,
    pitch_axis: float = 0.25,
    cp_fraction: float = 0.25,
    coefficients: tuple[float, float, float] = (1.8, 0.4, 3.4),
) -> tuple:
    """The arguments of :func:`fwavsim.aero.blade_element.wing_forces` for a left-type
    wing (span +y, chord -z in its frame) with its hinge at the origin: ``n`` strips (0:
    one element), ``added_mass`` None (off) or a model name
    (:data:`fwavsim.aero.blade_element.ADDED_MASS_MODELS`), ``prev`` the added-mass history
    of a previous call (None: none yet), ``coefficients`` (cl_max, cd_min, cd_max). The
    history (``[-5]``) and the output vector (``[-1]``) are fresh arrays the call fills."""
    strips = planform.strips(n) if n > 0 else planform.single_element()
    span, chord_dir = np.array([0.0, 1.0, 0.0]), np.array([0.0, 0.0, -1.0])
    r = np.append(strips.r, strips.r[-1])
    c = np.append(strips.chord, strips.chord[-1])
    cp = r[:, None] * span + ((cp_fraction - pitch_axis) * c)[:, None] * chord_dir
    mid = r[:, None] * span + ((0.5 - pitch_axis) * c)[:, None] * chord_dir
    axes = np.array([span, chord_dir, np.cross(span, chord_dir)])
    am = B.AM_OFF if added_mass is None else B.ADDED_MASS_MODELS[added_mass]
    params = np.array(
        [
            RHO,
            COEFFICIENT_MODELS[model].model_id,
            *coefficients,
            float(rotational),
            -1.0,
            pitch_axis,
            float(am),
        ]
    )
    history = np.zeros(B.history_size(strips.n)) if prev is None else prev.copy()
    return (
        np.zeros(3),
        np.ascontiguousarray(rot, dtype=float).reshape(9),
        np.asarray(lin_vel, float),
        np.asarray(ang_vel, float),
        np.zeros(3),
        axes,
        cp,
        mid,
        strips.chord.copy(),
        strips.area.copy(),
        np.tile(np.asarray(wind, float), (strips.n + 1, 1)),
        params,
        history,
        prev is not None,
        dt,
        np.zeros(3),
        np.zeros(B.WING_OUT_SIZE),
    )


def strip_forces(
    planform: Planform,
    n: int,
    rot: np.ndarray,
    ang_vel,
    lin_vel,
    wind,
    model: str = "fwavsim",
    **options,
) -> tuple[np.ndarray, np.ndarray]:
    """Blade-element output of a left-type wing (:func:`strip_kernel_args`, whose keyword
    ``options`` it takes), for unit tests and validation. Returns (out vector, history)."""
    args = strip_kernel_args(planform, n, rot, ang_vel, lin_vel, wind, model, **options)
    B.wing_forces(*args)
    return args[-1], args[-5]
