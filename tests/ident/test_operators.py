"""Hysteresis operators fitted to data (ident.operators): recovery of known parameters, the plant cross-check,
the Hammerstein chain, model files, the search grid and bad input."""
import numpy as np
import pytest

from piezohybrid.errors import PiezoValueError
from piezohybrid.ident import operators as O
from piezohybrid.ident.arx import ARX
from piezohybrid.ident.anfis import Anfis, SugenoEstimator
from piezohybrid.ident.modelfile import load_model, save_model
from piezohybrid.ident.narx import NarxModel
from piezohybrid.ident.regressors import NarxSpec
from piezohybrid.ident.search import default_grid, search
from piezohybrid.ident.semilinear import SemiLinearANN
from piezohybrid.ident.validation import validate
from piezohybrid.ident.workflow import IdentifyOptions, identify_trace
from piezohybrid.plant.hysteresis import Preisach, pi_run


def _input(n=3000, seed=0):
    """A decaying and regrowing two-tone input with inner loops (volts), starting at rest at 0."""
    t = np.arange(n) * 1e-3
    env = 0.55 + 0.45 * np.cos(2 * np.pi * 0.4 * t)
    return 20.0 * env * np.sin(2 * np.pi * 3.0 * t) + 3.0 * np.sin(2 * np.pi * 11.0 * t)


def _op(kind, u, size, weights, offset, nl=None):
    """An ident operator with the given weights (and nonlinear parameters) on the fit's default grid."""
    op = O.Operator(kind, O._skeleton(kind, u, size)).with_weights(weights, offset)
    if nl is not None:
        p = op.params.copy()
        b = 3 + op.n_basis + 2
        p[b:b + len(nl)] = nl
        op = O.Operator(kind, p)
    return op


def _pi_weights(m):
    return 0.3 / (1.0 + np.arange(m)) ** 1.2


def _thresholds(u, m):
    """r_i = i R / m, R the input's half range (the fit's documented grid)."""
    return 0.5 * (u.max() - u.min()) * np.arange(m) / m


def _plant_pi(u, m, w, offset):
    """The plant's Prandtl-Ishlinskii kernel on the documented grid, plays relaxed at u[0]."""
    out = np.empty(u.size)
    pi_run(u, _thresholds(u, m), w, np.full(m, u[0]), out)
    return out + offset


def _gpi_loop(u, m, w, offset, nl):
    """The generalised PI written out in Python (Al Janaideh's play with cubic envelopes)."""
    c, s = 0.5 * (u.max() + u.min()), 0.5 * (u.max() - u.min())
    r = _thresholds(u, m)
    z = np.full(m, u[0])
    out = np.empty(u.size)
    for k, uk in enumerate(u):
        x = (uk - c) / s
        up = uk + s * (nl[0] * x ** 2 + nl[1] * x ** 3)
        down = uk + s * (nl[2] * x ** 2 + nl[3] * x ** 3)
        z = np.minimum(np.maximum(z, up - r), down + r)
        out[k] = w @ z + offset
    return out


def _bouc_wen_loop(u, a, b, offset, beta, gamma):
    """dh = dx - beta |dx| h - gamma dx |h| on x = (u - centre) / span, y = a x + b h + offset, in Python."""
    c, s = 0.5 * (u.max() + u.min()), 0.5 * (u.max() - u.min())
    x = (u - c) / s
    h = 0.0
    out = np.empty(u.size)
    for k in range(u.size):
        dx = x[k] - x[k - 1] if k else 0.0
        h = h + dx - beta * abs(dx) * h - gamma * dx * abs(h)
        out[k] = a * x[k] + b * h + offset
    return out


def test_the_pi_operator_equals_the_plants_prandtl_ishlinskii_bit_for_bit():
    u = _input()
    m = 12
    w = _pi_weights(m)
    op = _op("pi", u, m, w, 0.7)
    ref = _plant_pi(u, m, w, 0.7)
    assert np.array_equal(op.run(u), ref)
    # the generalised operator with identity envelopes is the same operator
    assert np.array_equal(O.Operator("gpi", op.params).run(u), ref)
    # and its envelopes are the loop's
    nl = [0.1, -0.05, -0.08, 0.06]
    np.testing.assert_allclose(_op("gpi", u, m, w, 0.7, nl).run(u), _gpi_loop(u, m, w, 0.7, nl), rtol=0, atol=1e-12)


def test_a_pi_model_with_known_weights_is_recovered():
    u = _input()
    m = 15
    w = _pi_weights(m)
    y = _plant_pi(u, m, w, -1.5)
    fit = O.fit_operator("pi", u, y, m)
    assert np.all(fit.weights >= 0)
    np.testing.assert_allclose(fit.weights, w, rtol=1e-6, atol=1e-9)
    assert fit.offset == pytest.approx(-1.5, abs=1e-8)


def test_a_generalised_pi_model_with_asymmetric_envelopes_is_recovered():
    u = _input()
    m = 10
    w = _pi_weights(m)
    nl = np.array([0.12, -0.05, -0.08, 0.06])  # loading c2, c3; unloading c2, c3
    y = _gpi_loop(u, m, w, 0.4, nl)
    fit = O.fit_operator("gpi", u, y, m, max_nfev=200)
    got = fit.params[3 + m + 2:3 + m + 6]
    np.testing.assert_allclose(got, nl, atol=2e-3)
    assert O.rmse(fit.run(u) - y) < 1e-4 * np.ptp(y)


def test_preisach_weights_are_non_negative_and_reproduce_the_generating_model():
    u = _input()
    n = 8
    sk = O._skeleton("preisach", u, n)
    m = n * (n + 1) // 2  # relays; the basis has the linear term besides
    alpha, beta = sk[3 + m + 1:3 + 2 * m + 1], sk[3 + 2 * m + 1:]
    rng = np.random.default_rng(3)
    mu = rng.uniform(0.0, 0.2, m) * (rng.uniform(size=m) > 0.3)
    gen = Preisach(alpha, beta, mu, offset=2.0)
    gen.reset("demagnetised", center=float(u[0]))
    y = gen.apply(u) + 0.05 * u
    fit = O.fit_operator("preisach", u, y, n)
    assert np.all(fit.weights >= 0)
    assert O.rmse(fit.run(u) - y) < 1e-9 * np.ptp(y)


def test_bouc_wen_parameters_are_recovered_from_noise_free_data():
    u = _input()
    true = np.array([1.6, 0.35])
    y = _bouc_wen_loop(u, 2.0, -1.2, 0.5, *true)
    fit = O.fit_operator("boucwen", u, y, max_nfev=200)
    p = fit.params
    np.testing.assert_allclose(p[3 + 2 + 2:], true, rtol=1e-4)
    np.testing.assert_allclose(fit.weights, [2.0, -1.2], rtol=1e-4)


def _pi_first_order(n=4000, a=0.97, noise=0.0, seed=0):
    u = _input(n)
    h = _plant_pi(u, 10, _pi_weights(10), 0.0)
    y = np.empty(n)
    y[0] = h[0]
    for k in range(1, n):
        y[k] = a * y[k - 1] + (1 - a) * h[k - 1]
    return u, y + noise * np.random.default_rng(seed).standard_normal(n)


def test_a_hammerstein_fit_on_a_pi_then_first_order_chain_beats_each_part_alone():
    u, y = _pi_first_order(noise=1e-3)
    n = 3000
    spec = NarxSpec(input_lags=1, output_lags=1, delay=1)
    ham = O.fit_operator_model(u[:n], y[:n], operator="pi", form="hammerstein", spec=spec, size=10, dt=1e-3)
    alone = O.fit_operator_model(u[:n], y[:n], operator="pi", form="alone", size=10, dt=1e-3)
    arx = NarxModel(spec, ARX(), dt=1e-3).fit(u[:n], y[:n])
    err = {}
    for name, mod in (("ham", ham), ("alone", alone), ("arx", arx)):
        p = mod.predict(u, y[:mod.first_index])
        err[name] = O.rmse(p[n:] - y[n:])
    assert err["ham"] < 2e-3  # near the noise (1e-3)
    assert err["ham"] * 5 < err["alone"] and err["ham"] * 5 < err["arx"]


@pytest.mark.parametrize("form,kind,est", [("alone", "gpi", None), ("hammerstein", "boucwen", None),
                                            ("regressor", "preisach", "semilinear"), ("regressor", "pi", "anfis")])
def test_save_load_gives_bit_identical_predictions(tmp_path, form, kind, est):
    u, y = _pi_first_order(n=1500)
    est = {None: None, "semilinear": SemiLinearANN(n_sigmoid=3, n_linear=1, seed=0),
           "anfis": SugenoEstimator(radii=0.6, anfis=Anfis(n_epochs=3))}[est]
    mod = O.fit_operator_model(u, y, operator=kind, form=form, spec=NarxSpec(1, 1, 1), estimator=est, dt=1e-3,
                               size=6, joint_iter=1)
    save_model(mod, tmp_path / "m")
    back = load_model(tmp_path / "m")
    assert isinstance(back, O.OperatorModel) and back.form_ == form and back.operator_.kind == kind
    assert np.array_equal(back.predict(u, y), mod.predict(u, y))
    assert np.array_equal(back.predict(u, y, steps_ahead=1), mod.predict(u, y, steps_ahead=1))
    assert validate(back, u, y) == validate(mod, u, y)


def test_identify_trace_validates_an_operator_model_with_its_state_from_the_fit_part():
    u, y = _pi_first_order(n=2000)
    model, met = identify_trace(u, y, 1e-3, IdentifyOptions(model="hammerstein", operator="pi", input_lags=1,
                                                            output_lags=1, operator_size=10))
    n_fit = 1400
    p = model.predict(u, y[:model.first_index])
    assert met["free_run"]["rmse"] < 1e-3
    # the held-out free run equals the whole record's continued operator with the NARX restarted at the cut
    h = model.operator_.run(u)
    q = model.narx().predict(u[n_fit:], y[n_fit:], exog={"h": h[n_fit:]})
    assert met["free_run"]["rmse"] == pytest.approx(O.rmse(q[model.first_index:] - y[n_fit + model.first_index:]))
    assert O.rmse(p[n_fit:] - y[n_fit:]) < 1e-3


def test_the_default_search_grid_has_the_operator_candidates_and_a_search_picks_one_on_pi_data():
    maps = default_grid()["maps"]
    for entry in (("gpi", {}), ("preisach", {}), ("boucwen", {}), ("hammerstein", {"operator": "gpi"}),
                  ("arx", {"operator": "gpi"})):
        assert entry in maps
    u, y = _pi_first_order(n=3000, a=0.0, noise=1e-3)  # a = 0: the PI operator one sample late
    grid = {"input_lags": (1, 2), "output_lags": (1,), "delay": (1,), "extrema": ("none",), "refine": (False,),
            "maps": (("arx", {}), ("pi", {"operator_size": 10}), ("hammerstein", {"operator": "pi", "operator_size": 10}))}
    found = search(u, y, dt=1e-3, grid=grid, test=0.2)
    assert found.options.model == "hammerstein"
    # the operator alone has no lags: one candidate of it, two of the Hammerstein chain
    assert [r["structure"] for r in found.table].count("pi operator alone") == 1
    assert [r["operator"] for r in found.table].count("pi") == 3
    # noise 1e-3; the thresholds follow the fit part's input range, not the generating one
    assert found.test["free_run"]["rmse"] < 5e-3


def test_bad_input_gets_one_line_errors_naming_the_field():
    u = _input(200)
    cases = [
        (lambda: O.fit_operator("maxwell", u, u), "operator"),
        (lambda: O.fit_operator("pi", np.zeros(50), np.zeros(50)), "u"),
        (lambda: O.fit_operator("pi", u, u[:-1]), "y"),
        (lambda: O.fit_operator("preisach", u, u, 61), "operator_size"),
        (lambda: O.Operator("pi", np.zeros(5)), "operator.params"),
        (lambda: IdentifyOptions(model="hammerstein").validate(), "operator"),
        (lambda: IdentifyOptions(model="gpi", operator="pi").validate(), "operator"),
        (lambda: O.fit_operator_model(u, u, operator="pi", form="series"), "form"),
    ]
    for fn, field in cases:
        with pytest.raises(PiezoValueError) as exc:
            fn()
        msg = str(exc.value)
        assert msg.startswith(field + ":") and "\n" not in msg and "got" in msg, msg


def test_operator_candidates_of_the_search_are_fitted_on_whole_cycles_and_win_on_hysteresis_data():
    t = np.arange(6000) * 1e-3  # six cycles of a slow loop
    u = 20.0 * np.sin(2 * np.pi * t) * (0.8 + 0.2 * np.cos(2 * np.pi * 0.25 * t))
    y = _plant_pi(u, 10, _pi_weights(10), 0.0) + 1e-3 * np.random.default_rng(1).standard_normal(u.size)
    grid = {"input_lags": (1, 2, 4), "output_lags": (1, 2, 4), "delay": (1,), "extrema": ("none",),
            "refine": (False,), "maps": (("arx", {}), ("pi", {"operator_size": 10}))}
    found = search(u, y, dt=1e-3, grid=grid, test=0.2)
    # round 0 fits the ARX candidates on a ninth of the training part (0.37 of a cycle); the operator
    # on all of it, so it is scored on the loop it will run
    assert found.options.model == "pi"
    assert found.test["free_run"]["rmse"] < 1e-2  # noise 1e-3, range 9


def test_the_test_part_of_an_operator_model_starts_from_the_state_its_past_inputs_leave():
    from piezohybrid.ident.search import held_out_metrics
    u, y = _pi_first_order(noise=1e-3)
    n = 3000
    alone = O.fit_operator_model(u[:n], y[:n], operator="pi", form="alone", size=10, dt=1e-3)
    met = held_out_metrics(alone, u, y, n)
    # the whole record run from rest, scored on the test part: the operator's state there is that of its past
    whole = alone.predict(u, y[:alone.first_index])
    assert met["free_run"]["rmse"] == pytest.approx(O.rmse(whole[n:] - y[n:]), rel=1e-9)
    virgin = validate(alone, u[n - alone.first_index:], y[n - alone.first_index:])   # state reset at the part
    assert virgin["free_run"]["rmse"] != pytest.approx(met["free_run"]["rmse"], rel=1e-3)
    arx = NarxModel(NarxSpec(1, 1, 1), ARX(), dt=1e-3).fit(u[:n], y[:n])
    k = n - arx.first_index
    assert held_out_metrics(arx, u, y, n) == validate(arx, u[k:], y[k:])
    assert held_out_metrics(arx, u, y, u.size) is None
