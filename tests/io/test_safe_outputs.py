"""Safe outputs (issue 14 item 1): nothing at the target is destroyed that should not be.

FIFOs, symbolic links, read-only files and folders, an output that is the input, a model pair
interrupted between its two files, a result folder swapped in whole, and a process killed with
SIGINT or SIGTERM in the middle of a write. No test touches a real device node.
"""
import json
import os
import signal
import stat
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from piezohybrid.cli import main
from piezohybrid.ident.arx import ARX
from piezohybrid.ident.modelfile import load_model, model_files, save_model
from piezohybrid.ident.narx import NarxModel
from piezohybrid.ident.regressors import NarxSpec
from piezohybrid.io.atomic import (OutputError, atomic_directory, atomic_path, atomic_write_text, check_outputs,
                                   resolve_output)
from piezohybrid.io.trace import Trace
from piezohybrid.io.traces import read_trace, write_trace

posix = pytest.mark.skipif(sys.platform == "win32", reason="POSIX files")


def _listing(d):
    return sorted(p.name for p in Path(d).iterdir())


# --- one file ---------------------------------------------------------------------------------------
@posix
def test_fifo_is_refused_and_left_a_fifo(tmp_path):
    fifo = tmp_path / "pipe"
    os.mkfifo(fifo)
    with pytest.raises(OutputError, match=r"pipe.*FIFO"):
        atomic_write_text(fifo, "data")
    assert stat.S_ISFIFO(os.lstat(fifo).st_mode)
    assert _listing(tmp_path) == ["pipe"]


@posix
def test_symlink_is_written_through_and_stays_a_link(tmp_path):
    real = tmp_path / "data" / "real.txt"
    real.parent.mkdir()
    real.write_text("old")
    link = tmp_path / "link.txt"
    link.symlink_to(real)
    atomic_write_text(link, "new")
    assert link.is_symlink() and os.readlink(link) == str(real)
    assert real.read_text() == "new"
    assert _listing(tmp_path) == ["data", "link.txt"] and _listing(real.parent) == ["real.txt"]


@posix
def test_dangling_symlink_creates_its_target(tmp_path):
    link = tmp_path / "link.txt"
    link.symlink_to(tmp_path / "later.txt")
    atomic_write_text(link, "x")
    assert link.is_symlink() and (tmp_path / "later.txt").read_text() == "x"


@posix
def test_symlink_to_a_fifo_is_refused(tmp_path):
    os.mkfifo(tmp_path / "pipe")
    (tmp_path / "link").symlink_to(tmp_path / "pipe")
    with pytest.raises(OutputError, match="FIFO"):
        atomic_write_text(tmp_path / "link", "x")
    assert stat.S_ISFIFO(os.lstat(tmp_path / "pipe").st_mode)


@posix
def test_read_only_file_is_refused_and_unchanged(tmp_path):
    f = tmp_path / "keep.txt"
    f.write_text("precious")
    os.chmod(f, 0o444)
    with pytest.raises(OutputError, match="read-only"):
        atomic_write_text(f, "overwritten")
    assert f.read_text() == "precious" and stat.S_IMODE(f.stat().st_mode) == 0o444
    assert _listing(tmp_path) == ["keep.txt"]


@posix
def test_read_only_folder_and_file_in_place_of_a_folder_are_refused(tmp_path):
    ro = tmp_path / "ro"
    ro.mkdir()
    os.chmod(ro, 0o555)
    try:
        with pytest.raises(OutputError, match="read-only"):
            atomic_write_text(ro / "a.txt", "x")
        assert _listing(ro) == []
    finally:
        os.chmod(ro, 0o755)
    (tmp_path / "file").write_text("I am a file")
    with pytest.raises(OutputError, match="where a folder is expected"):
        atomic_write_text(tmp_path / "file" / "sub" / "a.txt", "x")
    assert (tmp_path / "file").read_text() == "I am a file"


def test_check_outputs_refuses_an_input_by_any_name(tmp_path):
    rec = tmp_path / "rec.csv"
    rec.write_text("1\n")
    with pytest.raises(OutputError, match=r"--out:.*also the input --data"):
        check_outputs([("--out", rec)], [("--data", rec)])
    with pytest.raises(OutputError, match="also the input"):
        check_outputs([("--out", tmp_path / "sub" / ".." / "rec.csv")], [("--data", str(rec))])
    if sys.platform != "win32":
        (tmp_path / "alias.csv").symlink_to(rec)
        os.link(rec, tmp_path / "hard.csv")
        for other in ("alias.csv", "hard.csv"):
            with pytest.raises(OutputError, match="also the input"):
                check_outputs([("--out", tmp_path / other)], [("--data", rec)])
    with pytest.raises(OutputError, match="also the output"):
        check_outputs([("--out", tmp_path / "a.csv"), ("--log", tmp_path / "a.csv")])
    assert check_outputs([("--out", tmp_path / "new.csv"), ("--x", None)], [("--data", rec)]) == \
        [Path(os.path.realpath(tmp_path / "new.csv"))]
    assert resolve_output(tmp_path / "new.csv").name == "new.csv"


# --- the CLI checks before it computes --------------------------------------------------------------
def _recording(path, n=400):
    t = np.arange(n) * 1e-3
    u = np.sin(2 * np.pi * 5 * t)
    y = np.convolve(u, [0.0, 0.5, 0.3], mode="full")[:n]
    write_trace(Trace({"u": u, "y": y}, {"u": "V", "y": "um"}, 1e-3), path)


def test_predict_refuses_to_overwrite_its_own_input(tmp_path, capsys):
    _recording(tmp_path / "rec.csv")
    assert main(["identify", "--data", str(tmp_path / "rec.csv"), "--input", "u", "--output", "y", "--model", "arx",
                 "--input-lags", "1", "--output-lags", "1", "--out", str(tmp_path / "m")]) == 0
    before = (tmp_path / "rec.csv").read_bytes()
    capsys.readouterr()
    code = main(["predict", "--model", str(tmp_path / "m"), "--data", str(tmp_path / "rec.csv"),
                 "--out", str(tmp_path / "rec.csv")])
    err = capsys.readouterr().err
    assert code == 2 and "also the input --data" in err and len(err.strip().splitlines()) == 1
    assert (tmp_path / "rec.csv").read_bytes() == before
    jpath, npath = model_files(tmp_path / "m")
    code = main(["predict", "--model", str(tmp_path / "m"), "--data", str(tmp_path / "rec.csv"), "--out", str(jpath)])
    assert code == 2  # .json is not a trace extension, and it is the model


def test_identify_checks_its_output_before_fitting(tmp_path, capsys, monkeypatch):
    _recording(tmp_path / "rec.csv")
    import piezohybrid.ident.workflow as wf
    monkeypatch.setattr(wf, "identify_trace", lambda *a, **k: pytest.fail("fitted before checking --out"))
    (tmp_path / "f").write_text("a file")
    code = main(["identify", "--data", str(tmp_path / "rec.csv"), "--input", "u", "--output", "y",
                 "--out", str(tmp_path / "f" / "m")])
    assert code == 2 and "where a folder is expected" in capsys.readouterr().err
    if sys.platform != "win32":
        ro = tmp_path / "ro"
        ro.mkdir()
        os.chmod(ro, 0o555)
        try:
            code = main(["identify", "--data", str(tmp_path / "rec.csv"), "--input", "u", "--output", "y",
                         "--out", str(ro / "m")])
        finally:
            os.chmod(ro, 0o755)
        err = capsys.readouterr().err
        assert code == 2 and "read-only" in err and str(ro) in err and _listing(ro) == []


def test_simulate_refuses_an_unknown_extension_before_running(tmp_path, capsys, monkeypatch):
    import piezohybrid.engine.runner as runner
    monkeypatch.setattr(runner, "simulate", lambda *a, **k: pytest.fail("simulated before checking --out"))
    code = main(["simulate", "--out", str(tmp_path / "run.txt")])
    err = capsys.readouterr().err
    assert code == 2 and ".csv, .mat, .h5, .hdf5" in err and "run.txt" in err
    assert _listing(tmp_path) == []


def test_simulate_mat_output_is_a_mat_file(tmp_path, capsys):
    assert main(["simulate", "--duration", "0.05", "--out", str(tmp_path / "run.mat")]) == 0
    head = (tmp_path / "run.mat").read_bytes()[:20]
    assert head.startswith(b"MATLAB")  # not CSV text
    tr = read_trace(tmp_path / "run.mat")
    assert "x_sensor" in tr.names


# --- a model is replaced as a unit ------------------------------------------------------------------
def _models():
    rng = np.random.default_rng(1)
    u = rng.standard_normal(300)
    y = np.convolve(u, [0.0, 0.4, 0.2], mode="full")[:300]
    spec = NarxSpec(input_lags=1, output_lags=1, delay=1)
    a = NarxModel(spec, ARX(), dt=1e-3).fit(u, y)
    b = NarxModel(spec, ARX(), dt=1e-3).fit(u, 2 * y)
    return u, y, a, b


@pytest.mark.parametrize("fail_at", [1, 2, 3])
def test_model_interrupted_at_any_step_leaves_old_or_new_loadable(tmp_path, monkeypatch, fail_at):
    """Step 1 renames the new NPZ in, step 2 the JSON, step 3 removes the old NPZ."""
    u, y, old, new = _models()
    save_model(old, tmp_path / "m")
    expected_old, expected_new = old.predict(u, y), new.predict(u, y)
    steps = []
    real_replace, real_unlink = os.replace, Path.unlink

    def replace(src, dst):
        steps.append("replace")
        if len(steps) == fail_at:
            raise KeyboardInterrupt("interrupted between the model files")
        real_replace(src, dst)

    def unlink(self, missing_ok=False):
        steps.append("unlink")
        if len(steps) == fail_at:
            raise KeyboardInterrupt("interrupted before the old NPZ was removed")
        real_unlink(self, missing_ok=missing_ok)

    monkeypatch.setattr(os, "replace", replace)
    monkeypatch.setattr(Path, "unlink", unlink)
    with pytest.raises(KeyboardInterrupt):
        save_model(new, tmp_path / "m")
    assert steps == ["replace", "replace", "unlink"][:fail_at]
    monkeypatch.undo()
    back = load_model(tmp_path / "m")
    got = back.predict(u, y)
    want = expected_old if fail_at <= 2 else expected_new  # the JSON's rename is the switch
    np.testing.assert_array_equal(got, want)
    assert not [n for n in _listing(tmp_path) if ".tmp-" in n]
    _, npath = save_model(old, tmp_path / "m")   # the next save removes what the interrupted one left
    assert _listing(tmp_path) == sorted(["m.json", npath.name])


def test_old_files_without_npz_key_still_load_and_are_replaced(tmp_path):
    u, y, old, new = _models()
    jpath, npath = save_model(old, tmp_path / "m")
    doc = json.loads(jpath.read_text())
    del doc["npz"]
    jpath.write_text(json.dumps(doc))
    os.rename(npath, tmp_path / "m.npz")  # the layout of earlier versions
    np.testing.assert_array_equal(load_model(tmp_path / "m").predict(u, y), old.predict(u, y))
    _, npath2 = save_model(new, tmp_path / "m")
    assert _listing(tmp_path) == sorted(["m.json", npath2.name])
    np.testing.assert_array_equal(load_model(tmp_path / "m").predict(u, y), new.predict(u, y))


def test_npz_key_cannot_point_outside_the_folder(tmp_path):
    from piezohybrid.ident.modelfile import ModelFileError
    _, _, old, _ = _models()
    jpath, _ = save_model(old, tmp_path / "m")
    doc = json.loads(jpath.read_text())
    doc["npz"] = "../elsewhere.npz"
    jpath.write_text(json.dumps(doc))
    with pytest.raises(ModelFileError, match="'npz'"):
        load_model(tmp_path / "m")


# --- a folder is replaced as a unit -----------------------------------------------------------------
def test_atomic_directory_swaps_in_whole_or_not_at_all(tmp_path):
    out = tmp_path / "report"
    out.mkdir()
    (out / "results.json").write_text("old")
    (out / "old-fig.png").write_text("old figure")
    with pytest.raises(KeyboardInterrupt):
        with atomic_directory(out) as tmp:
            (tmp / "results.json").write_text("new")
            raise KeyboardInterrupt
    assert _listing(out) == ["old-fig.png", "results.json"] and (out / "results.json").read_text() == "old"
    assert _listing(tmp_path) == ["report"]
    with atomic_directory(out) as tmp:
        (tmp / "results.json").write_text("new")
        (tmp / "report.html").write_text("<html>")
    assert _listing(out) == ["report.html", "results.json"] and (out / "results.json").read_text() == "new"
    assert _listing(tmp_path) == ["report"]


def test_reproduce_out_refuses_a_folder_with_other_files(tmp_path, capsys):
    (tmp_path / "thesis.tex").write_text("my thesis")
    code = main(["reproduce", "--only", "ch3-sensing-resistor", "--out", str(tmp_path)])
    assert code == 2 and "thesis.tex" in capsys.readouterr().err
    assert _listing(tmp_path) == ["thesis.tex"]


def test_reproduce_out_interrupted_keeps_the_old_report(tmp_path, capsys, monkeypatch):
    out = tmp_path / "rep"
    assert main(["reproduce", "--only", "ch3-sensing-resistor", "--out", str(out)]) == 0
    old = (out / "results.json").read_text()
    import piezohybrid.report.html as rh

    def half(results, out_dir, figures=True, provenance_info=None):
        (Path(out_dir) / "results.json").write_text("half")
        raise KeyboardInterrupt

    monkeypatch.setattr(rh, "write_report", half)
    assert main(["reproduce", "--only", "ch3-sensing-resistor", "--out", str(out)]) == 130
    assert (out / "results.json").read_text() == old and _listing(tmp_path) == ["rep"]


# --- signals ----------------------------------------------------------------------------------------
_SLOW_WRITER = textwrap.dedent("""
    import signal, sys, time
    from pathlib import Path
    from piezohybrid.cli import _on_sigterm
    from piezohybrid.io.atomic import atomic_directory, atomic_path
    signal.signal(signal.SIGTERM, _on_sigterm)
    # Ctrl-C as in a terminal, even when the test runner was started in the background (SIGINT ignored there)
    signal.signal(signal.SIGINT, signal.default_int_handler)
    d = Path(sys.argv[1])
    with atomic_directory(d / "out") as tmp:
        (tmp / "results.json").write_text("new")
        with atomic_path(d / "file.txt") as t:
            t.write_text("half written")
            print("ready", flush=True)
            time.sleep(60)
""")


@posix
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_signal_mid_write_leaves_no_temporary_files(tmp_path, sig):
    (tmp_path / "file.txt").write_text("old")
    (tmp_path / "out").mkdir()
    (tmp_path / "out" / "results.json").write_text("old")
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(sys.path))
    proc = subprocess.Popen([sys.executable, "-c", _SLOW_WRITER, str(tmp_path)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, env=env, text=True)
    try:
        assert proc.stdout.readline().strip() == "ready"
        proc.send_signal(sig)
        proc.wait(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode != 0
    assert _listing(tmp_path) == ["file.txt", "out"]
    assert (tmp_path / "file.txt").read_text() == "old"
    assert _listing(tmp_path / "out") == ["results.json"] and (tmp_path / "out" / "results.json").read_text() == "old"
