"""Tests of the rig presets (presets/__init__.py and the two built-in JSON files).

Expectations are independent of the loader: the raw JSON text read directly,
hand-written SI multipliers, and hand-converted values of the thesis's rigs.
"""
import copy
import json
import math
import re
from importlib import resources

import numpy as np
import pytest

import piezohybrid as ph
from piezohybrid.errors import PiezoTypeError, PiezoValueError
from piezohybrid.presets import UNIT_SCALE, Preset, list_presets, load_preset

BUILTINS = ("nec-ae0505d44h40", "pi-pt130.24")
STACK = "nec-ae0505d44h40"
TUBE = "pi-pt130.24"
TEXT_FIELDS = {("sensing", "topology"), ("sensor", "kind")}
INT_FIELDS = {("actuator", "hysteresis_elements"), ("adc", "bits"), ("dac", "bits"), ("controller", "substeps")}

# independent table of SI multipliers (written by hand, not read from the module)
HAND_SCALE = {
    "V": 1.0, "mV": 1e-3, "uV": 1e-6, "kV": 1e3, "V/V": 1.0, "1": 1.0, "": 1.0,
    "A": 1.0, "mA": 1e-3, "uA": 1e-6, "nA": 1e-9,
    "C": 1.0, "mC": 1e-3, "uC": 1e-6, "nC": 1e-9, "pC": 1e-12,
    "F": 1.0, "uF": 1e-6, "nF": 1e-9, "pF": 1e-12,
    "Ohm": 1.0, "kOhm": 1e3, "MOhm": 1e6, "GOhm": 1e9,
    "m": 1.0, "mm": 1e-3, "um": 1e-6, "nm": 1e-9,
    "s": 1.0, "ms": 1e-3, "us": 1e-6,
    "Hz": 1.0, "kHz": 1e3, "N": 1.0, "N/m": 1.0, "V/s": 1.0, "uV/s": 1e-6,
}


def raw_json(name):
    return json.loads(resources.files("piezohybrid.presets").joinpath(f"{name}.json").read_text())


def sections(data):
    return {k: v for k, v in data.items() if isinstance(v, dict)}


def write_preset(tmp_path, data, name="mine.json"):
    path = tmp_path / name
    path.write_text(data if isinstance(data, str) else json.dumps(data))
    return path


def names_field(field):
    """pytest.raises match pattern: the message names ``field``."""
    return re.escape(field)


# ----------------------------------------------------------------------------- built-ins

def test_both_builtins_are_listed_and_load():
    assert set(BUILTINS) <= set(list_presets())
    for name in BUILTINS:
        p = load_preset(name)
        assert isinstance(p, Preset)
        assert p.name == name
        assert p.kind == {"nec-ae0505d44h40": "stack", "pi-pt130.24": "tube"}[name]
        assert p.description
        assert set(p.values) == {"actuator", "amplifier", "sensing", "adc", "dac", "sensor", "controller"}
        # a Twin builds from each and has the preset's sample rate
        twin = ph.Twin(name)
        assert twin.sample_time == pytest.approx(1.0 / p.get("controller.sample_rate"), rel=1e-15)


@pytest.mark.parametrize("name", BUILTINS)
def test_every_field_has_a_source_and_a_known_unit(name):
    data = raw_json(name)
    p = load_preset(name)
    n_fields = 0
    for section, fields in sections(data).items():
        for field, entry in fields.items():
            n_fields += 1
            assert set(entry) == {"value", "unit", "source"}, (section, field)
            assert isinstance(entry["source"], str) and entry["source"].strip(), (section, field)
            assert entry["unit"] in HAND_SCALE, (section, field, entry["unit"])
            assert entry["unit"] in UNIT_SCALE, (section, field, entry["unit"])
            # the loaded preset keeps the same source and unit text
            assert p.sources[section][field] == entry["source"]
            assert p.units[section][field] == entry["unit"]
            if (section, field) in TEXT_FIELDS:
                assert entry["unit"] == ""
            else:
                # numeric fields say what they are: dimensionless ones use "1", never ""
                assert entry["unit"] != "", (section, field)
    assert n_fields > 40


def test_unit_table_matches_hand_multipliers_exactly():
    for unit, scale in HAND_SCALE.items():
        assert UNIT_SCALE[unit] == scale, unit
    assert UNIT_SCALE["1/uF"] == 1e6


@pytest.mark.parametrize("name", BUILTINS)
def test_every_value_is_converted_to_si(name):
    """SI value == file value * multiplier of its unit (integers and text untouched)."""
    data = raw_json(name)
    p = load_preset(name)
    for section, fields in sections(data).items():
        for field, entry in fields.items():
            raw, got = entry["value"], p.get(f"{section}.{field}")
            if (section, field) in TEXT_FIELDS:
                assert got == raw
            elif (section, field) in INT_FIELDS:
                assert got == raw and isinstance(got, int)
            elif isinstance(raw, list):
                assert got == [r * HAND_SCALE[entry["unit"]] for r in raw]
            else:
                assert got == raw * HAND_SCALE[entry["unit"]], (section, field)
                assert isinstance(got, float)


def test_hand_converted_values(tmp_path):
    """A preset file written with hand-picked values and units loads as the hand-converted SI values.

    (The built-in values are under calibration, so the hand values are set here.)
    """
    close = dict(rel=2e-16, abs=0.0)  # within one unit in the last place of the decimal value
    cases = {  # (section, field): (value, unit, SI value by hand)
        ("actuator", "capacitance"): (3.4, "uF", 3.4e-6),
        ("actuator", "stroke_at_rated_voltage"): (48.6, "um", 48.6e-6),
        ("actuator", "leakage_resistance"): (5.0, "GOhm", 5e9),
        ("actuator", "strain_hysteresis_charge_scale"): (40.0, "uC", 40e-6),
        ("actuator", "resonance"): (34.0, "kHz", 34e3),
        ("actuator", "creep_time_constant"): ([300.0, 3000.0], "ms", [0.3, 3.0]),
        ("sensing", "sensing_resistor"): (0.055, "kOhm", 55.0),
        ("sensing", "protection_resistor"): (10.0, "kOhm", 10e3),
        ("sensing", "adc_input_resistance"): (1.0, "MOhm", 1e6),
        ("amplifier", "output_noise"): (0.3, "mV", 0.3e-3),
        ("amplifier", "current_average_max"): (220.0, "mA", 0.22),
        ("amplifier", "current_average_window"): (100.0, "ms", 0.1),
        ("adc", "noise"): (1100.0, "uV", 1.1e-3),
        ("adc", "offset"): (-0.5, "mV", -0.5e-3),
        ("sensor", "noise"): (3.0, "nm", 3e-9),
        ("sensor", "resolution"): (0.001, "um", 1e-9),
    }
    data = raw_json(STACK)
    for (section, field), (value, unit, _) in cases.items():
        data[section][field] = {"value": value, "unit": unit, "source": "hand"}
    p = load_preset(write_preset(tmp_path, data))
    for (section, field), (_, _, si) in cases.items():
        got = p.get(f"{section}.{field}")
        if isinstance(si, list):
            assert got == [pytest.approx(v, **close) for v in si], field
        else:
            assert got == pytest.approx(si, **close), field
    # tube: nF capacitance, kOhm high-side resistor
    t = raw_json(TUBE)
    t["actuator"]["capacitance"] = {"value": 8500.0, "unit": "pF", "source": "hand"}
    t["sensing"]["sensing_resistor"] = {"value": 0.02, "unit": "MOhm", "source": "hand"}
    pt = load_preset(write_preset(tmp_path, t, "tube.json"))
    assert pt.get("actuator.capacitance") == pytest.approx(8.5e-9, **close)
    assert pt.get("sensing.sensing_resistor") == pytest.approx(20e3, **close)
    assert pt.get("sensing.topology") == "high_side" and load_preset(STACK).get("sensing.topology") == "low_side"


def test_get_returns_a_copy():
    p = load_preset(STACK)
    creep = p.get("actuator.creep_time_constant")
    before = list(creep)
    creep.append(99.0)
    assert p.get("actuator.creep_time_constant") == before


# ----------------------------------------------------------------------------- user files and overrides

def test_user_preset_file_with_one_value_changed(tmp_path):
    data = raw_json(STACK)
    data["name"] = "my-stack"
    data["sensing"]["sensing_resistor"] = {"value": 0.2, "unit": "kOhm", "source": "my bench"}
    path = write_preset(tmp_path, data)
    p = load_preset(path)
    assert p.name == "my-stack"
    assert p.get("sensing.sensing_resistor") == pytest.approx(200.0, rel=1e-15)
    assert p.sources["sensing"]["sensing_resistor"] == "my bench"
    # everything else is as in the built-in
    ref = load_preset(STACK)
    for section, fields in ref.values.items():
        for field, value in fields.items():
            if (section, field) != ("sensing", "sensing_resistor"):
                assert p.values[section][field] == value
    # loading by str path works too, and the Twin sees the value
    assert load_preset(str(path)).get("sensing.sensing_resistor") == pytest.approx(200.0, rel=1e-15)
    twin = ph.Twin(p)
    rin = p.get("sensing.protection_resistor") + p.get("sensing.adc_input_resistance")
    assert twin.derived()["r_total"] == pytest.approx(200.0 * rin / (200.0 + rin), rel=1e-13)


def test_user_tube_file(tmp_path):
    data = raw_json(TUBE)
    data["amplifier"]["gain"]["value"] = 20.0
    p = load_preset(write_preset(tmp_path, data, "tube.json"))
    assert p.kind == "tube" and p.get("amplifier.gain") == 20.0


def test_overrides_with_si_numbers():
    n = len(load_preset(STACK).get("actuator.creep_time_constant"))
    creep = [0.5 * (j + 1) for j in range(n)]
    p = load_preset(STACK, {"sensing.sensing_resistor": 100.0, "actuator.capacitance": 3.0e-6,
                            "adc.bits": 12, "actuator.creep_time_constant": creep})
    assert p.get("sensing.sensing_resistor") == 100.0
    assert p.get("actuator.capacitance") == 3.0e-6
    assert p.get("adc.bits") == 12
    assert p.get("actuator.creep_time_constant") == creep
    assert p.sources["sensing"]["sensing_resistor"] == "user override"
    # the unchanged fields keep their sources
    assert p.sources["sensing"]["protection_resistor"] == load_preset(STACK).sources["sensing"]["protection_resistor"]


@pytest.mark.parametrize("text, key, expected", [
    ("55 Ohm", "sensing.sensing_resistor", 55.0),
    ("55Ohm", "sensing.sensing_resistor", 55.0),
    ("0.2 kOhm", "sensing.sensing_resistor", 0.2e3),
    ("2 MOhm", "sensing.adc_input_resistance", 2e6),
    ("1 GOhm", "actuator.leakage_resistance", 1e9),
    ("3.4 uF", "actuator.capacitance", 3.4e-6),
    ("3400 nF", "actuator.capacitance", 3.4e-6),
    ("0.7 mV", "adc.noise", 0.7e-3),
    ("5 nm", "sensor.noise", 5e-9),
    ("45 um", "actuator.stroke_at_rated_voltage", 45e-6),
    ("20 kHz", "controller.sample_rate", 20e3),
    ("1e3 Ohm", "sensing.sensing_resistor", 1e3),
    ("75", "sensing.sensing_resistor", 75.0),
])
def test_overrides_with_unit_strings(text, key, expected):
    p = load_preset(STACK, {key: text})
    assert p.get(key) == pytest.approx(expected, rel=2e-16, abs=0.0)
    assert p.sources[key.split(".")[0]][key.split(".")[1]] == "user override"


def test_override_does_not_change_the_original_and_twin_overrides():
    p = load_preset(STACK)
    q = p.with_overrides({"sensing.sensing_resistor": "200 Ohm"})
    assert p.get("sensing.sensing_resistor") == 55.0
    assert q.get("sensing.sensing_resistor") == 200.0
    twin = ph.Twin(STACK, overrides={"sensing.sensing_resistor": "200 Ohm", "sensing.topology": "high_side"})
    assert twin.value("sensing.sensing_resistor") == 200.0
    assert twin.value("sensing.topology") == "high_side"
    assert twin.with_overrides({"adc.noise": "2 mV"}).value("adc.noise") == pytest.approx(2e-3, rel=1e-15)


def test_to_dict_is_json():
    d = load_preset(TUBE).to_dict()
    assert json.loads(json.dumps(d, allow_nan=False))["values"]["sensing"]["topology"] == "high_side"


# ----------------------------------------------------------------------------- bad input

@pytest.mark.parametrize("overrides, exc, field", [
    ({"nosuch.field": 1.0}, PiezoValueError, "nosuch"),
    ({"sensing.nosuch": 1.0}, PiezoValueError, "nosuch"),
    ({"sensing_resistor": 1.0}, PiezoValueError, "sensing_resistor"),
    ({"sensing.sensing_resistor": None}, PiezoTypeError, "sensing.sensing_resistor"),
    ({"sensing.sensing_resistor": True}, PiezoTypeError, "sensing.sensing_resistor"),
    ({"sensing.sensing_resistor": "fifty Ohm"}, PiezoValueError, "sensing.sensing_resistor"),
    ({"sensing.sensing_resistor": "55 ohms"}, PiezoValueError, "sensing.sensing_resistor"),
    ({"sensing.sensing_resistor": -55.0}, PiezoValueError, "sensing.sensing_resistor"),
    ({"sensing.sensing_resistor": "-55 Ohm"}, PiezoValueError, "sensing.sensing_resistor"),
    ({"sensing.sensing_resistor": 0.0}, PiezoValueError, "sensing.sensing_resistor"),
    ({"actuator.capacitance": 0.0}, PiezoValueError, "actuator.capacitance"),
    ({"actuator.capacitance": "0 uF"}, PiezoValueError, "actuator.capacitance"),
    ({"actuator.capacitance": math.nan}, PiezoValueError, "actuator.capacitance"),
    ({"actuator.capacitance": math.inf}, PiezoValueError, "actuator.capacitance"),
    ({"actuator.capacitance": "nan uF"}, PiezoValueError, "actuator.capacitance"),
    ({"actuator.leakage_resistance": -1.0}, PiezoValueError, "actuator.leakage_resistance"),
    ({"adc.bits": 15.5}, PiezoValueError, "adc.bits"),
    ({"adc.noise": -1e-3}, PiezoValueError, "adc.noise"),
    ({"actuator.creep_time_constant": [0.3, -3.0]}, PiezoValueError, "actuator.creep_time_constant"),
    ({"actuator.creep_time_constant": [0.3, "3 s"]}, PiezoTypeError, "actuator.creep_time_constant"),
    ({"sensing.topology": "middle"}, PiezoValueError, "sensing.topology"),
    ({"sensing.topology": 1}, PiezoValueError, "sensing.topology"),
    ({"sensor.kind": "laser"}, PiezoValueError, "sensor.kind"),
])
def test_bad_overrides_raise_and_name_the_field(overrides, exc, field):
    with pytest.raises(exc, match=names_field(field)):
        load_preset(STACK, overrides)


@pytest.mark.parametrize("name", BUILTINS)
def test_inconsistent_overrides_name_the_field(name):
    p = load_preset(name)
    hi = p.get("amplifier.rail_high")
    for bad in ({"amplifier.rail_low": hi}, {"amplifier.rail_low": hi + 10.0},
                {"amplifier.rail_low": 50.0, "amplifier.rail_high": 40.0}):
        with pytest.raises(PiezoValueError, match=names_field("amplifier.rail_low")):
            p.with_overrides(bad)
    with pytest.raises(PiezoValueError, match=names_field("amplifier.input_low")):
        p.with_overrides({"amplifier.input_low": p.get("amplifier.input_high")})
    with pytest.raises(PiezoValueError, match=names_field("amplifier.current_average_max")):
        p.with_overrides({"amplifier.current_average_max": 2.0 * p.get("amplifier.current_peak_max")})
    n = len(p.get("actuator.creep_time_constant"))
    for field in ("creep_time_constant", "creep_capacitance_fraction", "creep_strain_efficiency"):
        for m in (n + 1, max(n - 1, 0)):
            with pytest.raises(PiezoValueError, match=names_field(field)):
                p.with_overrides({f"actuator.{field}": [0.5] * m})
    # all three lists changed together to a new common length are fine
    q = p.with_overrides({"actuator.creep_time_constant": [0.2, 1.0, 9.0],
                          "actuator.creep_capacitance_fraction": [0.01, 0.02, 0.03],
                          "actuator.creep_strain_efficiency": [0.9, 0.9, 0.9]})
    assert q.get("actuator.creep_time_constant") == [0.2, 1.0, 9.0]


def test_bad_override_through_twin_names_the_field():
    with pytest.raises(PiezoValueError, match=names_field("sensing.sensing_resistor")):
        ph.Twin(STACK, overrides={"sensing.sensing_resistor": -1.0})
    with pytest.raises(PiezoValueError, match=names_field("sensing.topology")):
        ph.Twin(TUBE).with_overrides({"sensing.topology": "middle"})


@pytest.mark.parametrize("name", ["nope", "nec-ae0505d44h4", "NEC-AE0505D44H40", "missing.json"])
def test_unknown_preset_name(name):
    with pytest.raises(PiezoValueError, match=re.escape(repr(name))):
        load_preset(name)
    with pytest.raises(PiezoValueError, match=re.escape(repr(name))):
        ph.Twin(name)


def _edit(data, section, field, **entry):
    d = copy.deepcopy(data)
    d[section][field].update(entry)
    return d


@pytest.mark.parametrize("mutate, exc, pattern", [
    (lambda d: _edit(d, "actuator", "capacitance", source=""), PiezoValueError, r"actuator\.capacitance.*source"),
    (lambda d: (d["actuator"]["capacitance"].pop("source"), d)[1], PiezoValueError,
     r"actuator\.capacitance.*source"),
    (lambda d: _edit(d, "actuator", "capacitance", unit="furlong"), PiezoValueError,
     r"actuator\.capacitance.*furlong"),
    (lambda d: _edit(d, "actuator", "capacitance", value="3.4"), PiezoTypeError, r"actuator\.capacitance"),
    (lambda d: _edit(d, "actuator", "capacitance", value=None), PiezoTypeError, r"actuator\.capacitance"),
    (lambda d: _edit(d, "actuator", "capacitance", value=0), PiezoValueError, r"actuator\.capacitance"),
    (lambda d: _edit(d, "sensing", "sensing_resistor", value=-55), PiezoValueError, r"sensing\.sensing_resistor"),
    (lambda d: _edit(d, "adc", "bits", value=15.5), PiezoValueError, r"adc\.bits"),
    (lambda d: _edit(d, "amplifier", "rail_low", value=d["amplifier"]["rail_high"]["value"]), PiezoValueError,
     r"amplifier\.rail_low"),
    (lambda d: _edit(d, "actuator", "creep_time_constant", value=d["actuator"]["creep_time_constant"]["value"] + [1.0]),
     PiezoValueError, r"creep_time_constant"),
    (lambda d: _edit(d, "sensing", "topology", value="sideways"), PiezoValueError, r"sensing\.topology"),
    (lambda d: {**d, "actuator": {**d["actuator"], "colour": {"value": 1, "unit": "1", "source": "x"}}},
     PiezoValueError, r"colour"),
    (lambda d: {**d, "actuator": {k: v for k, v in d["actuator"].items() if k != "resonance"}},
     PiezoValueError, r"resonance"),
    (lambda d: {**d, "extra": {"a": {"value": 1, "unit": "1", "source": "x"}}}, PiezoValueError, r"extra"),
    (lambda d: {k: v for k, v in d.items() if k != "adc"}, PiezoValueError, r"'adc'"),
    (lambda d: {**d, "actuator": {**d["actuator"], "capacitance": 3.4}}, PiezoValueError,
     r"actuator\.capacitance"),
    (lambda d: {**d, "kind": "plate"}, PiezoValueError, r"kind"),
    (lambda d: {k: v for k, v in d.items() if k != "kind"}, PiezoValueError, r"kind"),
])
def test_bad_preset_files_raise_and_name_the_field(tmp_path, mutate, exc, pattern):
    path = write_preset(tmp_path, mutate(raw_json(STACK)))
    with pytest.raises(exc, match=pattern):
        load_preset(path)


def test_nan_in_a_preset_file(tmp_path):
    text = json.dumps(raw_json(STACK)).replace('"value": 3.4,', '"value": NaN,', 1)
    assert "NaN" in text
    with pytest.raises(PiezoValueError, match=r"actuator\.capacitance.*finite"):
        load_preset(write_preset(tmp_path, text))


def test_invalid_json_names_the_file(tmp_path):
    path = write_preset(tmp_path, '{"name": "broken", "kind": ', name="broken.json")
    with pytest.raises(PiezoValueError, match=r"broken\.json.*JSON"):
        load_preset(path)


# ----------------------------------------------------------------------------- known bugs (xfail, strict)

def test_override_unit_of_the_wrong_dimension_is_an_error():
    with pytest.raises(PiezoValueError, match=names_field("sensing.sensing_resistor")):
        load_preset(STACK, {"sensing.sensing_resistor": "3.4 uF"})


def test_list_for_a_scalar_field_is_an_error():
    with pytest.raises(PiezoTypeError, match=names_field("sensing.sensing_resistor")):
        load_preset(STACK, {"sensing.sensing_resistor": [100.0]})


def test_scalar_for_a_list_field_is_a_piezo_error():
    with pytest.raises(PiezoTypeError, match=names_field("actuator.creep_time_constant")):
        load_preset(STACK, {"actuator.creep_time_constant": 1.0})


def test_section_that_is_not_an_object(tmp_path):
    data = raw_json(STACK)
    data["actuator"] = 5
    with pytest.raises((PiezoTypeError, PiezoValueError), match=r"actuator"):
        load_preset(write_preset(tmp_path, data))


def test_missing_unit_in_a_file_is_an_error(tmp_path):
    data = raw_json(STACK)
    del data["actuator"]["capacitance"]["unit"]
    with pytest.raises(PiezoValueError, match=r"actuator\.capacitance.*unit"):
        load_preset(write_preset(tmp_path, data))


def test_numpy_scalar_overrides_are_numbers():
    p = load_preset(STACK, {"adc.bits": np.int64(12), "sensing.sensing_resistor": np.float32(100.0)})
    assert p.get("adc.bits") == 12 and p.get("sensing.sensing_resistor") == 100.0


# --------------------------------------------------------------------------- average limit equal to the peak limit

def test_average_current_limit_equal_to_the_peak_limit_is_accepted():
    p = load_preset(STACK, {"amplifier.current_average_max": 2.0, "amplifier.current_peak_max": 2.0})
    assert p.get("amplifier.current_average_max") == p.get("amplifier.current_peak_max") == 2.0
    with pytest.raises(PiezoValueError, match="current_average_max"):
        load_preset(STACK, {"amplifier.current_average_max": 2.0 * (1 + 1e-12), "amplifier.current_peak_max": 2.0})
