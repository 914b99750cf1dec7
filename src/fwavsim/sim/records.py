"""Record layouts the simulator emits: the state stream (one row per logged tick) and the
cycle-averaged force stream (one row per completed wingbeat). Column names carry units
in ``docs/data.md``; vectors are world-frame unless the name says ``body``.
"""

from __future__ import annotations

import numpy as np

from fwavsim.aero import blade_element as B
from fwavsim.sim import kernels as K


def _xyz(name: str) -> list[str]:
    return [f"{name}_x", f"{name}_y", f"{name}_z"]


# Aerodynamic power per wing, then each servo's power (0 for a passive joint) [W].
POWER_COLUMNS = [
    "power_aero_l",
    "power_aero_r",
    *(f"power_{k}_{w}" for w in "lr" for k in ("stroke", "elevation", "pitch")),
]

STATE_COLUMNS: list[str] = [
    "px",
    "py",
    "pz",
    "qw",
    "qx",
    "qy",
    "qz",
    "vx",
    "vy",
    "vz",
    "wx",
    "wy",
    "wz",
    "phi_l",
    "theta_l",
    "psi_l",
    "phi_r",
    "theta_r",
    "psi_r",
    "phi_dot_l",
    "theta_dot_l",
    "psi_dot_l",
    "phi_dot_r",
    "theta_dot_r",
    "psi_dot_r",
    "wingbeat_phase",
    *_xyz("lift_l"),
    *_xyz("drag_l"),
    *_xyz("lift_r"),
    *_xyz("drag_r"),
    "signed_lift_l",
    "signed_lift_r",
    *_xyz("body_drag"),
    *_xyz("aero_force"),
    *_xyz("aero_torque"),
    "aoa_l",
    "aoa_r",
    "airspeed_l",
    "airspeed_r",
    *_xyz("wind_l"),
    *_xyz("wind_r"),
    *_xyz("wind_body"),
    *_xyz("force_l"),
    *_xyz("torque_l"),
    *_xyz("force_r"),
    *_xyz("torque_r"),
    *_xyz("com"),
    *_xyz("added_mass_l"),
    *_xyz("added_mass_r"),
    *POWER_COLUMNS,
]

# One row per controller update: the reference it was given (world, SI; yaw [rad]) and the
# wingbeat command it returned (fwavsim.vehicle.kinematics.WingbeatCommand, rad and Hz).
CONTROL_COLUMNS: list[str] = [
    "ref_px",
    "ref_py",
    "ref_pz",
    "ref_vx",
    "ref_vy",
    "ref_vz",
    "ref_ax",
    "ref_ay",
    "ref_az",
    "ref_yaw",
    "cmd_frequency_hz",
    "cmd_amplitude",
    "cmd_differential_amplitude",
    "cmd_bias",
    "cmd_split_cycle",
    "cmd_differential_split_cycle",
    "cmd_pitch_bias",
    "cmd_differential_pitch_bias",
]

CYCLE_COLUMNS: list[str] = [
    "t_end_us",
    "frequency_hz",
    *_xyz("lift_l"),
    *_xyz("drag_l"),
    *_xyz("force_l"),
    *_xyz("lift_r"),
    *_xyz("drag_r"),
    *_xyz("force_r"),
    "signed_lift_l",
    "signed_lift_r",
    *_xyz("body_drag"),
    *_xyz("aero_force"),
    *_xyz("aero_torque"),
    *_xyz("torque_l"),
    *_xyz("torque_r"),
    *_xyz("added_mass_l"),
    *_xyz("added_mass_r"),
    *_xyz("added_mass_torque_l"),
    *_xyz("added_mass_torque_r"),
    *POWER_COLUMNS,
]

_W = B.WING_OUT_SIZE
_POWER_CHANNELS = [B.OUT_POWER, _W + B.OUT_POWER, *range(K.CH_JOINT_POWER, K.CH_JOINT_POWER + 6)]
# Channel indices copied into a state row after its kinematic columns, in STATE_COLUMNS order.
STATE_CHANNELS = np.array(
    [
        *range(B.OUT_LIFT, B.OUT_LIFT + 3),
        *range(B.OUT_DRAG, B.OUT_DRAG + 3),
        *range(_W + B.OUT_LIFT, _W + B.OUT_LIFT + 3),
        *range(_W + B.OUT_DRAG, _W + B.OUT_DRAG + 3),
        K.CH_SIGNED_LIFT,
        K.CH_SIGNED_LIFT + 1,
        *range(K.CH_BODY_DRAG, K.CH_BODY_DRAG + 3),
        *range(K.CH_AERO_FORCE, K.CH_AERO_FORCE + 3),
        *range(K.CH_AERO_TORQUE, K.CH_AERO_TORQUE + 3),
        B.OUT_AOA,
        _W + B.OUT_AOA,
        B.OUT_AIRSPEED,
        _W + B.OUT_AIRSPEED,
        *range(K.CH_WIND, K.CH_WIND + 9),
        *range(B.OUT_FORCE, B.OUT_FORCE + 3),
        *range(K.CH_WING_TORQUE, K.CH_WING_TORQUE + 3),
        *range(_W + B.OUT_FORCE, _W + B.OUT_FORCE + 3),
        *range(K.CH_WING_TORQUE + 3, K.CH_WING_TORQUE + 6),
        *range(K.CH_COM, K.CH_COM + 3),
        *range(B.OUT_ADDED_MASS, B.OUT_ADDED_MASS + 3),
        *range(_W + B.OUT_ADDED_MASS, _W + B.OUT_ADDED_MASS + 3),
        *_POWER_CHANNELS,
    ]
)
CYCLE_CHANNELS = np.array(
    [
        *range(B.OUT_LIFT, B.OUT_LIFT + 3),
        *range(B.OUT_DRAG, B.OUT_DRAG + 3),
        *range(B.OUT_FORCE, B.OUT_FORCE + 3),
        *range(_W + B.OUT_LIFT, _W + B.OUT_LIFT + 3),
        *range(_W + B.OUT_DRAG, _W + B.OUT_DRAG + 3),
        *range(_W + B.OUT_FORCE, _W + B.OUT_FORCE + 3),
        K.CH_SIGNED_LIFT,
        K.CH_SIGNED_LIFT + 1,
        *range(K.CH_BODY_DRAG, K.CH_BODY_DRAG + 3),
        *range(K.CH_AERO_FORCE, K.CH_AERO_FORCE + 3),
        *range(K.CH_AERO_TORQUE, K.CH_AERO_TORQUE + 3),
        *range(K.CH_WING_TORQUE, K.CH_WING_TORQUE + 6),
        *range(B.OUT_ADDED_MASS, B.OUT_ADDED_MASS + 3),
        *range(_W + B.OUT_ADDED_MASS, _W + B.OUT_ADDED_MASS + 3),
        *range(B.OUT_AM_TORQUE, B.OUT_AM_TORQUE + 3),
        *range(_W + B.OUT_AM_TORQUE, _W + B.OUT_AM_TORQUE + 3),
        *_POWER_CHANNELS,
    ]
)
# Pose, twist, 6 joint angles and their rates, phase (filled in kernels.advance).
N_KINEMATIC_COLUMNS = 26
assert N_KINEMATIC_COLUMNS + STATE_CHANNELS.size == len(STATE_COLUMNS)
assert 2 + CYCLE_CHANNELS.size == len(CYCLE_COLUMNS)  # t_end_us, frequency_hz, channels
