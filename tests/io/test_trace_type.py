"""The one trace type: a member axis, its files, and the one unit table behind presets and io."""
import numpy as np
import pytest

from piezohybrid.errors import PiezoTypeError, PiezoValueError
from piezohybrid.io import units as U
from piezohybrid.io.trace import SignalNotFoundError, Trace


def _members():
    k = np.arange(30)
    u = np.vstack([np.sin(0.2 * k + b) for b in range(4)])
    return Trace({"Model Root/u": u, "y": u ** 2}, {"Model Root/u": "mV", "y": "um"}, 1e-3, t0=2.0,
                 metadata={"sweep": "gain"}, member_axis=True)


def test_a_member_axis_is_declared_and_checked():
    tr = _members()
    assert tr.n_members == 4 and tr.n_samples == 30 and tr.member_axis
    np.testing.assert_allclose(tr.time, 2.0 + 1e-3 * np.arange(30), rtol=0, atol=1e-15)
    m2 = tr.member(2)
    assert not m2.member_axis and m2.n_members is None
    np.testing.assert_array_equal(m2["u"], tr["Model Root/u"][2])  # last path component resolves
    si = tr.to_si()
    np.testing.assert_array_equal(si["y"], tr["y"] * 1e-6)
    assert si.units == {"Model Root/u": "V", "y": "m"} and si.member_axis
    with pytest.raises(PiezoTypeError, match=r"column 'a': expected a 1-D array \(member_axis=True"):
        Trace({"a": np.ones((2, 3))}, None, 1.0)
    with pytest.raises(PiezoValueError, match=r"column 'b': expected the shape \(2, 3\)"):
        Trace({"a": np.ones((2, 3)), "b": np.ones((3, 3))}, None, 1.0, member_axis=True)
    with pytest.raises(PiezoValueError, match="index 2 of member 1"):
        Trace({"a": [[0.0, 0.0, 0.0], [0.0, 0.0, np.inf]]}, None, 1.0, member_axis=True)
    with pytest.raises(PiezoValueError, match="member"):
        tr.member(4)


@pytest.mark.parametrize("suffix", [".csv", ".h5", ".mat"])
def test_a_member_axis_round_trips_through_every_format(tmp_path, suffix):
    tr = _members()
    path = tmp_path / f"m{suffix}"
    tr.write(path)
    back = Trace.load(path)
    assert back.member_axis and back.names == tr.names and back.units == tr.units
    assert back.dt == tr.dt and back.t0 == tr.t0 and back.metadata["sweep"] == "gain"
    for name in tr.names:
        np.testing.assert_array_equal(back[name], tr[name])


def test_a_missing_name_is_a_value_and_a_key_error():
    tr = _members()
    with pytest.raises(SignalNotFoundError) as info:
        tr["z"]
    assert isinstance(info.value, KeyError) and isinstance(info.value, PiezoValueError)
    assert str(info.value).startswith("column 'z': expected one of the available columns ['Model Root/u', 'y']")
    assert tr.unit("time") == "s" and "time" in tr


def test_one_unit_table_for_presets_and_io():
    from piezohybrid.presets import UNIT_DIMENSION, UNIT_SCALE
    assert set(UNIT_SCALE) == set(U.UNITS)
    for unit, (factor, si) in U.UNITS.items():
        assert UNIT_SCALE[unit] == factor and UNIT_DIMENSION[unit] == (si or "1")
    # the decimal prefixes as float64 literals, so that presets convert exactly as by hand
    assert (U.scale("uF"), U.scale("GOhm"), U.scale("1/uF"), U.scale("\u00b5m")) == (1e-6, 1e9, 1e6, 1e-6)
    assert (U.si_unit("V/V"), U.dimension("V/V"), U.dimension("1/uF"), U.si_unit("kHz")) == ("", "1", "1/F", "Hz")
    with pytest.raises(PiezoValueError, match="furlong"):
        U.lookup("furlong")


def test_a_trace_unit_converts_as_a_preset_value_does():
    from piezohybrid.presets import load_preset
    p = load_preset("nec-ae0505d44h40", {"actuator.capacitance": "3.4 uF"})
    tr = Trace({"c": [3.4]}, {"c": "uF"}, 1.0).to_si()
    assert tr["c"][0] == p.get("actuator.capacitance")
