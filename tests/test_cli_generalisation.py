"""identify's defaults from the data, its progress and --json; validate over several records with the
extrapolation check (issue 15 items 3, 5 and 6; issue 16 item 4)."""
import json
import re
from pathlib import Path

import numpy as np
import pytest

from piezohybrid.cli import main
from piezohybrid.ident.modelfile import load_model
from piezohybrid.ident.validation import extrapolation
from piezohybrid.io.trace import Trace
from piezohybrid.io.traces import write_trace

DT = 1e-3
LEGACY = Path(__file__).resolve().parent / "data" / "legacy_models"
#: A progress line off a terminal (report/progress.py): '<what>: [i/n] <label> (<t> s elapsed)'.
PROGRESS = re.compile(r"^[\w ]+: \[\d+/\d+\] .* \(\d+\.\d s elapsed\)$")


def _arx(u):
    """y[k] = 1.2 y[k-1] - 0.5 y[k-2] + 0.8 u[k-2] + 0.4 u[k-3]: input lags 1, output lags 2, delay 2."""
    y = np.zeros(u.size)
    for k in range(3, u.size):
        y[k] = 1.2 * y[k - 1] - 0.5 * y[k - 2] + 0.8 * u[k - 2] + 0.4 * u[k - 3]
    return y


def _record(path, u, y):
    write_trace(Trace({"u": u, "y": y}, {"u": "V", "y": "um"}, DT), path)
    return path


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("gen")
    rng = np.random.default_rng(5)
    u = rng.uniform(-1.0, 1.0, 3000)
    _record(d / "fit.csv", u, _arx(u))
    for name, amp, seed in (("a.csv", 0.8, 6), ("b.csv", 1.6, 7)):  # b.csv leaves the training range
        v = amp * np.random.default_rng(seed).uniform(-1.0, 1.0, 1500)
        _record(d / name, v, _arx(v) + 1e-3 * np.random.default_rng(seed + 10).standard_normal(v.size))
    v = 0.8 * np.random.default_rng(8).uniform(-1.0, 1.0, 1500)
    v[[100, 700]] = 1.5  # two inputs beyond the training range: a few regressors outside, still a warning
    _record(d / "c.csv", v, _arx(v))
    return d


def _run(capsys, *args):
    code = main([str(a) for a in args])
    out, err = capsys.readouterr()
    return code, out, err


def _split(err):
    """(progress lines, other lines) of stderr."""
    lines = err.splitlines()
    return [x for x in lines if PROGRESS.match(x)], [x for x in lines if not PROGRESS.match(x)]


def test_identify_without_structure_options_picks_the_systems_orders_and_says_why(files, capsys):
    code, out, err = _run(capsys, "identify", "--data", files / "fit.csv", "--input", "u", "--output", "y",
                          "--out", files / "auto")
    assert code == 0, err
    progress, other = _split(err)
    said = [x for x in other if x.startswith("piezohybrid: structure from the data")]
    assert len(said) == 1
    assert "input lags 1, output lags 2, delay 2" in said[0] and "map arx (linear data)" in said[0]
    assert [x.split(":")[1].split("]")[0] for x in progress] == [" [1/3", " [2/3", " [3/3"]
    assert not any(PROGRESS.match(x) for x in out.splitlines())
    m = load_model(files / "auto")
    assert (m.kind_, m.spec.input_lags, m.spec.output_lags, m.spec.delay) == ("arx", 1, 2, 2)
    assert out.startswith("arx NARX fitted")


def test_explicit_structure_options_win(files, capsys):
    base = ["identify", "--data", files / "fit.csv", "--input", "u", "--output", "y"]
    code, out, err = _run(capsys, *base, "--model", "arx", "--input-lags", "0", "--output-lags", "1", "--delay", "1")
    assert code in (0, 3) and "structure from the data" not in err and out.startswith("arx NARX fitted")
    code, out, err = _run(capsys, *base, "--delay", "1", "--json")
    doc = json.loads(out)
    # with d = 1 the input terms must reach u[k-3]: input lags 2 (u[k-1], u[k-2], u[k-3])
    assert doc["structure"]["delay"] == 1 and doc["structure"]["input_lags"] == 2
    assert doc["structure"]["output_lags"] == 2 and doc["chosen_by"] == "order estimate"
    assert "given: delay" in err


def test_identify_json_stays_valid_and_progress_goes_to_stderr_only(files, capsys):
    base = ["identify", "--data", files / "fit.csv", "--input", "u", "--output", "y", "--model", "arx",
            "--input-lags", "1", "--output-lags", "2", "--delay", "2", "--json"]
    code, out, err = _run(capsys, *base)
    assert code == 0, err
    doc = json.loads(out)  # stdout is one JSON document, nothing else
    assert doc["chosen_by"] == "given" and doc["model"] == "arx" and doc["n_samples"] == 3000
    assert doc["held_out"]["free_run"]["nrmse"] < 1e-6
    assert doc["held_out"]["extrapolation"]["n_samples"] == 900 - 3
    progress, other = _split(err)
    assert len(progress) == 3 and any(x.startswith("arx NARX fitted") for x in other)  # the text went to stderr
    code, out, err = _run(capsys, *base, "--quiet")
    quiet = json.loads(out)
    assert code == 0 and quiet["structure"] == doc["structure"] and quiet["held_out"] == doc["held_out"]
    assert _split(err)[0] == []  # --quiet: no progress


def test_anfis_epochs_and_the_fuzzy_fit_report_progress(files, capsys):
    base = ["identify", "--data", files / "fit.csv", "--input", "u", "--output", "y", "--model", "anfis",
            "--epochs", "3", "--input-lags", "1", "--output-lags", "2", "--delay", "2", "--allow-poor"]
    code, out, err = _run(capsys, *base)
    assert code == 0, err
    progress, _ = _split(err)
    epochs = [x for x in progress if x.startswith("anfis epochs: ")]
    assert [x.split("]")[0] for x in epochs] == ["anfis epochs: [1/3", "anfis epochs: [2/3", "anfis epochs: [3/3"]
    assert "train RMSE" in epochs[0]
    assert [x.split("]")[0] for x in progress if x.startswith("fuzzy fit: ")] == ["fuzzy fit: [1/2",
                                                                                   "fuzzy fit: [2/2"]
    assert not any(PROGRESS.match(x) for x in out.splitlines())
    code, out, err = _run(capsys, *base, "--quiet")
    assert code == 0 and _split(err)[0] == []


def test_validate_reports_every_record_and_their_extrapolation(files, capsys):
    code, _, err = _run(capsys, "identify", "--data", files / "fit.csv", "--input", "u", "--output", "y",
                        "--model", "arx", "--input-lags", "1", "--output-lags", "2", "--delay", "2", "--out",
                        files / "m")
    assert code == 0, err
    model = load_model(files / "m")
    code, out, err = _run(capsys, "validate", "--model", files / "m", "--data", files / "a.csv", files / "b.csv",
                          "--json", "--allow-poor")
    assert code == 0, err
    doc = json.loads(out)
    assert [r["data"] for r in doc["records"]] == [str(files / "a.csv"), str(files / "b.csv")]
    for rec, amp, seed in zip(doc["records"], (0.8, 1.6), (6, 7)):
        # the free-run error computed here: the model's simulation from the first samples, RMSE by hand
        v = amp * np.random.default_rng(seed).uniform(-1.0, 1.0, 1500)
        y = _arx(v) + 1e-3 * np.random.default_rng(seed + 10).standard_normal(v.size)
        first = model.first_index
        free = model.predict(v, y[:first])
        assert rec["free_run"]["rmse"] == pytest.approx(np.sqrt(np.mean((free[first:] - y[first:]) ** 2)),
                                                        rel=1e-6)
        ext = extrapolation(model, v, free)
        assert rec["extrapolation"]["overall"] == pytest.approx(ext["overall"])
        assert rec["extrapolation"]["per_feature"] == pytest.approx(ext["per_feature"])
    a, b = doc["records"]
    assert a["extrapolation"]["overall"] == 0.0 < b["extrapolation"]["overall"]
    assert doc["training_ranges_recorded"] is True
    warned = [x for x in err.splitlines() if "warning: " in x and "extrapolation" in x]
    assert len(warned) == 1 and warned[0].startswith(f"piezohybrid: warning: {files / 'b.csv'}: extrapolation")
    assert f"{100 * b['extrapolation']['overall']:.3g} % of the free run's 1497 samples" in warned[0]
    # the text: both records' errors, the summary line; progress lines on stderr only
    code, out, err = _run(capsys, "validate", "--model", files / "m", "--data", files / "a.csv", files / "b.csv",
                          "--allow-poor")
    assert code == 0
    for rec in (a, b):
        assert f"on {rec['data']} (1500 samples)" in out
        assert f"RMSE {rec['free_run']['rmse']:.6g} um" in out
    assert "free-run RMSE over 2 records" in out
    assert [x.split("]")[0] for x in _split(err)[0]] == ["validate: [1/2", "validate: [2/2"]
    code, out, err = _run(capsys, "validate", "--model", files / "m", "--data", files / "c.csv", "--json", "--quiet")
    few = json.loads(out)["records"][0]["extrapolation"]
    assert 0.0 < few["overall"] < 0.02 and few["per_feature"]["u[k-2]"] == pytest.approx(2 / 1497)
    assert "warning: extrapolation: the free run leaves the training range" in err
    code, out, err = _run(capsys, "validate", "--model", files / "m", "--data", files / "a.csv", "--quiet")
    assert code == 0 and _split(err)[0] == [] and "free run outside the training range" in out


def test_validate_says_an_older_model_file_has_no_training_range(tmp_path, capsys):
    z = np.load(LEGACY / "expected.npz")
    write_trace(Trace({"u": z["u"], "y": z["y"]}, {"u": "", "y": ""}, 1e-3), tmp_path / "rec.csv")
    code, out, err = _run(capsys, "validate", "--model", LEGACY / "arx_plain", "--data", tmp_path / "rec.csv",
                          "--input", "u", "--output", "y", "--allow-poor")
    assert code == 0, err
    assert "holds no training range of the regressors (saved before it was recorded)" in err
    assert "free_run" in out and "outside the training range" not in out
    code, out, _ = _run(capsys, "validate", "--model", LEGACY / "arx_plain", "--data", tmp_path / "rec.csv",
                        "--input", "u", "--output", "y", "--allow-poor", "--json")
    assert json.loads(out)["records"][0]["extrapolation"] is None
