"""Wing planforms and their blade-element strips.

A planform is the chord distribution ``c(r)`` over the span ``0 <= r <= R`` measured from
the wing base (the hinge). Three shapes:

``rectangular``
    ``c(r) = c_mean``.
``elliptic``
    A quarter-ellipse with its root chord at the base, ``c(r) = (4/pi) c_mean sqrt(1 - (r/R)^2)``.
``beta``
    Ellington 1984 (Phil. Trans. R. Soc. B 305:1): ``c(r)/c_mean = r^(p-1) (1-r)^(q-1) / B(p, q)``
    in ``r = r/R``, with ``p`` and ``q`` from the non-dimensional radii of the first and second
    moments of area ``r1_hat`` and ``r2_hat``.

Area and moments of area are exact (closed forms or adaptive quadrature to 1e-12); strip
areas are exact integrals of the chord over each strip, so the strips always sum to the
exact area whatever their number.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np
from scipy import special


@dataclass(frozen=True)
class StripSet:
    """Blade-element strips of one wing, all arrays of length ``n`` (SI units).

    ``r`` is the area centroid radius of each strip [m], ``width`` its spanwise width [m],
    ``area`` its exact area [m^2] and ``chord`` = area / width [m].
    """

    r: np.ndarray
    width: np.ndarray
    area: np.ndarray
    chord: np.ndarray

    @property
    def n(self) -> int:
        return int(self.r.size)


@dataclass(frozen=True)
class Planform:
    """Chord distribution of a wing of length ``length_m`` and mean chord ``mean_chord_m``.

    ``shape`` is ``rectangular``, ``elliptic`` or ``beta``; ``beta`` needs ``r1_hat`` and
    ``r2_hat`` with ``r1_hat < r2_hat < sqrt(r1_hat)`` (the range in which ``p, q > 0``).
    """

    length_m: float
    mean_chord_m: float
    shape: str = "rectangular"
    r1_hat: float | None = None
    r2_hat: float | None = None

    def __post_init__(self) -> None:
        if self.shape not in ("rectangular", "elliptic", "beta"):
            raise ValueError(f"planform shape {self.shape!r}; allowed: rectangular, elliptic, beta")
        if self.shape == "beta":
            if self.r1_hat is None or self.r2_hat is None:
                raise ValueError("beta planform needs r1_hat and r2_hat")
            if not (0.0 < self.r1_hat < self.r2_hat < math.sqrt(self.r1_hat) < 1.0):
                raise ValueError(
                    "beta planform needs 0 < r1_hat < r2_hat < sqrt(r1_hat) < 1, got "
                    f"r1_hat={self.r1_hat}, r2_hat={self.r2_hat}"
                )

    @cached_property
    def beta_pq(self) -> tuple[float, float]:
        """Ellington's beta-distribution exponents (p, q) from r1_hat and r2_hat."""
        r1, r2 = float(self.r1_hat), float(self.r2_hat)
        k = r1 * (1.0 - r1) / (r2**2 - r1**2) - 1.0
        return r1 * k, (1.0 - r1) * k

    @property
    def area_m2(self) -> float:
        """Planform area S = R * c_mean [m^2] (exact by construction of every shape)."""
        return self.length_m * self.mean_chord_m

    def chord_hat(self, r_hat: np.ndarray) -> np.ndarray:
        """Non-dimensional chord c(r)/c_mean at non-dimensional radius r/R."""
        x = np.asarray(r_hat, dtype=float)
        if self.shape == "rectangular":
            return np.ones_like(x)
        if self.shape == "elliptic":
            return 4.0 / math.pi * np.sqrt(np.clip(1.0 - x**2, 0.0, None))
        p, q = self.beta_pq
        with np.errstate(divide="ignore"):
            return x ** (p - 1.0) * (1.0 - x) ** (q - 1.0) / special.beta(p, q)

    def chord(self, r_m: np.ndarray) -> np.ndarray:
        """Chord c(r) [m] at radius r [m] from the wing base."""
        return self.mean_chord_m * self.chord_hat(np.asarray(r_m) / self.length_m)

    def moment_hat(self, k: int, lo: float = 0.0, hi: float = 1.0) -> float:
        """Integral of r_hat^k * c_hat(r_hat) over [lo, hi] (non-dimensional, exact)."""
        if self.shape == "beta":
            p, q = self.beta_pq
            scale = special.beta(p + k, q) / special.beta(p, q)
            return float(scale * (special.betainc(p + k, q, hi) - special.betainc(p + k, q, lo)))
        # Imported here: scipy.integrate costs about 0.5 s to import, which every process
        # flying the default (beta) planform would pay for nothing.
        from scipy import integrate

        value, _ = integrate.quad(
            lambda x: x**k * float(self.chord_hat(np.array(x))), lo, hi, epsabs=1e-13, epsrel=1e-12
        )
        return float(value)

    def r_hat_moment(self, k: int) -> float:
        """Ellington's non-dimensional radius of the k-th moment of area, r_k_hat."""
        return self.moment_hat(k) ** (1.0 / k)

    def second_moment_m4(self) -> float:
        """Second moment of area, integral of r^2 c(r) dr = S R^2 r2_hat^2 [m^4]."""
        return self.area_m2 * self.length_m**2 * self.moment_hat(2)

    def strips(self, n: int) -> StripSet:
        """``n`` equal-width strips with exact areas, each placed at its area centroid."""
        if n < 1:
            raise ValueError(f"number of strips must be >= 1, got {n}")
        edges = np.linspace(0.0, 1.0, n + 1)
        area_hat = np.array([self.moment_hat(0, a, b) for a, b in itertools.pairwise(edges)])
        first = np.array([self.moment_hat(1, a, b) for a, b in itertools.pairwise(edges)])
        width = np.diff(edges) * self.length_m
        area = area_hat * self.area_m2
        return StripSet(
            r=first / area_hat * self.length_m, width=width, area=area, chord=area / width
        )

    def single_element(self) -> StripSet:
        """One element carrying the whole area at the radius of the second moment, R r2_hat.

        This is eq. (1) of the seed paper: one force per wing at one centre of pressure.
        For a wing revolving at constant rate it gives the same translational force as
        exact strip integration (both are proportional to S R^2 r2_hat^2).
        """
        return StripSet(
            r=np.array([self.length_m * self.r_hat_moment(2)]),
            width=np.array([self.length_m]),
            area=np.array([self.area_m2]),
            chord=np.array([self.mean_chord_m]),
        )


def wing_planform(wing) -> Planform:
    """The planform of a wing configuration (``fwavsim.config.schema.WingConfig``)."""
    return Planform(wing.length_m, wing.mean_chord_m, wing.planform, wing.r1_hat, wing.r2_hat)
