"""Each controller of the control benchmark flies one lap of its figure-eight (the
``control-figure-eight`` episode: 2 x 1 m, 8 s a lap, a 2 s start) in still air."""

import pytest

from fwavsim.config.loader import episode_from_dict, load_episode
from fwavsim.pipeline import build_episode
from fwavsim.sim.episode import run_episode

# Position RMSE [m] measured 2026-12-15 over 10 s (the ramp and one lap) on the 2-core VM,
# and the bound (about 1.5 x): hover-pid 0.088, l1 0.0069, nmpc 0.022, pid-gs 0.033. ppo,
# the shipped policy (a residual on pid-gs, docs/rl.md), is held to pid-gs's bound.
BOUNDS = {"hover-pid": 0.13, "l1": 0.011, "nmpc": 0.035, "pid-gs": 0.05, "ppo": 0.05}


@pytest.mark.parametrize("controller", sorted(BOUNDS))
def test_each_controller_flies_the_figure_eight_in_still_air(controller):
    if controller == "nmpc":
        pytest.importorskip("casadi")
    base = load_episode("control-figure-eight").model_dump(mode="json")
    cfg = episode_from_dict({**base, "duration_s": 10.0, "controller": {"type": controller}})
    setup = build_episode(cfg, 0)
    summary = run_episode(cfg, setup.sim, setup.controller, setup.reference, [])
    assert summary.termination_reason == "duration"
    rmse = summary.stats["position_error_rms_m"]
    assert rmse < BOUNDS[controller], rmse
    assert rmse > 0.2 * BOUNDS[controller]  # the bound is not far above what it does


def test_the_controller_benchmark_runs():
    """``fwavsim bench --control``'s measurement (its figures go to docs/performance.md)."""
    from fwavsim.diagnostics.bench import bench_controllers

    result = bench_controllers(controllers=("hover-pid",), duration_s=0.2, seconds=0.05)
    assert set(result.update_s) == {"hover-pid"} and result.update_s["hover-pid"] > 0
    assert result.sim_s_per_wall_s["hover-pid"] > 0 and result.bare_step_s > 0
