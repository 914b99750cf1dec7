"""Record layouts the simulator emits: the state stream (one row per logged tick) and the
cycle-averaged force stream (one row per completed wingbeat). Column names carry units
in ``docs/data.md``; vectors are world-frame unless the name says ``body``.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from fwavsim.aero import blade_element as B
from fwavsim.sim import kernels as K

if TYPE_CHECKING:
    from fwavsim.sim.simulator import Simulator


def _xyz(name: str) -> list[str]:
    return [f"{name}_x", f"{name}_y", f"{name}_z"]


STATE_COLUMNS: list[str] = [
    "px", "py", "pz", "qw", "qx", "qy", "qz", "vx", "vy", "vz", "wx", "wy", "wz",
    "phi_l", "theta_l", "psi_l", "phi_r", "theta_r", "psi_r", "wingbeat_phase",
    *_xyz("lift_l"), *_xyz("drag_l"), *_xyz("lift_r"), *_xyz("drag_r"),
    "signed_lift_l", "signed_lift_r",
    *_xyz("body_drag"), *_xyz("aero_force"), *_xyz("aero_torque"),
    "aoa_l", "aoa_r", "airspeed_l", "airspeed_r",
    *_xyz("wind_l"), *_xyz("wind_r"), *_xyz("wind_body"),
]  # fmt: skip

CYCLE_COLUMNS: list[str] = [
    "t_end_us", "frequency_hz",
    *_xyz("lift_l"), *_xyz("drag_l"), *_xyz("force_l"),
    *_xyz("lift_r"), *_xyz("drag_r"), *_xyz("force_r"),
    "signed_lift_l", "signed_lift_r",
    *_xyz("body_drag"), *_xyz("aero_force"), *_xyz("aero_torque"),
]  # fmt: skip

_W = B.WING_OUT_SIZE
# Channel indices copied into the state row after the kinematics, in STATE_COLUMNS order.
_STATE_CHANNELS = np.array(
    [
        *range(B.OUT_LIFT, B.OUT_LIFT + 3), *range(B.OUT_DRAG, B.OUT_DRAG + 3),
        *range(_W + B.OUT_LIFT, _W + B.OUT_LIFT + 3), *range(_W + B.OUT_DRAG, _W + B.OUT_DRAG + 3),
        K.CH_SIGNED_LIFT, K.CH_SIGNED_LIFT + 1,
        *range(K.CH_BODY_DRAG, K.CH_BODY_DRAG + 3), *range(K.CH_AERO_FORCE, K.CH_AERO_FORCE + 3),
        *range(K.CH_AERO_TORQUE, K.CH_AERO_TORQUE + 3),
        B.OUT_AOA, _W + B.OUT_AOA, B.OUT_AIRSPEED, _W + B.OUT_AIRSPEED,
        *range(K.CH_WIND, K.CH_WIND + 9),
    ]
)  # fmt: skip
_CYCLE_CHANNELS = np.array(
    [
        *range(B.OUT_LIFT, B.OUT_LIFT + 3), *range(B.OUT_DRAG, B.OUT_DRAG + 3),
        *range(B.OUT_FORCE, B.OUT_FORCE + 3),
        *range(_W + B.OUT_LIFT, _W + B.OUT_LIFT + 3), *range(_W + B.OUT_DRAG, _W + B.OUT_DRAG + 3),
        *range(_W + B.OUT_FORCE, _W + B.OUT_FORCE + 3),
        K.CH_SIGNED_LIFT, K.CH_SIGNED_LIFT + 1,
        *range(K.CH_BODY_DRAG, K.CH_BODY_DRAG + 3), *range(K.CH_AERO_FORCE, K.CH_AERO_FORCE + 3),
        *range(K.CH_AERO_TORQUE, K.CH_AERO_TORQUE + 3),
    ]
)  # fmt: skip
_N_KIN = 20  # columns before the channel block: pose, twist, 6 joint angles, phase
assert _N_KIN + _STATE_CHANNELS.size == len(STATE_COLUMNS)
assert 2 + _CYCLE_CHANNELS.size == len(CYCLE_COLUMNS)


def fill_state_row(sim: Simulator, row: np.ndarray) -> None:
    """Write the state at the current step's start time into ``row`` (STATE_COLUMNS)."""
    s = sim.base_state()
    row[0:3] = s.position_m
    row[3:7] = s.quaternion_wxyz
    row[7:10] = s.velocity_m_s
    row[10:13] = s.angular_velocity_rad_s
    row[13:19] = sim.wing_angles()
    row[19] = sim.phase_rad
    row[_N_KIN:] = sim.channels[_STATE_CHANNELS]


def cycle_row(end_s: float, frequency_hz: float, mean_channels: np.ndarray) -> np.ndarray:
    """A CYCLE_COLUMNS row (without the start time, which is the row's timestamp)."""
    row = np.empty(len(CYCLE_COLUMNS))
    row[0] = round(end_s * 1e6)
    row[1] = frequency_hz
    row[2:] = mean_channels[_CYCLE_CHANNELS]
    return row
