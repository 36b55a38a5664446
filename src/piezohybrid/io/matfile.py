"""The one MATLAB .mat reader and writer of piezohybrid: v5 (scipy) and v7.3 (HDF5 inside, h5py).

Read: three layouts. The ControlDesk / dSPACE capture struct (``S.X.Data`` time, ``S.Y(i).Name``,
``S.Y(i).Data``, optional ``.Unit``), the Simulink "structure with time" (``S.time``,
``S.signals(i).values`` and ``.label``), and plain variables (each numeric vector is a column; an
n x k matrix gives ``name(1)`` .. ``name(k)``). With one struct export in the file it is used;
with several, name one by ``variable=``.

Write: the ControlDesk layout (variable ``trace`` by default) plus a ``Metadata`` field, a JSON
text holding the trace's metadata and, under ``"piezohybrid"``, its file header (format, version,
dt, t0, members and the type's entries); a member axis becomes signals ``name@b``. For v7.3 a valid
HDF5 file with MATLAB's 512-byte userblock header, ``MATLAB_class`` attributes, ``MATLAB_fields``
and ``#refs#`` object references for the struct array, as MATLAB writes them.
"""
from __future__ import annotations

import datetime as _dt
import json
import re
from pathlib import Path

import h5py
import numpy as np
import scipy.io

from piezohybrid.errors import PiezoTypeError, PiezoValueError, require_choice
from piezohybrid.io.atomic import atomic_path
from piezohybrid.io.raw import RawFile, check_file
from piezohybrid.io.trace import Trace, short_name

__all__ = ["read", "write"]

_MAT_VERSIONS = ("5", "7.3")
_MATLAB_NAME = re.compile(r"^[A-Za-z][A-Za-z0-9_]{0,62}$")
_OWN_KEY = "piezohybrid"


def _where(source) -> str:
    return f"{source}: " if source else ""


def _as_str(v) -> str:
    if isinstance(v, str):
        return v
    if isinstance(v, bytes):
        return v.decode("utf-8", errors="replace")
    if isinstance(v, np.ndarray):
        if v.size == 0:
            return ""
        if v.dtype.kind in "US":
            return "".join(str(s) for s in v.ravel())
    return ""


def _as_list(v) -> list:
    if isinstance(v, dict):
        return [v]
    if isinstance(v, (list, tuple)):
        return list(v)
    if isinstance(v, np.ndarray) and v.dtype == object:
        return list(v.ravel())
    return []


def _numeric(v) -> np.ndarray | None:
    """``v`` as a float64 array if it is numeric, else None."""
    if isinstance(v, (bool, np.bool_)):
        return None
    if isinstance(v, (int, float, np.integer, np.floating)):
        return np.array([float(v)])
    if isinstance(v, np.ndarray) and v.dtype.kind in "iuf":
        return np.asarray(v, dtype=np.float64)
    return None


def _vector(v, where: str) -> np.ndarray:
    a = _numeric(v)
    if a is None:
        raise PiezoValueError(f"{where}: expected numeric data, got {type(v).__name__}")
    if a.ndim > 1 and sum(s > 1 for s in a.shape) > 1:
        raise PiezoValueError(f"{where}: expected a vector, got an array of shape {a.shape}")
    return a.ravel()


def _unique_name(name: str, taken: dict) -> str:
    if name not in taken:
        return name
    k = 2
    while f"{name}#{k}" in taken:
        k += 1
    return f"{name}#{k}"


def _metadata_field(struct: dict) -> dict:
    meta = {}
    text = _as_str(struct.get("Metadata", ""))
    if text:
        try:
            parsed = json.loads(text)
        except json.JSONDecodeError:
            parsed = {"Metadata": text}
        if isinstance(parsed, dict):
            meta.update(parsed)
    desc = struct.get("Description")
    if isinstance(desc, str) and desc:
        meta["description"] = desc
    return meta


def _from_controldesk(var: str, s: dict, source):
    xs = _as_list(s["X"])
    if not xs or not isinstance(xs[0], dict) or "Data" not in xs[0]:
        raise PiezoValueError(f"{_where(source)}{var}.X: expected a struct with field Data (time), got {s['X']!r}")
    x = xs[0]
    t = _vector(x["Data"], f"{_where(source)}{var}.X.Data")
    t_unit = _as_str(x.get("Unit", "")) or "s"
    raw, units = {}, {}
    for i, y in enumerate(_as_list(s["Y"])):
        if not isinstance(y, dict) or "Data" not in y:
            raise PiezoValueError(f"{_where(source)}{var}.Y({i + 1}): expected a struct with field Data, got {y!r}")
        name = _as_str(y.get("Name", "")).strip() or f"Y({i + 1})"
        name = _unique_name(name, raw)
        raw[name] = _vector(y["Data"], f"{_where(source)}{var}.Y({i + 1}).Data ({name!r})")
        units[name] = _as_str(y.get("Unit", ""))
    meta = _metadata_field(s)
    meta.update({"format": "mat", "layout": "controldesk", "variable": var})
    if len(xs) > 1:
        meta["note"] = f"{len(xs)} X rasters in the file; the first one is used as time"
    return raw, units, ("X.Data", t, t_unit), meta


def _from_simulink(var: str, s: dict, source):
    t = _vector(s["time"], f"{_where(source)}{var}.time")
    raw = {}
    for i, sig in enumerate(_as_list(s["signals"])):
        if not isinstance(sig, dict) or "values" not in sig:
            raise PiezoValueError(f"{_where(source)}{var}.signals({i + 1}): expected a struct with field values, got {sig!r}")
        label = _as_str(sig.get("label", "")).strip()
        block = short_name(_as_str(sig.get("blockName", "")))
        name = label or block or f"signal{i + 1}"
        values = _numeric(sig["values"])
        if values is None:
            raise PiezoValueError(f"{_where(source)}{var}.signals({i + 1}).values: expected numeric data")
        if values.ndim == 2 and min(values.shape) > 1:
            for j in range(values.shape[1]):
                raw[_unique_name(f"{name}({j + 1})", raw)] = values[:, j]
        else:
            raw[_unique_name(name, raw)] = values.ravel()
    meta = {"format": "mat", "layout": "simulink-structure-with-time", "variable": var}
    implicit = ("time", t, "s") if t.size > 0 else None
    return raw, {}, implicit, meta


def _plain_columns(items) -> dict:
    raw = {}
    for name, v in items:
        a = _numeric(v)
        if a is None or a.size < 2:
            continue
        if a.ndim <= 1 or sum(s > 1 for s in a.shape) == 1:
            raw[name] = a.ravel()
        elif a.ndim == 2:
            for j in range(a.shape[1]):
                raw[f"{name}({j + 1})"] = a[:, j]
    return raw


def _is_controldesk(v) -> bool:
    return isinstance(v, dict) and "X" in v and "Y" in v


def _is_simulink(v) -> bool:
    return isinstance(v, dict) and "time" in v and "signals" in v


def _interpret_mat(variables: dict, source, variable):
    """Turn loaded MATLAB variables into raw columns (see the module docstring)."""
    where = _where(source)
    if variable is not None:
        if variable not in variables:
            raise PiezoValueError(
                f"{where}variable {variable!r}: expected one of the file's variables {sorted(variables)}, got no such variable"
            )
        chosen = {variable: variables[variable]}
    else:
        exports = [k for k, v in variables.items() if _is_controldesk(v) or _is_simulink(v)]
        if len(exports) > 1:
            raise PiezoValueError(
                f"{where}variable: expected one struct export or variable=, got several {exports}"
            )
        chosen = {exports[0]: variables[exports[0]]} if exports else variables
    if len(chosen) == 1:
        (name, value), = chosen.items()
        if _is_controldesk(value):
            return _from_controldesk(name, value, source)
        if _is_simulink(value):
            return _from_simulink(name, value, source)
    raw = _plain_columns(chosen.items())
    if not raw:
        raise PiezoValueError(
            f"{where}expected a ControlDesk or Simulink struct or numeric vectors, got none among the variables "
            f"{sorted(variables)}"
        )
    return raw, {}, None, {"format": "mat", "layout": "plain"}


def _load_mat5(p: Path) -> dict:
    try:
        d = scipy.io.loadmat(str(p), simplify_cells=True)
    except Exception as exc:  # scipy raises several types for a damaged file; re-raised with the file
        raise PiezoValueError(f"{p}: expected a MATLAB .mat file, could not read it: {exc}") from exc
    return {k: v for k, v in d.items() if not k.startswith("__")}


def _attr_str(node, name: str) -> str:
    v = node.attrs.get(name)
    if v is None:
        return ""
    if isinstance(v, bytes):
        return v.decode("ascii", errors="replace")
    if isinstance(v, np.ndarray) and v.dtype.kind == "S":
        return b"".join(v.ravel()).decode("ascii", errors="replace")
    return str(v)


def _mat73_squeeze(a: np.ndarray):
    a = np.squeeze(a)
    if a.ndim == 0:
        return a.item()
    return a


def _mat73_value(node, f):
    """A MATLAB v7.3 HDF5 node as loadmat(simplify_cells=True) would give it."""
    cls = _attr_str(node, "MATLAB_class")
    if isinstance(node, h5py.Group):
        if cls not in ("", "struct"):
            return None
        fields = [k for k in node.keys()]
        members = {k: node[k] for k in fields}
        is_array = fields and all(
            isinstance(m, h5py.Dataset) and h5py.check_ref_dtype(m.dtype) is not None
            and not _attr_str(m, "MATLAB_class") for m in members.values()
        )
        if is_array:
            refs = {k: np.asarray(m[()]).ravel() for k, m in members.items()}
            n = min(r.size for r in refs.values())
            elems = [{k: _mat73_value(f[refs[k][i]], f) for k in fields} for i in range(n)]
            return elems[0] if n == 1 else elems
        return {k: _mat73_value(m, f) for k, m in members.items()}
    if "MATLAB_empty" in node.attrs and int(np.asarray(node.attrs["MATLAB_empty"]).ravel()[0]):
        return "" if cls == "char" else np.zeros(0)
    data = node[()]
    if h5py.check_ref_dtype(node.dtype) is not None:
        return [_mat73_value(f[r], f) for r in np.asarray(data).T.ravel()]
    arr = np.asarray(data)
    if cls == "char":
        codes = np.atleast_2d(arr.T.astype("<u2"))  # MATLAB orientation: one row per string
        rows = [np.ascontiguousarray(r).tobytes().decode("utf-16-le", errors="replace") for r in codes]
        return rows[0] if len(rows) == 1 else rows
    if arr.dtype.names:
        return None  # complex or other compound data is not a signal
    if cls == "logical":
        return _mat73_squeeze(arr.T.astype(bool))
    if arr.dtype.kind in "iuf":
        return _mat73_squeeze(arr.T)
    return None


def _load_mat73(p: Path) -> dict:
    try:
        with h5py.File(p, "r") as f:
            return {k: _mat73_value(f[k], f) for k in f.keys() if k not in ("#refs#", "#subsystem#")}
    except (OSError, KeyError, ValueError) as exc:
        raise PiezoValueError(f"{p}: expected a MATLAB v7.3 .mat file, could not read it: {exc}") from exc


def _check_variable(variable) -> str:
    if not isinstance(variable, str) or not _MATLAB_NAME.match(variable):
        raise PiezoValueError(
            f"variable: expected a MATLAB variable name (a letter, then letters, digits or _, at most 63), got {variable!r}"
        )
    return variable


def _write_mat5(tmp: Path, trace: Trace, variable: str, meta: str) -> None:
    names, units, arrays = trace.flat_columns()
    columns = dict(zip(names, arrays))
    unit_of = dict(zip(names, units))
    y = np.empty((1, len(names)), dtype=[("Name", object), ("Data", object), ("Unit", object)])
    for i, name in enumerate(names):
        y[0, i] = (name, columns[name], unit_of[name])
    struct = {"X": {"Name": "time", "Data": trace.time, "Unit": "s"}, "Y": y, "Metadata": meta}
    scipy.io.savemat(str(tmp), {variable: struct}, format="5", oned_as="row", appendmat=False)


def _mat73_class(obj, cls: str) -> None:
    obj.attrs["MATLAB_class"] = np.bytes_(cls)


def _mat73_fields(group, names: list[str]) -> None:
    vlen = h5py.vlen_dtype(np.dtype("S1"))
    arr = np.empty(len(names), dtype=vlen)
    for i, n in enumerate(names):
        arr[i] = np.array([c.encode("ascii") for c in n], dtype="S1")
    group.attrs.create("MATLAB_fields", arr, dtype=vlen)
    _mat73_class(group, "struct")


def _mat73_char(parent, name: str, text: str):
    if not text:
        ds = parent.create_dataset(name, data=np.zeros(2, dtype=np.uint64))
        _mat73_class(ds, "char")
        ds.attrs["MATLAB_empty"] = np.uint8(1)
        return ds
    codes = np.frombuffer(text.encode("utf-16-le"), dtype="<u2").reshape(-1, 1)  # MATLAB 1 x L
    ds = parent.create_dataset(name, data=codes)
    _mat73_class(ds, "char")
    ds.attrs["MATLAB_int_decode"] = np.int32(2)
    return ds


def _mat73_row(parent, name: str, values: np.ndarray):
    ds = parent.create_dataset(name, data=values.reshape(-1, 1))  # MATLAB 1 x n row vector
    _mat73_class(ds, "double")
    return ds


def _write_mat73(tmp: Path, trace: Trace, variable: str, meta: str) -> None:
    names, units, arrays = trace.flat_columns()
    columns = dict(zip(names, arrays))
    unit_of = dict(zip(names, units))
    with h5py.File(tmp, "w", userblock_size=512) as f:
        refs = f.create_group("#refs#")
        empty = refs.create_dataset("a", data=np.zeros(2, dtype=np.uint64))
        _mat73_class(empty, "canonical empty")
        empty.attrs["MATLAB_empty"] = np.uint8(1)
        g = f.create_group(variable)
        _mat73_fields(g, ["X", "Y", "Metadata"])
        x = g.create_group("X")
        _mat73_fields(x, ["Name", "Data", "Unit"])
        _mat73_char(x, "Name", "time")
        _mat73_row(x, "Data", trace.time)
        _mat73_char(x, "Unit", "s")
        y = g.create_group("Y")
        _mat73_fields(y, ["Name", "Data", "Unit"])
        counter = iter(range(10**9))
        per_field = {"Name": [], "Data": [], "Unit": []}
        for name in names:
            per_field["Name"].append(_mat73_char(refs, f"r{next(counter)}", name).ref)
            per_field["Data"].append(_mat73_row(refs, f"r{next(counter)}", columns[name]).ref)
            per_field["Unit"].append(_mat73_char(refs, f"r{next(counter)}", unit_of[name]).ref)
        for fname, ref_list in per_field.items():
            arr = np.array(ref_list, dtype=h5py.ref_dtype).reshape(-1, 1)  # MATLAB 1 x N struct array
            y.create_dataset(fname, data=arr, dtype=h5py.ref_dtype)
        _mat73_char(g, "Metadata", meta)
    with open(tmp, "r+b") as fh:
        fh.write(_mat73_header())


def _mat73_header() -> bytes:
    """MATLAB's v7.3 userblock header: 116 text bytes, 8 subsystem-offset bytes, version 0x0200, 'IM'."""
    now = _dt.datetime.now()
    days = ("Mon", "Tue", "Wed", "Thu", "Fri", "Sat", "Sun")
    months = ("Jan", "Feb", "Mar", "Apr", "May", "Jun", "Jul", "Aug", "Sep", "Oct", "Nov", "Dec")
    stamp = f"{days[now.weekday()]} {months[now.month - 1]} {now.day:2d} {now:%H:%M:%S} {now.year}"
    text = f"MATLAB 7.3 MAT-file, Platform: GLNXA64, Created on: {stamp} HDF5 schema 1.00 ."
    return text.encode("ascii").ljust(116, b" ")[:116] + b"\x00" * 8 + b"\x00\x02IM"


def read(path, variable: str | None = None) -> RawFile:
    """Read a .mat file (v5 or v7.3) into a :class:`~piezohybrid.io.raw.RawFile` (layouts in the module docstring).

    Parameters
    ----------
    path : str or os.PathLike
        The .mat file.
    variable : str, optional
        The MATLAB variable to read (needed when the file holds several struct exports).
    """
    p = check_file(path)
    variables = _load_mat73(p) if h5py.is_hdf5(p) else _load_mat5(p)
    columns, units, implicit, meta = _interpret_mat(variables, p.name, variable)
    header = meta.pop(_OWN_KEY, None)
    raw = RawFile(p.name, columns, units, header if isinstance(header, dict) else {}, meta)
    if implicit is not None:
        raw.time_name, raw.time, raw.time_unit = implicit
    return raw


def _metadata_json(trace: Trace) -> str:
    head = trace.file_header()
    meta = head.pop("metadata", None)
    if meta is None:  # a result type: its metadata is its header entries
        meta = {}
    return json.dumps({**meta, _OWN_KEY: head}, ensure_ascii=True, allow_nan=False, sort_keys=True)


def write(path, trace: Trace, version: str = "5", *, variable: str = "trace") -> Path:
    """Write ``trace`` (any trace type) as a MATLAB .mat file in the ControlDesk layout, atomically.

    ``variable.X.Data`` is time [s], ``variable.Y(i).Name``/``.Data``/``.Unit`` the signals,
    ``variable.Metadata`` the metadata as JSON text. In MATLAB:
    ``S = load(path); plot(S.trace.X.Data, S.trace.Y(1).Data)``.

    Parameters
    ----------
    path : str or os.PathLike
        Destination (written atomically).
    trace : Trace
        The trace to write.
    version : {"5", "7.3"}
        MAT-file version: v5 (scipy) or v7.3 (HDF5 with MATLAB's 512-byte userblock).
    variable : str
        MATLAB variable name of the struct.
    """
    if not isinstance(trace, Trace):
        raise PiezoTypeError(f"trace: expected a Trace, got {type(trace).__name__}")
    version = require_choice("version", str(version), _MAT_VERSIONS)
    variable = _check_variable(variable)
    meta = _metadata_json(trace)
    with atomic_path(path) as tmp:
        if version == "5":
            _write_mat5(tmp, trace, variable, meta)
        else:
            _write_mat73(tmp, trace, variable, meta)
    return Path(path)
