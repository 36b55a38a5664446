"""Rig presets: parameter files with the source of every value.

A preset is a JSON file of sections (``actuator``, ``amplifier``, ``sensing``,
``adc``, ``dac``, ``sensor``, ``controller``); each field is
``{"value": ..., "unit": ..., "source": ...}``. :func:`load_preset` converts
every value to SI units and returns a :class:`Preset`; overrides are given as
``{"section.field": value}`` in SI units (or as strings ``"55 Ohm"``,
``"3.4 uF"`` with a unit).
"""
from __future__ import annotations

import copy
import json
import numbers
import re
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from ..errors import PiezoTypeError, PiezoValueError
from ..io import units as _units

#: Multipliers from a unit to SI, for every unit of the one unit table (:mod:`piezohybrid.io.units`).
UNIT_SCALE: dict[str, float] = {unit: factor for unit, (factor, _) in _units.UNITS.items()}

#: Physical dimension of each unit ("1" if dimensionless); a value may only be given in a unit of its
#: field's dimension.
UNIT_DIMENSION: dict[str, str] = {unit: si or "1" for unit, (_, si) in _units.UNITS.items()}

#: Fields whose values are text, not numbers.
_TEXT_FIELDS = {("sensing", "topology"), ("sensor", "kind")}
#: Fields that must be integers.
_INT_FIELDS = {("actuator", "hysteresis_elements"), ("adc", "bits"), ("dac", "bits"),
               ("controller", "substeps")}
#: Fields that may be zero (all other numeric fields must be > 0 unless listed as signed).
_ZERO_OK = {("sensing", "protection_resistor"), ("adc", "offset"), ("adc", "noise"),
            ("adc", "offset_drift"), ("adc", "bias_current"),
            ("amplifier", "output_noise"), ("amplifier", "output_resistance"),
            ("sensor", "noise"), ("sensor", "resolution"), ("actuator", "hysteresis_max_breakaway"),
            ("actuator", "hysteresis_elastance_fraction"), ("actuator", "strain_hysteresis_fraction"),
            ("actuator", "damping_ratio"), ("adc", "bits"), ("dac", "bits"),
            ("actuator", "hysteresis_elements")}
_SIGNED = {("amplifier", "rail_low"), ("amplifier", "input_low"), ("adc", "offset"), ("adc", "offset_drift"),
           ("adc", "bias_current")}
_TOPOLOGIES = {"low_side", "high_side"}
_SENSOR_KINDS = {"strain_gauge", "capacitive", "optical", "ideal"}


@dataclass
class Preset:
    """A rig's parameters in SI units, with the source of each value.

    ``values[section][field]`` is the SI value; ``sources`` and ``units`` hold
    the file's text for each field. Use :meth:`get` and :meth:`with_overrides`.
    """

    name: str
    kind: str
    description: str
    values: dict[str, dict[str, Any]]
    sources: dict[str, dict[str, str]] = field(default_factory=dict)
    units: dict[str, dict[str, str]] = field(default_factory=dict)

    def get(self, key: str) -> Any:
        """Value of ``"section.field"`` in SI units."""
        section, name = _split_key(key, self.values)
        return copy.deepcopy(self.values[section][name])

    def with_overrides(self, overrides: Mapping[str, Any] | None) -> "Preset":
        """A copy with ``{"section.field": value}`` replaced (SI, or "number unit" text)."""
        if overrides is not None and not isinstance(overrides, Mapping):
            raise PiezoTypeError(f"overrides: expected a mapping of 'section.field' to value, got {overrides!r}")
        new = copy.deepcopy(self)
        for key, raw in (overrides or {}).items():
            section, name = _split_key(key, new.values)
            value = _parse_override(key, raw, new.units[section][name])
            new.values[section][name] = _validate_field(section, name, value)
            new.sources[section][name] = "user override"
        _validate_preset(new)
        return new

    def to_dict(self) -> dict[str, Any]:
        """JSON-safe dictionary of the SI values (for result metadata)."""
        return {"name": self.name, "kind": self.kind, "values": copy.deepcopy(self.values)}


def _split_key(key: str, values: Mapping[str, Any]) -> tuple[str, str]:
    if not isinstance(key, str) or key.count(".") != 1:
        raise PiezoValueError(f"override key: expected 'section.field', got {key!r}")
    section, name = key.split(".")
    if section not in values:
        raise PiezoValueError(f"override key {key!r}: unknown section {section!r}; expected one of {sorted(values)}")
    if name not in values[section]:
        raise PiezoValueError(
            f"override key {key!r}: unknown field {name!r}; expected one of {sorted(values[section])}")
    return section, name


_NUM_UNIT = re.compile(r"^\s*([-+0-9.eE]+)\s*([A-Za-z/0-9]*)\s*$")


def _parse_override(key: str, raw: Any, file_unit: str) -> Any:
    """Parse an override value: numbers are SI, strings may carry a unit of the field's dimension."""
    if isinstance(raw, str) and (key.endswith("topology") or key.endswith("kind")):
        return raw
    if isinstance(raw, str):
        m = _NUM_UNIT.match(raw)
        if not m:
            raise PiezoValueError(f"{key}: expected a number with an optional unit such as '55 Ohm', got {raw!r}")
        number, unit = m.groups()
        if unit and unit not in UNIT_SCALE:
            raise PiezoValueError(f"{key}: unknown unit {unit!r}; expected a known unit ({_units.describe()})")
        if unit:
            _check_dimension(key, unit, file_unit)
        try:
            return float(number) * UNIT_SCALE[unit]
        except ValueError:
            raise PiezoValueError(f"{key}: expected a number, got {number!r}") from None
    if isinstance(raw, np.generic):
        return raw.item()
    return raw


def _check_dimension(key: str, unit: str, expected_unit: str) -> None:
    want = UNIT_DIMENSION.get(expected_unit, "1")
    got = UNIT_DIMENSION[unit]
    if got != want:
        raise PiezoValueError(f"{key}: expected a value in a unit of {want} (like {expected_unit!r}), got unit {unit!r}")


_LIST_FIELDS = {("actuator", "creep_capacitance_fraction"), ("actuator", "creep_time_constant"),
                ("actuator", "creep_strain_efficiency")}
#: Upper bounds of the counts a preset sets, checked before anything is allocated from them.
_INT_MAX = {("actuator", "hysteresis_elements"): 10_000, ("adc", "bits"): 64, ("dac", "bits"): 64,
            ("controller", "substeps"): 10_000}
#: Most creep branches a preset may list.
MAX_CREEP_BRANCHES = 100
#: Largest preset file read [bytes].
MAX_PRESET_BYTES = 1 << 20


def _validate_field(section: str, name: str, value: Any) -> Any:
    key = f"{section}.{name}"
    is_list = isinstance(value, (list, tuple))
    if (section, name) in _LIST_FIELDS and not is_list:
        raise PiezoTypeError(f"{key}: expected a list of numbers (one per creep branch), got {value!r}")
    if (section, name) not in _LIST_FIELDS and is_list:
        raise PiezoTypeError(f"{key}: expected a single value, got the list {value!r}")
    if (section, name) in _TEXT_FIELDS:
        allowed = _TOPOLOGIES if name == "topology" else _SENSOR_KINDS
        if value not in allowed:
            raise PiezoValueError(f"{key}: expected one of {sorted(allowed)}, got {value!r}")
        return value
    if isinstance(value, (list, tuple)):
        if len(value) > MAX_CREEP_BRANCHES:
            raise PiezoValueError(f"{key}: expected at most {MAX_CREEP_BRANCHES} values, got {len(value)}")
        return [_validate_number(key, section, name, v) for v in value]
    return _validate_number(key, section, name, value)


def _validate_number(key: str, section: str, name: str, value: Any) -> float | int:
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise PiezoTypeError(f"{key}: expected a number, got {value!r}")
    v = float(value)
    if v != v or v in (float("inf"), float("-inf")):
        raise PiezoValueError(f"{key}: expected a finite number, got {value!r}")
    if (section, name) in _INT_FIELDS:
        if not v.is_integer():
            raise PiezoValueError(f"{key}: expected an integer, got {value!r}")
        v = int(v)
        top = _INT_MAX[(section, name)]
        if v > top:
            raise PiezoValueError(f"{key}: expected an integer <= {top}, got {value!r}")
    if (section, name) in _SIGNED:
        return v
    if (section, name) in _ZERO_OK:
        if v < 0:
            raise PiezoValueError(f"{key}: expected a value >= 0, got {value!r}")
    elif v <= 0:
        raise PiezoValueError(f"{key}: expected a value > 0, got {value!r}")
    return v


def _validate_preset(p: Preset) -> None:
    amp = p.values["amplifier"]
    if amp["rail_low"] >= amp["rail_high"]:
        raise PiezoValueError(
            f"amplifier.rail_low: expected a value below rail_high={amp['rail_high']}, got {amp['rail_low']}")
    if amp["input_low"] >= amp["input_high"]:
        raise PiezoValueError(
            f"amplifier.input_low: expected a value below input_high={amp['input_high']}, got {amp['input_low']}")
    act = p.values["actuator"]
    n = [len(act[k]) for k in ("creep_capacitance_fraction", "creep_time_constant", "creep_strain_efficiency")]
    if len(set(n)) != 1:
        raise PiezoValueError(
            "actuator.creep_*: expected creep_capacitance_fraction, creep_time_constant and "
            f"creep_strain_efficiency of equal length, got lengths {n}")
    if p.values["amplifier"]["current_average_max"] > p.values["amplifier"]["current_peak_max"]:
        raise PiezoValueError("amplifier.current_average_max: expected a value <= current_peak_max, got "
                              f"{amp['current_average_max']} > {amp['current_peak_max']}")


def _from_json(data: Mapping[str, Any], origin: str) -> Preset:
    for key in ("name", "kind"):
        if key not in data:
            raise PiezoValueError(f"preset {origin}: missing top-level field {key!r}")
    if data["kind"] not in ("stack", "tube"):
        raise PiezoValueError(f"preset {origin}: kind expected 'stack' or 'tube', got {data['kind']!r}")
    template, template_units = _template(data["kind"])
    values: dict[str, dict[str, Any]] = {}
    sources: dict[str, dict[str, str]] = {}
    units: dict[str, dict[str, str]] = {}
    for section, fields in template.items():
        if section not in data:
            raise PiezoValueError(f"preset {origin}: missing section {section!r}")
        given = data[section]
        if not isinstance(given, Mapping):
            raise PiezoValueError(f"preset {origin}: section {section!r} expected an object of fields, got {given!r}")
        unknown = set(given) - set(fields)
        if unknown:
            raise PiezoValueError(
                f"preset {origin}: unknown field(s) {sorted(unknown)} in section {section!r}; "
                f"expected {sorted(fields)}")
        missing = set(fields) - set(given)
        if missing:
            raise PiezoValueError(f"preset {origin}: missing field(s) {sorted(missing)} in section {section!r}")
        values[section], sources[section], units[section] = {}, {}, {}
        for name in fields:
            entry = given[name]
            if not isinstance(entry, Mapping) or not {"value", "unit", "source"} <= set(entry):
                raise PiezoValueError(f"preset {origin}: {section}.{name} expected {{'value', 'unit', 'source'}}, "
                                      f"got {entry!r}")
            unit = entry["unit"]
            if unit not in UNIT_SCALE:
                raise PiezoValueError(f"preset {origin}: {section}.{name} unknown unit {unit!r}; expected a known "
                                      f"unit ({_units.describe()})")
            if (section, name) not in _TEXT_FIELDS:
                _check_dimension(f"preset {origin}: {section}.{name}", unit, template_units[section][name])
            if not entry.get("source"):
                raise PiezoValueError(f"preset {origin}: {section}.{name} has no source")
            raw = entry["value"]
            if (section, name) not in _TEXT_FIELDS:
                scale = UNIT_SCALE[unit]
                if isinstance(raw, list):
                    raw = [r * scale if not isinstance(r, bool) and isinstance(r, (int, float)) else r for r in raw]
                elif (section, name) not in _INT_FIELDS and isinstance(raw, (int, float)) and not isinstance(raw, bool):
                    raw = raw * scale
            values[section][name] = _validate_field(section, name, raw)
            sources[section][name] = entry["source"]
            units[section][name] = unit
    extra = set(data) - set(template) - {"name", "kind", "description"}
    if extra:
        raise PiezoValueError(f"preset {origin}: unknown section(s) {sorted(extra)}")
    p = Preset(data["name"], data["kind"], data.get("description", ""), values, sources, units)
    _validate_preset(p)
    return p


def _template(kind: str) -> tuple[dict[str, list[str]], dict[str, dict[str, str]]]:
    """Field names each section must have, and their units, from the built-in preset of that kind."""
    builtin = {"stack": "nec-ae0505d44h40", "tube": "pi-pt130.24"}[kind]
    data = json.loads(resources.files(__package__).joinpath(f"{builtin}.json").read_text())
    sections = {k: v for k, v in data.items() if isinstance(v, dict)}
    return ({k: list(v) for k, v in sections.items()},
            {k: {f: e["unit"] for f, e in v.items()} for k, v in sections.items()})


def list_presets() -> list[str]:
    """Names of the built-in presets."""
    return sorted(p.name[:-5] for p in resources.files(__package__).iterdir() if p.name.endswith(".json"))


def load_preset(name_or_path: str | Path, overrides: Mapping[str, Any] | None = None) -> Preset:
    """Load a built-in preset by name, or a preset file by path, in SI units.

    Parameters
    ----------
    name_or_path : str or Path
        A built-in name (see :func:`list_presets`) or the path of a JSON file
        with the same sections and fields as the built-in preset of its kind.
    overrides : mapping, optional
        ``{"section.field": value}``; numbers are SI, strings may carry a unit
        (``"50 Ohm"``). Unknown fields and bad values are errors.
    """
    text, origin = _read_preset_text(name_or_path)
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise PiezoValueError(f"preset {origin}: not valid JSON ({exc})") from None
    except RecursionError:
        raise PiezoValueError(f"preset {origin}: not a preset: JSON nested too deeply") from None
    if not isinstance(data, dict):
        raise PiezoValueError(f"preset {origin}: expected a JSON object, got a {type(data).__name__}")
    return _from_json(data, origin).with_overrides(overrides)


def _read_preset_text(name_or_path: str | Path) -> tuple[str, str]:
    name = str(name_or_path)
    if name in list_presets():
        return resources.files(__package__).joinpath(f"{name}.json").read_text(), name
    path = Path(name)
    if path.suffix == ".json" and path.is_file():
        size = path.stat().st_size
        if size > MAX_PRESET_BYTES:
            raise PiezoValueError(f"preset {path}: expected a file of at most {MAX_PRESET_BYTES} bytes, got {size}")
        try:
            return path.read_text(encoding="utf-8"), path.name
        except UnicodeDecodeError as exc:
            raise PiezoValueError(f"preset {path.name}: not UTF-8 text (byte 0x{exc.object[exc.start]:02x} at "
                                  f"position {exc.start}); save the file as UTF-8") from None
    raise PiezoValueError(f"preset: expected one of {list_presets()} or a path to a .json file, got {name!r}")
