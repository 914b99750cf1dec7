"""Strict JSON for every file fwavsim writes: NaN and infinity (a diverged episode's
statistics, an undefined fit) become ``null``, so each file parses with any JSON reader
(Python's ``json`` would otherwise write the non-standard tokens ``NaN`` and ``Infinity``)."""

from __future__ import annotations

import json
import math
from typing import Any

import numpy as np


def finite_or_null(obj: Any) -> Any:
    """``obj`` with every non-finite float (Python or NumPy) replaced by None, NumPy
    scalars and arrays turned into Python numbers and lists; containers are copied."""
    if isinstance(obj, dict):
        return {k: finite_or_null(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [finite_or_null(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return finite_or_null(obj.tolist())
    if isinstance(obj, np.generic):
        obj = obj.item()
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def dumps(obj: Any, **kwargs: Any) -> str:
    """``json.dumps`` of ``finite_or_null(obj)`` that refuses anything non-standard."""
    return json.dumps(finite_or_null(obj), allow_nan=False, **kwargs)
