"""L1 adaptive augmentation (fwavsim.control.l1): it cuts the baseline's steady error in a
crosswind step, and it is wired from the config."""

import numpy as np
import pytest

from fwavsim.control.l1 import L1Augmented
from fwavsim.io.sinks import MemorySink
from fwavsim.pipeline import build_episode
from fwavsim.sim.episode import run_episode

from .conftest import short_episode


class StepWind:
    """Still air until ``t0_s`` [s], then ``velocity`` [m/s] everywhere (a user field)."""

    uniform = True

    def __init__(self, t0_s: float, velocity):
        self.t0_s, self.velocity = t0_s, np.asarray(velocity, dtype=float)

    def sample(self, points: np.ndarray, t: float) -> np.ndarray:
        v = self.velocity if t >= self.t0_s else np.zeros(3)
        return np.tile(v, (len(points), 1))


def _hover_error(controller: str) -> tuple[np.ndarray, np.ndarray, object]:
    """Position error [m] at the controller's updates and their times [s]: hover at 1 m,
    a 2 m/s crosswind (+y) switched on at 1 s."""
    cfg = short_episode(duration_s=4.0, controller={"type": controller})
    setup = build_episode(cfg, 0, wind=StepWind(1.0, (0.0, 2.0, 0.0)))
    sink = MemorySink()
    summary = run_episode(cfg, setup.sim, setup.controller, setup.reference, [sink])
    assert summary.termination_reason == "duration"
    t_state, state = sink.table("state")
    t_ctrl, control = sink.table("control")
    at = np.clip(np.searchsorted(t_state, t_ctrl), 0, len(t_state) - 1)
    error = np.linalg.norm(state[at, 0:3] - control[:, 0:3], axis=1)
    return error, t_ctrl / 1e6, setup.controller


def test_l1_cuts_the_steady_crosswind_error_of_its_baseline():
    base, t, _ = _hover_error("hover-pid")
    l1, _, controller = _hover_error("l1")
    assert isinstance(controller, L1Augmented)
    steady = t >= 3.0  # 2 s after the step
    rms_base = np.sqrt(np.mean(base[steady] ** 2))
    rms_l1 = np.sqrt(np.mean(l1[steady] ** 2))
    # Measured 2026-12-15: 5.5 cm for the baseline, 0.32 cm with L1 (-94 %); the issue
    # asks for at least -30 %.
    assert rms_l1 <= 0.7 * rms_base, (rms_base, rms_l1)
    assert rms_base > 0.02  # the baseline does feel the step (the check is not vacuous)
    # The estimated disturbance is the wind's push, +y (the compensation is its opposite).
    assert controller.force[1] > 0.0 and abs(controller.force[1]) > abs(controller.force[0])


def test_l1_config_is_bounded():
    from fwavsim.config.loader import ConfigError

    with pytest.raises(ConfigError, match=r"controller\.l1\.force_cutoff_hz"):
        short_episode(controller={"type": "l1", "force_cutoff_hz": 0.0})
