"""The machinery behind ``fwavsim bench --profile`` and ``--scaling`` (their figures are
measured, not asserted: docs/performance.md): the step profile leaves the physics alone
and accounts for the step, the kernel's address table refuses arrays it cannot view, and
the scaling curves run."""

import numpy as np
import pytest

from fwavsim.config.loader import load_vehicle
from fwavsim.sim import kernels as K
from fwavsim.sim.records import STATE_COLUMNS
from fwavsim.sim.simulator import Simulator
from fwavsim.vehicle.builder import build_vehicle


def _sim() -> Simulator:
    return Simulator(build_vehicle(load_vehicle("fwavsim-default"), ground=False))


def _rows(sim: Simulator, profiled: bool) -> np.ndarray:
    sim.profile(profiled)
    rec_t = np.zeros(401, dtype=np.int64)
    rec_rows = np.zeros((401, len(STATE_COLUMNS)))
    r = 0
    for _ in range(100):  # 100 calls of 20 steps, a row every 5 steps
        _, r, _ = sim.advance(20, record_every=5, rec_t=rec_t, rec_rows=rec_rows, rec_start=r)
    return rec_rows[:r]


def test_the_profile_leaves_the_physics_alone_and_counts_every_step():
    """Profiled and unprofiled runs give the same state rows bit for bit; every step is
    counted once; MuJoCo's two halves and the aerodynamics take time; stopped, the
    counters are zero."""
    plain, timed = _sim(), _sim()
    np.testing.assert_array_equal(_rows(plain, False), _rows(timed, True))
    parts, steps = timed.profile_cycles()
    assert steps == 2000
    assert set(parts) == set(K.PROFILE_PARTS)
    assert all(v >= 0 for v in parts.values())
    assert parts["mj_step1"] > 0 and parts["mj_step2"] > 0 and parts["wing aerodynamics"] > 0
    plain.profile(False)
    assert plain.profile_cycles() == (dict.fromkeys(K.PROFILE_PARTS, 0), 0)


def test_bench_profile_accounts_for_the_step():
    """The parts and the Python of each call add up to the profiled step's wall time
    (within 40 %: the rest is the timing loop itself)."""
    from fwavsim.diagnostics.bench import bench_profile

    p = bench_profile(seconds=0.1, rounds=1)
    total = sum(p.parts_us.values()) + p.python_us
    assert total == pytest.approx(p.profiled_us, rel=0.4)
    mujoco_us = p.parts_us["mj_step1"] + p.parts_us["mj_step2"]
    assert p.overhead_us == pytest.approx(total - mujoco_us)
    assert 0.0 < p.overhead_us < p.profiled_us


def test_address_table_refuses_arrays_it_cannot_view():
    """A wrong dtype, a wrong rank or a strided view is refused with its name; the
    simulator's table points at its own arrays."""
    sim = _sim()
    arrays = dict(sim._kernel_arrays)
    addr, dims = K.address_table(arrays)
    for i, (name, _, ndim) in enumerate(K.ADVANCE_ARRAYS):
        assert addr[i] == arrays[name].ctypes.data
        assert tuple(dims[i, :ndim]) == arrays[name].shape
    for name, bad in (
        ("params", arrays["params"].astype(np.float32)),
        ("cmd", arrays["cmd"][:, ::2]),
        ("ids", arrays["ids"][None, :]),
    ):
        with pytest.raises(ValueError, match=f"advance array {name}"):
            K.address_table({**arrays, name: bad})
    sim.reset()
    assert np.array_equal(K.address_table(sim._kernel_arrays)[0], addr)  # still in place


def test_the_scaling_curves_run_and_draw(tmp_path):
    """Two points of each curve, briefly, and their figure."""
    from fwavsim.diagnostics import bench_scaling as S

    r = S.ScalingResult(
        strips=S.scaling_strips("fwavsim-default", 0.02, 1, strips=(4, 16)),
        rays=S.scaling_rays(0.02, 1, columns=(64, 128)),
        geoms=S.scaling_geoms(0.02, 1, boxes=(0, 8)),
        frames=S.scaling_frames(0.05, 1, resolutions=((64, 48), (96, 72))),
    )
    assert [row[0] for row in r.strips] == [4, 16]
    assert [row[0] for row in r.rays] == [16 * 64, 16 * 128]
    assert r.geoms[1][0] == r.geoms[0][0] + 8  # one geom a box
    for rows in (r.strips, r.rays, r.geoms, r.frames):
        assert all(row[1] > 0 and row[2] > 0 for row in rows)
    png = S.plot_scaling(r, tmp_path / "scaling.png")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize(
    "args,match",
    [
        (["--figure", "{tmp}/f.png"], "give --scaling"),
        (["--scaling", "--figure", "{tmp}"], "writable"),
    ],
)
def test_bench_refuses_a_bad_figure_before_measuring(tmp_path, args, match):
    """``fwavsim bench --figure``: one line and exit 2 at once, not after the run."""
    from typer.testing import CliRunner

    from fwavsim.cli import app

    result = CliRunner().invoke(app, ["bench", *(a.format(tmp=tmp_path) for a in args)])
    assert result.exit_code == 2 and match in result.output, result.output
