"""The packed NARX model and its compiled free-run step (ident.kernel), as a drive uses them."""
import numpy as np
import pytest
from numba import njit

from piezohybrid.errors import PiezoTypeError, PiezoValueError
from piezohybrid.ident import kernel
from piezohybrid.ident.anfis import Anfis, SugenoEstimator
from piezohybrid.ident.arx import ARX
from piezohybrid.ident.domain import DomainClampedNarx
from piezohybrid.ident.narx import NarxModel
from piezohybrid.ident.regressors import NarxSpec
from piezohybrid.ident.semilinear import SemiLinearANN

N = 400
PLAIN = NarxSpec(input_lags=1, output_lags=2, delay=1)
EXT = NarxSpec(input_lags=1, output_lags=2, delay=2, use_u_ext=True, use_y_ext=True, extremum_threshold=0.5)
MAPS = {
    "arx": lambda nf: ARX(),
    "semilinear": lambda nf: SemiLinearANN(n_sigmoid=3, max_epochs=10, seed=1),
    "fuzzy": lambda nf: SugenoEstimator(radii=0.7),
    "anfis": lambda nf: SugenoEstimator(radii=0.8, anfis=Anfis(n_epochs=3)),
}
CODES = {"arx": kernel.MAP_ARX, "semilinear": kernel.MAP_SEMILINEAR, "fuzzy": kernel.MAP_SUGENO,
         "anfis": kernel.MAP_SUGENO}


@pytest.fixture(scope="module")
def data():
    rng = np.random.default_rng(5)
    t = np.arange(N)
    u = 8.0 * (2.0 * np.abs(((t / 45.0) % 2.0) - 1.0) - 1.0) * (1.0 - 0.4 * t / N) + 0.05 * rng.normal(size=N)
    y = np.zeros(N)
    h = 0.0
    for k in range(2, N):
        h += 0.3 * np.tanh(0.5 * (u[k - 1] - h))
        y[k] = 0.5 * y[k - 1] + 0.2 * y[k - 2] + 0.03 * u[k - 1] + 0.02 * h
    return u, y


@pytest.fixture(scope="module")
def models(data):
    u, y = data
    out = {}
    for tag, spec in (("plain", PLAIN), ("ext", EXT)):
        for kind, make in MAPS.items():
            m = NarxModel(spec, make(spec.n_features), dt=1e-3).fit(u[:300], y[:300])
            out[kind, tag] = m.set_signals("v_piezo", "V", "x", "um")
    return out


@njit(cache=True)
def _free_run(params, state, u, first, out):
    for k in range(first, u.shape[0]):
        out[k] = kernel.step(params, state, u[k])


@njit(cache=True)
def _free_run_embedded(big, o, bigstate, s, u, first, out):
    """As a drive does: the model's arrays stored inside its own flat arrays at offsets o and s."""
    for k in range(first, u.shape[0]):
        out[k] = kernel.step(big[o:], bigstate[s:], u[k])


def step_loop(model, u, y):
    f = model.first_index
    params, state = kernel.pack(model, u[:f], y[:f])
    out = np.asarray(y[:f].tolist() + [np.nan] * (u.size - f))
    _free_run(params, state, u, f, out)
    return out, state


@pytest.mark.parametrize("tag", ["plain", "ext"])
@pytest.mark.parametrize("kind", list(MAPS))
def test_step_loop_is_the_free_run_bit_for_bit(models, data, kind, tag):
    u, y = data
    m = models[kind, tag]
    got, state = step_loop(m, u, y)
    want = m.predict(u, y[:m.first_index], steps_ahead=None)
    np.testing.assert_array_equal(got, want)
    # the free run is a real one: it differs from the one-step prediction and the state counted every sample
    assert np.max(np.abs(want - m.predict(u, y, steps_ahead=1))) > 1e-6
    assert state[kernel.STATE_COUNT] == N


def test_step_inside_a_drive_array_at_an_offset(models, data):
    u, y = data
    m = models["anfis", "ext"]
    f = m.first_index
    params, state = kernel.pack(m, u[:f], y[:f])
    big = np.concatenate((np.full(7, -3.0), params, np.full(5, 9.0)))
    bigstate = np.concatenate((np.full(3, 2.0), state, np.full(4, -1.0)))
    out = np.zeros(N)
    _free_run_embedded(big, 7, bigstate, 3, u, f, out)
    np.testing.assert_array_equal(out[f:], m.predict(u, y[:f])[f:])
    # the drive's own entries around the model are untouched
    assert np.all(big[:7] == -3.0) and np.all(big[-5:] == 9.0)
    assert np.all(bigstate[:3] == 2.0) and np.all(bigstate[-4:] == -1.0)


def test_pack_without_history_starts_at_rest(models, data):
    u, y = data
    m = models["semilinear", "ext"]
    f = m.first_index
    params, state = kernel.pack(m)
    out = np.zeros(N + f)
    _free_run(params, state, np.concatenate((np.zeros(f), u)), f, out)
    np.testing.assert_array_equal(out[f:], m.predict(np.concatenate((np.zeros(f), u)), None)[f:])


def test_layout_constants(models):
    m = models["fuzzy", "ext"]
    params, state = kernel.pack(m)
    assert params.size == params[kernel.PAR_SIZE] and state.size == params[kernel.PAR_STATE_SIZE]
    assert params[kernel.PAR_DT] == 1e-3 and params[kernel.PAR_FIRST] == m.first_index
    assert params[kernel.PAR_N_EXOG] == 0
    o = int(params[kernel.PAR_MAP])
    np.testing.assert_array_equal(params[o:], m.estimator_.to_flat())
    assert params[o] == kernel.MAP_SUGENO
    ispec, fspec = m.spec.to_arrays()
    o = int(params[kernel.PAR_SPEC])
    np.testing.assert_array_equal(params[o:o + ispec.size], ispec)
    assert params[int(params[kernel.PAR_FSPEC])] == 0.5
    assert params[int(params[kernel.PAR_BOX])] == 0.0  # no box


@pytest.mark.parametrize("kind", list(MAPS))
def test_map_code_of_every_map(models, kind):
    params, _ = kernel.pack(models[kind, "plain"])
    assert params[int(params[kernel.PAR_MAP])] == CODES[kind]
    assert kernel.header(models[kind, "plain"]).map_code == CODES[kind]


def test_boxed_step_is_the_clamped_model(models, data):
    u, y = data
    m = models["arx", "ext"]
    f = m.first_index
    lo, hi = np.full(EXT.n_features, -0.5), np.full(EXT.n_features, 0.5)   # tight: the clip acts
    dc = DomainClampedNarx(m, lo, hi)
    params, state = dc.pack(u[:f], y[:f])
    out = np.zeros(N)
    _free_run(params, state, u, f, out)
    want = dc.predict(u, y[:f])
    np.testing.assert_array_equal(out[f:], want[f:])
    assert np.max(np.abs(want - m.predict(u, y[:f]))) > 1e-3


def test_header_and_the_drive_check(models):
    m = models["arx", "plain"]
    head = kernel.header(m)
    assert head == kernel.ModelHeader(1e-3, "v_piezo", "V", "x", "um", m.first_index, kernel.MAP_ARX)
    kernel.require_compatible(head, 1e-3, "V", "um")
    with pytest.raises(PiezoValueError, match=r"drive.model.dt: expected a model fitted at the drive's 0.0001 s, "
                                              r"got 0.001 s"):
        kernel.require_compatible(head, 1e-4, what="drive.model")
    with pytest.raises(PiezoValueError, match="output_unit: expected 'C', got 'um'"):
        kernel.require_compatible(head, 1e-3, "V", "C")
    with pytest.raises(PiezoValueError, match="without dt"):
        kernel.require_compatible(head._replace(dt=None), 1e-3)
    with pytest.raises(PiezoTypeError):
        kernel.require_compatible((1e-3,), 1e-3)


def test_pack_refuses(models, data):
    u, y = data
    spec = NarxSpec(input_lags=1, output_lags=1, exog=(("vs", 1),))
    m = NarxModel(spec, ARX(), dt=1e-3).fit(u[:300], y[:300], exog={"vs": np.cos(np.arange(300.0))})
    with pytest.raises(PiezoValueError, match="model.spec.exog: expected no exogenous signals"):
        kernel.pack(m)
    with pytest.raises(PiezoValueError, match="unfitted"):
        kernel.pack(NarxModel(PLAIN, ARX()))
    with pytest.raises(PiezoTypeError):
        kernel.pack("model")
    with pytest.raises(PiezoValueError, match="both or neither"):
        kernel.pack(models["arx", "plain"], u[:5])
    with pytest.raises(PiezoValueError, match="box"):
        kernel.pack(models["arx", "plain"], box=(np.zeros(2), np.ones(2)))
