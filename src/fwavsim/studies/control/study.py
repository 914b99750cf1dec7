"""The control benchmark's metrics (docs/control.md): tracking error, control effort,
wing power and success of one episode, from its files.

- ``rmse_m``: RMS of the position error |reference - position| at the controller's updates
  (the episode's ``position_error_rms_m``); ``max_error_m`` its maximum.
- ``effort``: the time mean, over the controller's updates, of the sum over the command's
  channels of the squared deviation from the hover trim, each normalised by its channel's
  range (:func:`channel_ranges`); 0 for a controller that never leaves the trim.
- ``power_w``: the mean mechanical power the six wing servos deliver [W].
- ``success``: the full duration flown (no termination limit: tilt, altitude, speed,
  contact) with the tracking error never above ``max_error_m`` (SUCCESS_MAX_ERROR_M).
- ``success_paper``: the paper's definition, the full duration flown within the attitude
  and altitude limits (no termination) whatever the tracking error.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from fwavsim.config.loader import ConfigError
from fwavsim.config.schema import VehicleConfig
from fwavsim.control.ppo import command_ranges
from fwavsim.io.reader import Episode
from fwavsim.sim.records import CONTROL_COLUMNS, POWER_COLUMNS

COMMAND_COLUMNS = [c for c in CONTROL_COLUMNS if c.startswith("cmd_")]
SERVO_POWER_COLUMNS = [c for c in POWER_COLUMNS if not c.startswith("power_aero")]
SUCCESS_MAX_ERROR_M = 0.5  # a run whose tracking error ever exceeds this has failed


def channel_ranges(vehicle: dict) -> np.ndarray:
    """The range of each command channel (COMMAND_COLUMNS order) of a vehicle (its config
    as in meta.json): :func:`fwavsim.control.ppo.command_ranges`, which the RL
    environments scale their actions by."""
    return command_ranges(VehicleConfig.model_validate(vehicle))


def trim_vector(trim: dict) -> np.ndarray:
    """The hover trim command of meta.json's ``trim`` in COMMAND_COLUMNS order."""
    c = trim["command"]
    return np.array(
        [
            c["frequency_hz"],
            c["amplitude_rad"],
            c["differential_amplitude_rad"],
            c["bias_rad"],
            c["split_cycle"],
            c["differential_split_cycle"],
            c["pitch_bias_rad"],
            c["differential_pitch_bias_rad"],
        ]
    )


def control_metrics(ep: Episode, max_error_m: float = SUCCESS_MAX_ERROR_M) -> dict:
    """The benchmark's metrics of episode ``ep`` (see the module docstring)."""
    meta = ep.meta
    control = ep.table("control")
    commands = np.column_stack([control[c] for c in COMMAND_COLUMNS])
    effort = float("nan")
    if meta.get("trim") is not None and len(commands):
        scaled = (commands - trim_vector(meta["trim"])) / channel_ranges(meta["config"]["vehicle"])
        effort = float(np.mean(np.sum(scaled**2, axis=1)))
    state = ep.table("state")
    power = sum(state[c] for c in SERVO_POWER_COLUMNS)
    stats = meta["stats"]
    completed = meta["termination"]["reason"] == "duration"
    return {
        "rmse_m": stats["position_error_rms_m"],
        "max_error_m": stats["position_error_max_m"],
        "effort": effort,
        "power_w": float(np.mean(power)) if len(state["t_us"]) else float("nan"),
        "success": bool(completed and stats["position_error_max_m"] <= max_error_m),
        "success_paper": bool(completed),
    }


# The study's wind (docs/control.md): a mean wind of the cell's speed from a direction
# drawn per episode, rising from zero over ONSET_S (the figure's start), fractal turbulence
# of TURBULENCE_INTENSITY times the mean speed per component, and one 1-cos crosswind gust
# of GUST_FRACTION times the mean speed.
ONSET_S = 2.0
TURBULENCE_INTENSITY = 0.15
GUST_FRACTION = 0.3
GUST_START_S = 4.0
GUST_DURATION_S = 1.0


def study_wind(
    speed_m_s: float,
    *,
    intensity: float = TURBULENCE_INTENSITY,
    gust_fraction: float = GUST_FRACTION,
    onset_s: float = ONSET_S,
) -> dict:
    """The wind table of a cell of mean speed ``speed_m_s`` [m/s] (TOML-shaped)."""
    turbulent = {
        "type": "fractal",
        "speed_m_s": speed_m_s,
        "direction_range_deg": [0.0, 360.0],
        "sigma_m_s": intensity * speed_m_s,
        "onset_s": onset_s,
    }
    if gust_fraction * speed_m_s <= 0.0:
        return turbulent
    gust = {
        "start_s": GUST_START_S,
        "duration_s": GUST_DURATION_S,
        "amplitude_m_s": gust_fraction * speed_m_s,
        "direction": [0.0, 1.0, 0.0],
    }
    return {"type": "sum", "fields": [turbulent, {"type": "gusts", "gusts": [gust]}]}


# Study names for controller configurations beyond a bare ``type``.
CONTROLLERS: dict[str, dict] = {
    "l1-pid-gs": {"type": "l1", "baseline": "pid-gs"},
}


def controller_table(name: str, own: dict | None = None) -> dict:
    """The controller table of study name ``name``: a CONTROLLERS entry; ``LABEL=config``,
    the episode config's own controller table ``own`` (any type; a row named LABEL);
    ``LABEL=PATH``, a ``ppo`` controller flying the policy file PATH; ``custom``, the
    config's controller where it is a custom one (a custom controller has no defaults:
    its factory is in the config); else the ``type`` of that name with its defaults."""
    if "=" in name:
        label, path = (part.strip() for part in name.split("=", 1))
        if not label or not path:
            raise ConfigError(f"controller {name!r}: LABEL=config or LABEL=POLICY.npz expected")
        if path == "config":
            if own is None:
                raise ConfigError(f"controller {label}=config: the episode has no controller")
            return dict(own)
        if not Path(path).is_file():
            raise ConfigError(f"controller {label}: no policy file {path!r}")
        return {"type": "ppo", "policy": path}
    if name == "custom":
        if own is None or own.get("type") != "custom":
            raise ConfigError(
                "controller custom: a custom controller's factory comes from the config: put "
                'controller = {type = "custom", factory = "file.py:make"} in CONFIG and '
                "name its row NAME=config (or custom)"
            )
        return dict(own)
    return dict(CONTROLLERS.get(name, {"type": name}))


def unflown_controller(base: dict, controllers: list[str]) -> str | None:
    """A line saying that the episode config ``base``'s controller is not among the rows
    ``controllers`` (where it is not the default one), or None."""
    from fwavsim.config.schema.episode import EpisodeConfig

    own = base.get("controller")
    default = EpisodeConfig.model_fields["controller"].default.model_dump(mode="json")
    if own is None or own == default:
        return None
    if any(c.split("=", 1)[-1].strip() == "config" or c == "custom" for c in controllers):
        return None
    return (
        f"note: the config's controller (type {own.get('type')}) is not a row of this study; "
        "add NAME=config to --controllers to fly it"
    )


def controller_label(name: str) -> str:
    """The row name of study name ``name`` (LABEL of ``LABEL=PATH``)."""
    return name.split("=", 1)[0].strip()


def control_cells(base: dict, controllers: list[str], winds: list[float], **wind_options):
    """The study's cells: every controller (a config ``type`` with its defaults, a
    CONTROLLERS name, ``LABEL=config`` for ``base``'s own controller, or ``LABEL=POLICY``:
    :func:`controller_table`) at every mean wind [m/s], on the episode table ``base``
    (TOML-shaped; its reference, vehicle, duration and seed)."""
    from fwavsim.config.loader import episode_from_dict
    from fwavsim.studies.runner import Cell

    return [
        Cell(
            {"controller": controller_label(c), "wind_m_s": float(w)},
            episode_from_dict(
                {
                    **base,
                    "controller": controller_table(c, base.get("controller")),
                    "wind": study_wind(float(w), **wind_options),
                }
            ),
        )
        for c in controllers
        for w in winds
    ]
