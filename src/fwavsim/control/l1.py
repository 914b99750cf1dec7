"""L1 adaptive augmentation of a cascaded baseline, after L1Quad (Wu et al. 2023, "L1Quad:
L1 adaptive augmentation of geometric control for agile quadrotors with performance
guarantees") and its Python port in AdaptiveQuadBench.

The uncertainty is estimated on the cycle-averaged rigid body and compensated through the
baseline's own inputs. State ``z = (v, w)``: the world velocity [m/s] and the body rate
[rad/s], both averaged over the last wingbeat as the baseline feeds them back (the body
rocks at the wingbeat frequency). Three parts, at the control period ``Ts``:

- state predictor: ``dv_hat/dt = g + F/m + sigma_v + A_v (v_hat - v)`` and
  ``dw_hat/dt = I^-1 (M - w x I w) + sigma_w + A_w (w_hat - w)``, with ``F`` the applied
  thrust (the collective along body z) plus the forces the baseline models (pid-gs's
  scheduled drag ``D(V) h``, which its feed-forward cancels) and ``M`` the applied moment,
  the thrust and moment read back from the command the baseline's limits let through, and
  Hurwitz ``A = -a I``: ``sigma`` is then what the baseline's model leaves unexplained;
- piecewise-constant adaptation: ``sigma = -Phi^-1 mu`` with ``Phi = A^-1 (e^{A Ts} - I)``
  and ``mu = e^{A Ts} (z_hat - z)``, which for ``A = -a I`` is
  ``sigma = -a / (e^{a Ts} - 1) (z_hat - z)``: the estimate that would have cancelled the
  prediction error over the last period;
- control law: the uncertainty as a force ``m sigma_v`` [N] (world) and a moment
  ``I sigma_w`` [N m] (body), low-passed (first order, cut-off ``force_cutoff_hz`` and
  ``moment_cutoff_hz``), is subtracted from the baseline's thrust vector and moment;
- airspeed schedule (on pid-gs, whose wind observer gives the airspeed ``V``): the
  compensation is scaled by ``k(V)``, 1 below ``fade_start_m_s``, 0 above ``fade_end_m_s``
  and linear between, so fast flight is left to the baseline's own scheduled trim and
  wind observer. Measured on ``delfly-nimble-class`` (docs/control.md): at 5 m/s every
  compensated channel made pid-gs worse (the moment at 2 Hz fights the pitch dynamics of
  fast flight; the force, even the vertical force alone or low-passed at 0.5 Hz, adds to
  the wind observer's own estimate of the same residual), so none is kept there.

Matched here means matched at the level of the baseline's inputs: the outer loop steers
a full thrust vector through the attitude, so a horizontal wind force is compensated by
tilting, as the baseline's own position loop does. The filter bandwidths set the
robustness-performance trade-off (L1 theory: the adaptation rate only has to be fast
against them); the defaults are in docs/control.md with the crosswind benefit measured.
"""

from __future__ import annotations

import math

import numpy as np

from fwavsim.control.base import ReferenceSample
from fwavsim.control.hover import HoverPID, _cross
from fwavsim.control.pid_gs import PidGs
from fwavsim.sim.simulator import VehicleState


class L1Augmented:
    """L1 augmentation of ``baseline`` (see the module docstring): a :class:`HoverPID` or a
    :class:`~fwavsim.control.pid_gs.PidGs`, whose scheduled drag enters the predictor.

    ``predictor_rate_1_s`` is ``a`` in ``A = -a I`` for velocity and rate [1/s];
    ``force_cutoff_hz`` / ``moment_cutoff_hz`` the low-pass cut-offs [Hz];
    ``max_force_fraction`` bounds the compensating force to that fraction of the weight
    and ``max_moment_nm`` the moment [N m] (per axis); ``fade_speeds_m_s`` (start, end)
    [m/s] is the airspeed schedule of the compensation (a PidGs baseline only; None: full
    compensation at every airspeed). :attr:`compensation` is the last update's ``k(V)``.
    """

    def __init__(
        self,
        baseline: HoverPID,
        *,
        predictor_rate_1_s: float = 10.0,
        force_cutoff_hz: float = 2.0,
        moment_cutoff_hz: float = 2.0,
        max_force_fraction: float = 0.5,
        max_moment_nm: float | None = None,
        fade_speeds_m_s: tuple[float, float] | None = None,
    ):
        self.baseline = baseline
        self.rate_hz = baseline.rate_hz
        ts = 1.0 / self.rate_hz
        a = predictor_rate_1_s
        self.a = a
        self.adaptation_gain = a / math.expm1(a * ts)
        self.alpha_force = -math.expm1(-2.0 * math.pi * force_cutoff_hz * ts)
        self.alpha_moment = -math.expm1(-2.0 * math.pi * moment_cutoff_hz * ts)
        self.mass = baseline.mass
        self.inertia = baseline.inertia
        self.gravity = np.array([0.0, 0.0, -baseline.g])
        self.max_force = max_force_fraction * baseline.mass * baseline.g
        self._models_drag = isinstance(baseline, PidGs)
        self.fade = fade_speeds_m_s if self._models_drag else None
        self.compensation = 1.0
        # By default as much moment as the bias range gives about pitch (the tightest axis).
        self.max_moment = (
            max_moment_nm
            if max_moment_nm is not None
            else abs(0.3 * baseline.stroke_limit * baseline.dmy_db)
        )
        self.v_hat = np.zeros(3)
        self.w_hat = np.zeros(3)
        self.force = np.zeros(3)  # low-passed uncertainty force [N], world
        self.moment = np.zeros(3)  # low-passed uncertainty moment [N m], body
        self._started = False

    def update(self, t_s: float, state: VehicleState, reference: ReferenceSample):
        """The wingbeat command for ``state`` at ``t_s`` [s]; called every 1/rate_hz."""
        b = self.baseline
        v, w = b.filtered(state)
        if not self._started:
            self.v_hat, self.w_hat, self._started = v.copy(), w.copy(), True
        # Adaptation: the uncertainty that explains the last period's prediction error.
        sigma_v = -self.adaptation_gain * (self.v_hat - v)
        sigma_w = -self.adaptation_gain * (self.w_hat - w)
        self.force += self.alpha_force * (self.mass * sigma_v - self.force)
        self.moment += self.alpha_moment * (self.inertia * sigma_w - self.moment)
        np.clip(self.force, -self.max_force, self.max_force, out=self.force)
        np.clip(self.moment, -self.max_moment, self.max_moment, out=self.moment)

        if self.fade is not None:
            start, end = self.fade
            speed = math.hypot(*b.airspeeds_m_s)
            self.compensation = min(1.0, max(0.0, (end - speed) / (end - start)))
        k = self.compensation
        thrust, moment = b.wrench(state, reference, v, w, -k * self.force, -k * self.moment)
        rot = state.rotation
        command = b.command(thrust, moment, rot)

        # Predictor, one period ahead with the wrench actually applied.
        collective, applied_moment = b.applied(command)
        dt = 1.0 / self.rate_hz
        force = collective * rot[:, 2]
        if self._models_drag:
            force = force + b.drag_force_n  # the drag the feed-forward cancels is known
        dv = self.gravity + force / self.mass + sigma_v - self.a * (self.v_hat - v)
        gyroscopic = _cross(w, self.inertia * w)
        dw = (applied_moment - gyroscopic) / self.inertia + sigma_w - self.a * (self.w_hat - w)
        self.v_hat = self.v_hat + dt * dv
        self.w_hat = self.w_hat + dt * dw
        return command
