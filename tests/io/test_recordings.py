"""Real recordings (issue 16, item 5): time columns with jitter, gaps, and a given dt.

The step of a time column is the median of its differences, its jitter max |diff - step| / step;
it is accepted up to ``time_tolerance`` (default 1 % of the step). Gaps (a difference of 1.5
steps or more) are reported by index. A given dt is used instead of the time column, with a notice.
"""
import re

import numpy as np
import pytest

from piezohybrid.cli import main
from piezohybrid.errors import PiezoTypeError, PiezoValueError
from piezohybrid.io.timebase import analyse_time, uniform_time_base
from piezohybrid.io.traces import read_csv, read_trace

DT = 5e-4


def _write_recording(path, t, columns):
    """A CSV as a data-acquisition PC writes it: a time column in ms, no piezohybrid header."""
    header = "time [ms]," + ",".join(columns)
    data = np.column_stack([t * 1e3] + list(columns.values()))
    np.savetxt(path, data, delimiter=",", header=header, comments="", fmt="%.15g")
    return path


def _linear_system(n):
    """y[k] = 1.5 y[k-1] - 0.6 y[k-2] + 0.05 u[k-1]: an ARX model with 1 input and 2 output lags is exact."""
    k = np.arange(n)
    u = np.sin(2 * np.pi * k / 400.0) + 0.3 * np.sin(2 * np.pi * k / 37.0)
    y = np.zeros(n)
    for i in range(2, n):
        y[i] = 1.5 * y[i - 1] - 0.6 * y[i - 2] + 0.05 * u[i - 1]
    return u, y


def _jittered_time(n, rel, seed=3):
    """k dt + e_k with e_k uniform in [-rel/2, rel/2] dt: every difference within rel of dt."""
    rng = np.random.default_rng(seed)
    return np.arange(n) * DT + rng.uniform(-0.5 * rel, 0.5 * rel, n) * DT


def test_analyse_time_gives_median_step_jitter_and_gaps():
    t = np.arange(20) * 2.0
    t[5:] += 0.1           # the step into 5 is 2.1: 5 % long
    t[12:] += 2.0          # the step into 12 spans 2 steps: one sample missing
    t[16:] += 4.0          # the step into 16 spans 3 steps: two missing
    tb = analyse_time(t)
    assert tb.step == 2.0  # the median, untouched by the long steps (their mean would be 2.32)
    assert tb.gaps == ((12, 1), (16, 2))
    assert tb.jitter == pytest.approx(0.05, rel=1e-12) and tb.jitter_index == 5
    assert tb.dt == pytest.approx((t[-1] - t[0]) / 19, rel=1e-15) and tb.t0 == 0.0


def test_gaps_are_reported_by_index(tmp_path):
    keep = np.ones(400, dtype=bool)
    keep[[150, 300, 301]] = False  # one sample missing before index 150 of the file, two before 299
    t = (np.arange(400) * DT)[keep]
    path = _write_recording(tmp_path / "gaps.csv", t, {"u": np.zeros(t.size)})
    with pytest.raises(PiezoValueError) as info:
        read_csv(path)
    msg = str(info.value)
    assert "gaps.csv: time column 'time'" in msg
    assert "2 gaps (missing samples) at index 150 (1 missing), 299 (2 missing)" in msg
    assert "--dt" in msg and "resample" in msg
    # with a given dt the file loads; the notice names the gaps
    tr = read_csv(path, dt=DT)
    assert tr.dt == DT and tr.n_samples == 397
    assert "index 150 (1 missing), 299 (2 missing)" in tr.notices[0]


def test_jitter_within_tolerance_is_accepted_beyond_it_named(tmp_path):
    n = 2000
    t = _jittered_time(n, 1e-4)
    u = np.cos(np.arange(n) * 0.01)
    path = _write_recording(tmp_path / "j4.csv", t, {"u": u})
    tr = read_csv(path)
    assert tr.notices == ()
    assert tr.dt == pytest.approx(DT, rel=1e-7)  # the mean step over the span: jitter / n relative
    assert tr.t0 == pytest.approx(t[0], abs=1e-15)
    np.testing.assert_allclose(tr["u"], u, rtol=1e-14)
    measured = analyse_time(t).jitter
    assert 0.5e-4 < measured <= 1e-4
    with pytest.raises(PiezoValueError, match=rf"jitter of {measured:.3g} of the step"):
        read_csv(path, time_tolerance=0.5 * measured)
    assert read_csv(path, time_tolerance=1.01 * measured).dt == tr.dt


@pytest.mark.parametrize("bad, exc", [(0.0, PiezoValueError), (0.5, PiezoValueError), (-0.01, PiezoValueError),
                                      (float("nan"), PiezoValueError), ("1%", PiezoTypeError),
                                      (True, PiezoTypeError)])
def test_time_tolerance_is_checked(tmp_path, bad, exc):
    path = _write_recording(tmp_path / "a.csv", np.arange(10) * DT, {"u": np.zeros(10)})
    with pytest.raises(exc, match="time_tolerance"):
        read_csv(path, time_tolerance=bad)


def test_uniform_time_base_error_states_the_options():
    t = np.arange(50) * 1e-3
    t[20] += 0.05e-3
    with pytest.raises(PiezoValueError) as info:
        uniform_time_base(t, 0.01, "x.csv: ", "t")
    msg = str(info.value)
    assert msg.startswith("x.csv: time column 't': expected uniform steps of 0.001 s")
    assert "got a jitter of 0.05 of the step" in msg and "first bad index 20" in msg
    assert "--time-tolerance" in msg and "--dt" in msg and "resample" in msg


# ----------------------------------------------------------------------------- through the command line

#: A progress line of identify off a terminal (report/progress.py): '<what>: [i/n] <label> (<t> s elapsed)'.
_PROGRESS = re.compile(r"^[\w ]+: \[\d+/\d+\] .* \(\d+\.\d s elapsed\)$")


def _identify(capsys, path, *extra):
    """identify with the system's structure given; stderr without its progress lines (checked to be only those)."""
    code = main(["identify", "--data", str(path), "--input", "u", "--output", "y", "--model", "arx",
                 "--input-lags", "0", "--output-lags", "2", "--delay", "1", *extra])
    out, err = capsys.readouterr()
    lines = err.splitlines(keepends=True)
    progress = [x for x in lines if _PROGRESS.match(x.rstrip("\n"))]
    assert not any(_PROGRESS.match(x) for x in out.splitlines())  # progress never on stdout
    if "--quiet" in extra:
        assert progress == []  # nothing with --quiet
    elif code == 0:
        assert progress and progress[-1].startswith("identify: [3/3] fitted arx")
    return code, out, "".join(x for x in lines if x not in progress)


def _free_run_nrmse(out):
    line = [x for x in out.splitlines() if "free_run" in x][0]
    return float(line.split("NRMSE")[1].split()[0])


@pytest.fixture(scope="module")
def system():
    return _linear_system(3000)


def test_identify_fits_a_recording_with_1e_4_jitter(tmp_path, capsys, system):
    u, y = system
    path = _write_recording(tmp_path / "daq.csv", _jittered_time(u.size, 1e-4), {"u": u, "y": y})
    code, out, err = _identify(capsys, path)
    assert code == 0, err
    assert "3000 samples at dt = 0.0005 s" in out
    assert _free_run_nrmse(out) < 1e-6  # the ARX structure is the system's: the fit is exact
    assert "note" not in err


def test_identify_refuses_5_percent_jitter_and_says_what_to_do(tmp_path, capsys, system):
    u, y = system
    t = np.arange(u.size) * DT
    t[1000] += 0.05 * DT  # the steps into 1000 and 1001 are 5 % off
    path = _write_recording(tmp_path / "bad.csv", t, {"u": u, "y": y})
    code, out, err = _identify(capsys, path)
    assert code == 2 and out == ""
    assert "bad.csv: time column 'time'" in err
    assert "got a jitter of 0.05 of the step" in err and "first bad index 1000" in err
    assert "--time-tolerance" in err and "--dt" in err and "resample" in err
    # either option makes it load: a larger tolerance, or a given dt (which the CLI says it used)
    code, out, err = _identify(capsys, path, "--time-tolerance", "0.06")
    assert code == 0 and "at dt = 0.0005 s" in out and err == ""
    code, out, err = _identify(capsys, path, "--time-tolerance", "0.06", "--quiet")
    assert code == 0 and "at dt = 0.0005 s" in out and err == ""  # --quiet: stderr is empty
    code, out, err = _identify(capsys, path, "--dt", "5e-4")
    assert code == 0 and "at dt = 0.0005 s" in out
    assert err.startswith("piezohybrid: note: bad.csv: dt = 0.0005 s given: used instead of the time column 'time'")
    assert "jitter 0.05 of the step" in err


def test_predict_reads_with_the_same_time_options(tmp_path, capsys, system):
    u, y = system
    path = _write_recording(tmp_path / "daq.csv", _jittered_time(u.size, 1e-4), {"u": u, "y": y})
    code, _, err = _identify(capsys, path, "--out", str(tmp_path / "m"))
    assert code == 0, err
    t = np.arange(u.size) * DT
    t[500] += 0.03 * DT
    other = _write_recording(tmp_path / "other.csv", t, {"u": u, "y": y})
    args = ["predict", "--model", str(tmp_path / "m"), "--data", str(other), "--output", "y",
            "--out", str(tmp_path / "p.csv")]
    assert main(args) == 2
    assert "jitter of 0.03 of the step" in capsys.readouterr().err
    assert main(args + ["--time-tolerance", "0.04"]) == 0
    capsys.readouterr()
    pred = read_trace(tmp_path / "p.csv")
    assert pred.dt == pytest.approx(DT, rel=1e-6)
    np.testing.assert_allclose(pred["y_predicted"][2:], y[2:], rtol=0, atol=1e-6 * np.ptp(y))
