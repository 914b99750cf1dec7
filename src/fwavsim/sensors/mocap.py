"""A motion-capture system (Vicon, OptiTrack): the fuselage's pose as the lab's tracker
reports it, the input FWAV labs fly their controllers on.

Each frame at rate ``1/T`` measures the pose at its capture tick: position ``p + n_p``
(``n_p ~ N(0, sigma_p^2)`` per axis, world) and attitude ``q (x) exp(n_q)`` (``n_q ~ N(0,
sigma_q^2)`` per axis, a small rotation in the body frame), the tracked rigid body being
the fuselage frame (the marker frame calibrated to it). Frames drop out in bursts, as
when markers are occluded: a frame starts a dropout with probability ``p_drop``, and a
dropout lasts a geometric number of frames of mean ``L``; a dropped frame has
``valid = 0`` and NaN pose. Every row carries the true pose of its capture tick
(``true_*``). The row is stamped at its capture tick; the system's
latency ``latency_s`` (camera exposure, processing, network) is when a consumer may use
it: :class:`fwavsim.control.estimator.MocapEkf` applies a frame only that long after
its capture. The true pose is in the state stream at the same tick.
"""

from __future__ import annotations

from typing import ClassVar

import mujoco
import numpy as np

from fwavsim.sensors.base import SensorClock


class MocapSensor:
    """The motion-capture system of the module docstring: frames at ``rate_hz`` [Hz]
    (``offset_s`` [s] before the first), ``position_sigma_m`` [m], ``attitude_sigma_rad``
    [rad], ``dropout_probability`` (a frame starting a dropout) and
    ``dropout_mean_frames`` (the mean dropout length), ``latency_s`` [s] (carried for the
    consumer), noise from ``rng``."""

    name = "mocap"
    columns: ClassVar[list[str]] = [
        *("px", "py", "pz", "qw", "qx", "qy", "qz", "valid"),
        *("true_px", "true_py", "true_pz", "true_qw", "true_qx", "true_qy", "true_qz"),
    ]

    def __init__(
        self,
        dt_s: float,
        rng: np.random.Generator,
        *,
        rate_hz: float = 100.0,
        offset_s: float = 0.0,
        latency_s: float = 0.01,
        position_sigma_m: float = 5e-4,
        attitude_sigma_rad: float = np.radians(0.2),
        dropout_probability: float = 0.01,
        dropout_mean_frames: float = 3.0,
    ):
        self.clock = SensorClock.from_rate(rate_hz, offset_s, dt_s)
        self.latency_ticks = round(latency_s / dt_s)
        self.position_sigma = position_sigma_m
        self.attitude_sigma = attitude_sigma_rad
        self.p_drop = dropout_probability
        # Each further frame of a dropout continues it with this probability (geometric
        # length of mean dropout_mean_frames).
        self.p_continue = 1.0 - 1.0 / dropout_mean_frames
        self.rng = rng
        self._rng_state = rng.bit_generator.state
        self._dropped = False

    def reset(self) -> None:
        """Back to the episode start: tracking, and the same draws as before."""
        self.rng.bit_generator.state = self._rng_state
        self._dropped = False

    def sample(self, sim) -> np.ndarray:
        """The frame (:attr:`columns`) of the fuselage pose at the simulator's tick. Draws
        eight uniforms and normals per frame in a fixed order, dropped or not."""
        u_drop, u_continue = self.rng.random(2)
        noise = self.rng.standard_normal(6)
        self._dropped = (u_continue < self.p_continue) if self._dropped else (u_drop < self.p_drop)
        state = sim.base_state()
        truth = [*state.position_m, *state.quaternion_wxyz]
        if self._dropped:
            return np.array([*([np.nan] * 7), 0.0, *truth])
        position = state.position_m + self.position_sigma * noise[:3]
        q = np.array(state.quaternion_wxyz, dtype=float)
        mujoco.mju_quatIntegrate(q, self.attitude_sigma * noise[3:], 1.0)  # q (x) exp(n_q)
        if q[0] < 0.0:
            q = -q
        return np.array([*position, *q, 1.0, *truth])
