"""The command line's drift remedies (issue 12 item 5): ``simulate --drive lpf|reset|leaky|fused``.

Expectations: the CSV a command writes equals ``simulate`` run from Python with the same drive, twin
and reference (the remedy's settings reached the drive); a charge model saved by the identification
package and loaded by ``--model`` drives the fused DCA; ``--wa auto`` is eqs 29-31 with the twin's
error statistics; a model at another interval, of other signals, or no model is refused in one line.
"""
import numpy as np
import pytest

from piezohybrid import Twin
from piezohybrid.analysis.fusion import optimal_fusion_weight
from piezohybrid.cli import _signal, main
from piezohybrid.drive import FusedDCA, LeakyDCA, LowPassBiasDCA
from piezohybrid import signals as sg
from piezohybrid.engine.result import SimulationResult
from piezohybrid.engine.runner import simulate
from piezohybrid.experiments import ch5
from piezohybrid.ident.modelfile import save_model

TS = 1e-4
SIM = ["simulate", "--signal", "sine", "--freq", "10", "--amplitude", "3um", "--offset", "3um",
       "--duration", "0.1", "--ts", str(TS)]


def run(capsys, *argv):
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def _python(drive):
    tw = Twin("nec-ae0505d44h40")
    ref = _signal(sg, "sine", 0.1, TS, 10.0, 3e-6, 3e-6)
    return simulate(tw, drive, ref, reference_kind="displacement", ts=TS, seed=0)


@pytest.fixture(scope="module")
def model_file(tmp_path_factory):
    model = ch5.train_charge_model(ch5.twin(), TS, 0)
    base = tmp_path_factory.mktemp("m") / "charge"
    save_model(model, base)
    return model, base


@pytest.mark.parametrize("name, extra, drive", [("lpf", ["--cutoff", "2.0"], LowPassBiasDCA(2.0)),
                                                ("leaky", ["--eps", "7.0"], LeakyDCA(7.0))])
def test_simulate_remedy_equals_the_python_run(capsys, tmp_path, name, extra, drive):
    path = tmp_path / f"{name}.csv"
    code, out, err = run(capsys, *SIM, "--drive", name, *extra, "--out", str(path))
    assert code == 0, err
    np.testing.assert_array_equal(SimulationResult.from_csv(path)["drive_aux"], _python(drive)["drive_aux"])


def test_simulate_fused_with_a_saved_model(capsys, tmp_path, model_file):
    model, base = model_file
    path = tmp_path / "fused.csv"
    code, out, err = run(capsys, *SIM, "--drive", "fused", "--model", str(base), "--wa", "0.99", "--out", str(path))
    assert code == 0, err
    np.testing.assert_array_equal(SimulationResult.from_csv(path)["drive_aux"],
                                  _python(FusedDCA(model, 0.99))["drive_aux"])


def test_simulate_fused_wa_auto_is_eqs_29_31_with_the_twins_statistics(capsys, model_file):
    model, base = model_file
    code, out, err = run(capsys, *SIM, "--drive", "fused", "--model", str(base))
    assert code == 0, err
    w, _ = optimal_fusion_weight(**ch5.error_statistics(Twin("nec-ae0505d44h40"), model, TS, 0))
    assert f"w_a = {w:.6g}" in out


def test_simulate_fused_refuses_a_model_at_another_interval_or_none(capsys, model_file):
    _, base = model_file
    code, out, err = run(capsys, *SIM[:-1], "1.5e-4", "--drive", "fused", "--model", str(base), "--wa", "0.9")
    assert code == 2 and "model.dt" in err and err.count("\n") == 1
    code, out, err = run(capsys, *SIM, "--drive", "fused", "--wa", "0.9")
    assert code == 2 and "--model" in err
    code, out, err = run(capsys, *SIM, "--drive", "fused", "--model", str(base), "--wa", "half")
    assert code == 2 and "--wa" in err
