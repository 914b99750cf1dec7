"""Adding your own components to fwavsim: a wind field, a controller, a sensor and a sink.

Each component kind has one small protocol (see the module docstrings of
``fwavsim.wind.base``, ``fwavsim.control.base``, ``fwavsim.sensors.base`` and
``fwavsim.io.sinks``); any object with those methods plugs in. Run: ``.venv/bin/python examples/extend.py``
"""

from __future__ import annotations

import numpy as np

from fwavsim.config import load_episode
from fwavsim.pipeline import build_episode
from fwavsim.sensors import SensorClock
from fwavsim.sim.episode import run_episode


class ShearWind:
    """WindField: a power-law boundary-layer profile along +x,
    ``u(z) = u_ref (z / z_ref)^exponent`` [m/s], zero at and below the ground."""

    uniform = False  # varies in space: sampled at every blade element, every step

    def __init__(self, u_ref_m_s: float = 1.0, z_ref_m: float = 1.0, exponent: float = 0.14):
        self.u_ref, self.z_ref, self.exponent = u_ref_m_s, z_ref_m, exponent

    def sample(self, points: np.ndarray, t: float) -> np.ndarray:
        out = np.zeros((len(points), 3))
        z = np.clip(points[:, 2], 0.0, None)
        out[:, 0] = self.u_ref * (z / self.z_ref) ** self.exponent
        return out


class CommandLogger:
    """Controller: wraps another controller and keeps every wingbeat command it gives."""

    def __init__(self, inner):
        self.inner = inner
        self.rate_hz = inner.rate_hz
        self.commands = []

    def update(self, t_s, state, reference):
        command = self.inner.update(t_s, state, reference)
        self.commands.append((t_s, command))
        return command


class Altimeter:
    """Sensor: height above the ground [m] at 50 Hz with Gaussian noise of ``sigma_m``;
    its own random stream, so adding it changes nothing else."""

    name = "altimeter"

    def __init__(self, dt_s: float, sigma_m: float = 0.01, seed: int = 0):
        self.columns = ["height_m", "true_height_m"]
        self.clock = SensorClock.from_rate(50.0, 0.0, dt_s)
        self.sigma_m, self.seed = sigma_m, seed

    def reset(self) -> None:
        self.rng = np.random.default_rng(self.seed)

    def sample(self, sim) -> np.ndarray:
        z = float(sim.base_state().position_m[2])
        return np.array([z + self.sigma_m * self.rng.standard_normal(), z])


class PeakForceSink:
    """Sink: keeps only the largest total aerodynamic force magnitude per stream."""

    def __init__(self) -> None:
        self.columns: dict[str, list[str]] = {}
        self.peak_n: float = 0.0
        self.meta: dict | None = None

    def open_stream(self, name: str, columns: list[str]) -> None:
        self.columns[name] = columns

    def write(self, name: str, t_us: np.ndarray, rows: np.ndarray) -> None:
        if name != "state":
            return
        cols = [self.columns[name].index(f"aero_force_{a}") - 1 for a in "xyz"]
        self.peak_n = max(self.peak_n, float(np.linalg.norm(rows[:, cols], axis=1).max()))

    def write_sample(self, sample) -> None:
        """Sensor samples (LiDAR scans, camera frames): not needed here."""

    def close(self, meta: dict) -> None:
        self.meta = meta

    def abort(self) -> None:
        self.meta = None


def main(duration_s: float = 2.0) -> dict:
    cfg = load_episode().model_copy(update={"duration_s": duration_s})
    setup = build_episode(cfg, wind=ShearWind(u_ref_m_s=0.5))
    controller = CommandLogger(setup.controller)
    sink = PeakForceSink()
    altimeter = Altimeter(cfg.sim.dt_s)
    summary = run_episode(cfg, setup.sim, controller, setup.reference, [sink], sensors=[altimeter])
    sink.close({"termination": summary.termination_reason})
    loads = setup.sim.loads()
    result = {
        "termination": summary.termination_reason,
        "commands": len(controller.commands),
        "peak_aero_force_n": sink.peak_n,
        "streams": sorted(sink.columns),
        "wind_left_m_s": loads.left.wind_m_s.tolist(),
        "wind_body_m_s": loads.wind_body_m_s.tolist(),
    }
    print(result)
    return result


if __name__ == "__main__":
    main()
