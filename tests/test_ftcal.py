import numpy as np
import pytest

from forcelfd.errors import ConfigError
from forcelfd.ftcal import GAUGE_MAX, FTCalibration


def test_round_trip_and_rated_range_fits_int16(rng):
    cal = FTCalibration()
    w = rng.uniform(-1, 1, (200, 6)) * np.array(cal.range_wrench)
    g = cal.wrench_to_gauges(w)
    assert np.allclose(cal.gauges_to_wrench(g), w, atol=1e-9)
    # rated range stays inside the int16 gauge range (with margin for bias)
    assert np.abs(g).max() < 0.9 * GAUGE_MAX


def test_bias_is_subtracted_before_the_matrix(rng):
    cal = FTCalibration()
    b = rng.integers(-2000, 2000, 6).astype(float)
    g = cal.wrench_to_gauges([1, 2, 3, 0.1, 0.2, 0.3]) + b
    assert np.allclose(cal.gauges_to_wrench(g, bias=b), [1, 2, 3, 0.1, 0.2, 0.3], atol=1e-9)


def test_dict_round_trip():
    cal = FTCalibration()
    cal2 = FTCalibration.from_dict(cal.to_dict())
    assert np.array_equal(cal.matrix, cal2.matrix) and cal2.serial == cal.serial


def test_singular_matrix_refused():
    with pytest.raises(ConfigError, match="singular"):
        FTCalibration(matrix=np.ones((6, 6)))
