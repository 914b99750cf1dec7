"""The static episode report: the HTML parses and embeds every figure, the sensor rates
and position error it states match the files, it is byte-identical when written twice,
and an episode without sensors or scene gets one too."""

import base64
import csv
import io
import json
import math
from html.parser import HTMLParser

import numpy as np
import pytest
from PIL import Image

from fwavsim.config import episode_from_dict
from fwavsim.control.reference import HoverReference, WaypointReference
from fwavsim.pipeline import run_episode_to
from fwavsim.viz.report import write_report

from .conftest import default_episode_dict

SENSORS = {
    "imu": {"rate_hz": 1000.0},
    "lidar": {"columns": 180, "rate_hz": 10.0},
    "camera": {"preset": "ov7251", "rate_hz": 10.0, "width": 80, "height": 60},
}
WAYPOINTS = [
    {"t_s": 0.0, "position_m": [0.0, 0.0, 1.0]},
    {"t_s": 0.2, "position_m": [0.02, 0.0, 1.02]},
]


def _episode(out, **changes):
    data = default_episode_dict()
    data.update(duration_s=0.3, **changes)
    run_episode_to(episode_from_dict(data), out, 0)
    return out / "episode_0000"


@pytest.fixture(scope="module")
def with_sensors(tmp_path_factory):
    """A hover episode in a room with an IMU, a LiDAR and a camera, and its report."""
    base = tmp_path_factory.mktemp("sensors")
    ep = _episode(
        base,
        reference={"type": "hover", "position_m": [0.0, 0.0, 1.0]},
        scene={"type": "room"},
        sensors=SENSORS,
    )
    return ep, write_report(ep, base / "report"), base / "report"


@pytest.fixture(scope="module")
def bare(tmp_path_factory):
    """An episode along waypoints without sensors or scene, and its HTML-only report."""
    base = tmp_path_factory.mktemp("bare")
    ep = _episode(base, reference={"type": "waypoints", "waypoints": WAYPOINTS})
    return ep, write_report(ep, base / "report", formats=("html",)), base / "report"


class _Page(HTMLParser):
    """The report's images (id -> decoded PNG bytes), section ids and any script or link."""

    def __init__(self):
        super().__init__()
        self.images, self.sections, self.external = {}, [], []

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        if tag == "img":
            prefix = "data:image/png;base64,"
            assert a["src"].startswith(prefix), a["src"][:40]
            self.images[a["id"].removeprefix("fig-")] = base64.b64decode(a["src"][len(prefix) :])
        elif tag == "h2":
            self.sections.append(a["id"])
        if tag in ("script", "link", "iframe") or any(
            v and v.startswith(("http:", "https:", "//")) for v in a.values()
        ):
            self.external.append((tag, a))


def _page(path) -> _Page:
    page = _Page()
    page.feed(path.read_text(encoding="utf-8"))
    page.close()
    return page


def _state_csv(ep) -> dict[str, np.ndarray]:
    with (ep / "state.csv").open() as fh:
        rows = list(csv.reader(fh))
    return {name: np.array([float(r[i]) for r in rows[1:]]) for i, name in enumerate(rows[0])}


def _error(state, reference) -> np.ndarray:
    p = np.column_stack([state["px"], state["py"], state["pz"]])
    ref = np.array([reference.sample(t).position for t in state["t_us"] / 1e6])
    return np.linalg.norm(p - ref, axis=1)


def test_html_embeds_every_png(with_sensors):
    _, result, out = with_sensors
    pngs = {p.stem: p.read_bytes() for p in out.glob("*.png")}
    assert set(pngs) == {"trajectory", "scene", "wingbeats", "cycles", "wind", "sensor_rates"}
    assert {k: p.name for k, p in result["png"].items()} == {k: f"{k}.png" for k in pngs}
    page = _page(result["html"])
    assert page.images == pngs  # each figure, byte for byte, and nothing else
    assert page.sections == ["run", "trajectory", "forces", "wind", "sensors"]
    assert page.external == []
    for data in pngs.values():
        with Image.open(io.BytesIO(data)) as img:
            assert img.width > 400 and img.height > 300
            assert "Software" not in img.info


def test_measured_sensor_rates_equal_configured(with_sensors):
    ep, result, _ = with_sensors
    rates = result["sensor_rates"]
    assert set(rates) == set(SENSORS)
    rows = json.loads((ep / "meta.json").read_text())["rows"]
    duration_us = 300_000
    for name, cfg in SENSORS.items():
        r = rates[name]
        period_us = 1e6 / cfg["rate_hz"]
        assert r["configured_hz"] == cfg["rate_hz"]
        assert abs(1e6 / r["measured_hz"] - period_us) <= 0.5  # time stamps are whole us
        assert r["min_interval_us"] == r["max_interval_us"] == round(period_us)
        # Samples at k / rate, k >= 1, before the end.
        assert r["count"] == rows[name] == math.ceil(duration_us / period_us) - 1
        assert r["first_s"] == pytest.approx(1.0 / cfg["rate_hz"], abs=1e-9)
    text = result["html"].read_text()
    assert "<td>imu</td><td class=n>1000</td><td class=n>1000</td>" in text


def test_position_error_recomputed_from_state_csv(with_sensors, bare):
    ep, result, _ = with_sensors
    state = _state_csv(ep)
    err = _error(state, HoverReference([0.0, 0.0, 1.0]))
    assert result["position_error_rms_m"] == pytest.approx(np.sqrt(np.mean(err**2)), rel=1e-12)
    assert result["position_error_max_m"] == pytest.approx(err.max(), rel=1e-12)
    assert err.max() > 1e-3  # the vehicle did move off the point
    wind = np.column_stack([state[f"wind_body_{a}"] for a in "xyz"])
    np.testing.assert_allclose(result["wind_mean_m_s"], wind.mean(axis=0), rtol=1e-12)
    assert f"<td class=n>{result['position_error_rms_m']:.6g}</td>" in result["html"].read_text()
    # meta.json's figure samples the same flight at the controller's ticks.
    stats = json.loads((ep / "meta.json").read_text())["stats"]
    assert result["position_error_rms_m"] == pytest.approx(stats["position_error_rms_m"], rel=0.05)

    ep, result, _ = bare
    state = _state_csv(ep)
    ref = WaypointReference([(w["t_s"], np.array(w["position_m"]), 0.0) for w in WAYPOINTS])
    err = _error(state, ref)
    assert result["position_error_rms_m"] == pytest.approx(np.sqrt(np.mean(err**2)), rel=1e-12)
    held = _error(state, HoverReference(WAYPOINTS[0]["position_m"]))
    assert abs(np.sqrt(np.mean(held**2)) - result["position_error_rms_m"]) > 1e-3  # moving ref


def test_report_is_byte_identical(with_sensors, tmp_path):
    ep, first, out = with_sensors
    again = write_report(ep, tmp_path)
    names = sorted(p.name for p in out.iterdir())
    assert names == sorted(p.name for p in tmp_path.iterdir())
    for name in names:
        assert (out / name).read_bytes() == (tmp_path / name).read_bytes(), name
    assert again["sensor_rates"] == first["sensor_rates"]


def test_episode_without_sensors_or_scene(bare):
    ep, result, out = bare
    assert not (ep / "scene.json").exists() and not (ep / "imu.csv").exists()
    assert result["png"] == {} and sorted(p.name for p in out.iterdir()) == ["report.html"]
    assert result["sensor_rates"] == {}
    page = _page(result["html"])
    assert page.sections == ["run", "trajectory", "forces", "wind"]
    assert set(page.images) == {"trajectory", "wingbeats", "cycles", "wind"}
    for data in page.images.values():
        with Image.open(io.BytesIO(data)) as img:
            img.verify()
    assert "Sensor rates" not in result["html"].read_text()


def test_unknown_format_is_refused(bare, tmp_path):
    with pytest.raises(ValueError, match="pdf"):
        write_report(bare[0], tmp_path, formats=("html", "pdf"))
