"""Allan-deviation noise identification (IEEE Std 952 / the Kalibr convention).

For white noise of density ``N`` and a bias random walk of density ``K`` the Allan
variance is ``sigma^2(tau) = N^2 / tau + K^2 tau / 3`` (slopes -1/2 and +1/2 of the Allan
deviation); a flat bias-instability floor ``B`` adds ``(0.664 B)^2``. :func:`fit_allan`
fits the non-negative coefficients to an Allan-deviation curve by least squares on
the relative error of ``sigma^2``, each tau weighted by its statistical precision, using
the taus up to a tenth of the record length where the estimate is still statistically
sound. The deviation itself comes from ``allantools`` (overlapping estimator).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import nnls

BIAS_INSTABILITY_FACTOR = 0.664  # sqrt(2 ln 2 / pi): flicker floor of the Allan deviation


@dataclass(frozen=True)
class AllanFit:
    """Identified noise: ``noise_density`` [unit/sqrt(Hz)], ``random_walk``
    [unit/s/sqrt(Hz)], ``bias_instability`` [unit]."""

    noise_density: float
    random_walk: float
    bias_instability: float

    def adev(self, taus: np.ndarray) -> np.ndarray:
        """The fitted Allan deviation at ``taus`` [s]."""
        taus = np.asarray(taus, dtype=float)
        return np.sqrt(
            self.noise_density**2 / taus
            + self.random_walk**2 * taus / 3.0
            + (BIAS_INSTABILITY_FACTOR * self.bias_instability) ** 2
        )


def fit_allan(
    taus: np.ndarray,
    adev: np.ndarray,
    record_s: float | None = None,
    *,
    bias_instability: bool = False,
) -> AllanFit:
    """Fit :class:`AllanFit` to the Allan deviation ``adev`` at ``taus`` [s]; with
    ``record_s`` (the data's length [s]) only taus <= record_s / 10 are used (default:
    10 x the largest tau, i.e. all). The flat bias-instability term is fitted only with
    ``bias_instability`` (a model without flicker noise would trade it against the random
    walk)."""
    taus, adev = np.asarray(taus, dtype=float), np.asarray(adev, dtype=float)
    limit = (record_s if record_s is not None else 10.0 * taus.max()) / 10.0
    keep = (taus <= limit) & (adev > 0)
    if keep.sum() < 3:
        raise ValueError("need at least 3 taus with a positive Allan deviation")
    t, var = taus[keep], adev[keep] ** 2
    # Relative errors, each weighted by sqrt(number of tau-long segments in the record):
    # the estimate at tau has a relative standard deviation ~ sqrt(tau / record).
    weight = np.sqrt(limit * 10.0 / t)
    columns = [1.0 / t, t / 3.0] + ([np.ones_like(t)] if bias_instability else [])
    basis = np.stack(columns, axis=1) * (weight / var)[:, None]
    coef, _ = nnls(basis, weight)
    coef = np.append(coef, 0.0) if not bias_instability else coef
    return AllanFit(
        float(np.sqrt(coef[0])),
        float(np.sqrt(coef[1])),
        float(np.sqrt(coef[2]) / BIAS_INSTABILITY_FACTOR),
    )
