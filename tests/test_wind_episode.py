"""Wind in episodes (issue 3): configured fields reach every wing and the body, the loads
respond, randomised mean wind is drawn from the episode seed."""

import numpy as np
import pytest

from fwavsim.config import ConfigError
from fwavsim.io.sinks import MemorySink
from fwavsim.pipeline import build_episode, make_wind
from fwavsim.sim.episode import run_episode
from fwavsim.sim.seeding import component_rng, episode_seed_sequence
from fwavsim.wind import ConstantWind, FractalNoiseWind, GustWind, SumWind
from fwavsim.wind.dryden import DrydenWind

from .conftest import short_episode

FRACTAL = {"type": "fractal", "speed_m_s": 1.0, "sigma_m_s": 0.4, "largest_scale_m": 0.5}


def _run(wind, duration_s=1.0):
    cfg = short_episode(duration_s=duration_s, wind=wind)
    setup = build_episode(cfg)
    sink = MemorySink()
    summary = run_episode(cfg, setup.sim, setup.controller, setup.reference, [sink])
    return summary, sink


def test_turbulence_differs_at_each_wing_and_body_and_loads_respond():
    summary, sink = _run(FRACTAL)
    assert summary.termination_reason == "duration", summary.termination_message
    col = sink.column
    wind_l = np.column_stack([col("state", f"wind_l_{a}") for a in "xyz"])
    wind_r = np.column_stack([col("state", f"wind_r_{a}") for a in "xyz"])
    wind_b = np.column_stack([col("state", f"wind_body_{a}") for a in "xyz"])
    for a, b in ((wind_l, wind_r), (wind_l, wind_b), (wind_r, wind_b)):
        assert np.mean(np.linalg.norm(a - b, axis=1)) > 0.02
    assert 0.2 < wind_b[:, 0].std() < 0.8  # sigma 0.4 m/s, advected past the vehicle
    _, still = _run({"type": "constant"})

    def settled_spread(run):  # cycle-to-cycle spread of the mean force after 0.3 s
        late = run.column("cycles", "t_us") > 3e5
        return run.column("cycles", "aero_force_x")[late].std()

    assert settled_spread(sink) > 5 * settled_spread(still)


@pytest.mark.parametrize("model", ["dryden", "von_karman"])
def test_dryden_episode(model):
    summary, sink = _run({"type": model, "speed_m_s": 1.0, "wind20_m_s": 2.0})
    assert summary.termination_reason == "duration", summary.termination_message
    u = sink.column("state", "wind_body_x")
    assert np.ptp(u) > 0.01 and np.allclose(u, sink.column("state", "wind_l_x"))


def test_wind_built_from_config():
    cfg = short_episode(
        wind={
            "type": "sum",
            "fields": [
                FRACTAL,
                {
                    "type": "gusts",
                    "gusts": [{"start_s": 0.1, "duration_s": 0.2, "amplitude_m_s": 1.0}],
                },
                {"type": "von_karman", "speed_m_s": 2.0, "altitude_m": 5.0},
                {"type": "constant", "speed_m_s": 1.0, "direction_deg": 90.0},
            ],
        }
    )
    wind = make_wind(cfg, np.random.default_rng(0))
    assert isinstance(wind, SumWind)
    kinds = [type(f) for f in wind.fields]
    assert kinds == [FractalNoiseWind, GustWind, DrydenWind, ConstantWind]
    np.testing.assert_allclose(wind.fields[3].velocity, [0.0, 1.0, 0.0], atol=1e-15)


def test_mean_wind_randomised_per_episode_from_the_seed():
    cfg = short_episode(
        wind={
            "type": "constant",
            "speed_range_m_s": [0.0, 5.0],
            "direction_range_deg": [0.0, 360.0],
        },
        episodes=3,
    )

    def mean(seed, index):
        rng = component_rng(episode_seed_sequence(seed, index), "wind")
        return make_wind(cfg, rng).velocity

    a, b = mean(0, 0), mean(0, 1)
    assert np.array_equal(a, mean(0, 0)) and not np.allclose(a, b)
    assert 0.0 <= np.linalg.norm(a) <= 5.0 and a[2] == 0.0


@pytest.mark.parametrize(
    "wind,match",
    [
        ({"type": "fractal", "speed_m_s": 1.0}, "exactly one of sigma_m_s and intensity"),
        ({"type": "fractal", "sigma_m_s": 0.5, "octaves": 0}, "octaves"),
        ({"type": "fractal", "sigma_m_s": -0.5}, "sigma_m_s"),
        ({"type": "fractal", "sigma_m_s": 0.5, "largest_scale_m": 0.0}, "largest_scale_m"),
        ({"type": "dryden", "altitude_m": 400.0}, "altitude_m"),
        ({"type": "gusts", "gusts": [{"start_s": 0, "amplitude_m_s": 1}]}, "duration_s"),
        ({"type": "tornado"}, "does not match any of the expected tags"),
        ({"type": "dryden", "airspeed_m_s": -1.0}, "airspeed_m_s"),
        ({"type": "constant", "speed_m_s": 1.0, "velocity_m_s": [1, 0, 0]}, "give one of"),
    ],
)
def test_bad_wind_config_refused(wind, match):
    with pytest.raises(ConfigError, match=match):
        short_episode(wind=wind)


class _ViaPython:
    """The same field behind a plain WindField, so the simulator samples it from Python."""

    uniform = False

    def __init__(self, field):
        self.field = field

    def sample(self, points, t):
        return self.field.sample(points, t)


@pytest.mark.parametrize("sampling", ["strips", "centre_of_pressure", "span_quadratic"])
def test_compiled_fractal_wind_equals_the_python_path(sampling):
    """The fractal field is sampled inside the compiled step loop; the result must be
    bit-identical to sampling it from Python every step."""
    from fwavsim.config import load_vehicle
    from fwavsim.sim.records import STATE_COLUMNS
    from fwavsim.sim.simulator import Simulator
    from fwavsim.vehicle.builder import build_vehicle

    vehicle = load_vehicle("fwavsim-default")
    rows = {}
    for path in ("compiled", "python"):
        field = FractalNoiseWind(
            np.random.default_rng(4), mean_m_s=(1.5, 0.3, 0.0), sigma_m_s=0.6, largest_scale_m=1.0
        )
        wind = field if path == "compiled" else _ViaPython(field)
        sim = Simulator(build_vehicle(vehicle, ground=False), wind, wind_sampling=sampling)
        assert sim._wind_compiled == (path == "compiled")
        t = np.zeros(80, dtype=np.int64)
        r = np.zeros((80, len(STATE_COLUMNS)))
        sim.advance(400, record_every=5, rec_t=t, rec_rows=r)
        rows[path] = r
    assert np.array_equal(rows["compiled"], rows["python"])
    winds = rows["compiled"][:, STATE_COLUMNS.index("wind_l_x")]
    assert np.ptp(winds) > 0.05  # the wind really varies


def test_turbulence_intensity_is_exposed():
    from fwavsim.wind import turbulence_sigma

    cfg = short_episode(
        wind={
            "type": "sum",
            "fields": [
                {"type": "fractal", "sigma_m_s": 0.3},
                {"type": "dryden", "length_m": [20.0, 20.0, 3.0], "sigma_m_s": [0.4, 0.4, 0.4]},
                {"type": "gusts", "gusts": [{"start_s": 0, "duration_s": 1, "amplitude_m_s": 2}]},
            ],
        }
    )
    setup = build_episode(cfg)
    assert setup.sim.turbulence_intensity_m_s == pytest.approx(0.5, rel=1e-12)  # hypot(.3, .4)
    assert turbulence_sigma(ConstantWind((3.0, 0.0, 0.0))) == 0.0


@pytest.mark.parametrize("kind", ["dryden", "gusts"])
def test_uniform_fields_sampled_ahead_equal_the_python_path(kind):
    """Uniform time-varying fields are sampled once per advance() over the coming steps
    (Dryden through sample_times); the result must equal per-step sampling from Python."""
    from fwavsim.config import load_vehicle
    from fwavsim.sim.records import STATE_COLUMNS
    from fwavsim.sim.simulator import Simulator
    from fwavsim.vehicle.builder import build_vehicle
    from fwavsim.wind import Gust
    from fwavsim.wind.dryden import low_altitude_scales

    def field():
        if kind == "dryden":
            return DrydenWind(
                "dryden",
                low_altitude_scales(1.0, 4.0),
                np.random.default_rng(3),
                mean_m_s=(1.5, 0.0, 0.0),
                dt_s=1e-4,
            )
        return GustWind([Gust(0.005, 0.02, 2.0, (0.0, 1.0, 0.0))])

    rows = {}
    for path in ("ahead", "python"):
        wind = field() if path == "ahead" else _ViaPython(field())
        sim = Simulator(build_vehicle(load_vehicle("fwavsim-default"), ground=False), wind)
        assert sim._wind_series == (path == "ahead")
        t = np.zeros(80, dtype=np.int64)
        r = np.zeros((80, len(STATE_COLUMNS)))
        row = 0
        for _ in range(20):  # in chunks, as the episode runner calls it
            _, row, _ = sim.advance(20, record_every=5, rec_t=t, rec_rows=r, rec_start=row)
        assert row == 80
        rows[path] = r
    assert np.array_equal(rows["ahead"], rows["python"])
    col = STATE_COLUMNS.index("wind_body_x" if kind == "dryden" else "wind_body_y")
    assert np.ptp(rows["ahead"][:, col]) > 0.01


def test_turbulent_runs_are_byte_identical(tmp_path):
    import filecmp

    from fwavsim.pipeline import run_config

    wind = {
        "type": "sum",
        "fields": [
            {"type": "fractal", "speed_range_m_s": [0.5, 2.0], "sigma_m_s": 0.3},
            {"type": "dryden", "wind20_m_s": 2.0},
            {"type": "gusts", "gusts": [{"start_s": 0.1, "duration_s": 0.1, "amplitude_m_s": 1}]},
        ],
    }
    cfg = short_episode(duration_s=0.25, wind=wind, episodes=2)
    run_config(cfg, tmp_path / "a")
    run_config(cfg, tmp_path / "b")
    for ep in ("episode_0000", "episode_0001"):
        for name in ("state.csv", "state.parquet", "cycles.csv", "meta.json"):
            assert filecmp.cmp(
                tmp_path / "a" / ep / name, tmp_path / "b" / ep / name, shallow=False
            ), (ep, name)
    assert not filecmp.cmp(
        tmp_path / "a/episode_0000/state.csv", tmp_path / "a/episode_0001/state.csv", shallow=False
    )


def _dryden_sim():
    from fwavsim.config import load_vehicle
    from fwavsim.sim.simulator import Simulator
    from fwavsim.vehicle.builder import build_vehicle
    from fwavsim.wind.dryden import low_altitude_scales

    wind = DrydenWind(
        "dryden",
        low_altitude_scales(1.0, 4.0),
        np.random.default_rng(3),
        mean_m_s=(1.5, 0.0, 0.0),
        dt_s=1e-4,
    )
    return Simulator(build_vehicle(load_vehicle("fwavsim-default"), ground=False), wind)


def test_time_series_wind_survives_early_stops_and_resets():
    """An advance() that stops early (full buffer) keeps the Dryden rows it sampled ahead
    for the next call, and reset() rewinds the series: the state rows are the same as one
    uninterrupted run."""
    from fwavsim.sim.records import STATE_COLUMNS

    def rows(chunk):
        t = np.zeros(chunk, dtype=np.int64)
        r = np.zeros((chunk, len(STATE_COLUMNS)))
        out = []
        while sum(len(o) for o in out) < 40:
            _, n, _ = sim.advance(400, record_every=5, rec_t=t, rec_rows=r)
            out.append(r[:n].copy())
        return np.vstack(out)[:40]

    sim = _dryden_sim()
    whole = rows(40)
    assert sim.tick == 200
    sim.reset()
    assert np.array_equal(rows(40), whole)  # rewound
    sim.reset()
    assert np.array_equal(rows(3), whole)  # 3-row buffer: each advance stops after 15 steps
    assert np.ptp(whole[:, STATE_COLUMNS.index("wind_body_x")]) > 0.0


@pytest.mark.parametrize("sampling", ["strips", "span_quadratic"])
def test_compiled_sum_of_fractal_and_uniform_fields_equals_the_python_path(sampling):
    """Fractal + Dryden + gusts: the fractal part is sampled in the compiled loop and the
    uniform parts ahead; against per-step Python sampling of the same sum the only
    difference is the order of the floating-point additions (rounding)."""
    from fwavsim.config import load_vehicle
    from fwavsim.sim.records import STATE_COLUMNS
    from fwavsim.sim.simulator import Simulator
    from fwavsim.vehicle.builder import build_vehicle
    from fwavsim.wind import Gust
    from fwavsim.wind.dryden import low_altitude_scales

    def field():
        return SumWind(
            [
                FractalNoiseWind(
                    np.random.default_rng(4),
                    mean_m_s=(1.5, 0.3, 0.0),
                    sigma_m_s=0.6,
                    largest_scale_m=1.0,
                ),
                DrydenWind(
                    "dryden", low_altitude_scales(1.0, 4.0), np.random.default_rng(3), dt_s=1e-4
                ),
                GustWind([Gust(0.005, 0.02, 2.0, (0.0, 1.0, 0.0))]),
            ]
        )

    rows = {}
    for path in ("compiled", "python"):
        wind = field() if path == "compiled" else _ViaPython(field())
        sim = Simulator(
            build_vehicle(load_vehicle("fwavsim-default"), ground=False),
            wind,
            wind_sampling=sampling,
        )
        assert sim._wind_compiled == (path == "compiled")
        t = np.zeros(80, dtype=np.int64)
        r = np.zeros((80, len(STATE_COLUMNS)))
        sim.advance(400, record_every=5, rec_t=t, rec_rows=r)
        rows[path] = r
    np.testing.assert_allclose(rows["compiled"], rows["python"], rtol=1e-9, atol=1e-12)
    gust_y = rows["compiled"][:, STATE_COLUMNS.index("wind_body_y")]
    assert np.ptp(gust_y) > 1.5  # the 2 m/s gust is there


def test_the_control_study_wind_runs_in_the_compiled_loop():
    """The study's wind is a sum of (turbulence + onset) and a gust: nested sums are
    flattened, so its fractal part is sampled in the compiled loop, not from Python per
    step (about 6x slower), and the sum keeps its terms."""
    from fwavsim.config.loader import episode_from_dict, load_episode
    from fwavsim.pipeline import build_episode
    from fwavsim.studies.control.study import study_wind
    from fwavsim.wind.gust import MeanOnset

    base = load_episode("control-figure-eight").model_dump(mode="json")
    cfg = episode_from_dict({**base, "controller": {"type": "open-loop"}, "wind": study_wind(3.0)})
    sim = build_episode(cfg).sim
    assert sim._wind_compiled
    kinds = [type(f) for f in sim.wind.fields]
    assert kinds == [FractalNoiseWind, MeanOnset, GustWind]
