"""The NMPC controller (fwavsim.control.nmpc): its identified model against the simulator,
hover and waypoint tracking in still air, and its solve times."""

from dataclasses import replace

import mujoco
import numpy as np
import pytest

from fwavsim.config.schema import NmpcControllerConfig
from fwavsim.io.sinks import MemorySink
from fwavsim.pipeline import build_episode
from fwavsim.sim.episode import run_episode
from fwavsim.sim.records import STATE_COLUMNS
from fwavsim.sim.simulator import VehicleState
from tests.conftest import short_episode

pytest.importorskip("casadi")

from fwavsim.control.nmpc import P_FORCE, NmpcController, euler_zyx

MOVE = {
    "type": "waypoints",
    "waypoints": [
        {"t_s": 0.5, "position_m": [0.0, 0.0, 1.0]},
        {"t_s": 2.0, "position_m": [0.3, 0.2, 1.1]},
    ],
}


@pytest.fixture(scope="module")
def tracked():
    """4 s of the NMPC on the default vehicle: hover, then a 0.38 m move over 1.5 s."""
    cfg = short_episode(duration_s=4.0, reference=MOVE)
    setup = build_episode(cfg)
    controller = NmpcController.from_trim(setup.trim, cfg.vehicle)
    sink = MemorySink()
    summary = run_episode(cfg, setup.sim, controller, setup.reference, [sink])
    return setup, controller, sink, summary


def _model_states(rows: np.ndarray) -> np.ndarray:
    """Model states (p, v, roll/pitch/yaw, w) of state rows."""
    eta = [euler_zyx(VehicleState(r[0:3], r[3:7], r[7:10], r[10:13]).rotation) for r in rows]
    return np.hstack([rows[:, 0:3], rows[:, 7:10], np.array(eta), rows[:, 10:13]])


class _StepAfter:
    """The NMPC until ``t_step_s``, then its last command plus ``step`` held open loop."""

    def __init__(self, controller: NmpcController, t_step_s: float, step: np.ndarray):
        self.controller, self.t_step, self.step = controller, t_step_s, step
        self.rate_hz = controller.rate_hz
        self.held = None

    def update(self, t_s, state, reference):
        if t_s < self.t_step - 1e-9:
            return self.controller.update(t_s, state, reference)
        if self.held is None:
            self.held = self.controller.u_prev + self.step
            t = self.controller.trim_command
            self.command = replace(
                t,
                amplitude_rad=t.amplitude_rad + self.held[0],
                differential_amplitude_rad=self.held[1],
                bias_rad=t.bias_rad + self.held[2],
                differential_split_cycle=self.held[3],
            )
        return self.command


def test_model_predicts_the_cycle_averaged_response():
    """From a settled hover, a step of +2 deg amplitude, +1 deg differential amplitude and
    +1 deg bias held for 0.2 s (5 wingbeats): the model's wingbeat means of velocity,
    attitude and rate against the simulator's."""
    cfg = short_episode(duration_s=1.2, logging={"state_rate_hz": None})
    setup = build_episode(cfg)
    controller = NmpcController.from_trim(setup.trim, cfg.vehicle)
    step = np.radians([2.0, 1.0, 1.0, 0.0])
    t_step = 1.0
    wrapper = _StepAfter(controller, t_step, step)
    sink = MemorySink()
    run_episode(cfg, setup.sim, wrapper, setup.reference, [sink])
    _, rows = sink.table("state")
    cols = [
        STATE_COLUMNS.index(c)
        for c in ("px", "py", "pz", "qw", "qx", "qy", "qz", "vx", "vy", "vz", "wx", "wy", "wz")
    ]
    period = 1.0 / setup.trim.command.frequency_hz
    per = int(round(period / setup.sim.dt))
    first = int(round(t_step / setup.sim.dt))
    x = _model_states(rows[first - per : first + 5 * per, cols])
    means = x.reshape(6, per, 12).mean(axis=1)
    step_fn = controller.model.discrete(period / 20)
    hover = controller.model.hover_parameters()
    state, predicted = means[0].copy(), []
    for _ in range(5):
        samples = []
        for _ in range(20):
            samples.append(state)
            state = np.asarray(step_fn(state, wrapper.held, hover)).ravel()
        predicted.append(np.mean(samples, axis=0))
    predicted = np.array(predicted)
    measured = means[1:]
    error = np.abs(predicted - measured)
    # The dominant responses (climb, roll) agree in sign; the model over-predicts them
    # (measured max errors 0.13 m/s, 0.16 rad, 1.34 rad/s: the tethered control derivatives
    # are about 2.5x the free-flight effectiveness of the first wingbeats); bounds 1.5x.
    assert predicted[-1, 5] > 0.0 and measured[-1, 5] > 0.0
    assert predicted[-1, 9] > 0.0 and measured[-1, 9] > 0.0
    assert error[:, 3:6].max() < 0.2
    assert error[:, 6:9].max() < 0.25
    assert error[:, 9:].max() < 2.0


def test_nmpc_holds_hover_and_tracks_a_waypoint_move(tracked):
    setup, controller, sink, summary = tracked
    assert summary.termination_reason == "duration"
    t_us, rows = sink.table("state")
    target = np.array([setup.reference.sample(t * 1e-6).position for t in t_us])
    error = np.linalg.norm(rows[:, :3] - target, axis=1)
    rmse = float(np.sqrt(np.mean(error**2)))
    # Measured 10.9 mm (max 29 mm, during the move); bound ~1.8x.
    assert rmse < 0.02
    assert error[t_us > 3.5e6].max() < 0.02  # settled at the last waypoint
    assert controller.qp_failures == 0


@pytest.mark.serial  # times the solver on the wall clock: alone, not beside other tests
def test_nmpc_solve_times_are_recorded_and_below_the_control_period(tracked):
    _, controller, _, _ = tracked
    timing = controller.timing()
    assert timing["count"] == len(controller.solve_times_s) == 400  # 4 s at 100 Hz
    assert timing["median_s"] <= timing["p99_s"] <= timing["max_s"]
    # Measured median 2.0 ms, p99 2.6 ms on 2 cores (docs/control.md); asserted loosely.
    assert timing["median_s"] < 1.0 / controller.rate_hz


def test_nmpc_config_bounds():
    assert NmpcControllerConfig().horizon_s >= 0.5
    with pytest.raises(ValueError):
        NmpcControllerConfig(rate_hz=50.0)
    with pytest.raises(ValueError):
        NmpcControllerConfig(horizon_s=0.2)


def _quaternion_zyx(eta: np.ndarray) -> np.ndarray:
    """The quaternion (w, x, y, z) of ZYX Euler angles (roll, pitch, yaw) [rad]."""
    q = np.zeros(4)
    mujoco.mju_euler2Quat(q, np.array([eta[2], eta[1], eta[0]]), "ZYX")
    return q


def test_disturbance_estimate_converges_on_the_models_own_plant():
    """The NMPC (hover model, no schedule) flying its own model as the plant, with a
    constant force (4, -3, 5) % of the weight added: the disturbance estimate converges
    to that force (measured within 0.3 % after 3 s; bound 3 %) and the hover holds."""
    cfg = short_episode(controller={"type": "nmpc", "scheduled": False})
    setup = build_episode(cfg)
    controller = setup.controller
    model = controller.model
    force = np.array([0.04, -0.03, 0.05]) * model.trim.weight_n
    params = model.hover_parameters()
    params[P_FORCE : P_FORCE + 3] = force
    rate = controller.rate_hz
    plant = model.discrete(1.0 / rate / 10)
    x = np.zeros(12)
    x[2] = 1.0
    trim = controller.trim_command
    reference = setup.reference
    for k in range(int(3.0 * rate)):
        state = VehicleState(x[0:3], _quaternion_zyx(x[6:9]), x[3:6], x[9:12])
        c = controller.update(k / rate, state, reference.sample(k / rate))
        u = [
            c.amplitude_rad - trim.amplitude_rad,
            c.differential_amplitude_rad,
            c.bias_rad - trim.bias_rad,
            c.differential_split_cycle,
        ]
        for _ in range(10):
            x = np.asarray(plant(x, u, params)).ravel()
    error = controller.force_disturbance_n - force
    assert np.linalg.norm(error) < 0.03 * np.linalg.norm(force), controller.force_disturbance_n
    assert np.linalg.norm(x[0:3] - [0.0, 0.0, 1.0]) < 0.01


def _hover_estimate(gravity: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
    """3 s of NMPC hover on the default vehicle under ``gravity`` [m/s^2] (world), the
    controller built for the nominal (0, 0, -9.81): the model's external force (the
    scheduled drag plus the disturbance estimate) [N] averaged over the last second, its
    spread (max - min over that second) and the QP failures."""
    cfg = short_episode(
        duration_s=3.0, controller={"type": "nmpc"}, logging={"state_rate_hz": None}
    )
    setup = build_episode(cfg)
    controller = setup.controller
    setup.sim.model.opt.gravity[:] = gravity
    seen = []
    update = controller.update

    def recorded(t_s, state, reference):
        command = update(t_s, state, reference)
        if t_s >= 2.0:
            seen.append(controller.parameters[P_FORCE : P_FORCE + 3].copy())
        return command

    controller.update = recorded
    run_episode(cfg, setup.sim, controller, setup.reference, [])
    seen = np.array(seen)
    return seen.mean(axis=0), np.ptp(seen, axis=0), controller.qp_failures


def test_nmpc_estimates_a_constant_force_on_the_blade_element_model():
    """On the full model, a constant horizontal force on the whole vehicle, applied as a
    tilt of gravity that the controller does not know of: m (0.6, -0.4, 0) m/s^2 (7 % of
    the weight). The model's external force (the scheduled drag plus the disturbance
    estimate) settles, against a run at the nominal gravity, to that force: measured
    within 12 % of its norm across (bound 20 %), and 19 % of it up or down (bound 30 %:
    the vehicle tilts into the force, and the tethered rig's thrust derivatives, which
    overstate the free vehicle's, leave a vertical residual the estimate takes up, as
    offset-free estimation must), with 0 QP failures and no swinging."""
    nominal = np.array([0.0, 0.0, -9.81])
    extra = np.array([0.6, -0.4, 0.0])
    base, _, _ = _hover_estimate(nominal)
    pushed, spread, failures = _hover_estimate(nominal + extra)
    force = short_episode().vehicle.total_mass_kg * extra
    error = pushed - base - force
    size = np.linalg.norm(force)
    assert np.linalg.norm(error[:2]) < 0.2 * size, (pushed - base, force)
    assert abs(error[2]) < 0.3 * size, (pushed - base, force)
    assert np.all(spread < 0.3 * size), spread  # settled, not swinging
    assert failures == 0
