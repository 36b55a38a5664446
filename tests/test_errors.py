"""The shared array validation names the field, the expected and the received value."""
import math

import numpy as np
import pytest

from piezohybrid.errors import PiezoTypeError, PiezoValueError, require_all_finite, require_array, require_signal


def test_require_array_converts_and_checks_the_dimension():
    a = require_array("X", [[1, 2], [3, 4]], 2)
    assert a.dtype == np.float64 and a.shape == (2, 2)
    with pytest.raises(PiezoTypeError, match=r"X: expected a 2-D array \(n, m\), got shape \(3,\)"):
        require_array("X", [1.0, 2.0, 3.0], 2, shape_hint=" (n, m)")
    with pytest.raises(PiezoTypeError, match=r"y: expected a 1-D array of numbers, got 'abc'"):
        require_array("y", "abc", 1)


def test_require_all_finite_names_the_first_bad_place():
    with pytest.raises(PiezoValueError, match=r"^y: expected finite samples, got nan at index 2$"):
        require_all_finite("y", np.array([0.0, 1.0, math.nan, math.inf]), "samples")
    with pytest.raises(PiezoValueError, match=r"^X: expected finite values, got inf at row 1, column 0$"):
        require_all_finite("X", np.array([[0.0, 1.0], [math.inf, 2.0]]))
    ok = np.array([[1.0]])
    assert require_all_finite("X", ok) is ok


def test_require_signal_is_both_checks_and_contiguous():
    x = np.arange(10.0)[::2]
    out = require_signal("x", x, min_length=5)
    assert out.flags.c_contiguous and np.array_equal(out, x)
    with pytest.raises(PiezoValueError, match=r"x: expected at least 6 samples, got 5"):
        require_signal("x", x, min_length=6)
    with pytest.raises(PiezoValueError, match=r"x: expected finite samples, got -inf at index 1"):
        require_signal("x", [0.0, -math.inf])


def test_require_limits_takes_an_ordered_finite_pair_and_names_the_low_end():
    from piezohybrid.errors import PiezoValueError, require_limits
    assert require_limits("u_min", -1, "u_max", 2.5) == (-1.0, 2.5)
    with pytest.raises(PiezoValueError, match=r"^u_min: expected a value below u_max=1.0 V, got 1.0$"):
        require_limits("u_min", 1.0, "u_max", 1.0, "V")
    with pytest.raises(PiezoValueError, match=r"u_max: expected a finite number"):
        require_limits("u_min", 0.0, "u_max", float("inf"))
