"""The CLI tells the user instead of being silently wrong (issue 14): units, quantities, resources, errors."""
import numpy as np
import pytest

from piezohybrid.cli import _quantity, main
from piezohybrid.errors import PiezoValueError
from piezohybrid.io.trace import Trace
from piezohybrid.io.traces import read_trace, write_trace

DT = 1e-3


def _run(capsys, *argv):
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def _system(n=1500):
    """y[k] = 0.6 y[k-1] + 0.3 u[k-1] + 0.05 u[k-1]^2 with u in V and y in um."""
    t = np.arange(n) * DT
    u = np.sin(2 * np.pi * 5 * t) + 0.3 * np.sin(2 * np.pi * 23 * t)
    y = np.zeros(n)
    for k in range(1, n):
        y[k] = 0.6 * y[k - 1] + 0.3 * u[k - 1] + 0.05 * u[k - 1] ** 2
    return u, y


@pytest.fixture(scope="module")
def model(tmp_path_factory):
    d = tmp_path_factory.mktemp("safety")
    u, y = _system()
    write_trace(Trace({"u": u, "y": y}, {"u": "V", "y": "um"}, DT), d / "si.csv")
    write_trace(Trace({"u": 1e3 * u, "y": 1e3 * y}, {"u": "mV", "y": "nm"}, DT), d / "milli.csv")
    write_trace(Trace({"u": u, "y": y}, {"u": "A", "y": "um"}, DT), d / "amps.csv")
    assert main(["identify", "--data", str(d / "si.csv"), "--input", "u", "--output", "y", "--model", "semilinear",
                 "--input-lags", "0", "--output-lags", "1", "--hidden", "3", "--out", str(d / "m")]) == 0
    return d


# --- units end to end -------------------------------------------------------------------------------
@pytest.mark.parametrize("mode", ["free-run", "one-step"])
def test_predict_converts_compatible_units_and_says_so(model, capsys, mode):
    d = model
    code, _, err = _run(capsys, "predict", "--model", d / "m", "--data", d / "si.csv", "--output", "y",
                        "--mode", mode, "--out", d / "p_si.csv")
    assert code == 0, err and "converted" not in err
    code, _, err = _run(capsys, "predict", "--model", d / "m", "--data", d / "milli.csv", "--output", "y",
                        "--mode", mode, "--out", d / "p_milli.csv")
    assert code == 0, err
    assert "converted from mV to the model's V (x 0.001)" in err and "converted from nm to the model's um" in err
    a, b = read_trace(d / "p_si.csv"), read_trace(d / "p_milli.csv")
    assert a.unit("y_predicted") == b.unit("y_predicted") == "um"
    np.testing.assert_allclose(b["y_predicted"], a["y_predicted"], rtol=1e-9, atol=1e-12)
    u, y = _system()
    assert np.sqrt(np.mean((a["y_predicted"][5:] - y[5:]) ** 2)) < 0.05 * np.ptp(y)   # a fit, not noise
    np.testing.assert_array_equal(b["u"], 1e3 * u)   # the recording's own columns are kept as they were


def test_predict_refuses_incompatible_units(model, capsys):
    d = model
    code, out, err = _run(capsys, "predict", "--model", d / "m", "--data", d / "amps.csv", "--out", d / "p_a.csv")
    assert code == 2 and "'A'" in err and "'V'" in err and "not convertible" in err
    assert len(err.strip().splitlines()) == 1 and not (d / "p_a.csv").exists()


@pytest.mark.parametrize("text, value", [("4um", 4e-6), ("4 um", 4e-6), (" 4.5e3 nm ", 4.5e-6), ("-2mm", -2e-3),
                                         (".5 um", 0.5e-6), ("1 cm", 1e-2), ("3 \u00b5m", 3e-6)])
def test_quantity_reads_a_number_and_a_length_unit(text, value):
    assert _quantity("--amplitude", text) == pytest.approx(value, rel=1e-15)


@pytest.mark.parametrize("text", ["4 um garbage", "4 um 5", "4umx", "4 V", "4", "um", "4 u m", "1e999 m", "nan um",
                                  "4,0 um", ""])
def test_quantity_is_strict(text):
    with pytest.raises(PiezoValueError, match="--amplitude"):
        _quantity("--amplitude", text)


def test_simulate_with_a_trailing_word_exits_2(capsys):
    code, out, err = _run(capsys, "simulate", "--amplitude", "4 um garbage", "--duration", "0.01")
    assert code == 2 and "4 um garbage" in err and out == ""


# --- bounded resources ------------------------------------------------------------------------------
def test_simulate_memory_estimate_covers_a_measured_run(capsys):
    import tracemalloc

    from piezohybrid.cli import run_memory_estimate
    from piezohybrid.plant.twin import Twin
    assert main(["simulate", "--duration", "0.02"]) == 0   # compile outside the measurement
    ts = Twin("nec-ae0505d44h40").sample_time
    tracemalloc.start()
    try:
        assert main(["simulate", "--duration", "0.5"]) == 0
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    est = run_memory_estimate(0.5, ts)
    assert peak <= est <= 2 * peak   # an upper bound, and not a wild one


def test_simulate_refuses_a_run_larger_than_memory_before_allocating(capsys, monkeypatch):
    import piezohybrid.cli as cli
    import piezohybrid.engine.runner as runner
    monkeypatch.setattr(cli, "_available_memory", lambda: 2 ** 30)
    monkeypatch.setattr(runner, "simulate", lambda *a, **k: pytest.fail("allocated before checking the memory"))
    code, out, err = _run(capsys, "simulate", "--duration", "2500")
    assert code == 2 and out == ""
    line = err.strip()
    assert len(line.splitlines()) == 1 and "GiB" in line and "--duration" in line and "--ts" in line
    need = float(line.split("needs about ")[1].split()[0])
    assert need == pytest.approx(cli.run_memory_estimate(2500, 2.5e-5) / 2 ** 30, rel=1e-2)


@pytest.mark.parametrize("flag, value", [("--duration", "nan"), ("--duration", "-1"), ("--freq", "inf"),
                                         ("--ts", "0")])
def test_simulate_bad_numbers_exit_2_naming_the_option(capsys, flag, value):
    code, out, err = _run(capsys, "simulate", flag, value)
    assert code == 2 and flag in err and out == ""


@pytest.mark.parametrize("option, value", [("--input-lags", "1000000000"), ("--output-lags", "5000"),
                                           ("--delay", "100000"), ("--epochs", "10000000"), ("--hidden", "100000")])
def test_identify_options_are_bounded(model, capsys, option, value):
    code, _, err = _run(capsys, "identify", "--data", model / "si.csv", "--input", "u", "--output", "y",
                        option, value)
    assert code == 2 and option.lstrip("-").replace("-", "_") in err and "<=" in err


def test_model_file_with_a_billion_lags_is_refused_at_once(model, tmp_path):
    import json

    from piezohybrid.ident.modelfile import ModelFileError, load_model, model_files
    jpath, npath = model_files(model / "m")
    doc = json.loads(jpath.read_text())
    doc["spec"]["input_lags"] = 1_000_000_000
    (tmp_path / "big.json").write_text(json.dumps(doc))
    (tmp_path / npath.name).write_bytes(npath.read_bytes())
    with pytest.raises(ModelFileError, match=r"input_lags.*1000000000"):
        load_model(tmp_path / "big")
    doc = json.loads(jpath.read_text())
    first = next(iter(doc["arrays"]))
    doc["arrays"][first]["shape"] = [10 ** 6, 10 ** 6]
    (tmp_path / "huge.json").write_text(json.dumps(doc))
    with pytest.raises(ModelFileError, match="at most"):
        load_model(tmp_path / "huge")


def test_preset_counts_are_bounded(tmp_path):
    from piezohybrid.presets import load_preset
    with pytest.raises(PiezoValueError, match=r"actuator.hysteresis_elements: expected an integer <= 10000"):
        load_preset("nec-ae0505d44h40", {"actuator.hysteresis_elements": 10 ** 9})
    with pytest.raises(PiezoValueError, match=r"adc.bits"):
        load_preset("nec-ae0505d44h40", {"adc.bits": 1000})


# --- fit health and the data screen -----------------------------------------------------------------
def _identify(capsys, data, out, *extra):
    return _run(capsys, "identify", "--data", data, "--input", "u", "--output", "y", "--model", "semilinear",
                "--input-lags", "0", "--output-lags", "1", "--hidden", "3", "--out", out, *extra)


def test_one_huge_cell_is_flagged_and_cleaned(capsys, tmp_path):
    u, y = _system()
    u_bad = u.copy()
    u_bad[400] = 1e300
    write_trace(Trace({"u": u_bad, "y": y}, {"u": "V", "y": "um"}, DT), tmp_path / "spoilt.csv")
    code, out, err = _identify(capsys, tmp_path / "spoilt.csv", tmp_path / "m")
    assert code == 3 and "piezohybrid: warning: poor fit: data screen: column 'u': 1 outlier(s)" in err
    assert "400" in err and "--clean" in err
    from piezohybrid.ident.modelfile import load_model, model_files
    assert all(p.exists() for p in model_files(tmp_path / "m"))   # written, to be inspected
    assert load_model(tmp_path / "m").training_["health"]["problems"]
    code, out, err = _identify(capsys, tmp_path / "spoilt.csv", tmp_path / "m2", "--clean")
    assert code == 0, err
    assert "piezohybrid: cleaned: column 'u': 1 outlier(s)" in err and "interpolated" in err
    free = float([x for x in out.splitlines() if "free_run" in x][0].split("NRMSE")[1].split()[0])
    assert free < 0.05   # as good as a fit on the clean record
    code, out, err = _identify(capsys, tmp_path / "spoilt.csv", tmp_path / "m3", "--allow-poor")
    assert code == 0 and "poor fit" in err


def test_held_out_part_outside_the_training_range_exits_3(capsys, tmp_path):
    u, y = _system()
    n_fit = int(round(0.7 * u.size))
    u2 = u.copy()
    u2[n_fit:] *= 3.0
    y2 = np.zeros_like(y)
    for k in range(1, y.size):
        y2[k] = 0.6 * y2[k - 1] + 0.3 * u2[k - 1] + 0.05 * u2[k - 1] ** 2
    write_trace(Trace({"u": u2, "y": y2}, {"u": "V", "y": "um"}, DT), tmp_path / "wide.csv")
    code, out, err = _identify(capsys, tmp_path / "wide.csv", tmp_path / "m")
    assert code == 3 and "held-out input leaves the training range" in err
    assert "model written to" in out


def test_healthy_fit_exits_0_without_warnings(model, capsys, tmp_path):
    code, out, err = _identify(capsys, model / "si.csv", tmp_path / "m")
    assert code == 0 and "warning" not in err


def test_validate_reports_errors_and_flags_data_outside_the_training_range(model, capsys, tmp_path):
    d = model
    code, out, err = _run(capsys, "validate", "--model", d / "m", "--data", d / "milli.csv")
    assert code == 0, err
    assert "free_run" in out and "converted from mV" in err
    free = float([x for x in out.splitlines() if "free_run" in x][0].split("NRMSE")[1].split()[0])
    assert free < 0.05
    u, y = _system()
    y3 = np.zeros_like(y)
    for k in range(1, y.size):
        y3[k] = 0.6 * y3[k - 1] + 0.3 * 3 * u[k - 1] + 0.05 * (3 * u[k - 1]) ** 2
    write_trace(Trace({"u": 3 * u, "y": y3}, {"u": "V", "y": "um"}, DT), tmp_path / "wide.csv")
    code, out, err = _run(capsys, "validate", "--model", d / "m", "--data", tmp_path / "wide.csv")
    assert code == 3 and "recorded input leaves the training range" in err
    code, out, err = _run(capsys, "validate", "--model", d / "m", "--data", tmp_path / "wide.csv", "--allow-poor")
    assert code == 0 and "poor fit" in err
