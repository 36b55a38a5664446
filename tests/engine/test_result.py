"""Tests of SimulationResult and Event: validation, access, files, plotting."""
import json
import os

import h5py
import numpy as np
import pytest
from matplotlib.axes import Axes
from matplotlib.figure import Figure

from piezohybrid.engine.result import Event, SimulationResult
from piezohybrid.errors import PiezoTypeError, PiezoValueError

DT = 1e-3
N = 500


def _signals(rng):
    t = np.arange(N) * DT
    return t, {
        "v_in": 20.0 * np.sin(2 * np.pi * 10 * t),
        "v_p": rng.standard_normal(N) * 1e3,
        "x": rng.standard_normal(N) * 1e-6,
        "q": rng.standard_normal(N) * 1e-7,
    }


UNITS = {"v_in": "V", "v_p": "V", "x": "m", "q": "C"}
EVENTS = [
    Event("rail", "v_p", 0.123, 17, 183.25, 150.0, "amplifier at its +150 V rail"),
    Event("adc_clip", "v_s", 0.4, 1, -10.5, -10.0),
]


@pytest.fixture
def result():
    t, s = _signals(np.random.default_rng(1))
    params = {"dt": DT, "preset": "stack", "gains": np.array([1.0, 2.5]), "n": np.int64(3),
              "nested": {"ok": True, "pair": (1, 2.5)}}
    return SimulationResult(t, s, UNITS, params, EVENTS)


def _assert_same(a, b):
    assert a.names == b.names
    assert a.units == b.units
    assert a.params == b.params
    assert a.events == b.events
    assert a.dt == b.dt
    np.testing.assert_array_equal(a.time, b.time)
    for name in a.names:
        # bit-exact, including signed zeros, NaN and inf
        assert a[name].tobytes() == b[name].tobytes()


# --------------------------------------------------------------------------- Event

def test_event_fields_and_serialisation():
    ev = EVENTS[0]
    d = ev.to_dict()
    assert d == {"kind": "rail", "signal": "v_p", "time_first": 0.123, "count": 17, "extreme": 183.25,
                 "limit": 150.0, "message": "amplifier at its +150 V rail"}
    assert Event.from_dict(json.loads(json.dumps(d))) == ev
    assert "rail" in str(ev) and "v_p" in str(ev)
    with pytest.raises(AttributeError):
        ev.count = 3  # frozen


def test_event_normalises_numpy_numbers():
    ev = Event("dac_clip", "u", np.float32(0.5), np.int64(2), np.float64(11.0), 10)
    assert type(ev.count) is int and type(ev.time_first) is float and type(ev.limit) is float
    json.dumps(ev.to_dict())


@pytest.mark.parametrize(
    "kwargs, exc, field",
    [
        ({"kind": ""}, PiezoValueError, "kind"),
        ({"signal": 3}, PiezoTypeError, "signal"),
        ({"signal": "  "}, PiezoValueError, "signal"),
        ({"time_first": float("nan")}, PiezoValueError, "time_first"),
        ({"count": 0}, PiezoValueError, "count"),
        ({"count": 1.5}, PiezoTypeError, "count"),
        ({"extreme": float("inf")}, PiezoValueError, "extreme"),
        ({"limit": None}, PiezoTypeError, "limit"),
        ({"message": None}, PiezoTypeError, "message"),
    ],
)
def test_event_validation(kwargs, exc, field):
    base = {"kind": "rail", "signal": "v", "time_first": 0.0, "count": 1, "extreme": 1.0, "limit": 1.0}
    with pytest.raises(exc, match=field):
        Event(**{**base, **kwargs})


def test_event_from_dict_rejects_unknown_and_missing_keys():
    d = EVENTS[1].to_dict()
    with pytest.raises(PiezoValueError, match="unknown"):
        Event.from_dict({**d, "severity": 3})
    d.pop("limit")
    with pytest.raises(PiezoValueError, match="limit"):
        Event.from_dict(d)


# --------------------------------------------------------------------------- construction

def test_basic_access(result):
    assert result.names == ("v_in", "v_p", "x", "q")
    assert result.dt == pytest.approx(DT, rel=1e-12)
    assert result.n_samples == len(result) == N
    assert result.duration == pytest.approx(N * DT, rel=1e-12)
    assert result.units["x"] == "m"
    assert result.params["gains"] == [1.0, 2.5] and result.params["n"] == 3
    assert result.params["nested"]["pair"] == [1, 2.5]
    assert result.has_events() and result.has_events("rail") and not result.has_events("current_limit")
    assert "x" in result and "time" in result and "nope" not in result
    np.testing.assert_array_equal(result["time"], np.arange(N) * DT)
    json.dumps(result.params)


def test_getitem_unknown_lists_available_names(result):
    with pytest.raises(KeyError) as info:
        result["displacement"]
    msg = str(info.value)
    assert "displacement" in msg and all(n in msg for n in ("time", "v_in", "v_p", "x", "q"))


def test_data_is_copied_and_read_only():
    t = np.arange(4) * 0.5
    v = np.array([1.0, 2.0, 3.0, 4.0])
    r = SimulationResult(t, {"v": v}, {"v": "V"})
    v[0] = 99.0
    t[0] = -1.0
    assert r["v"][0] == 1.0 and r.time[0] == 0.0
    with pytest.raises(ValueError):
        r["v"][1] = 5.0
    with pytest.raises(ValueError):
        r.time[1] = 5.0
    p = r.params
    p["x"] = 1
    assert "x" not in r.params


def test_explicit_dt_is_kept_exactly():
    dt = 0.1
    t = 100.0 + np.arange(10) * dt
    assert (t[-1] - t[0]) / 9 != dt  # the derived value differs in the last bits
    r = SimulationResult(t, {"v": np.zeros(10)}, {"v": "V"}, dt=dt)
    assert r.dt == dt
    with pytest.raises(PiezoValueError, match="dt"):
        SimulationResult(t, {"v": np.zeros(10)}, {"v": "V"}, dt=0.1001)


def test_time_base_far_from_zero_is_uniform_within_float_resolution():
    # at t ~ 1e4 s the stored times resolve only ulp(1e4) = 1.8e-12 s, 1.8e-7 of dt = 10 us;
    # the check allows that resolution instead of rejecting a correct time base
    t = 1e4 + np.arange(1000) * 1e-5
    steps = np.diff(t)
    assert np.max(np.abs(steps - 1e-5)) > 1e-9 * 1e-5
    r = SimulationResult(t, {"v": np.zeros(t.size)}, {"v": "V"}, copy=False)
    assert r.dt == pytest.approx(1e-5, rel=1e-9)


@pytest.mark.parametrize(
    "time, signals, units, exc, field",
    [
        (np.arange(5.0), {"v": np.zeros(4)}, {"v": "V"}, PiezoValueError, r"signals\['v'\].*5 samples"),
        (np.arange(5.0), {"v": np.zeros(5)}, {}, PiezoValueError, "units.*'v'"),
        (np.arange(5.0), {"v": np.zeros(5)}, {"v": "V", "w": "A"}, PiezoValueError, "units.*'w'"),
        (np.arange(5.0), {"v": np.zeros(5)}, {"v": 1}, PiezoTypeError, r"units\['v'\]"),
        (np.array([0.0, 1.0, 2.0, 3.5, 4.0]), {"v": np.zeros(5)}, {"v": "V"}, PiezoValueError, "time.*uniform"),
        (np.array([0.0, 1.0, np.nan, 3.0]), {"v": np.zeros(4)}, {"v": "V"}, PiezoValueError, "time.*index 2"),
        (np.array([0.0, 1.0, 1.0, 3.0]), {"v": np.zeros(4)}, {"v": "V"}, PiezoValueError, "time.*increasing"),
        (np.array([3.0, 2.0, 1.0]), {"v": np.zeros(3)}, {"v": "V"}, PiezoValueError, "time.*increasing"),
        (np.array([0.0]), {"v": np.zeros(1)}, {"v": "V"}, PiezoValueError, "time.*2 samples"),
        (np.zeros((2, 2)), {"v": np.zeros(2)}, {"v": "V"}, PiezoTypeError, "time"),
        (np.arange(3.0), {}, {}, PiezoValueError, "signals"),
        (np.arange(3.0), [1, 2, 3], {}, PiezoTypeError, "signals"),
        (np.arange(3.0), {"v": np.zeros((3, 1))}, {"v": "V"}, PiezoTypeError, r"signals\['v'\]"),
        (np.arange(3.0), {"v": ["a", "b", "c"]}, {"v": "V"}, PiezoTypeError, r"signals\['v'\]"),
        (np.arange(3.0), {"time": np.zeros(3)}, {"time": "s"}, PiezoValueError, "time"),
        (np.arange(3.0), {"a,b": np.zeros(3)}, {"a,b": "V"}, PiezoValueError, "signals.*'a,b'"),
        (np.arange(3.0), {"x [m]": np.zeros(3)}, {"x [m]": "m"}, PiezoValueError, "signals"),
        (np.arange(3.0), {"v": np.zeros(3)}, {"v": "V,A"}, PiezoValueError, r"units\['v'\]"),
    ],
)
def test_construction_validation(time, signals, units, exc, field):
    with pytest.raises(exc, match=field):
        SimulationResult(time, signals, units)


def test_nonuniform_time_just_above_tolerance_is_rejected():
    t = np.arange(100) * 1e-3
    t[50:] += 1e-3 * 1e-8  # one interval 1e-8 relative too long
    with pytest.raises(PiezoValueError, match="uniform"):
        SimulationResult(t, {"v": np.zeros(100)}, {"v": "V"})
    t = np.arange(100) * 1e-3
    t[50:] += 1e-3 * 1e-10  # within 1e-9 relative
    SimulationResult(t, {"v": np.zeros(100)}, {"v": "V"})


@pytest.mark.parametrize(
    "params, exc, field",
    [
        ({"r": float("nan")}, PiezoValueError, r"params\['r'\]"),
        ({"a": {"b": [1.0, np.inf]}}, PiezoValueError, r"params\['a'\]\['b'\]\[1\]"),
        ({"f": object()}, PiezoTypeError, r"params\['f'\]"),
        ({1: 2}, PiezoTypeError, "params"),
        ([1, 2], PiezoTypeError, "params"),
    ],
)
def test_params_must_be_json_serialisable(params, exc, field):
    with pytest.raises(exc, match=field):
        SimulationResult(np.arange(3.0), {"v": np.zeros(3)}, {"v": "V"}, params)


def test_events_must_be_events():
    with pytest.raises(PiezoTypeError, match=r"events\[0\]"):
        SimulationResult(np.arange(3.0), {"v": np.zeros(3)}, {"v": "V"}, events=[{"kind": "rail"}])
    with pytest.raises(PiezoTypeError, match="events"):
        SimulationResult(np.arange(3.0), {"v": np.zeros(3)}, {"v": "V"}, events=EVENTS[0])


# --------------------------------------------------------------------------- slice, dict, summary

def test_slice_is_half_open_and_keeps_metadata(result):
    part = result.slice(0.1, 0.2)
    assert part.n_samples == 100
    assert part.time[0] == result.time[100] and part.time[-1] == result.time[199]
    np.testing.assert_array_equal(part["x"], result["x"][100:200])
    assert part.dt == result.dt and part.duration == pytest.approx(0.1)
    assert part.params == result.params and part.events == result.events
    assert result.slice(t1=0.25).n_samples == 250
    assert result.slice(0.25).n_samples == N - 250


def test_slice_validation(result):
    with pytest.raises(PiezoValueError, match="t1"):
        result.slice(0.3, 0.2)
    with pytest.raises(PiezoValueError, match="2 samples"):
        result.slice(0.1, 0.1005)
    with pytest.raises(PiezoValueError, match="t0"):
        result.slice(float("nan"), 0.2)


def test_to_dict_is_json_safe_and_round_trips(result):
    meta = result.to_dict()
    assert "signals" not in meta and "time" not in meta
    assert meta["n_samples"] == N and meta["names"] == list(result.names) and meta["units"] == UNITS
    assert meta["events"][0]["kind"] == "rail"
    json.dumps(meta, allow_nan=False)
    full = json.loads(json.dumps(result.to_dict(include_signals=True), allow_nan=False))
    _assert_same(SimulationResult.from_dict(full), result)
    with pytest.raises(PiezoValueError, match=r"data: expected a piezohybrid.SimulationResult file .*'piezohybrid.Trace'"):
        SimulationResult.from_dict({**full, "format": "piezohybrid.Trace"})
    with pytest.raises(PiezoValueError, match="data: expected format version <= 2 .* got 3; upgrade"):
        SimulationResult.from_dict({**full, "version": 3})


def test_to_dict_writes_nonfinite_samples_as_null():
    r = SimulationResult(np.arange(3.0), {"v": [1.0, np.nan, -np.inf]}, {"v": "V"})
    d = r.to_dict(include_signals=True)
    assert d["signals"]["v"] == [1.0, None, None]
    json.dumps(d, allow_nan=False)
    assert "2 non-finite" in r.summary()


def test_summary_mentions_signals_units_and_events(result):
    text = result.summary()
    assert f"{N} samples" in text
    for name, unit in UNITS.items():
        assert f"{name} [{unit}]" in text
    assert "rail on v_p" in text and "adc_clip" in text
    ranged = SimulationResult(np.arange(3.0), {"v": [-2.0, 0.5, 3.0]}, {"v": "V"}).summary()
    assert "min -2" in ranged and "max 3" in ranged and "events: none" in ranged


# --------------------------------------------------------------------------- files

def _awkward_result():
    rng = np.random.default_rng(7)
    t = 12.5 + np.arange(300) * 1e-4
    values = rng.standard_normal(300) * 10.0 ** rng.integers(-300, 300, 300)
    values[:6] = [0.0, -0.0, 5e-324, -1.7976931348623157e308, 0.1, 1 / 3]
    special = rng.standard_normal(300)
    special[[3, 10, 20]] = [np.nan, np.inf, -np.inf]
    return SimulationResult(
        t, {"a": values, "b": special, "flag": (special > 0).astype(float)}, {"a": "V/s", "b": "", "flag": "1"},
        {"text": "µ and \"quotes\"\nnewline", "list": [1, None, 2.5]}, EVENTS, dt=1e-4,
    )


def test_csv_round_trip_is_exact(tmp_path, result):
    for r in (result, _awkward_result()):
        path = tmp_path / "sub" / "run.csv"
        r.to_csv(path)
        _assert_same(SimulationResult.from_csv(path), r)
    assert os.listdir(tmp_path / "sub") == ["run.csv"]


def test_csv_layout(tmp_path, result):
    path = tmp_path / "run.csv"
    result.to_csv(path)
    lines = path.read_text(encoding="utf-8").splitlines()
    comments = [ln for ln in lines if ln.startswith("# ")]
    header = lines[len(comments)]
    assert header == "time [s],v_in [V],v_p [V],x [m],q [C]"
    meta = {ln[2:].partition(": ")[0]: json.loads(ln[2:].partition(": ")[2]) for ln in comments}
    assert meta["params"] == result.params
    assert [Event.from_dict(e) for e in meta["events"]] == list(result.events)
    assert len(lines) == len(comments) + 1 + N
    row = lines[len(comments) + 1 + 7].split(",")
    assert float(row[0]) == result.time[7] and float(row[3]) == result["x"][7]


def test_from_csv_rejects_foreign_files(tmp_path):
    path = tmp_path / "other.csv"
    path.write_text("a,b\n1,2\n3,4\n")
    with pytest.raises(PiezoValueError, match="format"):
        SimulationResult.from_csv(path)
    path.write_text('# format: "piezohybrid.SimulationResult"\n# version: 1\nt,v [V]\n1,2\n3,4\n')
    with pytest.raises(PiezoValueError, match="time \\[s\\]"):
        SimulationResult.from_csv(path)
    path.write_text('# format: "piezohybrid.SimulationResult"\n# version: 1\ntime [s],v [V]\n0,2,5\n1,4,6\n')
    with pytest.raises(PiezoValueError, match="columns"):
        SimulationResult.from_csv(path)
    path.write_text('# format: "piezohybrid.SimulationResult"\n# version: 99\ntime [s],v [V]\n0,2\n1,4\n')
    with pytest.raises(PiezoValueError, match="version"):
        SimulationResult.from_csv(path)


def test_hdf5_round_trip_is_exact(tmp_path, result):
    for r in (result, _awkward_result()):
        path = tmp_path / "run.h5"
        r.to_hdf5(path)
        _assert_same(SimulationResult.from_hdf5(path), r)
    assert os.listdir(tmp_path) == ["run.h5"]


def test_hdf5_layout(tmp_path, result):
    path = tmp_path / "run.h5"
    result.to_hdf5(path)
    with h5py.File(path, "r") as f:
        assert f["time"].attrs["unit"] == "s"
        assert f["signals/x"].attrs["unit"] == "m"
        assert f["signals/q"].dtype == np.float64
        assert json.loads(f.attrs["params"]) == result.params
        assert json.loads(f.attrs["names"]) == list(result.names)
        assert [Event.from_dict(e) for e in json.loads(f.attrs["events"])] == list(result.events)


def test_failed_write_leaves_the_old_file(tmp_path, result, monkeypatch):
    path = tmp_path / "run.csv"
    result.to_csv(path)
    before = path.read_bytes()

    def broken(*args, **kwargs):
        raise OSError("disk full")

    monkeypatch.setattr(np, "savetxt", broken)
    with pytest.raises(OSError, match="disk full"):
        result.slice(0.0, 0.1).to_csv(path)
    assert path.read_bytes() == before
    assert os.listdir(tmp_path) == ["run.csv"]


# --------------------------------------------------------------------------- plot

def test_plot_one_axis_per_unit_group(result):
    fig = result.plot()
    assert isinstance(fig, Figure)
    assert len(fig.axes) == 3  # V, m, C
    labels = [ax.get_ylabel() for ax in fig.axes]
    assert labels == ["[V]", "[m]", "[C]"]
    # V: v_in, v_p, the rail marker and its limit line, the adc_clip marker (v_s is not
    # plotted, so its marker goes on every axis); m: x + adc_clip; C: q + adc_clip
    assert [len(ax.get_lines()) for ax in fig.axes] == [5, 2, 2]
    fig2 = result.plot(names=["x", "v_in"], scale="display")
    assert len(fig2.axes) == 2
    assert [ax.get_ylabel() for ax in fig2.axes] == ["[um]", "[V]"]
    trace = fig2.axes[0].get_lines()[0]
    np.testing.assert_allclose(trace.get_ydata(), result["x"] * 1e6)


def test_plot_marks_events(result):
    fig = result.plot(names=["v_p"])
    ax = fig.axes[0]
    lines = ax.get_lines()
    # the v_p trace, the rail event's vertical marker and its horizontal limit line,
    # and a vertical marker for the adc_clip event (its signal is not plotted)
    assert len(lines) == 4
    xs = sorted(float(np.asarray(ln.get_xdata())[0]) for ln in lines[1:] if np.ptp(ln.get_xdata()) == 0)
    assert xs == [0.123, 0.4]
    limit = [ln for ln in lines[1:] if np.ptp(ln.get_ydata()) == 0]
    assert float(np.asarray(limit[0].get_ydata())[0]) == 150.0
    assert {t.get_text().strip() for t in ax.texts} == {"rail", "adc_clip"}


def test_plot_on_given_axes(result):
    fig = Figure()
    ax = fig.add_subplot()
    assert result.plot(names="v_in", ax=ax) is fig
    axes = Figure().subplots(3, 1)
    assert result.plot(ax=axes) is axes[0].figure
    with pytest.raises(PiezoValueError, match="ax"):
        result.plot(ax=ax)  # three unit groups, one axis
    with pytest.raises(PiezoTypeError, match="ax"):
        result.plot(names="x", ax="axis")
    with pytest.raises(PiezoValueError, match="names"):
        result.plot(names=["nope"])
    with pytest.raises(PiezoTypeError, match="scale"):
        result.plot(scale={"m": 1e6})
    assert isinstance(fig.axes[0], Axes)


# --------------------------------------------------------------------------- units of a simulated run

def test_simulated_signals_carry_their_si_units():
    """Each recorded signal of simulate() carries the SI unit of its quantity (the DCA's reference and
    aux are charges)."""
    from piezohybrid import Twin, simulate
    from piezohybrid.drive import DCA
    res = simulate(Twin("nec-ae0505d44h40"), DCA(), np.zeros(20), ts=1e-4, seed=None)
    expected = {"dac": "V", "v_amp": "V", "v_piezo": "V", "current": "A", "vs": "V", "vs_meas": "V",
                "q_core": "C", "q_delivered": "C", "x": "m", "x_sensor": "m", "v_sense_element": "V",
                "drive_aux": "C", "native_reference": "C"}
    assert {name: res.units[name] for name in expected} == expected


# --------------------------------------------------------------------------- one trace type

def test_simulation_result_is_a_trace_and_round_trips_through_mat(tmp_path, result):
    from piezohybrid.io.trace import Trace
    assert isinstance(result, Trace)
    for version in ("5", "7.3"):
        path = tmp_path / f"run{version}.mat"
        result.to_mat(path, version=version)
        _assert_same(SimulationResult.from_mat(path), result)
        _assert_same(SimulationResult.load(path), result)
    awkward = _awkward_result()
    awkward.to_mat(tmp_path / "awkward.mat")
    _assert_same(SimulationResult.from_mat(tmp_path / "awkward.mat"), awkward)


def test_a_file_of_another_type_is_refused_naming_the_format(tmp_path, result):
    from piezohybrid.io.trace import Trace
    Trace({"v": [1.0, 2.0, 3.0]}, {"v": "V"}, 0.1).to_csv(tmp_path / "trace.csv")
    with pytest.raises(PiezoValueError, match="expected a piezohybrid.SimulationResult file.*piezohybrid.Trace"):
        SimulationResult.from_csv(tmp_path / "trace.csv")
    # while a plain trace reads a simulation result's file (as identification does)
    result.to_hdf5(tmp_path / "run.h5")
    tr = Trace.load(tmp_path / "run.h5")
    assert type(tr) is Trace and tr.names == list(result.names) and tr.dt == result.dt
    np.testing.assert_array_equal(tr["x"], result["x"])


def _batch(members=3, rows=40, dt=2.5e-4):
    from piezohybrid.engine.result import BatchResult
    from piezohybrid.plant import electronics as el
    rng = np.random.default_rng(11)
    x = rng.standard_normal((members, rows)) * 1e-6
    x[1, 5] = np.nan
    v = rng.standard_normal((members, rows)) * 10.0
    counts = np.arange(members * el.N_EV, dtype=np.int64).reshape(members, el.N_EV) % 3
    return BatchResult(np.arange(rows) * dt, {"x_sensor": x, "v_amp": v, "reference": v / 7.0}, counts,
                       el.EVENT_KINDS, kernel="lanes", kernel_note="stack8: not the DCA", rerun=(2,))


def _assert_same_batch(a, b):
    assert type(a) is type(b)
    assert a.names == b.names and a.units == b.units and a.dt == b.dt and a.n_members == b.n_members
    np.testing.assert_array_equal(a.time, b.time)
    for name in a.names:
        assert a[name].tobytes() == b[name].tobytes(), name
    np.testing.assert_array_equal(a.event_counts, b.event_counts)
    assert (a.event_kinds, a.kernel, a.kernel_note, a.rerun) == (b.event_kinds, b.kernel, b.kernel_note, b.rerun)


def test_batch_result_keeps_its_fields_and_gains_units():
    b = _batch()
    assert b.signals["x_sensor"].shape == (3, 40) and b.n_members == 3 and b.n_samples == 40
    # the unit of each recorded quantity (plant.electronics.REC_UNITS); the reference's is the drive's
    assert b.units == {"x_sensor": "m", "v_amp": "V", "reference": ""}
    assert b.dt == pytest.approx(2.5e-4, rel=1e-12)
    # member 1's counts are (8 .. 15) % 3 = 2 0 1 2 0 1 2 0 over the kinds; the zero ones are left out
    assert b.events(1) == {"rail": 2, "dac_clip": 1, "adc_clip": 2, "current_average_limit": 1,
                           "near_rail": 2}
    assert b.member(2)["v_amp"].tobytes() == b["v_amp"][2].tobytes()
    with pytest.raises(ValueError):
        b["x_sensor"][0, 0] = 1.0  # read-only, as a simulation result's signals
    with pytest.raises(PiezoValueError, match="event_counts"):
        type(b)(b.time, b.signals, b.event_counts[:2], b.event_kinds)


def test_batch_result_of_a_single_row_has_no_derived_dt():
    from piezohybrid.engine.result import BatchResult
    b = BatchResult(np.zeros(1), {"x": np.ones((2, 1))}, np.zeros((2, 1), dtype=np.int64), ("rail",))
    assert b.n_samples == 1 and b.dt is None and b.units == {"x": "m"}


@pytest.mark.parametrize("suffix", [".csv", ".h5", ".mat"])
def test_batch_result_round_trips_through_every_format(tmp_path, suffix):
    from piezohybrid.engine.result import BatchResult
    b = _batch()
    path = tmp_path / f"batch{suffix}"
    b.write(path)
    _assert_same_batch(BatchResult.load(path), b)
    if suffix == ".csv":
        header = [ln for ln in path.read_text().splitlines() if not ln.startswith("#")][0]
        assert header.startswith("time [s],x_sensor@0 [m],x_sensor@1 [m],x_sensor@2 [m],v_amp@0 [V]")


def test_batch_result_plot_draws_every_member_per_unit():
    b = _batch()
    fig = b.plot()
    assert [ax.get_ylabel() for ax in fig.axes] == ["[m]", "[V]", "(dimensionless)"]
    assert [len(ax.get_lines()) for ax in fig.axes] == [3, 3, 3]
    legend = [t.get_text() for t in fig.axes[0].get_legend().get_texts()]
    assert legend == ["x_sensor (3 members)"]
    one = b.plot(names="v_amp", members=[1], scale={"V": (1e3, "mV")})
    np.testing.assert_array_equal(one.axes[0].get_lines()[0].get_ydata(), b["v_amp"][1] * 1e3)
    with pytest.raises(PiezoValueError, match="members"):
        b.plot(members=[3])
