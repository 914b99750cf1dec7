"""Aerodynamics: force-coefficient models, wing planforms, blade-element integration and
body drag. Pure functions on arrays; nothing here knows about MuJoCo or files."""

from fwavsim.aero.coefficients import COEFFICIENT_MODELS, CoefficientModel, force_coefficients
from fwavsim.aero.planform import Planform, StripSet

__all__ = [
    "COEFFICIENT_MODELS",
    "CoefficientModel",
    "Planform",
    "StripSet",
    "force_coefficients",
]
