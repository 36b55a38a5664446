"""Model files written before the model API was unified still load and predict as they did.

The files in ``tests/data/legacy_models`` were written by ``generate.py`` there with the code of
commit 158aeda (ARX, semi-linear, fuzzy by subtractive clustering and ANFIS maps, each with and
without the extremum features; a model of the older SugenoNarx type; a hybrid velocity estimator);
``expected.npz`` holds the predictions that code made on 100 held-out samples.
"""
from pathlib import Path

import numpy as np
import pytest

from piezohybrid.ident.hybrid import HybridVelocity
from piezohybrid.ident.modelfile import load_model
from piezohybrid.ident.narx import NarxModel

HERE = Path(__file__).resolve().parents[1] / "data" / "legacy_models"
NAMES = sorted(p.stem for p in HERE.glob("*.json"))
KINDS = {"arx": "arx", "semilinear": "semilinear", "fuzzy": "sugeno", "anfis": "sugeno", "sugeno": "sugeno",
         "hybrid": "sugeno"}


@pytest.fixture(scope="module")
def expected():
    with np.load(HERE / "expected.npz", allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


def close(got, want):
    """Equal to 1e-12 of the signal's scale (bit for bit where the arithmetic order is unchanged)."""
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12 * float(np.max(np.abs(want))))


def test_every_kind_is_there():
    assert len(NAMES) == 10
    for kind in ("arx", "semilinear", "fuzzy", "anfis"):
        assert {f"{kind}_plain", f"{kind}_ext"} <= set(NAMES)


@pytest.mark.parametrize("name", [n for n in NAMES if not n.startswith("hybrid")])
def test_legacy_model_predicts_as_before(name, expected):
    m = load_model(HERE / name)
    assert isinstance(m, NarxModel) and m.kind_ == KINDS[name.split("_")[0]] and m.dt == 1e-3
    assert m.spec.uses_extrema == name.endswith("_ext")
    u, y = expected["u"], expected["y"]
    close(m.predict(u, y, steps_ahead=None), expected[f"{name}.free_run"])
    close(m.predict(u, y, steps_ahead=1), expected[f"{name}.one_step"])
    # the predictions are not trivial: the free run differs from the one-step prediction
    assert not np.allclose(expected[f"{name}.free_run"], expected[f"{name}.one_step"], rtol=0, atol=1e-9)


def test_legacy_hybrid_predicts_as_before(expected):
    h = load_model(HERE / "hybrid_fuzzy_plain")
    assert isinstance(h, HybridVelocity) and h.n == 3 and h.velocity_gain == 20.0
    close(h.predict(expected["u"], expected["vs"], expected["y"]), expected["hybrid_fuzzy_plain.hybrid"])
