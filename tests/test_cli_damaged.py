"""Every CLI command over the damaged inputs of tests/data/damaged: one line naming the file or field, exit 2.

The files are written by ``tests/data/damaged/generate.py``. No command may end in a Python
traceback: an error that reaches the CLI's last-resort handler exits 1, not 2, and fails here.
"""
from pathlib import Path

import numpy as np
import pytest

from piezohybrid.cli import main
from piezohybrid.ident.arx import ARX
from piezohybrid.ident.modelfile import save_model
from piezohybrid.ident.narx import NarxModel
from piezohybrid.ident.regressors import NarxSpec

DAMAGED = Path(__file__).resolve().parent / "data" / "damaged"
TRACES = sorted(p.name for p in DAMAGED.iterdir() if p.suffix in (".csv", ".h5", ".mat"))
MODELS = ["model_invalid", "model_latin1", "model_pickled", "deep"]
PRESETS = ["preset_deep.json", "preset_latin1.json", "deep.json"]


@pytest.fixture(scope="module")
def good_model(tmp_path_factory):
    d = tmp_path_factory.mktemp("damaged")
    k = np.arange(200)
    u, y = np.sin(k / 10), np.cos(k / 10)
    m = NarxModel(NarxSpec(input_lags=1, output_lags=1, delay=1), ARX(), dt=1e-3).fit(u, y)
    m.set_signals("u", "V", "y", "um")
    save_model(m, d / "m")
    return d


def _one_error_line(capsys, argv, name):
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    assert "Traceback" not in err + out
    lines = err.strip().splitlines()
    assert code == 2, (argv, err)
    assert len([x for x in lines if x.startswith("piezohybrid: error:")]) == 1, err
    assert all(x.startswith("piezohybrid: ") for x in lines), err
    error = [x for x in lines if x.startswith("piezohybrid: error:")][0]
    assert name in error, error
    return error


def test_the_folder_holds_every_kind_of_damage():
    assert {"latin1.csv", "empty.csv", "binary.csv", "truncated.h5", "not_mat.mat", "huge_cell.csv"} <= set(TRACES)


@pytest.mark.parametrize("name", TRACES)
def test_identify_over_a_damaged_trace(capsys, tmp_path, name):
    _one_error_line(capsys, ["identify", "--data", DAMAGED / name, "--input", "u", "--output", "y", "--out",
                             tmp_path / "m"], name)
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("name", TRACES)
def test_predict_over_a_damaged_trace(capsys, tmp_path, good_model, name):
    _one_error_line(capsys, ["predict", "--model", good_model / "m", "--data", DAMAGED / name, "--out",
                             tmp_path / "p.csv"], name)
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("name", MODELS)
def test_predict_with_a_damaged_model(capsys, tmp_path, name):
    (tmp_path / "d.csv").write_text("time [s],u [V],y [um]\n" + "".join(f"{k * 1e-3},{k},{k}\n" for k in range(50)))
    _one_error_line(capsys, ["predict", "--model", DAMAGED / name, "--data", tmp_path / "d.csv", "--out",
                             tmp_path / "p.csv"], name)
    assert not (tmp_path / "p.csv").exists()


@pytest.mark.parametrize("name", PRESETS)
@pytest.mark.parametrize("command", ["simulate", "presets"])
def test_damaged_preset(capsys, tmp_path, name, command):
    argv = ["simulate", "--preset", DAMAGED / name, "--duration", "0.01"] if command == "simulate" \
        else ["presets", "--show", DAMAGED / name]
    _one_error_line(capsys, argv, name)


def test_file_where_a_folder_is_expected_and_folder_where_a_file_is(capsys, tmp_path, good_model):
    (tmp_path / "file").write_text("x")
    _one_error_line(capsys, ["reproduce", "--only", "ch3-sensing-resistor", "--out", tmp_path / "file"], "file")
    _one_error_line(capsys, ["simulate", "--duration", "0.01", "--out", tmp_path / "file" / "r.csv"], "file")
    (tmp_path / "dir.csv").mkdir()
    _one_error_line(capsys, ["identify", "--data", tmp_path / "dir.csv", "--input", "u", "--output", "y"], "dir.csv")
    _one_error_line(capsys, ["simulate", "--duration", "0.01", "--out", tmp_path / "dir.csv"], "dir.csv")


# --- the one error path -----------------------------------------------------------------------------
def test_os_error_is_one_line_with_the_path_and_what_to_do(capsys, monkeypatch, tmp_path):
    import errno

    import piezohybrid.cli as cli

    def denied(args):
        raise PermissionError(errno.EACCES, "Permission denied", str(tmp_path / "locked.csv"))
    parser = cli.build_parser()
    monkeypatch.setattr(cli, "build_parser", lambda: _patched(parser, denied))
    code = main(["presets"])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1
    assert "locked.csv: Permission denied; check the permissions" in err


def _patched(parser, func):
    parser.set_defaults(func=func)
    for action in parser._subparsers._group_actions:
        for sub in action.choices.values():
            sub.set_defaults(func=func)
    return parser


def test_debug_shows_the_traceback_and_a_bug_exits_1(capsys, monkeypatch):
    import piezohybrid.cli as cli

    def bug(args):
        raise ZeroDivisionError("division by zero")
    monkeypatch.setattr(cli, "build_parser", lambda p=cli.build_parser(): _patched(p, bug))
    code = main(["presets"])
    err = capsys.readouterr().err
    assert code == 1 and "Traceback" not in err and err.count("\n") == 1
    assert "internal error ZeroDivisionError" in err and "--debug" in err
    code = main(["--debug", "presets"])
    err = capsys.readouterr().err
    assert code == 1 and "Traceback (most recent call last)" in err and "ZeroDivisionError" in err
    monkeypatch.undo()
    code = main(["--debug", "presets", "--show", str(DAMAGED / "preset_latin1.json")])
    err = capsys.readouterr().err
    assert code == 2 and "Traceback" in err and err.strip().splitlines()[-1].startswith("piezohybrid: error:")


@pytest.mark.parametrize("name", TRACES)
def test_validate_over_a_damaged_trace(capsys, good_model, name):
    _one_error_line(capsys, ["validate", "--model", good_model / "m", "--data", DAMAGED / name], name)


@pytest.mark.parametrize("name", MODELS)
def test_validate_with_a_damaged_model(capsys, tmp_path, name):
    (tmp_path / "d.csv").write_text("time [s],u [V],y [um]\n" + "".join(f"{k * 1e-3},{k},{k}\n" for k in range(50)))
    _one_error_line(capsys, ["validate", "--model", DAMAGED / name, "--data", tmp_path / "d.csv"], name)
