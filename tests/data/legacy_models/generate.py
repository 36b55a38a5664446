"""Writes the legacy model files of this folder and their expected predictions.

Run once with the code of commit 158aeda (the model API before ``SugenoNarx``
and ``fit_sugeno_narx`` were removed), from the repository root::

    PYTHONPATH=src python tests/data/legacy_models/generate.py

It is kept as the record of how the files were made; it imports names that no
longer exist, so it does not run on later code. ``tests/ident/test_legacy_models.py``
loads every model and compares its predictions with ``expected.npz``.
"""
from pathlib import Path

import numpy as np

from piezohybrid.ident.anfis import Anfis, fit_sugeno_narx
from piezohybrid.ident.arx import ARX
from piezohybrid.ident.hybrid import HybridVelocity
from piezohybrid.ident.modelfile import save_model
from piezohybrid.ident.narx import NarxModel, SugenoEstimator
from piezohybrid.ident.regressors import NarxSpec
from piezohybrid.ident.semilinear import SemiLinearANN

HERE = Path(__file__).resolve().parent
N = 400


def signals():
    """A noisy triangle u [V] into a hysteretic second-order system y [um], and a sensing voltage vs [V]."""
    rng = np.random.default_rng(11)
    t = np.arange(N)
    u = 10.0 * (2.0 * np.abs(((t / 50.0) % 2.0) - 1.0) - 1.0) * (1.0 - 0.3 * t / N) + 0.05 * rng.normal(size=N)
    y = np.zeros(N)
    h = 0.0
    for k in range(2, N):
        h = h + 0.3 * (np.tanh(0.4 * (u[k - 1] - h)))
        y[k] = 0.5 * y[k - 1] + 0.2 * y[k - 2] + 0.03 * u[k - 1] + 0.01 * h
    vs = np.concatenate(([0.0], np.diff(y))) / 1e-3 / 20.0
    return u, y, vs


def main():
    u, y, vs = signals()
    fit = slice(0, 300)
    plain = NarxSpec(input_lags=1, output_lags=2, delay=1)
    ext = NarxSpec(input_lags=1, output_lags=2, delay=1, use_u_ext=True, use_y_ext=True, extremum_threshold=0.5)
    models = {}
    for tag, spec in (("plain", plain), ("ext", ext)):
        nf = spec.n_features
        models[f"arx_{tag}"] = NarxModel(spec, ARX(), dt=1e-3).fit(u[fit], y[fit])
        models[f"semilinear_{tag}"] = NarxModel(spec, SemiLinearANN(n_sigmoid=2, max_epochs=6, seed=3),
                                                dt=1e-3).fit(u[fit], y[fit])
        models[f"fuzzy_{tag}"] = NarxModel(spec, SugenoEstimator(radii=0.9, rcond=1e-3), dt=1e-3).fit(
            u[fit], y[fit])
        models[f"anfis_{tag}"] = NarxModel(spec, SugenoEstimator(radii=[0.9] * (nf + 1), anfis=Anfis(n_epochs=3)),
                                           dt=1e-3).fit(u[fit], y[fit], u_val=u[300:], y_val=y[300:])
    sn, _ = fit_sugeno_narx(ext, u[fit], y[fit], radii=0.9, dt=1e-3)   # the older model type, saved as a NarxModel
    models["sugeno_narx_ext"] = sn
    hyb = HybridVelocity(models["fuzzy_plain"], 3, 20.0, 1e-3)
    models["hybrid_fuzzy_plain"] = hyb
    ev = slice(300, N)                                 # the expected predictions: the 100 held-out samples
    expected = {"u": u[ev], "y": y[ev], "vs": vs[ev]}
    for name, m in models.items():
        save_model(m, HERE / name)
        if isinstance(m, HybridVelocity):
            expected[f"{name}.hybrid"] = m.predict(u[ev], vs[ev], y[ev])
            continue
        for h, key in ((None, "free_run"), (1, "one_step")):
            expected[f"{name}.{key}"] = m.predict(u[ev], y[ev], steps_ahead=h)
    np.savez(HERE / "expected.npz", **expected)


if __name__ == "__main__":
    main()
