import importlib.util
from pathlib import Path

EXAMPLE = Path(__file__).parents[1] / "examples" / "extend.py"


def test_extension_example_runs():
    spec = importlib.util.spec_from_file_location("extend_example", EXAMPLE)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    result = module.main(duration_s=0.5)
    assert result["termination"] == "duration"
    assert result["commands"] == 250  # 0.5 s at 500 Hz
    assert result["peak_aero_force_n"] > 0.0
    assert "altimeter" in result["streams"]  # the example sensor got its stream
    # The shear profile gives a wind that depends on height, sampled where each part is.
    assert 0.45 < result["wind_body_m_s"][0] < 0.55
    assert result["wind_left_m_s"][0] != result["wind_body_m_s"][0]
