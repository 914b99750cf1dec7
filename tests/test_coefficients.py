import math

import numpy as np
import pytest

from fwavsim.aero.coefficients import force_coefficients
from fwavsim.diagnostics.validation import COEFFICIENT_TABLE, check_coefficients

ANGLES = np.radians(COEFFICIENT_TABLE["angles_deg"])


@pytest.mark.parametrize("model", ["dickinson1999", "whitney2010"])
def test_reference_table(model):
    cl, cd = force_coefficients(model, ANGLES)
    # The table has 3 decimals: agreement to 1e-3.
    np.testing.assert_allclose(cl, COEFFICIENT_TABLE[model]["cl"], atol=1e-3)
    np.testing.assert_allclose(cd, COEFFICIENT_TABLE[model]["cd"], atol=1e-3)


def test_wang2004_and_fwavsim_closed_forms():
    a = np.radians([0, 15, 45, 75, 90])
    cl, cd = force_coefficients("wang2004", a)
    np.testing.assert_allclose(cl, 1.2 * np.sin(2 * a), atol=1e-12)
    np.testing.assert_allclose(cd, 1.4 - np.cos(2 * a), atol=1e-12)
    cl, cd = force_coefficients("fwavsim", a, cl_max=1.5, cd_min=0.2, cd_max=2.8)
    np.testing.assert_allclose(cl, 1.5 * np.sin(2 * a), atol=1e-12)
    np.testing.assert_allclose(cd, 0.2 + 2.6 * (1 - np.cos(2 * a)) / 2, atol=1e-12)


def test_corrected_eq4_reaches_cd_max_and_printed_form_overshoots():
    _, cd = force_coefficients("fwavsim", math.pi / 2, cd_min=0.4, cd_max=3.4)
    _, cd_printed = force_coefficients("fwavsim-printed", math.pi / 2, cd_min=0.4, cd_max=3.4)
    assert cd[0] == pytest.approx(3.4, abs=1e-12)
    assert cd_printed[0] == pytest.approx(2 * 3.4 - 0.4, abs=1e-12)


def test_dickinson_uses_degrees():
    """The fit's phase constants are degrees: read as radians, C_L(20 deg) would be
    0.225 + 1.58 sin(2.13 * 0.349 - 7.20) = -0.05 instead of the reference 1.140."""
    cl, cd = force_coefficients("dickinson1999", math.radians(20))
    assert cl[0] == pytest.approx(1.140, abs=1e-3)
    assert cd[0] == pytest.approx(0.591, abs=1e-3)
    misread = 0.225 + 1.58 * math.sin(2.13 * math.radians(20) - 7.20)
    assert abs(cl[0] - misread) > 1.0


def test_unknown_model():
    with pytest.raises(KeyError, match="allowed"):
        force_coefficients("nope", 0.1)


def test_validation_checks_pass():
    assert all(c.passed for c in check_coefficients())
