"""Wing kinematics: per-wing stroke (phi), elevation (theta) and pitch (psi) from a
wingbeat description, and the phase-continuous :class:`WingbeatCommand` interface.

Angles follow the joint conventions of :mod:`fwavsim.vehicle.builder` and are the same
for both wings (mirror-symmetric motion):

* ``phi > 0``: the wing swings forward (towards body +x).
* ``theta > 0``: the wing tip rises above the stroke plane.
* ``psi > 0``: the trailing edge swings backward; ``psi = 0`` is the chord normal to the
  stroke plane (trailing edge below the leading edge).

One wingbeat is a phase ``Theta`` in [0, 2 pi). The downstroke (forward stroke) takes the
split-cycle fraction ``s`` of the period through the smooth warp
``Theta' = Theta + A [sin(Theta - pi s) + sin(pi s)]``, ``A = pi (1 - 2 s) / (2 sin(pi s))``,
which maps ``Theta = 2 pi s`` to the stroke reversal ``Theta' = pi``, is periodic and
infinitely differentiable (a piecewise-linear warp would make the pitch and elevation
rates jump at every reversal), and is monotonic for ``|A| < 1``, i.e. ``0.3 <= s <= 0.7``;
``s = 0.5`` is symmetric. With ``w`` the stroke waveform:

* stroke ``phi = bias + A w(Theta')``: ``w = -cos`` (``sinusoid``) or the smoothed
  triangle ``w = -asin(K cos Theta') / asin(K)`` (``triangle``, ``0 < K < 1``; Berman &
  Wang 2007, JFM 582:153);
* pitch ``psi = pitch_bias + P tanh(C sin(Theta' + delta)) / tanh(C)`` (``C -> 0`` is a
  sinusoid, large ``C`` a square wave; ``delta > 0`` advances the wing rotation);
* elevation ``theta = E cos(h Theta' + epsilon)``, ``h`` = 1 (oval) or 2 (figure-eight).

Commands do not jump: each command parameter passes a critically damped second-order
filter with time constant ``tau`` (so value and rate are continuous) and the phase
integrates the filtered frequency.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import TYPE_CHECKING

import numpy as np
from numba import njit

if TYPE_CHECKING:
    from fwavsim.config.schema import VehicleConfig

# Command vector layout (see WingbeatCommand).
CMD_FREQUENCY = 0
CMD_AMPLITUDE = 1
CMD_DIFF_AMPLITUDE = 2
CMD_BIAS = 3
CMD_SPLIT = 4
CMD_DIFF_SPLIT = 5
CMD_PITCH_BIAS = 6
CMD_DIFF_PITCH_BIAS = 7
CMD_SIZE = 8

# Shape vector layout.
SHAPE_WAVEFORM = 0  # 0 sinusoid, 1 smoothed triangle
SHAPE_STROKE_K = 1
SHAPE_PITCH_AMPLITUDE = 2
SHAPE_PITCH_C = 3
SHAPE_ROTATION_PHASE = 4
SHAPE_ELEVATION_AMPLITUDE = 5
SHAPE_ELEVATION_PHASE = 6
SHAPE_ELEVATION_HARMONIC = 7
SHAPE_SIZE = 8

WAVEFORMS = {"sinusoid": 0, "triangle": 1}


@dataclass(frozen=True)
class WingbeatCommand:
    """What a controller sets: the wingbeat of both wings (SI units, angles in rad).

    ``differential_*`` split a quantity between the wings: the left wing gets
    ``value + differential/2``, the right ``value - differential/2``. A positive
    ``differential_amplitude`` therefore rolls the vehicle right-side down (positive
    moment about body +x); a positive ``bias`` moves the mean stroke angle forward
    (nose-up pitch moment, negative about body +y).
    """

    frequency_hz: float
    amplitude_rad: float
    differential_amplitude_rad: float = 0.0
    bias_rad: float = 0.0
    split_cycle: float = 0.5
    differential_split_cycle: float = 0.0
    pitch_bias_rad: float = 0.0
    differential_pitch_bias_rad: float = 0.0

    def as_array(self) -> np.ndarray:
        """The command as the kernel's float64 vector (layout ``CMD_*``)."""
        # Listed, not dataclasses.astuple: that deep-copies each field (10x slower).
        return np.array(
            [
                self.frequency_hz,
                self.amplitude_rad,
                self.differential_amplitude_rad,
                self.bias_rad,
                self.split_cycle,
                self.differential_split_cycle,
                self.pitch_bias_rad,
                self.differential_pitch_bias_rad,
            ],
            dtype=float,
        )

    @classmethod
    def from_array(cls, values: np.ndarray) -> WingbeatCommand:
        return cls(*(float(v) for v in values))


@njit(cache=True)
def filter_commands(x, v, target, dt, tau):
    """Advance the critically damped filters ``(x, v)`` towards ``target`` by ``dt`` [s].

    Exact solution of ``x'' = -(2/tau) x' - (x - target)/tau^2`` over one step.
    """
    w = 1.0 / tau
    decay = math.exp(-w * dt)
    for i in range(x.size):
        e0 = x[i] - target[i]
        v0 = v[i]
        k = v0 + w * e0
        x[i] = target[i] + (e0 + k * dt) * decay
        v[i] = (v0 - w * k * dt) * decay


def clip_command(c: np.ndarray, vehicle: VehicleConfig) -> np.ndarray:
    """Command vector ``c`` (``CMD_*`` order; or an (n, 8) array of them) within the
    vehicle's limits: the frequency band; |bias| <= half the stroke limit (1 deg margin),
    |differential| <= half of it, the amplitude in [0.05 rad, what the bias and
    differential leave]; split cycle 0.3-0.7, its differential +-0.2; pitch bias +-half
    the pitch limit, its differential +-a quarter."""
    wb = vehicle.wingbeat
    limit = math.radians(vehicle.joints.stroke_limit_deg - 1.0)
    pitch = math.radians(vehicle.joints.pitch_limit_deg)
    out = np.array(c, dtype=float)
    x = out.T  # rows: channels
    x[0] = np.clip(x[0], wb.min_frequency_hz, wb.max_frequency_hz)
    x[3] = np.clip(x[3], -0.5 * limit, 0.5 * limit)
    x[2] = np.clip(x[2], -0.5 * limit, 0.5 * limit)
    x[1] = np.clip(x[1], 0.05, np.maximum(0.05, limit - np.abs(x[3]) - np.abs(x[2]) / 2))
    x[4] = np.clip(x[4], 0.3, 0.7)
    x[5] = np.clip(x[5], -0.2, 0.2)
    x[6] = np.clip(x[6], -0.5 * pitch, 0.5 * pitch)
    x[7] = np.clip(x[7], -0.25 * pitch, 0.25 * pitch)
    return out


SPLIT_MIN, SPLIT_MAX = 0.3, 0.7


def _per_wing(out: list, mean: int, diff: int, low: float, high: float) -> None:
    """Hold each wing's ``value +- differential/2`` of ``out`` within [low, high]; a pair
    already within is left untouched (not re-rounded)."""
    left, right = out[mean] + 0.5 * out[diff], out[mean] - 0.5 * out[diff]
    if low <= min(left, right) and max(left, right) <= high:
        return
    left, right = min(max(left, low), high), min(max(right, low), high)
    out[mean], out[diff] = 0.5 * (left + right), left - right


def vehicle_limits(c: np.ndarray, vehicle: VehicleConfig) -> np.ndarray:
    """Command vector ``c`` (``CMD_*`` order) within what the vehicle can fly, the limits
    :meth:`~fwavsim.sim.simulator.Simulator.set_command` enforces, each wing on its own
    (a wing gets ``value +- differential/2``): the frequency from 0 (wings held still) to
    the band's top; each wing's split cycle
    in [``SPLIT_MIN``, ``SPLIT_MAX``] (where the wing references hold it too); each
    wing's stroke, ``|bias| + |amplitude|``, within the stroke joint's limit; and with a
    driven pitch joint, each wing's pitch bias plus the pitch amplitude within the pitch
    joint's. A wing within its limits keeps its value. Wider than :func:`clip_command`'s
    margins for the stroke; narrower for the pitch bias, which that allows to half the
    joint's limit whatever the pitch amplitude. Raises ValueError for a non-finite channel."""
    return np.array(_limited(np.asarray(c, dtype=float).tolist(), vehicle))


def _limited(requested: list[float], vehicle: VehicleConfig) -> list[float]:
    """:func:`vehicle_limits` on a list of the channels (a new list)."""
    out = list(requested)
    if not all(map(math.isfinite, out)):
        k = next(k for k, x in enumerate(out) if not math.isfinite(x))
        name = fields(WingbeatCommand)[k].name
        raise ValueError(f"wingbeat command {name} is {out[k]}: it must be finite")
    wb, joints = vehicle.wingbeat, vehicle.joints
    # 0 Hz is wings held still (a glide, a test of the sensors); else up to the band's top.
    out[CMD_FREQUENCY] = min(max(out[CMD_FREQUENCY], 0.0), wb.max_frequency_hz)
    _per_wing(out, CMD_SPLIT, CMD_DIFF_SPLIT, SPLIT_MIN, SPLIT_MAX)
    stroke = math.radians(joints.stroke_limit_deg)
    out[CMD_BIAS] = min(max(out[CMD_BIAS], -stroke), stroke)
    reach = stroke - abs(out[CMD_BIAS])
    _per_wing(out, CMD_AMPLITUDE, CMD_DIFF_AMPLITUDE, -reach, reach)
    if joints.pitch == "driven":
        spare = max(0.0, math.radians(joints.pitch_limit_deg - wb.pitch_amplitude_deg))
        _per_wing(out, CMD_PITCH_BIAS, CMD_DIFF_PITCH_BIAS, -spare, spare)
    return out


def held_to_limits(c: np.ndarray, vehicle: VehicleConfig) -> tuple[np.ndarray, bool]:
    """Command vector ``c`` within :func:`vehicle_limits`, and whether that changed it."""
    requested = np.asarray(c, dtype=float).tolist()
    limited = _limited(requested, vehicle)
    return np.array(limited), limited != requested


@njit(cache=True)
def _warp(phase, split):
    """Warped phase Theta', d Theta'/d Theta and d Theta'/d s for split-cycle fraction s."""
    ps = math.pi * split
    sin_ps, cos_ps = math.sin(ps), math.cos(ps)
    amp = math.pi * (1.0 - 2.0 * split) / (2.0 * sin_ps)
    damp = (
        -math.pi * (2.0 * sin_ps + math.pi * (1.0 - 2.0 * split) * cos_ps) / (2.0 * sin_ps * sin_ps)
    )
    x = phase - ps
    bump = math.sin(x) + sin_ps
    return (
        phase + amp * bump,
        1.0 + amp * math.cos(x),
        damp * bump + amp * math.pi * (cos_ps - math.cos(x)),
    )


@njit(cache=True)
def _stroke_waveform(waveform, k, x):
    """Stroke waveform w(x) in [-1, 1] and dw/dx."""
    if waveform == 1 and k > 1e-6:
        ak = math.asin(k)
        cx = math.cos(x)
        return -math.asin(k * cx) / ak, k * math.sin(x) / (ak * math.sqrt(1.0 - k * k * cx * cx))
    return -math.cos(x), math.sin(x)


@njit(cache=True)
def _pitch_waveform(c, x):
    """Pitch waveform g(x) in [-1, 1] and dg/dx."""
    if c > 1e-6:
        th = math.tanh(c * math.sin(x))
        tc = math.tanh(c)
        return th / tc, c * math.cos(x) * (1.0 - th * th) / tc
    return math.sin(x), math.cos(x)


@njit(cache=True, inline="always")
def _split_of(cmd, cmd_rate, half):
    """Split-cycle fraction and its rate of the wing on side ``half`` (+-1/2), held at the
    limits (where it does not move)."""
    split = cmd[CMD_SPLIT] + half * cmd[CMD_DIFF_SPLIT]
    split_rate = cmd_rate[CMD_SPLIT] + half * cmd_rate[CMD_DIFF_SPLIT]
    if split < SPLIT_MIN or split > SPLIT_MAX:
        split = min(max(split, SPLIT_MIN), SPLIT_MAX)
        split_rate = 0.0
    return split, split_rate


@njit(cache=True)
def _waveforms(phase, split, shape):
    """The wing-independent part of the reference: warped phase, d/d phase, d/d split; the
    stroke waveform and its derivative; cos and sin of the elevation argument; the pitch
    waveform and its derivative."""
    xw, dxw, dxw_ds = _warp(phase, split)
    w, dw = _stroke_waveform(int(shape[SHAPE_WAVEFORM]), shape[SHAPE_STROKE_K], xw)
    arg = shape[SHAPE_ELEVATION_HARMONIC] * xw + shape[SHAPE_ELEVATION_PHASE]
    g, dg = _pitch_waveform(shape[SHAPE_PITCH_C], xw + shape[SHAPE_ROTATION_PHASE])
    return xw, dxw, dxw_ds, w, dw, math.cos(arg), math.sin(arg), g, dg


@njit(cache=True, inline="always")
def _wing_angles(cmd, cmd_rate, shape, half, split_rate, wave, q, qd, o):
    """One wing's (phi, theta, psi) and rates into ``q[o:o+3]``, ``qd[o:o+3]`` from its
    :func:`_waveforms`."""
    _, dxw, dxw_ds, w, dw, ce, se, g, dg = wave
    amp = cmd[CMD_AMPLITUDE] + half * cmd[CMD_DIFF_AMPLITUDE]
    amp_rate = cmd_rate[CMD_AMPLITUDE] + half * cmd_rate[CMD_DIFF_AMPLITUDE]
    pitch_bias = cmd[CMD_PITCH_BIAS] + half * cmd[CMD_DIFF_PITCH_BIAS]
    pitch_bias_rate = cmd_rate[CMD_PITCH_BIAS] + half * cmd_rate[CMD_DIFF_PITCH_BIAS]
    omega = 2.0 * math.pi * cmd[CMD_FREQUENCY]
    xdot = dxw * omega + dxw_ds * split_rate
    q[o] = cmd[CMD_BIAS] + amp * w
    qd[o] = cmd_rate[CMD_BIAS] + amp_rate * w + amp * dw * xdot
    q[o + 1] = shape[SHAPE_ELEVATION_AMPLITUDE] * ce
    qd[o + 1] = -shape[SHAPE_ELEVATION_AMPLITUDE] * shape[SHAPE_ELEVATION_HARMONIC] * se * xdot
    q[o + 2] = pitch_bias + shape[SHAPE_PITCH_AMPLITUDE] * g
    qd[o + 2] = pitch_bias_rate + shape[SHAPE_PITCH_AMPLITUDE] * dg * xdot


@njit(cache=True)
def wing_references(phase, cmd, cmd_rate, shape, q, qd):
    """Reference (phi, theta, psi) [rad] of the left then the right wing into ``q[0:6]``
    and their rates [rad/s] into ``qd[0:6]``.

    ``phase`` [rad] in [0, 2 pi); ``cmd``/``cmd_rate``: filtered command vector and its
    time derivative; ``shape``: shape vector. The waveforms (12 transcendental calls) are
    evaluated once when both wings have the same split cycle, the usual case."""
    split_l, rate_l = _split_of(cmd, cmd_rate, 0.5)
    split_r, rate_r = _split_of(cmd, cmd_rate, -0.5)
    wave = _waveforms(phase, split_l, shape)
    _wing_angles(cmd, cmd_rate, shape, 0.5, rate_l, wave, q, qd, 0)
    if split_r != split_l:
        wave = _waveforms(phase, split_r, shape)
    _wing_angles(cmd, cmd_rate, shape, -0.5, rate_r, wave, q, qd, 3)


@njit(cache=True)
def advance_phase(phase, frequency, dt):
    """Phase [rad] after ``dt`` [s] at ``frequency`` [Hz], wrapped to [0, 2 pi); and whether
    it wrapped (a new wingbeat began)."""
    p = phase + 2.0 * math.pi * frequency * dt
    two_pi = 2.0 * math.pi
    if p >= two_pi:
        return p - two_pi * math.floor(p / two_pi), True
    return p, False
