"""Tests of model files (JSON + NPZ, no pickle): round trips and every damaged-file path."""
import copy
import json
import re
import zipfile

import numpy as np
import pytest

from piezohybrid.errors import PiezoTypeError, PiezoValueError
from piezohybrid.ident.anfis import Anfis
from piezohybrid.ident.arx import ARX
from piezohybrid.ident.hybrid import HybridVelocity
from piezohybrid.ident.modelfile import FORMAT, FORMAT_VERSION, ModelFileError, load_model, model_paths, save_model
from piezohybrid.ident.narx import NarxModel, SugenoEstimator
from piezohybrid.ident.regressors import NarxSpec
from piezohybrid.ident.semilinear import SemiLinearANN

SPEC = NarxSpec(input_lags=1, output_lags=2, delay=1, use_u_ext=True, use_y_ext=True, extremum_threshold=0.5)
n = 500


@pytest.fixture(scope="module")
def data():
    rng = np.random.default_rng(0)
    t = np.arange(n)
    u = 20.0 * (2.0 * np.abs(((t / 60.0) % 2.0) - 1.0) - 1.0) + 0.2 * rng.normal(size=n)
    y = np.zeros(n)
    for k in range(2, n):
        y[k] = 0.6 * y[k - 1] + 0.2 * y[k - 2] + 1e-7 * u[k - 1] + 5e-8 * np.tanh(u[k - 2] / 6.0)
    return u, y


@pytest.fixture(scope="module")
def models(data):
    u, y = data
    fit = dict(u_val=u[350:], y_val=y[350:])
    return {
        "arx": NarxModel(SPEC, ARX(ridge=0.0), dt=1e-3).fit(u[:350], y[:350], **fit),
        "semilinear": NarxModel(SPEC, SemiLinearANN(n_sigmoid=2, max_epochs=8, seed=4), dt=1e-3)
        .fit(u[:350], y[:350], **fit),
        "anfis": NarxModel(SPEC, SugenoEstimator(radii=[0.6] * 7, anfis=Anfis(n_epochs=3)), dt=1e-3)
        .fit(u[:350], y[:350], **fit),
        "sugeno": NarxModel(SPEC, SugenoEstimator(radii=0.7), dt=None, normalise="zscore").fit(u, y),
    }


def same_predictions(a, b, u, y):
    for h in (None, 1, 5):
        np.testing.assert_array_equal(a.predict(u, y, steps_ahead=h), b.predict(u, y, steps_ahead=h))


@pytest.mark.parametrize("which", ["arx", "semilinear", "anfis", "sugeno"])
def test_round_trip_is_bit_identical(models, data, tmp_path, which):
    u, y = data
    m = models[which]
    jpath, npath = save_model(m, tmp_path / which)
    assert jpath.name == f"{which}.json" and re.fullmatch(rf"{which}\.[0-9a-f]{{16}}\.npz", npath.name)
    back = load_model(tmp_path / which)
    assert isinstance(back, NarxModel) and back.kind_ == m.kind_
    same_predictions(m, back, u, y)
    assert back.spec == m.spec and back.dt == m.dt and back.normalise == m.normalise
    assert back.training_ == json.loads(json.dumps(m.training_))
    assert type(back.estimator_) is type(m.estimator_)
    assert back.estimator.__dict__.keys() >= {k for k in m.estimator.__dict__ if not k.endswith("_")}
    doc = json.loads(jpath.read_text())
    assert doc["format"] == FORMAT and doc["format_version"] == FORMAT_VERSION
    with np.load(npath, allow_pickle=False) as z:
        assert set(z.files) == set(doc["arrays"]) and all(z[k].dtype == np.float64 for k in z.files)
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([f"{which}.json", npath.name])   # no temp files
    assert doc["npz"] == npath.name


def test_round_trip_keeps_training_histories(models, tmp_path):
    m = models["anfis"]
    back = load_model(save_model(m, tmp_path / "a")[0])
    np.testing.assert_array_equal(back.estimator_.anfis_.check_error_, m.estimator_.anfis_.check_error_)
    assert back.estimator_.anfis_.best_epoch_ == m.estimator_.anfis_.best_epoch_
    assert back.estimator_.model_.input_names == SPEC.feature_names()
    s = models["semilinear"]
    back = load_model(save_model(s, tmp_path / "s")[0])
    np.testing.assert_array_equal(back.estimator_.val_error_, s.estimator_.val_error_)
    assert back.estimator_.stop_reason_ == s.estimator_.stop_reason_
    assert back.estimator.seed == 4 and back.estimator.n_sigmoid == 2


def test_sugeno_and_hybrid_round_trip(data, tmp_path):
    u, y = data
    sn = NarxModel(SPEC, SugenoEstimator(radii=0.7), dt=1e-3).fit(u, y)
    back = load_model(save_model(sn, tmp_path / "sn.json")[0])      # a .json ending is dropped
    for h in (None, 1):
        np.testing.assert_array_equal(back.predict(u, y, steps_ahead=h), sn.predict(u, y, steps_ahead=h))
    hv = HybridVelocity(back, 4, 2.5e-3)
    vs = np.gradient(y) / (2.5e-3 * 1e-3)
    hb = load_model(save_model(hv, tmp_path / "hv")[1])              # so is a .npz ending
    assert isinstance(hb, HybridVelocity) and hb.n == 4 and hb.velocity_gain == 2.5e-3 and hb.dt == 1e-3
    np.testing.assert_array_equal(hb.predict(u, vs, y), hv.predict(u, vs, y))


def test_save_overwrites_atomically(models, data, tmp_path):
    u, y = data
    _, first = save_model(models["arx"], tmp_path / "m")
    _, second = save_model(models["semilinear"], tmp_path / "m")
    assert first != second
    back = load_model(tmp_path / "m")
    assert back.kind_ == "semilinear"
    same_predictions(back, models["semilinear"], u, y)
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(["m.json", second.name])   # the old NPZ is removed


def test_model_paths():
    j, z = model_paths("dir/model.v2")
    assert (j.name, z.name) == ("model.v2.json", "model.v2.npz")
    with pytest.raises(PiezoTypeError, match="path"):
        model_paths(3)
    with pytest.raises(PiezoValueError, match="path"):
        model_paths("")


# ---------------------------------------------------------------------------
# Damaged and foreign files
# ---------------------------------------------------------------------------
@pytest.fixture
def saved(models, tmp_path):
    jpath, npath = save_model(models["anfis"], tmp_path / "model")
    return tmp_path / "model", jpath, npath


def edit_json(jpath, change):
    doc = json.loads(jpath.read_text())
    change(doc)
    jpath.write_text(json.dumps(doc))


def expect_error(base, jpath_or_npath, match):
    with pytest.raises(ModelFileError, match=match) as info:
        load_model(base)
    assert str(jpath_or_npath) in str(info.value)           # the message names the file
    return info


def test_wrong_format_version(saved):
    base, jpath, _ = saved
    edit_json(jpath, lambda d: d.update(format_version=2))
    expect_error(base, jpath, "format_version 1.*got 2")


def test_wrong_format_name(saved):
    base, jpath, _ = saved
    edit_json(jpath, lambda d: d.update(format="something-else"))
    expect_error(base, jpath, "format")


def test_missing_key(saved):
    base, jpath, _ = saved
    edit_json(jpath, lambda d: d.pop("spec"))
    expect_error(base, jpath, r"missing key\(s\) \['spec'\]")


def test_missing_nested_key(saved):
    base, jpath, _ = saved
    edit_json(jpath, lambda d: d["estimator"].pop("hyperparameters"))
    expect_error(base, jpath, "invalid 'sugeno' model")


def test_bad_spec_value(saved):
    base, jpath, _ = saved
    edit_json(jpath, lambda d: d["spec"].update(input_lags=-1))
    expect_error(base, jpath, "input_lags")


def test_damaged_json(saved):
    base, jpath, _ = saved
    text = jpath.read_text()
    jpath.write_text(text[: len(text) // 2])
    expect_error(base, jpath, "damaged model file: invalid JSON")
    jpath.write_bytes(b"\xff\xfe\x00garbage")
    expect_error(base, jpath, "damaged model file")
    jpath.write_text("[1, 2]")
    expect_error(base, jpath, "expected a JSON object")


def test_unknown_kind(saved):
    base, jpath, _ = saved
    edit_json(jpath, lambda d: d.update(kind="lstm"))
    expect_error(base, jpath, "unknown model kind 'lstm'")


def test_missing_files(saved):
    base, jpath, npath = saved
    npath.unlink()
    with pytest.raises(FileNotFoundError, match=re.escape(npath.name)):
        load_model(base)
    jpath.unlink()
    with pytest.raises(FileNotFoundError, match="model.json"):
        load_model(base)


def test_missing_npz_array(saved):
    base, jpath, npath = saved
    with np.load(npath, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files if k != "estimator.fis.sigmas"}
    np.savez(npath, **arrays)
    expect_error(base, npath, "missing array 'estimator.fis.sigmas'")


def test_manifest_missing_an_array(saved):
    base, jpath, _ = saved
    edit_json(jpath, lambda d: d["arrays"].pop("kernel_params"))
    expect_error(base, jpath, "missing entries \\['kernel_params'\\]")


def test_mismatched_npz_array(saved):
    base, jpath, npath = saved
    with np.load(npath, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    arrays["estimator.fis.consequents"] = arrays["estimator.fis.consequents"] * (1 + 1e-12)
    np.savez(npath, **arrays)
    expect_error(base, npath, "'estimator.fis.consequents' does not match the JSON file")
    arrays["estimator.fis.consequents"] = arrays["estimator.fis.consequents"][:1]
    np.savez(npath, **arrays)
    expect_error(base, npath, "expected float64 of shape")


def test_npz_from_another_save(models, saved, tmp_path):
    base, jpath, npath = saved
    m = models["anfis"]
    est = copy.deepcopy(m.estimator_)
    est.model_.consequents = est.model_.consequents * 2.0      # same shapes, other values
    twin = NarxModel.from_fitted(SPEC, est, m.x_normaliser_, m.y_normaliser_, dt=1e-3)
    _, other = save_model(twin, tmp_path / "other")
    npath.write_bytes(other.read_bytes())
    expect_error(base, npath, "'estimator.fis.consequents' does not match the JSON file")
    _, other = save_model(models["sugeno"], tmp_path / "other")  # another model altogether
    npath.write_bytes(other.read_bytes())
    expect_error(base, npath, "expected float64 of shape")


def test_damaged_npz(saved):
    base, jpath, npath = saved
    npath.write_bytes(b"PK\x03\x04 not really a zip")
    expect_error(base, npath, "damaged array file")


def test_npz_with_an_object_array_is_refused(saved):
    base, jpath, npath = saved
    with np.load(npath, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    arrays["x_scale"] = np.array([{"a": 1}], dtype=object)
    np.savez(npath, **arrays)
    expect_error(base, npath, "damaged array file")        # never unpickled


def test_kernel_params_cross_check(saved):
    base, jpath, npath = saved
    with np.load(npath, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    arrays["kernel_params"] = arrays["kernel_params"] + 1.0

    def fix_manifest(d):
        from piezohybrid.ident.modelfile import _digest
        d["arrays"]["kernel_params"]["sha256"] = _digest(arrays["kernel_params"])
    edit_json(jpath, fix_manifest)
    np.savez(npath, **arrays)
    expect_error(base, npath, "kernel_params")


def test_bad_hybrid_entry(models, data, tmp_path):
    jpath, _ = save_model(HybridVelocity(models["arx"], 3, 1.0), tmp_path / "h")
    edit_json(jpath, lambda d: d["hybrid"].update(n=0))
    expect_error(tmp_path / "h", jpath, "'hybrid'")
    edit_json(jpath, lambda d: d["hybrid"].pop("velocity_gain"))
    expect_error(tmp_path / "h", jpath, "'hybrid'")


def test_bad_save_arguments(models, tmp_path):
    with pytest.raises(PiezoTypeError, match="model"):
        save_model(ARX(), tmp_path / "x")
    with pytest.raises(PiezoValueError, match="fitted"):
        save_model(NarxModel(SPEC, ARX()), tmp_path / "x")
    (tmp_path / "d.json").mkdir()
    with pytest.raises(PiezoValueError, match="directory"):
        save_model(models["arx"], tmp_path / "d")
    assert not list(tmp_path.glob("x*"))


def test_files_are_json_and_plain_npz(saved):
    base, jpath, npath = saved
    json.loads(jpath.read_text(), parse_constant=lambda c: pytest.fail(f"non-standard JSON constant {c}"))
    with zipfile.ZipFile(npath) as zf:
        assert all(name.endswith(".npy") for name in zf.namelist())


@pytest.mark.parametrize("which", ["arx", "semilinear", "anfis"])
def test_each_map_refuses_a_description_of_another_map_or_version(models, which):
    """The maps' from_dict check the same three fields (errors.require_model_dict), each named in the error."""
    est = models[which].estimator_
    d = est.to_dict()
    name = type(est).__name__
    assert type(est).from_dict(d).to_dict() == d
    with pytest.raises(PiezoTypeError, match=rf"^d: expected a dict from {name}\.to_dict\(\), got list$"):
        type(est).from_dict([d])
    other = models["semilinear" if which == "arx" else "arx"].estimator_.to_dict()
    with pytest.raises(PiezoValueError, match=rf"^d\['model'\]: expected '{name}', got '{other['model']}'$"):
        type(est).from_dict(other)
    with pytest.raises(PiezoValueError, match=rf"^d\['format_version'\]: expected {d['format_version']}, got 99$"):
        type(est).from_dict({**d, "format_version": 99})
