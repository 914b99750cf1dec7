"""Translational lift and drag coefficients as functions of the angle of attack.

Every model takes the acute angle of attack ``alpha`` in radians, in [0, pi/2] (the
blade-element kernel folds any flow direction into that range, see
:mod:`fwavsim.aero.blade_element`), and returns dimensionless ``(C_L, C_D)``.

Models (see ``docs/aerodynamics.md`` and the reference sheet):

``fwavsim``
    Seed paper eq. (4), corrected: ``C_L = C_Lmax sin 2a``,
    ``C_D = C_Dmin + (C_Dmax - C_Dmin)(1 - cos 2a)/2`` (reaches ``C_Dmax`` at 90 deg).
``fwavsim-printed``
    Eq. (4) exactly as printed, without the 1/2: reaches ``2 C_Dmax - C_Dmin`` at 90 deg.
    Offered only so that the paper's printed form can be reproduced on purpose.
``dickinson1999``
    Dickinson, Lehmann & Sane 1999 (Science 284:1954), Robofly fit with its phase
    constants in degrees: ``C_L = 0.225 + 1.58 sin(2.13a - 7.20)``,
    ``C_D = 1.92 - 1.55 cos(2.04a - 9.82)`` (a in degrees).
``whitney2010``
    Whitney & Wood 2010 (JFM 660:197): ``C_L = 1.8 sin 2a``, ``C_D = 1.9 - 1.5 cos 2a``.
``wang2004``
    Wang, Birch & Dickinson 2004 (JEB 207:449), 2-D: ``C_L = 1.2 sin 2a``,
    ``C_D = 1.4 - cos 2a``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

MODEL_FWAVSIM = 0
MODEL_FWAVSIM_PRINTED = 1
MODEL_DICKINSON1999 = 2
MODEL_WHITNEY2010 = 3
MODEL_WANG2004 = 4


@dataclass(frozen=True)
class CoefficientModel:
    """A named coefficient model: its kernel id and whether it uses C_Lmax/C_Dmin/C_Dmax."""

    name: str
    model_id: int
    uses_parameters: bool
    source: str


COEFFICIENT_MODELS: dict[str, CoefficientModel] = {
    m.name: m
    for m in (
        CoefficientModel("fwavsim", MODEL_FWAVSIM, True, "seed paper eq. (4), corrected"),
        CoefficientModel(
            "fwavsim-printed", MODEL_FWAVSIM_PRINTED, True, "seed paper eq. (4) as printed"
        ),
        CoefficientModel(
            "dickinson1999", MODEL_DICKINSON1999, False, "Dickinson, Lehmann & Sane 1999"
        ),
        CoefficientModel("whitney2010", MODEL_WHITNEY2010, False, "Whitney & Wood 2010"),
        CoefficientModel("wang2004", MODEL_WANG2004, False, "Wang, Birch & Dickinson 2004"),
    )
}


@njit(cache=True, inline="always")
def coefficients_kernel(
    model_id: int, sin_a: float, cos_a: float, cl_max: float, cd_min: float, cd_max: float
):
    """(C_L, C_D) of model ``model_id`` at the acute angle of attack with sine ``sin_a`` and
    cosine ``cos_a`` (both >= 0). The sin 2a / cos 2a models need no trigonometric call."""
    sin2 = 2.0 * sin_a * cos_a
    cos2 = cos_a * cos_a - sin_a * sin_a
    if model_id == MODEL_FWAVSIM:
        return cl_max * sin2, cd_min + (cd_max - cd_min) * 0.5 * (1.0 - cos2)
    if model_id == MODEL_FWAVSIM_PRINTED:
        return cl_max * sin2, cd_min + (cd_max - cd_min) * (1.0 - cos2)
    if model_id == MODEL_DICKINSON1999:
        a_deg = math.degrees(math.atan2(sin_a, cos_a))
        return (
            0.225 + 1.58 * math.sin(math.radians(2.13 * a_deg - 7.20)),
            1.92 - 1.55 * math.cos(math.radians(2.04 * a_deg - 9.82)),
        )
    if model_id == MODEL_WHITNEY2010:
        return 1.8 * sin2, 1.9 - 1.5 * cos2
    # MODEL_WANG2004
    return 1.2 * sin2, 1.4 - cos2


@njit(cache=True, inline="always")
def has_double_angle_form(model_id: int) -> bool:
    """Whether model ``model_id`` is ``C_L = a sin 2a`` and ``C_D = b + k (1 - cos 2a)`` or
    ``b - k cos 2a`` (:func:`double_angle_form`)."""
    return model_id != MODEL_DICKINSON1999


@njit(cache=True, inline="always")
def double_angle_form(model_id: int, cl_max: float, cd_min: float, cd_max: float):
    """``(a, b, k, one_minus)`` of a model of :func:`has_double_angle_form`, with the
    constants grouped as :func:`coefficients_kernel` evaluates them (so the same bits):
    ``C_L = a sin 2a``; ``C_D = b + k (1 - cos 2a)`` if ``one_minus``, else
    ``b - k cos 2a``."""
    if model_id == MODEL_FWAVSIM:
        return cl_max, cd_min, (cd_max - cd_min) * 0.5, True
    if model_id == MODEL_FWAVSIM_PRINTED:
        return cl_max, cd_min, cd_max - cd_min, True
    if model_id == MODEL_WHITNEY2010:
        return 1.8, 1.9, 1.5, False
    return 1.2, 1.4, 1.0, False  # MODEL_WANG2004


def force_coefficients(
    model: str,
    alpha_rad: np.ndarray | float,
    cl_max: float = 1.8,
    cd_min: float = 0.4,
    cd_max: float = 3.4,
) -> tuple[np.ndarray, np.ndarray]:
    """Vectorised (C_L, C_D) of the named model at angles of attack ``alpha_rad`` [rad].

    ``cl_max``, ``cd_min`` and ``cd_max`` are used by the ``fwavsim`` models only.
    Raises ``KeyError`` naming the allowed models for an unknown name.
    """
    if model not in COEFFICIENT_MODELS:
        raise KeyError(
            f"unknown coefficient model {model!r}; allowed: {sorted(COEFFICIENT_MODELS)}"
        )
    model_id = COEFFICIENT_MODELS[model].model_id
    alpha = np.atleast_1d(np.asarray(alpha_rad, dtype=float))
    cl = np.empty_like(alpha)
    cd = np.empty_like(alpha)
    for i, a in enumerate(alpha.flat):
        cl.flat[i], cd.flat[i] = coefficients_kernel(
            model_id, math.sin(a), math.cos(a), cl_max, cd_min, cd_max
        )
    return cl, cd
