"""``identify --model`` with the hysteresis operators (ident.operators), then ``predict`` and ``validate``."""
import numpy as np
import pytest

from piezohybrid.cli import main
from piezohybrid.ident.modelfile import load_model
from piezohybrid.io.trace import Trace
from piezohybrid.io.traces import read_trace, write_trace
from piezohybrid.plant.hysteresis import pi_run

DT = 1e-3


def _chain(n=4000):
    """A PI operator (10 plays, known weights) then y[k] = 0.95 y[k-1] + 0.05 h[k-1] (u in V, y in um)."""
    t = np.arange(n) * DT
    u = 20.0 * (0.55 + 0.45 * np.cos(2 * np.pi * 0.4 * t)) * np.sin(2 * np.pi * 3.0 * t)
    r = 0.5 * np.ptp(u) * np.arange(10) / 10
    h = np.empty(n)
    pi_run(u, r, 0.3 / (1.0 + np.arange(10)) ** 1.2, np.full(10, u[0]), h)
    y = np.empty(n)
    y[0] = h[0]
    for k in range(1, n):
        y[k] = 0.95 * y[k - 1] + 0.05 * h[k - 1]
    return u, y + 1e-3 * np.random.default_rng(0).standard_normal(n)


@pytest.fixture(scope="module")
def rec(tmp_path_factory):
    d = tmp_path_factory.mktemp("ops")
    u, y = _chain()
    write_trace(Trace({"v": u, "x": y}, {"v": "V", "x": "um"}, DT), d / "rec.csv")
    return d


def _run(capsys, *argv):
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def _free_rmse(out):
    line = [x for x in out.splitlines() if "free_run" in x][0]
    return float(line.split("RMSE")[1].split()[0])


@pytest.mark.parametrize("extra", [["--model", "hammerstein", "--operator", "pi"], ["--model", "gpi"],
                                   ["--model", "arx", "--operator", "boucwen"]])
def test_identify_fits_an_operator_model_and_predict_and_validate_run_it(rec, capsys, extra):
    out_base = rec / ("m_" + "_".join(extra[1::2]))
    code, out, err = _run(capsys, "identify", "--data", str(rec / "rec.csv"), "--time-column", "time", "--input", "v",
                          "--output", "x", "--input-lags", "1", "--output-lags", "1", "--out", str(out_base),
                          "--allow-poor", *extra)
    assert code == 0, err
    if extra[1] == "hammerstein":
        assert _free_rmse(out) < 3e-3  # noise 1e-3
    code, out, err = _run(capsys, "predict", "--model", str(out_base), "--info")
    assert code == 0 and "hysteresis operator" in out
    code, out, err = _run(capsys, "predict", "--model", str(out_base), "--data", str(rec / "rec.csv"),
                          "--time-column", "time", "--output", "x", "--out", str(rec / "pred.csv"))
    assert code == 0, err
    pred = read_trace(rec / "pred.csv", time_column="time")["x_predicted"]
    model = load_model(out_base)
    u, y = _chain()
    np.testing.assert_allclose(pred, model.predict(u, y), rtol=1e-12, atol=1e-12)
    code, out, err = _run(capsys, "validate", "--model", str(out_base), "--data", str(rec / "rec.csv"),
                          "--time-column", "time", "--input", "v", "--output", "x", "--allow-poor")
    assert code == 0, err


def test_identify_refuses_a_hammerstein_model_without_an_operator(rec, capsys):
    code, out, err = _run(capsys, "identify", "--data", str(rec / "rec.csv"), "--time-column", "time", "--input", "v",
                          "--output", "x", "--model", "hammerstein")
    assert code != 0 and "operator:" in err and len(err.strip().splitlines()) == 1
