"""Model files: a fitted NARX model (or a hybrid velocity estimator) as JSON + NPZ, no pickle.

``save_model(model, path)`` writes two files, each atomically (temporary file,
then rename): ``path.json`` and ``path.<tag>.npz`` (a ``.json`` or ``.npz`` ending
of ``path`` is dropped first), where ``<tag>`` is the start of the SHA-256 of the
JSON text, named in the JSON's ``"npz"`` key. The pair is replaced as a unit: the
new NPZ is written under its own name beside the old one, then the JSON is
replaced (the one rename that switches models), then the old NPZ is removed. An
interruption at any point leaves the old model or the new one loadable (at worst an
unreferenced NPZ beside it). ``load_model(path)`` reads them back into an
equivalent model whose predictions are bit-identical; a JSON without ``"npz"``
(files of earlier versions) pairs with ``path.npz``.

JSON (UTF-8, strict: no NaN or inf)::

    {
      "format": "piezohybrid-narx-model",
      "format_version": 1,
      "kind": "arx" | "semilinear" | "sugeno",
      "created_by": "piezohybrid <version>",
      "spec": NarxSpec.to_dict(),
      "dt": sampling interval [s] or null,
      "normalise": the model's normalise setting,
      "x_normaliser": {"method": ...}, "y_normaliser": {"method": ...},
      "estimator": the estimator's own to_dict() without its arrays,
      "training": training metadata (JSON-safe; non-finite numbers as null),
      "hybrid": null or {"n": N, "velocity_gain": K/Rs [output unit / (V_s unit s)], "dt": [s]},
      "npz": "<name>.<tag>.npz" (the array file beside the JSON; absent in older files: <name>.npz),
      "arrays": {name: {"shape": [...], "dtype": "float64", "sha256": hex digest}}
    }

NPZ (``numpy.savez``, read with ``allow_pickle=False``): float64 arrays named
in ``"arrays"``: ``x_scale``, ``x_offset``, ``y_scale``, ``y_offset``,
``kernel_params`` (the flat map of :func:`~piezohybrid.ident.kernel.map_eval`,
checked bit for bit on load) and the estimator's arrays, e.g.
``estimator.coef`` (ARX), ``estimator.params`` (semi-linear ANN),
``estimator.fis.centres`` (Sugeno). The SHA-256 of each array's bytes is in
the JSON, so a JSON and an NPZ from different saves are detected.

Errors: a missing file is a ``FileNotFoundError``; every other problem (wrong
format or version, missing key, damaged JSON, missing, extra-shaped or
mismatched arrays, unknown kind) is a :class:`ModelFileError` naming the file
and the problem.
"""
from __future__ import annotations

import hashlib
import io
import json
import math
import os
import re
import zipfile
from pathlib import Path

import numpy as np

import piezohybrid
from piezohybrid.errors import PiezoTypeError, PiezoValueError
from piezohybrid.ident.arx import ARX
from piezohybrid.ident.hybrid import HybridVelocity
from piezohybrid.ident.narx import KIND_CODES, NarxModel, SugenoEstimator, fitted_model
from piezohybrid.ident.regressors import NarxSpec, Normaliser
from piezohybrid.ident.semilinear import SemiLinearANN
from piezohybrid.io.atomic import atomic_write_bytes, atomic_write_text, resolve_output

__all__ = ["FORMAT", "FORMAT_VERSION", "ModelFileError", "save_model", "load_model", "model_files", "model_paths"]

FORMAT = "piezohybrid-narx-model"
FORMAT_VERSION = 1

_REQUIRED = ("format", "format_version", "kind", "spec", "dt", "normalise", "x_normaliser", "y_normaliser",
             "estimator", "training", "arrays")
#: Key paths (inside the estimator's to_dict) of the arrays moved to the NPZ, per kind.
_ESTIMATOR_ARRAYS = {
    "arx": (("coef",),),
    "semilinear": (("x_min",), ("x_gain",), ("params",), ("train_error",), ("val_error",)),
    "sugeno": (("fis", "centres"), ("fis", "sigmas"), ("fis", "consequents")),
}
_SUGENO_HISTORY = ("train_error", "check_error", "step_size")
_ESTIMATOR_CLASSES = {"arx": ARX, "semilinear": SemiLinearANN, "sugeno": SugenoEstimator}


#: Bounds a model file is checked against before anything is built from it.
MAX_MODEL_JSON_BYTES = 64 << 20
MAX_MODEL_NPZ_BYTES = 1 << 30
MAX_LAGS = 1000
MAX_ARRAY_ELEMENTS = 50_000_000


class ModelFileError(PiezoValueError):
    """A model file is damaged, of another format or version, or inconsistent with its NPZ."""


def model_paths(path) -> tuple[Path, Path]:
    """``(path.json, path.npz)`` for a model path (a ``.json``/``.npz`` ending is dropped)."""
    if isinstance(path, bytes) or not isinstance(path, (str, os.PathLike)):
        raise PiezoTypeError(f"path: expected a str or os.PathLike, got {path!r}")
    p = Path(os.fspath(path))
    if p.suffix.lower() == ".npz" and re.fullmatch(r".+\.[0-9a-f]{16}\.npz", p.name, flags=re.IGNORECASE):
        p = p.with_suffix("").with_suffix("")  # the content-addressed NPZ of a save: name.<tag>.npz
    elif p.suffix.lower() in (".json", ".npz"):
        p = p.with_suffix("")
    if p.name in ("", ".", ".."):
        raise PiezoValueError(f"path: expected a file path, got {str(path)!r}")
    return p.with_name(p.name + ".json"), p.with_name(p.name + ".npz")


_NPZ_NAME = re.compile(r"[^/\\\x00]{1,240}\.npz")


def _npz_of(jpath: Path, doc: dict) -> Path:
    """The NPZ a model JSON document names (beside the JSON file it is read from)."""
    real = Path(os.path.realpath(jpath))
    name = doc.get("npz")
    if name is None:  # files of earlier versions: path.npz
        return real.with_name(real.name[:-len(".json")] + ".npz") if real.name.endswith(".json") \
            else real.with_suffix(".npz")
    if not isinstance(name, str) or not _NPZ_NAME.fullmatch(name) or name in (".npz", "..npz"):
        raise ModelFileError(f"{jpath}: 'npz': expected the file name of the array file beside the JSON "
                             f"(no folder), got {name!r}")
    return real.with_name(name)


def model_files(path) -> tuple[Path, Path]:
    """``(json, npz)`` of the saved model at ``path``: the NPZ its JSON names (``path.npz`` for older files)."""
    jpath, legacy = model_paths(path)
    try:
        doc = json.loads(jpath.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError, RecursionError):
        return jpath, legacy
    if not isinstance(doc, dict):
        return jpath, legacy
    try:
        return jpath, _npz_of(jpath, doc)
    except ModelFileError:
        return jpath, legacy


# ---------------------------------------------------------------------------
# Saving
# ---------------------------------------------------------------------------
def _digest(a: np.ndarray) -> str:
    return hashlib.sha256(np.ascontiguousarray(a, dtype="<f8").tobytes()).hexdigest()


def _json_safe(value):
    """Copy of ``value`` with tuples as lists, numpy scalars as Python and non-finite floats as None."""
    if isinstance(value, dict):
        return {str(k): _json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_safe(v) for v in value]
    if isinstance(value, np.ndarray):
        return _json_safe(value.tolist())
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        v = float(value)
        return v if math.isfinite(v) else None
    if value is None or isinstance(value, str):
        return value
    raise PiezoTypeError(f"training metadata: expected JSON-safe values, got {type(value).__name__}")


def _pop_path(d: dict, path: tuple):
    node = d
    for key in path[:-1]:
        node = node[key]
    return node.pop(path[-1])


def _put_path(d: dict, path: tuple, value) -> None:
    node = d
    for key in path[:-1]:
        node = node[key]
    node[path[-1]] = value


def _split(model: NarxModel) -> tuple[dict, dict]:
    """The model's JSON document (without the manifest) and its arrays."""
    kind = model.kind_
    est = model.estimator_.to_dict()
    arrays = {}
    for path in _ESTIMATOR_ARRAYS[kind]:
        arrays["estimator." + ".".join(path)] = np.asarray(_pop_path(est, path), dtype=np.float64)
    if kind == "sugeno" and est.get("anfis_history") is not None:
        for key in _SUGENO_HISTORY:
            arrays[f"estimator.anfis_history.{key}"] = np.asarray(est["anfis_history"].pop(key), dtype=np.float64)
    xn, yn = model.x_normaliser_, model.y_normaliser_
    arrays.update({
        "x_scale": np.asarray(xn.scale_, dtype=np.float64), "x_offset": np.asarray(xn.offset_, dtype=np.float64),
        "y_scale": np.asarray(yn.scale_, dtype=np.float64), "y_offset": np.asarray(yn.offset_, dtype=np.float64),
        "kernel_params": np.asarray(model.estimator_.to_flat(), dtype=np.float64),
    })
    doc = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "kind": kind,
        "created_by": f"piezohybrid {piezohybrid.__version__}",
        "spec": model.spec.to_dict(),
        "dt": model.dt,
        "normalise": model.normalise,
        "x_normaliser": {"method": xn.method},
        "y_normaliser": {"method": yn.method},
        "estimator": _json_safe(est),
        "training": _json_safe(getattr(model, "training_", {})),
        "hybrid": None,
    }
    return doc, arrays


def save_model(model, path) -> tuple[Path, Path]:
    """Write a fitted model as ``path.json`` + ``path.<tag>.npz``, replaced as a unit.

    The NPZ is written first under its new name, the JSON (which names it) replaces the
    old JSON last, and the NPZ of the replaced model is removed after that. Both paths
    are checked (:func:`~piezohybrid.io.atomic.resolve_output`: no device, FIFO,
    read-only file or folder; symbolic links followed) before anything is written.

    Parameters
    ----------
    model : NarxModel or HybridVelocity
        Fitted model (a HybridVelocity saves its model plus N, the velocity
        gain [output unit / (V_s unit s)] and dt [s]).
    path : str or os.PathLike
        Base path; missing directories are created.

    Returns
    -------
    (Path, Path)
        The JSON and NPZ paths written.
    """
    hybrid = None
    if isinstance(model, HybridVelocity):
        hybrid = {"n": model.n, "velocity_gain": model.velocity_gain, "dt": model.dt}
        inner = model.model
    elif isinstance(model, NarxModel):
        inner = fitted_model(model)
    else:
        raise PiezoTypeError(f"model: expected a NarxModel or HybridVelocity, got {type(model).__name__}")
    jpath, npath = model_paths(path)
    doc, arrays = _split(inner)
    doc["hybrid"] = hybrid
    doc["arrays"] = {name: {"shape": list(a.shape), "dtype": "float64", "sha256": _digest(a)}
                     for name, a in arrays.items()}
    tag = hashlib.sha256(json.dumps(doc, indent=2, allow_nan=False).encode("utf-8")).hexdigest()[:16]
    jreal = resolve_output(jpath)
    npath = jreal.with_name(f"{npath.name[:-len('.npz')]}.{tag}.npz")
    resolve_output(npath)
    doc["npz"] = npath.name
    text = json.dumps(doc, indent=2, allow_nan=False) + "\n"
    old = _replaced_npz(jreal)
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    atomic_write_bytes(npath, buf.getvalue())
    atomic_write_text(jpath, text)  # the switch from the old model to the new one
    stale = {old} if old is not None else set()
    stem = re.escape(npath.name[:-len(".0123456789abcdef.npz")])
    stale |= {f for f in jreal.parent.iterdir() if re.fullmatch(stem + r"\.[0-9a-f]{16}\.npz", f.name)}
    for f in stale - {npath}:  # the replaced model's NPZ and those of saves interrupted before their JSON
        if f.is_file() and not f.is_symlink():
            try:
                f.unlink()
            except OSError:
                pass
    return jpath, npath


def _replaced_npz(jreal: Path) -> Path | None:
    """The NPZ of the model that a save at ``jreal`` replaces (None if there is none)."""
    if not jreal.is_file():
        return None
    try:
        doc = json.loads(jreal.read_text(encoding="utf-8"))
        if not isinstance(doc, dict) or doc.get("format") != FORMAT:
            return None
        return _npz_of(jreal, doc)
    except (OSError, UnicodeDecodeError, json.JSONDecodeError, RecursionError, ModelFileError):
        return None


# ---------------------------------------------------------------------------
# Loading
# ---------------------------------------------------------------------------
def _read_json(jpath: Path) -> dict:
    if not jpath.is_file():
        raise FileNotFoundError(f"{jpath}: model file not found (expected the JSON part of a saved model)")
    size = jpath.stat().st_size
    if size > MAX_MODEL_JSON_BYTES:
        raise ModelFileError(f"{jpath}: expected a model file of at most {MAX_MODEL_JSON_BYTES} bytes, got {size}")
    try:
        doc = json.loads(jpath.read_text(encoding="utf-8"))
    except UnicodeDecodeError as exc:
        raise ModelFileError(f"{jpath}: damaged model file: not UTF-8 text ({exc.reason})") from None
    except json.JSONDecodeError as exc:
        raise ModelFileError(f"{jpath}: damaged model file: invalid JSON at line {exc.lineno}, "
                             f"column {exc.colno} ({exc.msg})") from None
    except RecursionError:
        raise ModelFileError(f"{jpath}: damaged model file: JSON nested too deeply") from None
    if not isinstance(doc, dict):
        raise ModelFileError(f"{jpath}: expected a JSON object, got a {type(doc).__name__}")
    if doc.get("format") != FORMAT:
        raise ModelFileError(f"{jpath}: expected format {FORMAT!r}, got {doc.get('format')!r}")
    if doc.get("format_version") != FORMAT_VERSION:
        raise ModelFileError(f"{jpath}: expected format_version {FORMAT_VERSION} (this piezohybrid reads only "
                             f"that), got {doc.get('format_version')!r}")
    missing = [k for k in _REQUIRED if k not in doc]
    if missing:
        raise ModelFileError(f"{jpath}: missing key(s) {missing}")
    if doc["kind"] not in KIND_CODES:
        raise ModelFileError(f"{jpath}: unknown model kind {doc['kind']!r}, expected one of {sorted(KIND_CODES)}")
    if not isinstance(doc["arrays"], dict):
        raise ModelFileError(f"{jpath}: 'arrays': expected an object name -> {{shape, dtype, sha256}}")
    _check_bounds(jpath, doc)
    return doc


def _check_bounds(jpath: Path, doc: dict) -> None:
    """Lags and array sizes within bounds, before a feature list or an array is built from them."""
    spec = doc["spec"]
    if not isinstance(spec, dict):
        raise ModelFileError(f"{jpath}: 'spec': expected an object, got {type(spec).__name__}")
    for key in ("input_lags", "output_lags", "delay"):
        v = spec.get(key)
        if isinstance(v, bool) or not isinstance(v, int) or not 0 <= v <= MAX_LAGS:
            raise ModelFileError(f"{jpath}: 'spec'.{key}: expected an integer in [0, {MAX_LAGS}], got {v!r}")
    total = 0
    for name, info in doc["arrays"].items():
        shape = info.get("shape") if isinstance(info, dict) else None
        if not isinstance(shape, list) or len(shape) > 8 or not all(
                isinstance(n, int) and not isinstance(n, bool) and 0 <= n <= MAX_ARRAY_ELEMENTS for n in shape):
            raise ModelFileError(f"{jpath}: 'arrays'[{name!r}]: expected a shape of at most 8 sizes in "
                                 f"[0, {MAX_ARRAY_ELEMENTS}], got {shape!r}")
        total += math.prod(shape)
    if total > MAX_ARRAY_ELEMENTS:
        raise ModelFileError(f"{jpath}: 'arrays': expected at most {MAX_ARRAY_ELEMENTS} numbers in all, got {total}")


def _read_arrays(npath: Path, manifest: dict) -> dict:
    if not npath.is_file():
        raise FileNotFoundError(f"{npath}: model array file not found (expected the NPZ part of a saved model)")
    size = npath.stat().st_size
    if size > MAX_MODEL_NPZ_BYTES:
        raise ModelFileError(f"{npath}: expected an array file of at most {MAX_MODEL_NPZ_BYTES} bytes, got {size}")
    try:
        with zipfile.ZipFile(npath) as zf:
            unpacked = sum(info.file_size for info in zf.infolist())
    except (zipfile.BadZipFile, OSError, ValueError, EOFError) as exc:
        raise ModelFileError(f"{npath}: damaged array file: {exc}") from None
    limit = 8 * MAX_ARRAY_ELEMENTS + (1 << 20)
    if unpacked > limit:
        raise ModelFileError(f"{npath}: expected arrays of at most {limit} bytes unpacked, got {unpacked}")
    try:
        with np.load(npath, allow_pickle=False) as z:
            stored = {name: z[name] for name in z.files}
    except (zipfile.BadZipFile, OSError, ValueError, EOFError) as exc:
        raise ModelFileError(f"{npath}: damaged array file: {exc}") from None
    out = {}
    for name, info in manifest.items():
        if name not in stored:
            raise ModelFileError(f"{npath}: missing array {name!r} (listed in the JSON file)")
        a = stored[name]
        try:
            shape = tuple(int(s) for s in info["shape"])
            digest = str(info["sha256"])
        except (KeyError, TypeError, ValueError):
            raise ModelFileError(f"{npath.with_suffix('.json')}: 'arrays'[{name!r}]: expected shape and sha256")
        if a.dtype != np.float64 or a.shape != shape:
            raise ModelFileError(f"{npath}: array {name!r}: expected float64 of shape {shape}, "
                                 f"got {a.dtype} of shape {a.shape}")
        if _digest(a) != digest:
            raise ModelFileError(f"{npath}: array {name!r} does not match the JSON file (SHA-256 differs): "
                                 f"the two files are from different saves or one is damaged")
        out[name] = a
    return out


def _rebuild_estimator(kind: str, est_doc: dict, arrays: dict):
    est = json.loads(json.dumps(est_doc))  # deep copy
    for path in _ESTIMATOR_ARRAYS[kind]:
        _put_path(est, path, arrays["estimator." + ".".join(path)].tolist())
    if kind == "sugeno" and est.get("anfis_history") is not None:
        for key in _SUGENO_HISTORY:
            est["anfis_history"][key] = arrays[f"estimator.anfis_history.{key}"].tolist()
    if kind == "arx" and est.get("train_rmse") is None:
        est.pop("train_rmse", None)
    return _ESTIMATOR_CLASSES[kind].from_dict(est)


def _check_training_ranges(jpath: Path, model: NarxModel) -> None:
    """The regressors' training ranges in "training" (identify writes them) must fit the spec; files saved
    before they were recorded have none (``validate`` then says it cannot check extrapolation)."""
    from .validation import RANGES_KEY, _check_ranges
    ranges = model.training_.get(RANGES_KEY)
    if ranges is None:
        return
    try:
        _check_ranges(ranges, model.spec.feature_names())
    except (PiezoValueError, TypeError, ValueError) as exc:
        raise ModelFileError(f"{jpath}: 'training'.{RANGES_KEY}: {str(exc).split(': ', 1)[-1]}") from None


def load_model(path):
    """Read a model written by :func:`save_model`.

    Parameters
    ----------
    path : str or os.PathLike
        Base path (``.json``/``.npz`` ending optional).

    Returns
    -------
    NarxModel or HybridVelocity
        An equivalent fitted model (bit-identical predictions).
    """
    jpath, _ = model_paths(path)
    doc = _read_json(jpath)
    npath = _npz_of(jpath, doc)
    kind = doc["kind"]
    expected = {"x_scale", "x_offset", "y_scale", "y_offset", "kernel_params"}
    expected |= {"estimator." + ".".join(p) for p in _ESTIMATOR_ARRAYS[kind]}
    missing = sorted(expected - set(doc["arrays"]))
    if missing:
        raise ModelFileError(f"{jpath}: 'arrays': missing entries {missing} for a {kind!r} model")
    arrays = _read_arrays(npath, doc["arrays"])
    try:
        spec = NarxSpec.from_dict(doc["spec"])
        xn = Normaliser.from_dict({"method": doc["x_normaliser"]["method"], "scale": arrays["x_scale"].tolist(),
                                   "offset": arrays["x_offset"].tolist()})
        yn = Normaliser.from_dict({"method": doc["y_normaliser"]["method"], "scale": arrays["y_scale"].tolist(),
                                   "offset": arrays["y_offset"].tolist()})
        est = _rebuild_estimator(kind, doc["estimator"], arrays)
        model = NarxModel.from_fitted(spec, est, xn, yn, doc["dt"], doc["normalise"], doc["training"] or {})
    except ModelFileError:
        raise
    except (PiezoValueError, PiezoTypeError, KeyError, TypeError, ValueError) as exc:
        what = f"missing key {exc.args[0]!r}" if isinstance(exc, KeyError) else str(exc)
        raise ModelFileError(f"{jpath}: invalid {kind!r} model description: {what}") from None
    _check_training_ranges(jpath, model)
    flat = model.estimator_.to_flat()
    if flat.shape != arrays["kernel_params"].shape or not np.array_equal(flat, arrays["kernel_params"]):
        raise ModelFileError(f"{npath}: array 'kernel_params' disagrees with the parameters rebuilt from the files")
    hyb = doc.get("hybrid")
    if hyb is None:
        return model
    try:
        return HybridVelocity(model, hyb["n"], hyb["velocity_gain"], hyb["dt"])
    except (KeyError, TypeError):
        raise ModelFileError(f"{jpath}: 'hybrid': expected n, velocity_gain and dt, got {hyb!r}") from None
    except PiezoValueError as exc:
        raise ModelFileError(f"{jpath}: 'hybrid': {exc}") from None
