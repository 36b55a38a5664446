"""Tests of the command line (cli.py), in process through ``main(argv)`` (its exit code) and capsys.

Independent expectations: the registry's ids, the experiment's own metrics,
the preset's sections and fields, and ``simulate`` run from Python on the same
twin, drive and reference as the command (the CSV it writes must read back to
exactly those samples). One test runs ``python -m piezohybrid`` as a process.
"""
import json
import subprocess
import sys

import numpy as np
import pytest

from piezohybrid import Twin, signals, simulate
from piezohybrid.cli import main
from piezohybrid.drive import DCA
from piezohybrid.engine.result import SimulationResult
from piezohybrid.experiments import REGISTRY, get, ids
from piezohybrid.presets import list_presets, load_preset

STACK = "nec-ae0505d44h40"
TUBE = "pi-pt130.24"
SIM = ["simulate", "--drive", "dca", "--signal", "triangle", "--freq", "5", "--amplitude", "4um",
       "--offset", "4um", "--duration", "0.2"]


def run(capsys, *argv):
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def _python_run(duration=0.2, overrides=None):
    """What ``SIM`` (with the same duration and ``--set``s) simulates, from Python."""
    twin = Twin(STACK, overrides)
    ref = signals.triangle(duration, twin.sample_time, 5.0, 4e-6, offset=4e-6, phase=-np.pi / 2)  # from rest
    return simulate(twin, DCA(), ref, reference_kind="displacement", seed=0)


# --- experiments and reproduce ----------------------------------------------------------------------
def test_experiments_lists_every_id(capsys):
    code, out, err = run(capsys, "experiments")
    assert code == 0 and err == ""
    lines = out.strip().splitlines()
    assert [line.split()[0] for line in lines] == ids()
    for line, eid in zip(lines, ids()):
        assert REGISTRY[eid].title in line


def test_module_entry_point_lists_experiments():
    proc = subprocess.run([sys.executable, "-m", "piezohybrid", "experiments"], capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 0, proc.stderr
    listed = [line.split()[0] for line in proc.stdout.strip().splitlines()]
    assert listed == ids()


def test_reproduce_json(capsys):
    code, out, err = run(capsys, "reproduce", "--only", "ch3-sensing-resistor", "--json")
    assert code == 0
    data = json.loads(out)  # stdout is nothing but the JSON document
    assert list(data) == ["experiments"] and len(data["experiments"]) == 1
    entry = data["experiments"][0]
    assert {"id", "title", "metrics", "published", "notes", "params"} <= set(entry)
    assert entry["id"] == "ch3-sensing-resistor"
    direct = get("ch3-sensing-resistor").run(quick=False, seed=0)
    assert entry["metrics"] == pytest.approx(direct.metrics, rel=1e-15)
    assert entry["published"] == direct.published == {"rs_ohm": 50.0, "min_frequency_hz": 3.0}
    assert entry["wall_time_s"] >= 0 and entry["seed"] == 0 and entry["quick"] is False


def test_reproduce_table(capsys):
    code, out, _ = run(capsys, "reproduce", "--only", "ch3-sensing-resistor")
    assert code == 0
    assert "== ch3-sensing-resistor" in out
    row = next(line for line in out.splitlines() if line.split()[:1] == ["rs_ohm"])
    twin, thesis = map(float, row.split()[1:3])
    assert thesis == 50.0
    assert twin == pytest.approx(get("ch3-sensing-resistor").run().metrics["rs_ohm"], rel=1e-3)


def test_reproduce_unknown_id_exits_2_listing_valid_ids(capsys):
    code, out, err = run(capsys, "reproduce", "--only", "bad-id")
    assert code == 2
    assert "bad-id" in err
    for eid in ids():
        assert eid in err
    assert out == ""


def test_reproduce_validates_every_id_before_running_any(capsys):
    code, out, err = run(capsys, "reproduce", "--only", "ch3-sensing-resistor", "bad-id", "--json")
    assert code == 2 and "bad-id" in err
    assert out == ""  # nothing ran, nothing printed


def test_reproduce_out_writes_results_and_report(capsys, tmp_path):
    out_dir = tmp_path / "results"
    code, out, _ = run(capsys, "reproduce", "--only", "ch3-sensing-resistor", "--out", str(out_dir))
    assert code == 0
    assert "report written to" in out
    data = json.loads((out_dir / "results.json").read_text(encoding="utf-8"))
    assert data["experiments"][0]["id"] == "ch3-sensing-resistor"
    assert set(data["experiments"][0]["metrics"]) >= {"rs_ohm", "min_frequency_hz"}
    html = (out_dir / "report.html").read_text(encoding="utf-8")
    assert "ch3-sensing-resistor" in html and "<table" in html


def test_reproduce_json_with_out_keeps_stdout_pure_json(capsys, tmp_path):
    code, out, err = run(capsys, "reproduce", "--only", "ch3-sensing-resistor", "--json", "--out", str(tmp_path))
    assert code == 0
    assert json.loads(out)["experiments"][0]["id"] == "ch3-sensing-resistor"
    assert "report written to" in err
    assert (tmp_path / "results.json").is_file() and (tmp_path / "report.html").is_file()


def test_reproduce_quick_out_draws_figures_unless_told_not_to(capsys, tmp_path):
    with_figs, without = tmp_path / "a", tmp_path / "b"
    assert run(capsys, "reproduce", "--only", "ch3-charge-displacement", "--quick", "--out", str(with_figs))[0] == 0
    assert run(capsys, "reproduce", "--only", "ch3-charge-displacement", "--quick", "--no-figures",
               "--out", str(without))[0] == 0
    pngs = list(with_figs.glob("*.png"))
    assert [p.name for p in pngs] == ["ch3-charge-displacement-loops.png"]
    assert pngs[0].read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert not list(without.glob("*.png")) and (without / "report.html").is_file()


# --- simulate ----------------------------------------------------------------------------------------
def test_simulate_writes_a_csv_that_reads_back(capsys, tmp_path):
    path = tmp_path / "tmp.csv"
    code, out, err = run(capsys, *SIM, "--out", str(path))
    assert code == 0, err
    assert f"written {path}" in out
    res = SimulationResult.from_csv(path)
    expected = _python_run()
    assert res.n_samples == expected.n_samples == 8000
    assert res.dt == pytest.approx(expected.dt, rel=1e-15)
    assert set(res.names) == set(expected.names)
    for name in ("reference", "x_sensor", "x", "v_amp", "vs_meas", "q_delivered"):
        np.testing.assert_array_equal(res[name], expected[name], err_msg=name)
        assert res.units[name] == expected.units[name]
    assert [e.kind for e in res.events] == [e.kind for e in expected.events]
    assert res.params["preset"] == STACK


def test_simulate_hdf5_output(capsys, tmp_path):
    path = tmp_path / "run.h5"
    code, _, err = run(capsys, *SIM[:-1], "0.01", "--out", str(path))
    assert code == 0, err
    res = SimulationResult.from_hdf5(path)
    np.testing.assert_array_equal(res["x_sensor"], _python_run(0.01)["x_sensor"])


def test_simulate_set_overrides_a_preset_field(capsys, tmp_path):
    a, b = tmp_path / "a.csv", tmp_path / "b.csv"
    code, _, err = run(capsys, *SIM[:-1], "0.05", "--set", "sensing.sensing_resistor=50", "--out", str(a))
    assert code == 0, err
    code, _, err = run(capsys, *SIM[:-1], "0.05", "--set", "sensing.sensing_resistor=50 Ohm", "--out", str(b))
    assert code == 0, err
    ra, rb = SimulationResult.from_csv(a), SimulationResult.from_csv(b)
    expected = _python_run(0.05, {"sensing.sensing_resistor": 50.0})
    default = _python_run(0.05)
    np.testing.assert_array_equal(ra["vs_meas"], expected["vs_meas"])
    np.testing.assert_array_equal(rb["vs_meas"], expected["vs_meas"])
    assert not np.array_equal(ra["vs_meas"], default["vs_meas"])  # the override reached the twin


@pytest.mark.parametrize("setting, field", [("sensing.nope=1", "nope"), ("nosection.x=1", "nosection"),
                                            ("sensing.sensing_resistor=-5", "sensing.sensing_resistor"),
                                            ("sensing.sensing_resistor=abc", "sensing.sensing_resistor"),
                                            ("sensing.sensing_resistor=5 V", "sensing.sensing_resistor"),
                                            ("noequals", "--set")])
def test_simulate_bad_set_exits_2_naming_the_field(capsys, tmp_path, setting, field):
    path = tmp_path / "never.csv"
    code, out, err = run(capsys, *SIM, "--set", setting, "--out", str(path))
    assert code == 2
    assert err.startswith("piezohybrid: error:") and field in err
    assert out == "" and not path.exists()


@pytest.mark.parametrize("flag, value", [("--amplitude", "5xyz"), ("--offset", "4 parsecs"), ("--amplitude", "um")])
def test_simulate_bad_length_exits_2(capsys, flag, value):
    argv = list(SIM)
    argv[argv.index(flag) + 1] = value
    code, out, err = run(capsys, *argv)
    assert code == 2
    assert flag in err and value.split()[-1] in err
    assert out == ""


def test_simulate_bad_choice_is_an_argparse_usage_error(capsys):
    with pytest.raises(SystemExit) as info:
        main(["simulate", "--drive", "nope"])
    assert info.value.code == 2
    assert "nope" in capsys.readouterr().err


def test_readme_simulate_command_tracks_its_reference(capsys, tmp_path):
    path = tmp_path / "run.csv"
    code, _, err = run(capsys, *SIM, "--out", str(path))
    assert code == 0, err
    res = SimulationResult.from_csv(path)
    late = res.time >= 0.1
    assert not res.has_events("adc_clip")
    assert abs(np.mean(res["x_sensor"][late]) - np.mean(res["reference"][late])) < 1e-6


# --- presets -------------------------------------------------------------------------------------------
def test_presets_lists_every_preset(capsys):
    code, out, _ = run(capsys, "presets")
    assert code == 0
    names = [line.split()[0] for line in out.strip().splitlines()]
    assert names == list_presets()
    assert {STACK, TUBE} <= set(names)


@pytest.mark.parametrize("name", [TUBE, STACK])
def test_presets_show_prints_every_section_and_field(capsys, name):
    code, out, _ = run(capsys, "presets", "--show", name)
    assert code == 0
    preset = load_preset(name)
    lines = out.splitlines()
    sections = [line[1:-1] for line in lines if line.startswith("[")]
    assert sections == list(preset.values)
    fields = [line.split()[0] for line in lines if line.startswith("  ")]
    assert fields == [f for sec in preset.values.values() for f in sec]
    sources = " ".join(lines)
    for sec, entries in preset.sources.items():
        for f, src in entries.items():
            assert src[:40] in sources, (sec, f)


def test_presets_show_unknown_exits_2(capsys):
    code, out, err = run(capsys, "presets", "--show", "no-such-rig")
    assert code == 2
    assert "no-such-rig" in err and STACK in err
    assert out == ""


# --- option handling reaching the code (audit: each option must change what runs) ---------------------
def test_reproduce_passes_quick_and_seed_to_the_experiment(capsys, monkeypatch):
    from piezohybrid.experiments import Experiment, ExperimentResult
    calls = []

    def probe(quick=False, seed=0):
        calls.append((quick, seed))
        return ExperimentResult("ch9-probe", "probe", {"x": 1.0 + seed}, {"x": 2.0})
    get("ch3-snr")  # load the registry before adding the probe
    monkeypatch.setitem(REGISTRY, "ch9-probe", Experiment("ch9-probe", "probe", probe))
    code, out, err = run(capsys, "reproduce", "--only", "ch9-probe", "--seed", "7", "--json")
    assert code == 0, err
    assert calls == [(False, 7)]
    assert json.loads(out)["experiments"][0]["metrics"] == {"x": 8.0}
    code, out, err = run(capsys, "reproduce", "--only", "ch9-probe", "--quick")
    assert code == 0, err
    assert calls[1] == (True, 0)
    row = next(line for line in out.splitlines() if line.split()[:1] == ["x"])
    assert list(map(float, row.split()[1:3])) == [1.0, 2.0]  # twin, then thesis


def test_simulate_ts_option_sets_the_controller_period(capsys, tmp_path):
    path = tmp_path / "ts.csv"
    code, out, err = run(capsys, *SIM[:-1], "0.01", "--ts", "1e-4", "--out", str(path))
    assert code == 0, err
    assert "100 samples at 0.0001 s" in out
    res = SimulationResult.from_csv(path)
    assert res.dt == pytest.approx(1e-4, rel=1e-12)
    twin = Twin(STACK)
    ref = signals.triangle(0.01, 1e-4, 5.0, 4e-6, offset=4e-6, phase=-np.pi / 2)
    expected = simulate(twin, DCA(), ref, reference_kind="displacement", ts=1e-4, seed=0)
    np.testing.assert_array_equal(res["x_sensor"], expected["x_sensor"])


def test_simulate_capacitor_insertion_uses_c_series(capsys, tmp_path):
    from piezohybrid.drive import CapacitorInsertion
    path = tmp_path / "ci.csv"
    argv = ["simulate", "--drive", "capacitor_insertion", "--c-series", "2e-6", "--signal", "triangle", "--freq", "5",
            "--amplitude", "4um", "--offset", "4um", "--duration", "0.01", "--out", str(path)]
    code, _, err = run(capsys, *argv)
    assert code == 0, err
    twin = Twin(STACK)
    ref = signals.triangle(0.01, twin.sample_time, 5.0, 4e-6, offset=4e-6, phase=-np.pi / 2)
    expected = simulate(twin, CapacitorInsertion(2e-6), ref, reference_kind="displacement", seed=0)
    res = SimulationResult.from_csv(path)
    np.testing.assert_array_equal(res["v_piezo"], expected["v_piezo"])
    assert res.params["drive"]["name"] == expected.params["drive"]["name"]


@pytest.mark.parametrize("amplitude, offset", [("0.004mm", "0.004 mm"), ("4000nm", "4000 nm"), ("4e-6 m", "4 um"),
                                               ("4000nm", "4um")])  # the last: a start of -1e-21 m, no ramp
def test_simulate_lengths_in_every_unit_give_the_same_reference(capsys, tmp_path, amplitude, offset):
    path = tmp_path / "u.csv"
    argv = list(SIM[:-1]) + ["0.01", "--out", str(path)]
    argv[argv.index("--amplitude") + 1] = amplitude
    argv[argv.index("--offset") + 1] = offset
    code, _, err = run(capsys, *argv)
    assert code == 0, err
    ref = signals.triangle(0.01, Twin(STACK).sample_time, 5.0, 4e-6, offset=4e-6, phase=-np.pi / 2)
    np.testing.assert_allclose(SimulationResult.from_csv(path)["reference"], ref, rtol=1e-12, atol=1e-18)


def test_simulate_length_without_unit_exits_2(capsys):
    argv = list(SIM)
    argv[argv.index("--amplitude") + 1] = "5"
    code, out, err = run(capsys, *argv)
    assert code == 2 and "--amplitude" in err and "unit" in err
    assert out == ""


@pytest.mark.parametrize("estimator", ["fused", "ann"])
def test_simulate_sensorless_drive(capsys, tmp_path, estimator):
    """--drive sensorless runs the ch6 drive: the model file's ANN, Kc 230 V/um (5 for the ANN alone), 10 us loop."""
    from piezohybrid.drive import SensorlessDrive
    from piezohybrid.experiments import ch6_ann
    path = tmp_path / "s.csv"
    code, out, err = run(capsys, "simulate", "--preset", TUBE, "--drive", "sensorless", "--estimator", estimator,
                         "--signal", "sine", "--freq", "20", "--amplitude", "6um", "--offset", "0um",
                         "--duration", "0.02", "--out", str(path))
    assert code == 0, err
    res = SimulationResult.from_csv(path)
    twin = Twin(TUBE)
    kc = 5e6 if estimator == "ann" else 2.3e8
    assert res.params["drive"]["kc"] == kc and res.params["drive"]["estimator"] == estimator
    assert res.dt == pytest.approx(1e-5, rel=1e-12)
    ref = res["reference"]
    expected = simulate(twin, SensorlessDrive(estimator, model=ch6_ann.trained_ann(), kc=kc), ref,
                        reference_kind="displacement", ts=1e-5, seed=0)
    np.testing.assert_array_equal(res["x_sensor"], expected["x_sensor"])
    np.testing.assert_array_equal(res["drive_aux"], expected["drive_aux"])


def test_the_text_table_prints_a_metric_without_a_value(capsys):
    # ch5-drift's time_to_rail_s_<drive> is None for a drive that never reaches a rail
    from piezohybrid.cli import _print_result
    from piezohybrid.experiments import ExperimentResult
    _print_result(ExperimentResult("x-1", "t", {"time_to_rail_s_fused": None, "drift": 0.5}, {"drift": 1.0}))
    out = capsys.readouterr().out
    assert "time_to_rail_s_fused" in out and out.splitlines()[-2].split()[1:] == ["-", "-"]
    assert out.splitlines()[-1].split()[1:] == ["0.5", "1"]
