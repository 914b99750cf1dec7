"""Dryden and von Karman turbulence, MIL-F-8785C (section 3.7) low-altitude rules, as
shaping filters driven by white noise and discretised exactly.

Scales and intensities (the standard's formulas are in feet; converted here with
1 ft = 0.3048 m, for 10 ft <= h <= 1000 ft):

* ``L_w = h``, ``L_u = L_v = h / (0.177 + 0.000823 h)^1.2``  [ft]
* ``sigma_w = 0.1 W20``, ``sigma_u = sigma_v = sigma_w / (0.177 + 0.000823 h)^0.4``, with
  ``W20`` the wind speed at 20 ft (any unit; sigma comes out in the same unit).

Rule outside the range: below 10 ft (3.048 m: every small vehicle near the ground) the
10 ft values are used; above 1000 ft the low-altitude rules do not apply and the altitude
is refused (the medium/high-altitude rules of the standard are not implemented).

Spectra (MIL-F-8785C, one-sided in the spatial frequency Omega [rad/m], each integrating
to sigma^2), Dryden:
``Phi_u = sigma_u^2 (2 L_u/pi) / (1 + (L_u Omega)^2)``,
``Phi_v = sigma_v^2 (L_v/pi) (1 + 3 (L_v Omega)^2) / (1 + (L_v Omega)^2)^2`` (w alike);
von Karman: ``Phi_u = sigma_u^2 (2 L_u/pi) / (1 + (1.339 L_u Omega)^2)^(5/6)``,
``Phi_v = sigma_v^2 (L_v/pi) (1 + 8/3 (1.339 L_v Omega)^2) / (1 + (1.339 L_v Omega)^2)^(11/6)``.
Taylor's frozen-turbulence hypothesis maps them to time at airspeed ``V``:
``omega = Omega V``, ``Phi(omega) = Phi(Omega) / V``. The filters (``T = L / V``):
Dryden ``H_u = sigma_u sqrt(2L/(pi V)) / (1 + T s)``,
``H_v = sigma_v sqrt(L/(pi V)) (1 + sqrt(3) T s) / (1 + T s)^2``; von Karman, the rational
approximations in wide use (e.g. MATLAB's von Karman block):
``H_u = sigma_u sqrt(2L/(pi V)) (1 + 0.25 T s) / (1 + 1.357 T s + 0.1987 T^2 s^2)``,
``H_v = sigma_v sqrt(L/(pi V)) (1 + 2.7478 T s + 0.3398 T^2 s^2) /
(1 + 2.9958 T s + 1.9754 T^2 s^2 + 0.1539 T^3 s^3)``.
With white noise of one-sided density 1 per rad/s (``E[w(t) w(t')] = pi delta(t - t')``),
``|H(i omega)|^2`` is the one-sided output spectrum per rad/s. Each filter is a
state-space system ``x' = A x + B w, y = C x`` discretised exactly over the step
(``x <- e^{A dt} x + N(0, Q_d)``, ``Q_d`` by Van Loan's method). The von Karman filters are
within 3.3 % (u) and 4.5 % (v, w) of the exact spectra for ``omega T <= 10``; above that
their ``omega^-2`` tail falls faster than ``omega^-5/3``.

Near-zero airspeed (hover): Taylor's hypothesis maps a frozen field past a vehicle; at
``V -> 0`` the time scales ``L/V`` diverge. The rule applied: ``V_eff = max(V, v_floor)``
with ``v_floor`` = 1 m/s by default (eddies then evolve on the time scale ``L / v_floor``).
``V`` is a nominal airspeed fixed per episode: the configured ``airspeed_m_s`` (a vehicle
cruising through the air) or, by default, the mean wind speed (a vehicle hovering in it).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit
from scipy import linalg

FT = 0.3048  # m per ft
H_MIN_FT, H_MAX_FT = 10.0, 1000.0
VK = 1.339  # von Karman length factor


@dataclass(frozen=True)
class TurbulenceScales:
    """Scale lengths [m] and intensities [m/s] of the three components (u, v, w)."""

    length_m: tuple[float, float, float]
    sigma_m_s: tuple[float, float, float]


def low_altitude_scales(altitude_m: float, wind20_m_s: float) -> TurbulenceScales:
    """MIL-F-8785C low-altitude scale lengths and intensities (see the module docstring).

    ``altitude_m`` below 3.048 m (10 ft) uses the 10 ft values; above 304.8 m (1000 ft) it
    is refused. ``wind20_m_s`` is the wind speed at 20 ft [m/s], >= 0.
    """
    if not altitude_m >= 0.0:
        raise ValueError(f"altitude_m must be >= 0, got {altitude_m}")
    if altitude_m > H_MAX_FT * FT:
        raise ValueError(
            f"altitude_m={altitude_m} is above the low-altitude range of MIL-F-8785C "
            f"(<= {H_MAX_FT * FT:.1f} m = 1000 ft); higher-altitude rules are not implemented"
        )
    if not wind20_m_s >= 0.0:
        raise ValueError(f"wind20_m_s must be >= 0, got {wind20_m_s}")
    h_ft = max(altitude_m / FT, H_MIN_FT)
    base = 0.177 + 0.000823 * h_ft
    l_uv_ft = h_ft / base**1.2
    sigma_w = 0.1 * wind20_m_s
    sigma_uv = sigma_w / base**0.4
    return TurbulenceScales((l_uv_ft * FT, l_uv_ft * FT, h_ft * FT), (sigma_uv, sigma_uv, sigma_w))


def spectrum(model: str, component: int, omega_rad_m, length_m: float, sigma: float):
    """One-sided spatial spectrum Phi(Omega) [m^3/s^2 per rad/m] of component 0 (u) or
    1, 2 (v, w) of ``model`` ``dryden`` or ``von_karman``."""
    x = np.asarray(omega_rad_m, dtype=float) * length_m
    if model == "dryden":
        if component == 0:
            return sigma**2 * 2 * length_m / math.pi / (1 + x**2)
        return sigma**2 * length_m / math.pi * (1 + 3 * x**2) / (1 + x**2) ** 2
    if model == "von_karman":
        y = (VK * x) ** 2
        if component == 0:
            return sigma**2 * 2 * length_m / math.pi / (1 + y) ** (5 / 6)
        return sigma**2 * length_m / math.pi * (1 + 8 / 3 * y) / (1 + y) ** (11 / 6)
    raise ValueError(f"unknown turbulence model {model!r}; allowed: dryden, von_karman")


def filter_coefficients(model: str, component: int, length_m: float, sigma: float, speed: float):
    """Numerator and denominator (descending powers of s) of the shaping filter."""
    t = length_m / speed
    if model == "dryden":
        if component == 0:
            return [sigma * math.sqrt(2 * length_m / (math.pi * speed))], [t, 1.0]
        k = sigma * math.sqrt(length_m / (math.pi * speed))
        return [k * math.sqrt(3.0) * t, k], [t * t, 2 * t, 1.0]
    if model == "von_karman":
        if component == 0:
            k = sigma * math.sqrt(2 * length_m / (math.pi * speed))
            return [k * 0.25 * t, k], [0.1987 * t * t, 1.357 * t, 1.0]
        k = sigma * math.sqrt(length_m / (math.pi * speed))
        return (
            [k * 0.3398 * t * t, k * 2.7478 * t, k],
            [0.1539 * t**3, 1.9754 * t * t, 2.9958 * t, 1.0],
        )
    raise ValueError(f"unknown turbulence model {model!r}; allowed: dryden, von_karman")


def _discretise(num, den, dt: float):
    """Exact discretisation of a strictly proper filter driven by white noise of one-sided
    density 1 per rad/s, i.e. E[w(t) w(t')] = pi delta(t - t'): (Phi, chol(Q_d), C)."""
    from scipy import signal  # half a second to import: only Dryden fields pay it

    a, b, c, d = signal.tf2ss(num, den)
    if np.any(np.abs(d) > 0):  # pragma: no cover - every filter here is strictly proper
        raise ValueError("filter must be strictly proper")
    n = a.shape[0]
    # Van Loan: expm([[-A, B W B^T], [0, A^T]] dt) gives Phi and Q_d.
    m = np.zeros((2 * n, 2 * n))
    m[:n, :n] = -a
    m[:n, n:] = math.pi * (b @ b.T)
    m[n:, n:] = a.T
    e = linalg.expm(m * dt)
    phi = e[n:, n:].T
    q = phi @ e[:n, n:]
    q = 0.5 * (q + q.T)
    chol = linalg.cholesky(q, lower=True)
    return phi, chol, c.reshape(-1)


ORDER = 3  # the largest filter order (von Karman v, w); smaller filters are zero-padded


@njit(cache=True)
def _run_filters(phi, chol, c, x, noise, out):
    """Step three padded filters over ``noise`` (n, 3, ORDER): x <- Phi x + L e, y = C x."""
    for k in range(noise.shape[0]):
        for i in range(3):
            new = np.zeros(ORDER)
            for r in range(ORDER):
                acc = 0.0
                for q in range(ORDER):
                    acc += phi[i, r, q] * x[i, q] + chol[i, r, q] * noise[k, i, q]
                new[r] = acc
            y = 0.0
            for r in range(ORDER):
                x[i, r] = new[r]
                y += c[i, r] * new[r]
            out[k, i] = y


class TurbulenceSeries:
    """A three-component Dryden or von Karman time series at one point moving through the
    air at ``speed_m_s`` (floored at ``v_floor_m_s``), stepped exactly at ``dt_s``.

    ``rng`` is the series' own generator (white noise); the components are independent and
    start in their stationary distribution.
    """

    def __init__(
        self,
        model: str,
        scales: TurbulenceScales,
        speed_m_s: float,
        dt_s: float,
        rng: np.random.Generator,
        v_floor_m_s: float = 1.0,
    ):
        if model not in ("dryden", "von_karman"):
            raise ValueError(f"unknown turbulence model {model!r}; allowed: dryden, von_karman")
        if not (dt_s > 0 and v_floor_m_s > 0):
            raise ValueError("dt_s and v_floor_m_s must be > 0")
        self.model, self.scales, self.rng = model, scales, rng
        self.speed = max(float(speed_m_s), v_floor_m_s)
        self._phi = np.zeros((3, ORDER, ORDER))
        self._chol = np.zeros((3, ORDER, ORDER))
        self._c = np.zeros((3, ORDER))
        self._x = np.zeros((3, ORDER))
        for i in range(3):
            num, den = filter_coefficients(
                model, i, scales.length_m[i], scales.sigma_m_s[i], self.speed
            )
            phi, chol, c = _discretise(num, den, dt_s)
            n = len(c)
            self._phi[i, :n, :n], self._chol[i, :n, :n], self._c[i, :n] = phi, chol, c
            # Start in the stationary distribution: x ~ N(0, P), P = Phi P Phi^T + Q.
            p = linalg.solve_discrete_lyapunov(phi, chol @ chol.T)
            self._x[i, :n] = linalg.cholesky(p, lower=True) @ rng.standard_normal(n)
        self._start = (self._x.copy(), rng.bit_generator.state)

    def rewind(self) -> None:
        """Back to the initial state and noise stream: the same series is generated again."""
        self._x[:] = self._start[0]
        self.rng.bit_generator.state = self._start[1]

    def generate(self, n: int) -> np.ndarray:
        """Gust velocities [m/s] (u, v, w) of the next ``n`` steps, shape (n, 3)."""
        out = np.empty((n, 3))
        _run_filters(
            self._phi, self._chol, self._c, self._x, self.rng.standard_normal((n, 3, ORDER)), out
        )
        return out

    def step(self) -> np.ndarray:
        """The gust velocity [m/s] (u, v, w) after one more step."""
        return self.generate(1)[0]

    def current(self) -> np.ndarray:
        """The gust velocity [m/s] (u, v, w) of the present state (no step)."""
        return np.einsum("ij,ij->i", self._c, self._x)


class DrydenWind:
    """Mean wind plus Dryden or von Karman turbulence as a :class:`~fwavsim.wind.WindField`.

    The turbulence is one time series for the whole vehicle: the same gust velocity at every
    sampling point at a time (the scale lengths, >= 3 m, exceed a flapping vehicle's span
    many times; the standard's rotational gust terms for span effects are not modelled).
    Taylor's hypothesis uses the airspeed ``airspeed_m_s`` (a vehicle cruising through the
    air; None: ``V = |mean wind|``, a vehicle hovering in the mean wind), floored at
    ``v_floor_m_s``: the filters are fixed for the episode, so the airspeed is a nominal
    one, not the vehicle's instantaneous airspeed. The gust components (u, v, w) are
    along the mean wind, horizontal across it, and vertical (for calm air: world x, y, z).

    The series advances in steps of ``dt_s``: sampling at time ``t`` first steps it up to
    ``t`` (times must not go backwards; repeated times return the same wind);
    :meth:`rewind` returns to t = 0 and the same series.
    """

    uniform = True

    def __init__(
        self,
        model: str,
        scales: TurbulenceScales,
        rng: np.random.Generator,
        *,
        mean_m_s=(0.0, 0.0, 0.0),
        dt_s: float = 1e-4,
        v_floor_m_s: float = 1.0,
        airspeed_m_s: float | None = None,
    ):
        self.mean = np.asarray(mean_m_s, dtype=float).reshape(3)
        speed = float(np.linalg.norm(self.mean))
        airspeed = speed if airspeed_m_s is None else float(airspeed_m_s)
        self.series = TurbulenceSeries(model, scales, airspeed, dt_s, rng, v_floor_m_s)
        self.dt = dt_s
        along = self.mean / speed if speed > 0 else np.array([1.0, 0.0, 0.0])
        across = np.cross([0.0, 0.0, 1.0], along)
        if np.linalg.norm(across) < 1e-9:  # mean wind vertical: any horizontal axis
            across = np.array([0.0, 1.0, 0.0])
        across /= np.linalg.norm(across)
        self.axes = np.column_stack([along, across, np.cross(along, across)])
        self._steps = 0
        self._gust = self.series.current()

    def rewind(self) -> None:
        """Back to t = 0: sampling again gives the same wind as before."""
        self.series.rewind()
        self._steps = 0
        self._gust = self.series.current()

    @property
    def turbulence_sigma_m_s(self) -> float:
        """RMS over the three components of their standard deviations [m/s]."""
        return float(np.sqrt(np.mean(np.square(self.series.scales.sigma_m_s))))

    def sample_times(self, times: np.ndarray) -> np.ndarray:
        """Wind [m/s] (n, 3) at increasing ``times`` [s], stepping the series once for all
        (the same values as calling :meth:`sample` at each time)."""
        targets = np.rint(np.asarray(times) / self.dt).astype(np.int64)
        if len(targets) == 0:
            return np.zeros((0, 3))
        if targets[0] < self._steps or np.any(np.diff(targets) < 0):
            raise ValueError("DrydenWind sampled at times before its present time")
        steps = targets[-1] - self._steps
        gusts = (
            np.vstack([self._gust[None, :], self.series.generate(steps)])
            if steps
            else (self._gust[None, :])
        )
        self._steps = int(targets[-1])
        self._gust = gusts[-1].copy()
        return self._world(gusts[targets - targets[-1] + steps])

    def _world(self, gusts: np.ndarray) -> np.ndarray:
        """Mean + gust rows (n, 3) turned from (along, across, up) into world axes; written
        element-wise so that every row rounds the same whatever n (BLAS would not)."""
        a = self.axes
        return self.mean + (
            gusts[:, 0:1] * a[:, 0] + gusts[:, 1:2] * a[:, 1] + gusts[:, 2:3] * a[:, 2]
        )

    def sample(self, points: np.ndarray, t: float) -> np.ndarray:
        target = int(round(t / self.dt))
        if target < self._steps:
            raise ValueError(f"DrydenWind sampled at t={t} s after t={self._steps * self.dt} s")
        if target > self._steps:
            self._gust = self.series.generate(target - self._steps)[-1]
            self._steps = target
        out = np.empty((len(points), 3))
        out[:] = self._world(self._gust[None, :])
        return out
