"""Trace files: round trips for CSV, .mat v5, .mat v7.3 and HDF5, MATLAB export layouts,
unit conversion, and every bad-input path."""
import json

import h5py
import numpy as np
import pytest
import scipy.io

from piezohybrid.errors import PiezoTypeError, PiezoValueError
from piezohybrid.io import traces as T
from piezohybrid.io.trace import Trace
from piezohybrid.io.traces import read_csv, read_hdf5, read_mat
from piezohybrid.io.units import known_units, si_unit, to_si


N = 64
DT = 1e-3


@pytest.fixture
def trace():
    k = np.arange(N)
    return Trace(
        {
            "Vp": 1000.0 * np.sin(0.1 * k),              # mV
            "Model Root/Plant/d": 3.0 * np.cos(0.1 * k),  # um
            "q": 1e-3 * k / 3.0,                          # no unit
        },
        {"Vp": "mV", "Model Root/Plant/d": "\u00b5m"},
        DT,
        metadata={"rig": "stack", "fs_hz": 1000, "notes": ["a", "b"]},
        t0=0.5,
    )


def write_text(path, text):
    path.write_text(text, encoding="utf-8")
    return path


def assert_same_data(a, b):
    assert a.names == b.names
    assert a.units == b.units
    for name in a.names:
        np.testing.assert_array_equal(a.columns[name], b.columns[name])
    assert a.dt == pytest.approx(b.dt, rel=1e-12)
    assert a.t0 == pytest.approx(b.t0, abs=1e-12)


# ----------------------------------------------------------------------------- units

@pytest.mark.parametrize(
    "unit, factor, base",
    [("V", 1.0, "V"), ("mV", 1e-3, "V"), ("kV", 1e3, "V"), ("A", 1.0, "A"), ("mA", 1e-3, "A"),
     ("uA", 1e-6, "A"), ("C", 1.0, "C"), ("uC", 1e-6, "C"), ("nC", 1e-9, "C"), ("m", 1.0, "m"),
     ("mm", 1e-3, "m"), ("um", 1e-6, "m"), ("\u00b5m", 1e-6, "m"), ("\u03bcm", 1e-6, "m"),
     ("nm", 1e-9, "m"), ("s", 1.0, "s"), ("ms", 1e-3, "s"), ("us", 1e-6, "s"), ("cm", 1e-2, "m"),
     ("kOhm", 1e3, "Ohm"), ("nF", 1e-9, "F"), ("", 1.0, "")],
)
def test_to_si_factors(unit, factor, base):
    np.testing.assert_allclose(to_si([2.0, -3.0], unit), [2.0 * factor, -3.0 * factor], rtol=1e-15)
    assert si_unit(unit) == base


def test_to_si_rejects_unknown_units():
    with pytest.raises(PiezoValueError, match="furlong"):
        to_si(1.0, "furlong")
    with pytest.raises(PiezoTypeError, match="unit"):
        to_si(1.0, 3)
    assert "mV" in known_units() and "um" in known_units()


def test_trace_to_si_converts_on_load_when_asked(tmp_path, trace):
    path = tmp_path / "t.csv"
    T.write_csv(trace, path)
    si = read_csv(path, si=True)
    np.testing.assert_allclose(si["Vp"], trace["Vp"] * 1e-3, rtol=1e-15)
    np.testing.assert_allclose(si["Model Root/Plant/d"], trace["Model Root/Plant/d"] * 1e-6, rtol=1e-15)
    np.testing.assert_array_equal(si["q"], trace["q"])
    assert si.units == {"Vp": "V", "Model Root/Plant/d": "m", "q": ""}


# ----------------------------------------------------------------------------- Trace

def test_trace_basics(trace):
    assert trace.n_samples == len(trace) == N
    np.testing.assert_allclose(trace.time, 0.5 + DT * np.arange(N))
    assert "q" in trace and trace.unit("q") == ""
    # last-component lookup of a path-like signal name
    np.testing.assert_array_equal(trace["d"], trace["Model Root/Plant/d"])
    sub = trace.select(["q", "Vp"])
    assert sub.names == ["q", "Vp"] and sub.dt == DT and sub.units["Vp"] == "mV"


def test_trace_validation():
    with pytest.raises(PiezoValueError, match=r"column 'b': expected 3 samples \(as column 'a'\), got 2"):
        Trace({"a": [1.0, 2.0, 3.0], "b": [1.0, 2.0]}, None, 1.0)
    with pytest.raises(PiezoValueError, match=r"column 'a': expected finite samples, got nan at index 1"):
        Trace({"a": [1.0, np.nan]}, None, 1.0)
    with pytest.raises(PiezoValueError, match="dt"):
        Trace({"a": [1.0, 2.0]}, None, 0.0)
    with pytest.raises(PiezoValueError, match="units"):
        Trace({"a": [1.0, 2.0]}, {"b": "V"}, 1.0)
    with pytest.raises(PiezoValueError, match="columns"):
        Trace({}, None, 1.0)
    with pytest.raises(PiezoTypeError, match="1-D"):
        Trace({"a": np.ones((2, 2))}, None, 1.0)
    with pytest.raises(PiezoValueError, match=r"column 'zz': expected one of the available columns \['a'\]"):
        Trace({"a": [1.0, 2.0]}, None, 1.0)["zz"]


def test_trace_from_engine_result():
    result_mod = pytest.importorskip("piezohybrid.engine.result")
    t = np.arange(10) * 1e-4
    res = result_mod.SimulationResult(t + 2.0, {"v": np.sin(t), "x": t * 2}, {"v": "V", "x": "m"},
                                      params={"gain": 10.0})
    tr = Trace.from_result(res, columns=["x"])
    assert tr.names == ["x"] and tr.units == {"x": "m"}
    assert tr.dt == pytest.approx(1e-4) and tr.t0 == pytest.approx(2.0)
    assert tr.metadata["params"] == {"gain": 10.0}
    with pytest.raises(PiezoTypeError, match="SimulationResult"):
        Trace.from_result(object())


# ----------------------------------------------------------------------------- round trips

@pytest.mark.parametrize(
    "suffix, options",
    [(".csv", {}), (".mat", {"version": "5"}), (".mat", {"version": "7.3"}), (".h5", {})],
)
def test_round_trip_every_format(tmp_path, trace, suffix, options):
    path = tmp_path / f"trace{suffix}"
    T.write_trace(trace, path, **options)
    back = T.read_trace(path)
    assert_same_data(back, trace)
    assert back.source == path.name
    if suffix != ".csv":  # CSV has no place for metadata
        for key, value in trace.metadata.items():
            assert back.metadata[key] == value
    # selection by name (also by last path component) and SI conversion work on every format
    sel = T.read_trace(path, columns=["d", "Vp"], si=True)
    assert sel.names == ["Model Root/Plant/d", "Vp"]
    np.testing.assert_allclose(sel["Vp"], trace["Vp"] * 1e-3, rtol=1e-15)


def test_csv_file_content_and_exact_values(tmp_path, trace):
    path = tmp_path / "t.csv"
    T.write_csv(trace, path)
    lines = path.read_text(encoding="utf-8").splitlines()
    # the one CSV layout of every trace type: '# key: JSON' header lines, then the header row
    head = [ln for ln in lines if ln.startswith("# ")]
    meta = {ln[2:].partition(": ")[0]: json.loads(ln[2:].partition(": ")[2]) for ln in head}
    assert meta["format"] == "piezohybrid.Trace" and meta["dt"] == DT and meta["metadata"] == trace.metadata
    lines = lines[len(head):]
    assert lines[0] == "time [s],Vp [mV],Model Root/Plant/d [\u00b5m],q"
    assert len(lines) == N + 1
    assert float(lines[1].split(",")[0]) == 0.5
    back = read_csv(path)
    np.testing.assert_array_equal(back["q"], trace["q"])  # 17 significant digits: bit-exact


def test_mat73_file_has_matlab_header_and_attributes(tmp_path, trace):
    path = tmp_path / "t.mat"
    T.write_mat(trace, path, version="7.3")
    head = path.read_bytes()[:128]
    assert head.startswith(b"MATLAB 7.3 MAT-file")
    assert b"HDF5 schema 1.00 ." in head[:116]
    assert head[116:124] == b"\x00" * 8
    assert head[124:128] == b"\x00\x02IM"
    assert h5py.is_hdf5(path)
    with h5py.File(path, "r") as f:
        assert f.userblock_size == 512
        g = f["trace"]
        assert g.attrs["MATLAB_class"] == b"struct"
        fields = [b"".join(x).decode() for x in g.attrs["MATLAB_fields"]]
        assert fields == ["X", "Y", "Metadata"]
        data = f["trace/X/Data"]
        assert data.attrs["MATLAB_class"] == b"double"
        assert data.shape == (N, 1)  # MATLAB sees a 1 x N row vector, as ControlDesk writes it
        assert f["trace/Y/Data"].shape == (3, 1)  # 1 x 3 struct array of object references
        first = f[f["trace/Y/Data"][0, 0]]
        np.testing.assert_array_equal(first[()].ravel(), trace["Vp"])
        name = f[f["trace/Y/Name"][1, 0]]
        assert name.attrs["MATLAB_class"] == b"char"
        assert name[()].ravel().astype(np.uint16).tobytes().decode("utf-16-le") == "Model Root/Plant/d"
        assert "a" in f["#refs#"]


def test_mat5_is_readable_as_a_controldesk_struct_by_scipy(tmp_path, trace):
    path = tmp_path / "t.mat"
    T.write_mat(trace, path, version="5", variable="exp1")
    d = scipy.io.loadmat(str(path), simplify_cells=True)["exp1"]
    np.testing.assert_allclose(d["X"]["Data"], trace.time)
    assert [y["Name"] for y in d["Y"]] == trace.names
    np.testing.assert_array_equal(d["Y"][1]["Data"], trace["Model Root/Plant/d"])
    assert json.loads(d["Metadata"])["rig"] == "stack"


def test_single_column_round_trip_mat(tmp_path):
    tr = Trace({"x": np.arange(5.0)}, {"x": "nm"}, 0.25)
    for version in ("5", "7.3"):
        path = tmp_path / f"one{version}.mat"
        T.write_mat(tr, path, version=version)
        assert_same_data(read_mat(path), tr)


# ----------------------------------------------------------------------------- MATLAB layouts

def controldesk_struct(n=20, dt=1e-4, names=("Model Root/In1", "Model Root/Out1")):
    t = np.arange(n) * dt
    y = np.empty((1, len(names)), dtype=[("Name", object), ("Type", object), ("Data", object), ("Unit", object)])
    for i, name in enumerate(names):
        y[0, i] = (name, "Value", (i + 1) * np.sin(t * 100.0), "V" if i == 0 else "um")
    return {"X": {"Name": "Time", "Type": "Time", "Data": t, "Unit": "s"}, "Y": y,
            "Description": "capture 1"}


def test_reads_a_controldesk_v5_capture(tmp_path):
    path = tmp_path / "cd.mat"
    scipy.io.savemat(str(path), {"exp_001": controldesk_struct()}, oned_as="row")
    tr = read_mat(path, columns=["Out1", "In1"], si=True)
    assert tr.names == ["Model Root/Out1", "Model Root/In1"]
    assert tr.dt == pytest.approx(1e-4, rel=1e-12)
    assert tr.units == {"Model Root/Out1": "m", "Model Root/In1": "V"}
    t = np.arange(20) * 1e-4
    np.testing.assert_allclose(tr["Model Root/Out1"], 2e-6 * np.sin(t * 100.0))
    assert tr.metadata["layout"] == "controldesk" and tr.metadata["description"] == "capture 1"


def test_controldesk_time_unit_is_honoured(tmp_path):
    # X.Unit = "ms": a raster of 0.5 ms steps is dt = 5e-4 s, t0 = 2 ms = 2e-3 s
    s = controldesk_struct(n=10)
    s["X"] = {"Name": "Time", "Type": "Time", "Data": 2.0 + 0.5 * np.arange(10), "Unit": "ms"}
    path = tmp_path / "cd_ms.mat"
    scipy.io.savemat(str(path), {"exp_002": s}, oned_as="row")
    tr = read_mat(path)
    assert tr.dt == pytest.approx(5e-4, rel=1e-12)
    assert tr.t0 == pytest.approx(2e-3, rel=1e-12)


def test_reads_a_simulink_structure_with_time(tmp_path):
    t = np.arange(30) * 0.002
    sig = np.empty((1, 2), dtype=[("values", object), ("dimensions", object), ("label", object),
                                  ("blockName", object)])
    sig[0, 0] = (np.sin(t)[:, None], 1.0, "Vp", "model/To Workspace")
    sig[0, 1] = (np.column_stack([t, 2 * t]), 2.0, "", "model/Scope")
    path = tmp_path / "sl.mat"
    scipy.io.savemat(str(path), {"simout": {"time": t[:, None], "signals": sig, "blockName": "model"}})
    tr = read_mat(path)
    assert tr.names == ["Vp", "Scope(1)", "Scope(2)"]
    assert tr.dt == pytest.approx(0.002)
    np.testing.assert_allclose(tr["Scope(2)"], 2 * t)


def test_reads_plain_variables_with_a_time_vector(tmp_path):
    t = np.arange(40) * 0.01
    path = tmp_path / "plain.mat"
    scipy.io.savemat(str(path), {"t": t[:, None], "u": np.cos(t)[None, :], "y": np.sin(t), "Ts": 0.01, "note": "x"})
    tr = read_mat(path, units={"u": "mV"})
    assert tr.names == ["u", "y"] and tr.dt == pytest.approx(0.01) and tr.units["u"] == "mV"
    tr2 = read_mat(path, columns=["y"], time_column="t", dt=0.01)
    np.testing.assert_allclose(tr2["y"], np.sin(t))


def test_reads_plain_variables_from_a_v73_file(tmp_path):
    """A v7.3 file as MATLAB writes plain column vectors: datasets of shape (1, n), MATLAB_class."""
    n = 25
    path = tmp_path / "plain73.mat"
    with h5py.File(path, "w", userblock_size=512) as f:
        for name, values in (("time", np.arange(n) * 0.5e-3), ("vs", np.linspace(-1, 1, n))):
            ds = f.create_dataset(name, data=values[None, :])
            ds.attrs["MATLAB_class"] = np.bytes_("double")
    with open(path, "r+b") as fh:
        fh.write(b"MATLAB 7.3 MAT-file".ljust(116) + b"\x00" * 8 + b"\x00\x02IM")
    tr = read_mat(path)
    assert tr.names == ["vs"] and tr.dt == pytest.approx(0.5e-3)
    np.testing.assert_allclose(tr["vs"], np.linspace(-1, 1, n))


def test_mat_time_in_milliseconds_is_converted(tmp_path):
    path = tmp_path / "ms.mat"
    scipy.io.savemat(str(path), {"tms": np.arange(10) * 0.1, "u": np.ones(10)})
    tr = read_mat(path, time_column="tms", units={"tms": "ms"})
    assert tr.dt == pytest.approx(1e-4)


# ----------------------------------------------------------------------------- CSV options

def test_csv_units_from_options_delimiters_comments_and_dt(tmp_path):
    path = write_text(tmp_path / "lab.csv",
                      "# exported by the lab PC\n\ntime [ms];u;y\n0;1,5;2\n0.5;2;3\n1.0;3;4\n"
                      .replace("1,5", "1.5"))
    tr = read_csv(path, units={"u": "mV", "y": "um"}, si=True)
    assert tr.dt == pytest.approx(5e-4) and tr.t0 == 0.0
    np.testing.assert_allclose(tr["u"], [1.5e-3, 2e-3, 3e-3])
    np.testing.assert_allclose(tr["y"], [2e-6, 3e-6, 4e-6])
    nodt = write_text(tmp_path / "nodt.csv", "u [V],y [nm]\n1,2\n3,4\n")
    tr = read_csv(nodt, dt=1e-3)
    assert tr.dt == 1e-3 and tr.units == {"u": "V", "y": "nm"}
    tab = write_text(tmp_path / "tab.csv", "t\tu\n0\t1\n0.1\t2\n")
    assert read_csv(tab).dt == pytest.approx(0.1)


def test_csv_dt_given_with_a_time_column_is_used_and_said(tmp_path):
    # issue 16: a given dt is used instead of the file's time column (it was an error when they disagreed)
    path = write_text(tmp_path / "a.csv", "time,u\n0,1\n0.001,2\n0.002,3\n")
    assert read_csv(path).notices == ()
    same = read_csv(path, dt=1e-3)
    assert same.dt == 1e-3 and same.names == ["u"] and len(same.notices) == 1
    other = read_csv(path, dt=2e-3)
    assert other.dt == 2e-3 and other.t0 == 0.0
    np.testing.assert_array_equal(other["u"], [1.0, 2.0, 3.0])
    (note,) = other.notices
    assert note.startswith("a.csv: dt = 0.002 s given: used instead of the time column 'time'")
    assert "median step 0.001 s" in note and "-0.5 relative to dt" in note


# ----------------------------------------------------------------------------- bad input

def test_missing_column_names_the_file_and_lists_the_available_ones(tmp_path):
    path = write_text(tmp_path / "m.csv", "time,u,y\n0,1,2\n1,2,3\n")
    with pytest.raises(PiezoValueError, match=r"m\.csv: column 'd'.*\['u', 'y'\]"):
        read_csv(path, columns=["u", "d"])
    with pytest.raises(PiezoValueError, match=r"m\.csv: time_column 'tt'.*\['time', 'u', 'y'\]"):
        read_csv(path, time_column="tt")
    with pytest.raises(PiezoValueError, match=r"m\.csv: units: column 'zz'"):
        read_csv(path, units={"zz": "V"})


@pytest.mark.parametrize("bad", ["nan", "inf", "-inf"])
def test_nan_and_inf_name_file_column_and_index(tmp_path, bad):
    path = write_text(tmp_path / "n.csv", f"time,u,y\n0,1,2\n1,2,3\n2,3,{bad}\n")
    with pytest.raises(PiezoValueError, match=r"n\.csv: column 'y': expected finite samples, got .* at index 2"):
        read_csv(path)


def test_nan_in_time_column(tmp_path):
    path = write_text(tmp_path / "nt.csv", "time,u\n0,1\nnan,2\n2,3\n")
    with pytest.raises(PiezoValueError, match=r"nt\.csv: time column 'time': expected finite values, got nan at index 1"):
        read_csv(path)


def test_non_uniform_time_names_file_column_and_first_bad_index(tmp_path):
    path = write_text(tmp_path / "nu.csv", "t [s],u\n0,0\n0.001,0\n0.002,0\n0.0031,0\n0.004,0\n")
    with pytest.raises(PiezoValueError, match=r"nu\.csv: time column 't'.*first bad index 3"):
        read_csv(path)
    path = write_text(tmp_path / "dec.csv", "t,u\n1,0\n0,0\n")
    with pytest.raises(PiezoValueError, match=r"dec\.csv: time column 't': expected increasing time"):
        read_csv(path)


def test_time_uniformity_tolerance_is_relative_to_the_step(tmp_path):
    # the time tolerance (here 1e-6; the default is 1e-2, issue 16) is relative to the median step, so the
    # verdict does not depend on dt: a 1e-4 relative step error is rejected at 1 MHz sampling ...
    path = write_text(tmp_path / "fast.csv", "t [s],u\n0,0\n1e-6,0\n2e-6,0\n3.0001e-6,0\n4e-6,0\n")
    with pytest.raises(PiezoValueError, match=r"fast\.csv: time column 't'.*first bad index 3"):
        read_csv(path, time_tolerance=1e-6)
    assert read_csv(path).dt == pytest.approx(1e-6, rel=1e-12)  # within the default 1 %
    # ... and the same column written in microseconds is rejected too
    path = write_text(tmp_path / "fast_us.csv", "t [us],u\n0,0\n1,0\n2,0\n3.0001,0\n4,0\n")
    with pytest.raises(PiezoValueError, match=r"fast_us\.csv: time column 't'.*first bad index 3"):
        read_csv(path, time_tolerance=1e-6)
    # while a 5e-7 relative error at dt = 1000 s is within the tolerance
    path = write_text(tmp_path / "slow.csv", "t [s],u\n0,0\n1000,1\n2000,2\n3000.0005,3\n4000,4\n")
    tr = read_csv(path, time_tolerance=1e-6)
    assert tr.dt == pytest.approx(1000.0, rel=1e-12)
    np.testing.assert_array_equal(tr["u"], [0.0, 1.0, 2.0, 3.0, 4.0])


def test_ragged_rows_and_text_cells(tmp_path):
    path = write_text(tmp_path / "r.csv", "time,u,y\n0,1,2\n1,2\n")
    with pytest.raises(PiezoValueError, match=r"r\.csv: line 3: expected 3 fields.*got 2"):
        read_csv(path)
    path = write_text(tmp_path / "x.csv", "time,u,y\n0,1,2\n1,abc,3\n")
    with pytest.raises(PiezoValueError, match=r"x\.csv: column 'u', line 3 \(index 1\): expected a number, got 'abc'"):
        read_csv(path)


def test_empty_and_header_only_files(tmp_path):
    empty = write_text(tmp_path / "e.csv", "")
    with pytest.raises(PiezoValueError, match=r"e\.csv: expected data, got an empty file"):
        read_csv(empty)
    header = write_text(tmp_path / "h.csv", "time,u\n")
    with pytest.raises(PiezoValueError, match=r"h\.csv: expected data rows"):
        read_csv(header)
    comments = write_text(tmp_path / "c.csv", "# nothing\n\n")
    with pytest.raises(PiezoValueError, match=r"c\.csv: expected a header row"):
        read_csv(comments)
    with pytest.raises(FileNotFoundError, match="nofile.csv"):
        read_csv(tmp_path / "nofile.csv")
    for name in ("e.mat", "e.h5"):
        (tmp_path / name).write_bytes(b"")
    with pytest.raises(PiezoValueError, match="empty file"):
        read_mat(tmp_path / "e.mat")
    with pytest.raises(PiezoValueError, match="empty file"):
        read_hdf5(tmp_path / "e.h5")


def test_no_time_and_no_dt_is_an_error(tmp_path):
    path = write_text(tmp_path / "nt.csv", "u,y\n1,2\n3,4\n")
    with pytest.raises(PiezoValueError, match=r"nt\.csv: time: expected time_column=, dt= .*\['u', 'y'\]"):
        read_csv(path)


def test_duplicate_header_names(tmp_path):
    path = write_text(tmp_path / "d.csv", "time,u [V],u [mV]\n0,1,2\n1,2,3\n")
    with pytest.raises(PiezoValueError, match=r"d\.csv: header: expected unique column names, got 'u' twice"):
        read_csv(path)


def test_mismatched_lengths_in_a_mat_file(tmp_path):
    path = tmp_path / "len.mat"
    scipy.io.savemat(str(path), {"u": np.ones(10), "y": np.ones(9)})
    with pytest.raises(PiezoValueError, match=r"len\.mat: column 'y': expected 10 samples \(as column 'u'\), got 9"):
        read_mat(path, dt=1e-3)
    path = tmp_path / "lent.mat"
    scipy.io.savemat(str(path), {"time": np.arange(10.0), "u": np.ones(8)})
    with pytest.raises(PiezoValueError, match=r"lent\.mat: column 'u': expected 10 samples \(as time column 'time'\), got 8"):
        read_mat(path)


def test_nan_inside_a_controldesk_capture(tmp_path):
    s = controldesk_struct()
    s["Y"][0, 1][2][5] = np.nan
    path = tmp_path / "cdnan.mat"
    scipy.io.savemat(str(path), {"exp": s}, oned_as="row")
    with pytest.raises(PiezoValueError, match=r"cdnan\.mat: column 'Model Root/Out1': expected finite samples, got nan at index 5"):
        read_mat(path)


def test_mat_variable_choice_errors(tmp_path):
    path = tmp_path / "two.mat"
    scipy.io.savemat(str(path), {"a": controldesk_struct(), "b": controldesk_struct()}, oned_as="row")
    with pytest.raises(PiezoValueError, match=r"two\.mat: variable: expected one struct export or variable=, got several \['a', 'b'\]"):
        read_mat(path)
    assert read_mat(path, variable="b").metadata["variable"] == "b"
    with pytest.raises(PiezoValueError, match=r"two\.mat: variable 'c'"):
        read_mat(path, variable="c")
    strings = tmp_path / "s.mat"
    scipy.io.savemat(str(strings), {"note": "text only", "k": 3.0})
    with pytest.raises(PiezoValueError, match=r"s\.mat: expected a ControlDesk or Simulink struct or numeric vectors"):
        read_mat(strings)


def test_ambiguous_short_name(tmp_path):
    s = controldesk_struct(names=("A/out", "B/out"))
    path = tmp_path / "amb.mat"
    scipy.io.savemat(str(path), {"x": s}, oned_as="row")
    with pytest.raises(PiezoValueError, match=r"amb\.mat: column 'out': expected a unique name, got several"):
        read_mat(path, columns=["out"])


def test_damaged_files(tmp_path):
    junk = tmp_path / "junk.mat"
    junk.write_bytes(b"this is not a mat file at all" * 10)
    with pytest.raises(PiezoValueError, match=r"junk\.mat: expected a MATLAB \.mat file"):
        read_mat(junk)
    notdf = tmp_path / "junk.h5"
    notdf.write_bytes(b"plain text")
    with pytest.raises(PiezoValueError, match=r"junk\.h5: expected an HDF5 file"):
        read_hdf5(notdf)
    with h5py.File(tmp_path / "v9.h5", "w") as f:
        f.attrs["piezohybrid_format"] = "trace"
        f.attrs["format_version"] = 9
    with pytest.raises(PiezoValueError, match=r"format_version: expected 1, got 9"):
        read_hdf5(tmp_path / "v9.h5")
    with pytest.raises(PiezoValueError, match="extensions"):
        T.read_trace(tmp_path / "x.xlsx")


def test_generic_hdf5_file(tmp_path):
    path = tmp_path / "lab.h5"
    with h5py.File(path, "w") as f:
        f["time"] = np.arange(12) * 2e-3
        g = f.create_group("daq")
        g["vs"] = np.linspace(0.0, 1.0, 12)
        g["vs"].attrs["unit"] = "mV"
        f["matrix"] = np.ones((12, 3))  # not a signal column
    tr = read_hdf5(path, si=True)
    assert tr.names == ["daq/vs"] and tr.dt == pytest.approx(2e-3)
    np.testing.assert_allclose(tr["vs"], np.linspace(0.0, 1.0, 12) * 1e-3)


def test_hdf5_dt_given_is_used_and_said(tmp_path, trace):
    path = tmp_path / "t.h5"
    T.write_hdf5(trace, path)
    assert read_hdf5(path).dt == DT and read_hdf5(path).notices == ()
    assert read_hdf5(path, dt=DT).dt == DT
    # issue 16: a given dt is used instead of the file's time (it was an error when they disagreed)
    other = read_hdf5(path, dt=2 * DT)
    assert other.dt == 2 * DT and other.t0 == trace.t0
    assert other.notices[0].startswith("t.h5: dt = 0.002 s given: used instead of the time column")


# ----------------------------------------------------------------------------- writers

def test_writer_errors(tmp_path, trace):
    with pytest.raises(PiezoValueError, match="version"):
        T.write_mat(trace, tmp_path / "a.mat", version="6")
    with pytest.raises(PiezoValueError, match="variable"):
        T.write_mat(trace, tmp_path / "a.mat", variable="1bad name")
    with pytest.raises(PiezoTypeError, match="trace"):
        T.write_csv({"a": [1.0]}, tmp_path / "a.csv")
    with pytest.raises(PiezoValueError, match="time_column"):
        T.write_csv(Trace({"time": [1.0, 2.0]}, None, 1.0), tmp_path / "a.csv")
    assert not any(tmp_path.iterdir())


def test_failed_write_leaves_the_old_file_and_no_temporary(tmp_path, trace):
    path = tmp_path / "t.h5"
    T.write_hdf5(trace, path)
    before = path.read_bytes()
    bad = Trace(trace.columns, trace.units, trace.dt, metadata={"x": object()})
    with pytest.raises(PiezoValueError, match="metadata"):
        T.write_hdf5(bad, path)
    assert path.read_bytes() == before
    # a failure inside the writer (a column that h5py cannot name) also cleans up
    with pytest.raises(Exception):
        T.write_hdf5(Trace({"a\x00b": [1.0, 2.0]}, None, 1.0), path)
    assert path.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["t.h5"]


def test_csv_names_with_brackets_survive(tmp_path):
    tr = Trace({"x[1]": [1.0, 2.0], "y": [3.0, 4.0]}, {"y": "V"}, 0.1)
    path = tmp_path / "b.csv"
    T.write_csv(tr, path)
    back = read_csv(path)
    assert back.names == ["x[1]", "y"] and back.units == {"x[1]": "", "y": "V"}


def test_a_column_named_t_survives_a_csv_round_trip(tmp_path):
    tr = Trace({"t": [1.0, 2.0, 3.0], "u": [0.0, 1.0, 0.0]}, None, 0.01)
    path = tmp_path / "t.csv"
    T.write_csv(tr, path)
    back = read_csv(path)  # "time" is preferred over "t" as the time column
    assert back.names == ["t", "u"] and back.dt == pytest.approx(0.01)
