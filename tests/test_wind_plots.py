"""`fwavsim wind plot`: the three pictures are written for each kind of field."""

import pytest

from fwavsim.diagnostics.wind_plots import plot_wind

from .conftest import short_episode

PNG = b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize(
    "wind",
    [
        {"type": "fractal", "speed_m_s": 2.0, "sigma_m_s": 0.5},
        {"type": "dryden", "speed_m_s": 3.0, "wind20_m_s": 4.0},
        {
            "type": "sum",
            "fields": [
                {"type": "constant", "speed_m_s": 1.0},
                {
                    "type": "gusts",
                    "gusts": [{"start_s": 0.1, "duration_s": 0.2, "amplitude_m_s": 1.0}],
                },
            ],
        },
    ],
)
def test_pictures_written(tmp_path, wind):
    paths = plot_wind(short_episode(duration_s=0.5, wind=wind), tmp_path)
    assert sorted(p.name for p in paths) == ["series.png", "slice.png", "spectrum.png"]
    for p in paths:
        data = p.read_bytes()
        assert data.startswith(PNG) and len(data) > 2_000
