"""``piezohybrid identify`` and ``predict`` on CSV and .mat files in other units and at another rate."""
import numpy as np
import pytest

from piezohybrid.cli import main
from piezohybrid.io.trace import Trace
from piezohybrid.io.traces import read_trace, write_trace

DT = 5e-4  # 2 kHz, not the twin's rate


def _system(n=6000):
    """A known NARX system: y[k] = 1.5 y[k-1] - 0.6 y[k-2] + 0.05 u[k-1] + 2e-5 u[k-1]^2 (u in mV, y in nm)."""
    t = np.arange(n) * DT
    u = 1000 * np.sin(2 * np.pi * 3 * t) + 300 * np.sin(2 * np.pi * 17 * t)
    y = np.zeros(n)
    for k in range(2, n):
        y[k] = 1.5 * y[k - 1] - 0.6 * y[k - 2] + 0.05 * u[k - 1] + 2e-5 * u[k - 1] ** 2
    return u, y


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("ident")
    u, y = _system()
    tr = Trace({"volts": u, "disp": y}, {"volts": "mV", "disp": "nm"}, DT)
    write_trace(tr, d / "rec.csv")
    write_trace(tr, d / "rec.mat")
    write_trace(Trace({"volts": u, "disp": y}, {"volts": "mV", "disp": "nm"}, 2 * DT), d / "slow.csv")
    return d


def _run(capsys, *argv):
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def test_identify_semilinear_on_mat_reaches_a_small_free_run_error(files, capsys):
    code, out, err = _run(capsys, "identify", "--data", str(files / "rec.mat"), "--input", "volts", "--output",
                          "disp", "--model", "semilinear", "--input-lags", "1", "--output-lags", "2", "--out",
                          str(files / "sl"))
    assert code == 0, err
    free = [line for line in out.splitlines() if "free_run" in line][0]
    nrmse = float(free.split("NRMSE")[1].split()[0])
    assert nrmse < 1e-3
    assert "nm" in free  # the output's unit from the file
    from piezohybrid.ident.modelfile import model_files
    jpath, npath = model_files(files / "sl")
    assert jpath.exists() and npath.exists() and npath.name.startswith("sl.")


def test_predict_writes_the_free_run_of_a_saved_model(files, capsys):
    _run(capsys, "identify", "--data", str(files / "rec.csv"), "--time-column", "time", "--input", "volts",
         "--output", "disp", "--model", "arx", "--input-lags", "1", "--output-lags", "2", "--out",
         str(files / "arx"))
    code, out, err = _run(capsys, "predict", "--model", str(files / "arx"), "--data", str(files / "rec.mat"),
                          "--output", "disp", "--mode", "one-step", "--out", str(files / "pred.csv"))
    assert code == 0, err
    pred = read_trace(files / "pred.csv", time_column="time")
    assert pred.dt == pytest.approx(DT)
    u, y = _system()
    e = pred["disp_predicted"][3:] - y[3:]
    assert np.sqrt(np.mean(e ** 2)) < 0.01 * np.ptp(y)  # an ARX one-step prediction of this system is close
    assert pred.unit("disp_predicted") == "nm"


def test_predict_rejects_data_at_another_sampling_interval(files, capsys):
    _run(capsys, "identify", "--data", str(files / "rec.csv"), "--input", "volts", "--output", "disp",
         "--model", "arx", "--out", str(files / "arx2"))
    code, out, err = _run(capsys, "predict", "--model", str(files / "arx2"), "--data", str(files / "slow.csv"),
                          "--out", str(files / "p2.csv"))
    assert code == 2 and "sampling interval" in err and not (files / "p2.csv").exists()


def test_identify_errors_name_the_problem(files, capsys):
    code, _, err = _run(capsys, "identify", "--data", str(files / "rec.csv"), "--input", "nope", "--output", "disp")
    assert code == 2 and "nope" in err
    code, _, err = _run(capsys, "identify", "--data", str(files / "missing.csv"), "--input", "a", "--output", "b")
    assert code == 2 and "missing.csv" in err
    code, _, err = _run(capsys, "identify", "--data", str(files / "rec.csv"), "--input", "volts", "--output",
                        "disp", "--holdout", "0.99")
    assert code == 2 and "holdout" in err


def test_identify_fuzzy_with_automatic_cutoff(files, capsys):
    code, out, err = _run(capsys, "identify", "--data", str(files / "rec.csv"), "--time-column", "time", "--input",
                          "volts", "--output", "disp", "--model", "fuzzy", "--input-lags", "1", "--output-lags",
                          "2", "--rcond", "auto", "--out", str(files / "fz"))
    assert code == 0, err
    assert "NARX fitted on" in out
    import json
    meta = json.loads((files / "fz.json").read_text())
    assert "rcond" in json.dumps(meta)
    code, out, err = _run(capsys, "identify", "--data", str(files / "rec.csv"), "--time-column", "time", "--input",
                          "volts", "--output", "disp", "--model", "fuzzy", "--rcond", "tiny")
    assert code == 2 and "--rcond" in err


def test_identify_refine_lowers_the_free_run_error_on_held_out_data(files, capsys):
    base = ["identify", "--data", str(files / "rec.csv"), "--time-column", "time", "--input", "volts", "--output",
            "disp", "--model", "arx", "--input-lags", "0", "--output-lags", "1"]

    def free_rmse(out):
        line = [x for x in out.splitlines() if "free_run" in x][0]
        return float(line.split("RMSE")[1].split()[0])
    code, plain, err = _run(capsys, *base)
    assert code == 0, err
    code, refined, err = _run(capsys, *base, "--refine")
    assert code == 0, err
    assert "refined for free run" in refined
    # a first-order ARX cannot fit the second-order system one step ahead; refining it for the free run
    # lowers the held-out free-run error
    assert free_rmse(refined) < free_rmse(plain)


def test_identify_auto_prints_and_stores_the_search_table_and_predict_info_shows_it(tmp_path, capsys):
    import csv
    u, y = _system(n=3000)
    write_trace(Trace({"volts": u, "disp": y}, {"volts": "mV", "disp": "nm"}, DT), tmp_path / "rec.csv")
    code, out, err = _run(capsys, "identify", "--data", str(tmp_path / "rec.csv"), "--input", "volts", "--output",
                          "disp", "--auto", "--budget", "3", "--out", str(tmp_path / "m"), "--allow-poor")
    assert code == 0, err
    chosen = [x for x in out.splitlines() if x.startswith("chosen structure: ")]
    assert len(chosen) == 1
    name = chosen[0][len("chosen structure: "):]
    with open(tmp_path / "m.search.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 3 and rows[0]["structure"] == name  # a budget of 3 candidates, best first
    assert all(r["structure"] in out for r in rows)
    code, out, err = _run(capsys, "predict", "--model", str(tmp_path / "m"), "--info")
    assert code == 0, err
    assert f"chosen by the structure search: {name} (3 candidates" in out
    assert all(r["structure"] in out for r in rows)
    assert "input volts [mV] -> output disp [nm]" in out


def test_identify_budget_and_predict_info_errors_name_the_option(files, capsys):
    code, out, err = _run(capsys, "identify", "--data", str(files / "rec.csv"), "--input", "volts", "--output",
                          "disp", "--auto", "--budget", "soon")
    assert code != 0 and "--budget" in err
    code, out, err = _run(capsys, "predict", "--model", str(files / "arx"))
    assert code != 0 and "--data" in err


def test_identify_semilinear_refine_stops_on_the_fit_parts_tail_and_takes_its_budget_options(files, capsys):
    import json
    base = ["identify", "--data", str(files / "rec.csv"), "--time-column", "time", "--input", "volts", "--output",
            "disp", "--model", "semilinear", "--input-lags", "1", "--output-lags", "2", "--hidden", "3", "--refine"]
    code, out, err = _run(capsys, *base, "--max-epochs", "6", "--early-stop", "0.25", "--out", str(files / "es"))
    assert code == 0, err
    meta = json.loads((files / "es.json").read_text())["training"]
    # 6000 samples, holdout 0.3: 4200 to fit, its last quarter (1050) stops the fit, the rest (3150) is fitted
    assert meta["validation"] == 0.25 and meta["max_epochs"] == 6 and meta["n_samples"] == 3150
    assert len(meta["refined"]["val_history"]) == sum(meta["refined"]["n_iter"])
    code, out, err = _run(capsys, *base, "--max-epochs", "6", "--early-stop", "0", "--out", str(files / "whole"))
    assert code == 0, err
    meta = json.loads((files / "whole.json").read_text())["training"]
    assert meta["n_samples"] == 4200 and meta["n_epochs"] <= 6 and "val_history" not in meta["refined"]
    assert meta["refined"]["horizons"] == [5, 20, 100, 500, None]
    code, _, err = _run(capsys, *base, "--early-stop", "0.02")
    assert code == 2 and "early_stop" in err and "0.02" in err
