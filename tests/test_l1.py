"""L1 adaptive augmentation (fwavsim.control.l1): it cuts the baseline's steady error in a
crosswind step, on pid-gs it improves the figure-eight (the scheduled drag is known to its
predictor, not estimated a second time), and it is wired from the config."""

import warnings

import numpy as np
import pytest

from fwavsim.config.loader import episode_from_dict, load_episode
from fwavsim.config.schema import L1ControllerConfig, PidGsControllerConfig
from fwavsim.control.hover import HoverPID
from fwavsim.control.l1 import L1Augmented
from fwavsim.control.pid_gs import PidGs
from fwavsim.io.sinks import MemorySink
from fwavsim.pipeline import build_episode
from fwavsim.sim.episode import run_episode
from fwavsim.studies.control.study import study_wind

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


def _figure_eight(controller: dict, duration_s: float, wind: dict | None = None, seed: int = 0):
    """Position RMSE [m] of ``controller`` (a config table) on the ``control-figure-eight``
    episode over ``duration_s`` [s] (still air unless ``wind``), and the controller."""
    base = load_episode("control-figure-eight").model_dump(mode="json")
    data = {**base, "duration_s": duration_s, "controller": controller}
    if wind is not None:
        data["wind"] = wind
    cfg = episode_from_dict(data)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the default schedule stops short of 8 m/s
        setup = build_episode(cfg, seed)
    summary = run_episode(cfg, setup.sim, setup.controller, setup.reference, [])
    assert summary.termination_reason == "duration"
    return summary.stats["position_error_rms_m"], setup.controller


def test_l1_on_pid_gs_flies_the_figure_eight_in_still_air():
    """Measured 2026-12-15 (10 s: the ramp and one lap): pid-gs 0.023 m, L1 on pid-gs
    0.0105 m (0.0072 m before pid-gs modelled the drag across the heading, 0.080 m when
    L1's predictor left out the modelled drag and compensated it a second time)."""
    gs, _ = _figure_eight({"type": "pid-gs"}, 10.0)
    l1, controller = _figure_eight({"type": "l1", "baseline": "pid-gs"}, 10.0)
    assert isinstance(controller, L1Augmented) and isinstance(controller.baseline, PidGs)
    assert l1 <= 0.6 * gs, (l1, gs)
    assert 0.002 < l1 < 0.015, l1


def test_l1_and_pid_gs_in_a_3_m_s_wind():
    """The study's 3 m/s wind (turbulence and a gust), seed 1. Measured 2026-12-25 over
    18 s: pid-gs 0.076 m, L1 on pid-gs 0.073 m (its compensation fades out above 1-2 m/s
    of airspeed; 0.081 m before that schedule). Once pid-gs scheduled flight in every
    direction (it was 0.169 m with the schedule along the heading only, and L1 then halved
    it), L1 no longer improves on it here (docs/control.md)."""
    gs, _ = _figure_eight({"type": "pid-gs"}, 18.0, study_wind(3.0), seed=1)
    l1, _ = _figure_eight({"type": "l1", "baseline": "pid-gs"}, 18.0, study_wind(3.0), seed=1)
    assert gs < 0.1, gs
    assert l1 < 0.13, l1
    assert min(gs, l1) > 0.03  # the wind is felt (the checks are not vacuous)


def test_l1_config_is_bounded():
    from fwavsim.config.loader import ConfigError

    with pytest.raises(ConfigError, match=r"controller\.l1\.force_cutoff_hz"):
        short_episode(controller={"type": "l1", "force_cutoff_hz": 0.0})
    with pytest.raises(ConfigError, match=r"controller\.l1\.baseline"):
        short_episode(controller={"type": "l1", "baseline": "nmpc"})


def test_l1_config_picks_its_baseline():
    """The union tells l1 from pid-gs by ``type`` (L1's config subclasses pid-gs's), and
    ``baseline`` picks the controller that L1 wraps."""
    gs = short_episode(controller={"type": "pid-gs"}).controller
    assert type(gs) is PidGsControllerConfig
    l1 = short_episode(controller={"type": "l1"}).controller
    assert isinstance(l1, L1ControllerConfig) and l1.baseline == "hover-pid"
    controller = build_episode(short_episode(controller={"type": "l1"}), 0).controller
    assert type(controller.baseline) is HoverPID
