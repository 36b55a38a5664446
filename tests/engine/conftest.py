"""Shared fixtures of the engine tests."""
import numpy as np
import pytest

from piezohybrid import Twin


@pytest.fixture(scope="session")
def stack():
    """The stack preset's twin, as shipped."""
    return Twin("nec-ae0505d44h40")


def _batches_equal(a, b):
    """Two BatchResults with the same signals, bit for bit, the same event counts and time axis."""
    assert list(a.signals) == list(b.signals)
    for name in a.signals:
        np.testing.assert_array_equal(b.signals[name], a.signals[name], err_msg=name)
    np.testing.assert_array_equal(b.event_counts, a.event_counts)
    np.testing.assert_array_equal(b.time, a.time)


@pytest.fixture(scope="session")
def assert_batches_equal():
    """The check that two batch results are identical (see ``_batches_equal``)."""
    return _batches_equal
