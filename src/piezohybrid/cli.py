"""Command line: ``piezohybrid experiments | reproduce | report | simulate | presets | identify | predict | validate | bench``."""
from __future__ import annotations

import argparse
import errno
import json
import math
import os
import re
import signal
import sys
from pathlib import Path
from typing import Sequence

from .errors import PiezoTypeError, PiezoValueError


def _parse_set(items: Sequence[str] | None) -> dict[str, object]:
    """``--set section.field=value`` options into an overrides dict (numbers or 'number unit' strings)."""
    out: dict[str, object] = {}
    for item in items or []:
        if "=" not in item:
            raise PiezoValueError(f"--set: expected section.field=value, got {item!r}")
        key, value = item.split("=", 1)
        try:
            out[key.strip()] = json.loads(value)
        except json.JSONDecodeError:
            out[key.strip()] = value.strip()
    return out


def cmd_experiments(args) -> int:
    from .experiments import REGISTRY, ids
    for eid in ids():
        print(f"{eid:28s} {REGISTRY[eid].title}")
    return 0


def cmd_reproduce(args) -> int:
    from .experiments import ExperimentResult, get, ids
    from .experiments.base import default_jobs, run_many, task_count
    from .report.html import provenance, write_report
    from .report.progress import Progress
    chosen = args.only or ids()
    for eid in chosen:
        get(eid)  # validate every id before running anything
    if args.out:
        _check_report_dir(args.out)
    jobs = default_jobs() if args.jobs is None else args.jobs
    if jobs < 1:
        raise PiezoValueError(f"--jobs: expected an integer >= 1, got {jobs}")
    with Progress(task_count(chosen, args.quick), "reproduce", "quiet" if args.quiet else "auto") as bar:
        bar.start(chosen[0] if len(chosen) == 1 or jobs == 1 else f"{min(jobs, len(chosen))} jobs")
        entries = run_many(chosen, quick=args.quick, seed=args.seed, figures=bool(args.out) and not args.no_figures,
                           jobs=jobs, progress=lambda eid, e: bar.step(f"{eid} ({e['wall_time_s']:.1f} s)"),
                           cost=_earlier_wall_times(args.out),
                           part_progress=lambda eid, key, wall: bar.step(f"{eid}, part {key} ({wall:.1f} s)"))
    if args.json:
        print(json.dumps({"experiments": [_public(e) for e in entries]}, indent=2))
    else:
        for e in entries:
            _print_result(ExperimentResult(e["id"], e["title"], e["metrics"], e["published"]))
    if args.out:
        from .io.atomic import atomic_directory
        with atomic_directory(args.out) as tmp:  # the whole set is swapped in at the end
            path = write_report(entries, tmp, figures=not args.no_figures,
                                provenance_info=provenance(entries, jobs=jobs))
        print(f"report written to {Path(args.out) / path.name}", file=sys.stderr if args.json else sys.stdout)
    return 0


#: What ``reproduce --out`` writes: a folder holding anything else is not replaced.
_REPORT_FILES = ("results.json", "report.html")
_REPORT_SUFFIXES = (".png", ".svg")


def _check_report_dir(out) -> None:
    """``reproduce --out DIR``: refused before the run if DIR is a file, is read-only or holds other files."""
    from .io.atomic import OutputError, check_outputs
    d = Path(out)
    if os.path.lexists(d) and not d.is_dir():
        raise OutputError(f"--out: {str(d)!r} is an existing file where a folder is expected; "
                          "remove it or choose another path")
    check_outputs([("--out", d / "results.json")])
    if d.is_dir():
        foreign = sorted(f.name for f in d.iterdir() if f.name not in _REPORT_FILES and f.suffix not in _REPORT_SUFFIXES)
        if foreign:
            raise OutputError(f"--out: the folder {str(d)!r} holds files reproduce did not write "
                              f"({', '.join(foreign[:3])}{', ...' if len(foreign) > 3 else ''}), and the whole "
                              "folder is replaced: choose a new or empty folder")


def _earlier_wall_times(out) -> dict:
    """Wall times [s] of a results.json an earlier run left in --out (none if there is none or it is unreadable)."""
    try:
        data = json.loads((Path(out) / "results.json").read_text(encoding="utf-8"))
        return {k: float(v) for k, v in data["provenance"]["wall_time_s"].items() if v is not None}
    except (TypeError, OSError, ValueError, KeyError, AttributeError):
        return {}


def _public(entry: dict) -> dict:
    """A run entry as --json prints it: everything but the figures' bytes."""
    return {k: v for k, v in entry.items() if k != "figures"}


def cmd_report(args) -> int:
    from .report.html import render_saved
    path = render_saved(Path(args.results), Path(args.out) if args.out else None)
    print(f"report written to {path}")
    return 0


def _print_result(res) -> None:
    print(f"\n== {res.id}: {res.title}")
    print(f"   {'metric':34s} {'twin':>12s} {'thesis':>12s}")
    for name, value in res.metrics.items():
        print(f"   {name:34s} {_cell(value)} {_cell(res.published.get(name))}")


def _cell(value) -> str:
    """A metric for the text table: a number, or '-' where there is none (a rail never reached is None)."""
    return f"{value:12.4g}" if isinstance(value, (int, float)) else f"{'-':>12s}"


def cmd_presets(args) -> int:
    from .presets import list_presets, load_preset
    if not args.show:
        for name in list_presets():
            p = load_preset(name)
            print(f"{name:20s} {p.kind:6s} {p.description[:90]}")
        return 0
    p = load_preset(args.show)
    for section, fields in p.values.items():
        print(f"[{section}]")
        for name, value in fields.items():
            print(f"  {name:34s} = {value!r:>24}   ({p.sources[section][name][:80]})")
    return 0


_DRIVES = ("voltage", "dca", "capacitor_insertion", "charge_amp", "comstock", "lpf", "reset", "leaky", "fused",
           "sensorless")
_SIGNALS = ("sine", "triangle", "step", "chirp")


def cmd_simulate(args) -> int:
    import numpy as np

    from . import drive as drives
    from . import signals as sg
    from .engine.runner import simulate
    from .plant.twin import Twin
    _check_trace_out("--out", args.out)
    amp = _quantity("--amplitude", args.amplitude)
    offset = _quantity("--offset", args.offset)
    for flag, value in (("--duration", args.duration), ("--freq", args.freq), ("--ts", args.ts)):
        if value is not None and not (math.isfinite(value) and value > 0):
            raise PiezoValueError(f"{flag}: expected a finite number > 0, got {value!r}")
    twin = Twin(args.preset, _parse_set(args.set))
    if args.ts is not None:
        ts = args.ts
    else:
        ts = SENSORLESS_TS if args.drive == "sensorless" else twin.sample_time
    _check_run_memory(args.duration, ts)
    ref = _signal(sg, args.signal, args.duration, ts, args.freq, amp, offset)
    drive = {"voltage": lambda: drives.VoltageDrive(), "dca": lambda: drives.DCA(),
             "capacitor_insertion": lambda: drives.CapacitorInsertion(args.c_series),
             "charge_amp": lambda: drives.ChargeAmplifier(args.c_sense),
             "comstock": lambda: drives.Comstock(args.c_sense),
             "lpf": lambda: drives.LowPassBiasDCA(args.cutoff),
             "leaky": lambda: drives.LeakyDCA(args.eps),
             "reset": lambda: drives.ResetDCA(float(drives.DCA().reference_from_displacement(
                 twin, np.array([offset]), ts)[0])),
             "fused": lambda: _fused_drive(args, twin, ts),
             "sensorless": lambda: _sensorless(args, twin)}[args.drive]()
    res = simulate(twin, drive, ref, reference_kind="displacement", ts=ts, seed=args.seed)
    x = res["x_sensor"]
    print(f"{args.drive} on {twin.preset.name}: {res.n_samples} samples at {ts:g} s; "
          f"displacement range {np.ptp(x) * 1e6:.4g} um; events: "
          f"{', '.join(e.message for e in res.events) or 'none'}")
    if args.out:
        print(f"written {res.write(args.out)}")
    return 0


def _fused_drive(args, twin, ts):
    """The model-based drift correction (ch5 eqs 12-13) with the charge model of ``--model`` and ``--wa``.

    ``--wa auto``: w_a from eqs 29-31 with the error statistics measured on the twin under a 10 Hz
    triangle (ch5 section 4.3, ``experiments.ch5.error_statistics``).
    """
    from .analysis.fusion import optimal_fusion_weight
    from .drive import FusedDCA
    from .ident.modelfile import load_model
    if not args.model:
        raise PiezoValueError("--model: expected a charge model file (piezo voltage [V] in, charge [C] out; "
                              "fit one with 'identify'), got none")
    model = load_model(args.model)
    FusedDCA(model, 1.0).params(twin, ts)  # a model at another dt or of other signals is refused here
    if args.wa == "auto":
        from .experiments.ch5 import error_statistics
        w_a, _ = optimal_fusion_weight(**error_statistics(twin, model, ts, args.seed or 0))
        print(f"w_a = {w_a:.6g} from eqs 29-31 with the twin's error statistics")
    else:
        try:
            w_a = float(args.wa)
        except ValueError:
            raise PiezoValueError(f"--wa: expected 'auto' or a weight in [0, 1], got {args.wa!r}") from None
    return FusedDCA(model, w_a)


#: default loop period of ``--drive sensorless`` [s] (the ch6 experiments' 10 us; the ANN runs at its own dt)
SENSORLESS_TS = 1e-5


def _sensorless(args, twin):
    """``--drive sensorless``: the ch6 drive with ``--estimator``, ``--model`` (default the ch6 model file), ``--kc``."""
    from .drive import SensorlessDrive
    from .experiments import ch6
    from .ident.modelfile import load_model
    model = None
    if args.estimator != "gdcde":
        model = load_model(args.model) if args.model else ch6.trained_ann()
    if args.kc is None:
        kc = ch6.ANN_KC_FRACTION * twin.volts_per_metre if args.estimator == "ann" else ch6.KC
    else:
        kc = args.kc * 1e6
    return SensorlessDrive(args.estimator, model=model, kc=kc, k=args.k)


#: Float64 columns a run holds per sample besides the recorded signals (reference, native reference,
#: time and the copies made while the result is assembled), and the copies of the record itself.
_RUN_EXTRA_COLUMNS = 8
_RUN_RECORD_COPIES = 1
#: Share of the available memory a run may use.
_RUN_MEMORY_SHARE = 0.5
#: Mechanical modes allowed for in the estimate (the presets have at most 3).
_RUN_MODES = 4


def _available_memory() -> int | None:
    """Memory the machine can give this process now [bytes] (MemAvailable), None where unknown."""
    try:
        with open("/proc/meminfo", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (AttributeError, OSError, ValueError):
        return None


def run_memory_estimate(duration: float, ts: float, n_modes: int = _RUN_MODES) -> int:
    """Bytes a ``simulate`` run of ``duration`` [s] at period ``ts`` [s] needs (record, reference, result)."""
    from .plant import electronics as el
    n = int(math.ceil(duration / ts)) + int(round(0.05 / ts)) + 1  # the run plus the 50 ms start ramp
    cols = (el.N_REC_BASE + n_modes) * _RUN_RECORD_COPIES + _RUN_EXTRA_COLUMNS
    return 8 * n * cols


def _check_run_memory(duration: float, ts: float, n_modes: int = _RUN_MODES) -> None:
    """Refuse a run whose record would not fit in memory, before allocating it."""
    need = run_memory_estimate(duration, ts, n_modes)
    have = _available_memory()
    if have is not None and need > _RUN_MEMORY_SHARE * have:
        raise PiezoValueError(
            f"--duration: a run of {duration:g} s at ts = {ts:g} s needs about {need / 2**30:.3g} GiB, more than "
            f"{_RUN_MEMORY_SHARE:.0%} of the {have / 2**30:.3g} GiB available; give a shorter --duration or a longer "
            f"--ts (at most {_RUN_MEMORY_SHARE * have / need * duration:.3g} s at this ts)")


#: Trace file extensions the commands write (the format follows the extension).
_TRACE_OUT = (".csv", ".mat", ".h5", ".hdf5")


def _check_trace_out(flag: str, path, inputs=()) -> None:
    """An output trace path: a known extension, writable, none of the inputs (checked before any work)."""
    from .io.atomic import OutputError, check_outputs
    if path is None:
        return
    suffix = Path(path).suffix.lower()
    if suffix not in _TRACE_OUT:
        raise OutputError(f"{flag}: expected a file ending in one of {', '.join(_TRACE_OUT)} (the format follows "
                          f"the extension), got {str(path)!r}")
    check_outputs([(flag, path)], inputs)


_QUANTITY = re.compile(r"\s*([+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?)\s*(\S*)\s*")


def _quantity(flag: str, text: str) -> float:
    """A length option, strictly: a number, an optional space, a length unit and nothing after [m]."""
    from .io.units import UNITS, scale
    m = _QUANTITY.fullmatch(text)
    if m is None:
        raise PiezoValueError(f"{flag}: expected a number and a length unit such as '5um' or '5 um', got {text!r}")
    value, unit = m.groups()
    if not unit:
        raise PiezoValueError(f"{flag}: expected a length with its unit such as '5um', got {text!r}")
    if unit not in UNITS or UNITS[unit][1] != "m":
        raise PiezoValueError(f"{flag}: expected a length unit (m, mm, um, nm, ...) after the number, "
                              f"got {unit!r} in {text!r}")
    out = float(value) * scale(unit)
    if not math.isfinite(out):
        raise PiezoValueError(f"{flag}: expected a finite length, got {text!r}")
    return out


def _signal(sg, kind, duration, ts, freq, amp, offset):
    """The reference, starting at its lowest point with zero slope (the twin starts at rest).

    If that point is not 0 (beyond rounding: 1e-9 of the signal's scale), a 50 ms
    raised-cosine ramp from 0 is put in front, so the run does not begin with a
    step the drive cannot follow.
    """
    import numpy as np
    if kind == "sine":
        ref = sg.sine(duration, ts, freq, amp, offset=offset, phase=-np.pi / 2)
    elif kind == "triangle":
        ref = sg.triangle(duration, ts, freq, amp, offset=offset, phase=-np.pi / 2)
    elif kind == "step":
        ref = sg.step(duration, ts, amp, t_step=min(0.01, duration / 2), offset=offset)
    else:
        ref = sg.chirp(duration, ts, 1.0, freq, amp, offset=offset)
    if abs(ref[0]) > 1e-9 * max(abs(amp), abs(offset)):
        n = max(int(round(0.05 / ts)), 2)
        ramp = ref[0] * 0.5 * (1.0 - np.cos(np.pi * np.arange(n) / n))
        ref = np.concatenate([ramp, ref])
    return ref


def cmd_bench(args) -> int:
    from .bench import run_bench
    report = run_bench(quick=args.quick, progress="quiet" if args.quiet else "auto")  # progress on stderr
    if args.json:
        print(json.dumps(report, indent=2))
    else:
        for name, value in report["results"].items():
            print(f"{name:48s} {value:14.4g}")
        for name, ok in report["targets"].items():
            print(f"target {name:41s} {'not measurable' if ok is None else ('met' if ok else 'MISSED')}")
    return 0


def _rcond_arg(text):
    """--rcond: None, 'auto' or a number (range checked by IdentifyOptions)."""
    if text is None or text == "auto":
        return text
    try:
        return float(text)
    except ValueError:
        raise PiezoValueError(f"--rcond: expected 'auto' or a number in (0, 1), got {text!r}") from None


def _json_out(doc) -> None:
    """--json: one JSON document on stdout (non-finite numbers as null, so any JSON reader takes it)."""
    from .ident.modelfile import _json_safe
    print(json.dumps(_json_safe(doc), indent=2, allow_nan=False))


def _metric_lines(met: dict, unit: str, stream) -> None:
    for mode in ("one_step", "free_run"):
        m = met[mode]
        div = f"  (diverged at sample {m['diverged_at']})" if m.get("diverged_at") is not None else ""
        print(f"  {mode:9s} MAE {m['mae']:.6g} {unit}  RMSE {m['rmse']:.6g} {unit}  NRMSE {m['nrmse']:.4g}  "
              f"max {m['max_error']:.6g} {unit}{div}", file=stream)


#: What identify falls back to when the order estimate cannot run (IdentifyOptions' defaults, ch4.2 eq 17).
_FALLBACK_STRUCTURE = {"model": "anfis", "input_lags": 2, "output_lags": 3, "delay": 1}


def _structure_options(args, u, y) -> dict:
    """identify's model, lags and delay: the given options, the rest from the data (said on stderr)."""
    from .ident.workflow import default_structure
    given = {"model": args.model, "input_lags": args.input_lags, "output_lags": args.output_lags,
             "delay": args.delay}
    if args.auto or all(v is not None for v in given.values()):
        return {k: (_FALLBACK_STRUCTURE[k] if v is None else v) for k, v in given.items()}
    try:
        chosen, reason = default_structure(u, y, args.holdout, **given)
    except PiezoValueError as exc:
        chosen = {k: (_FALLBACK_STRUCTURE[k] if v is None else v) for k, v in given.items()}
        reason = (f"structure: the order estimate could not run ({exc}); the defaults: model {chosen['model']}, "
                  f"input lags {chosen['input_lags']}, output lags {chosen['output_lags']}, delay {chosen['delay']}")
    print(f"piezohybrid: {reason} (--model, --input-lags, --output-lags and --delay set them)", file=sys.stderr,
          flush=True)
    return chosen


def _identify_options(args, structure: dict):
    """IdentifyOptions of identify's options with the structure (model, lags, delay) given."""
    from .ident.workflow import IdentifyOptions
    return IdentifyOptions(model=structure["model"], input_lags=structure["input_lags"],
                           output_lags=structure["output_lags"], delay=structure["delay"], extrema=args.extrema,
                           threshold=args.threshold, holdout=args.holdout, radius=args.radius, accept=args.accept,
                           reject=args.reject, epochs=args.epochs, hidden=args.hidden, seed=args.seed,
                           rcond=_rcond_arg(args.rcond), refine=args.refine, operator=args.operator,
                           operator_size=args.operator_size, early_stop=args.early_stop, max_epochs=args.max_epochs)


def cmd_identify(args) -> int:
    from .ident.fitprogress import fit_progress
    from .ident.modelfile import save_model
    from .ident.workflow import fit_length, identify_trace
    from .io.traces import read_trace
    if args.out:
        _check_model_out(args.out, [("--data", args.data)])
    from .report.progress import Progress
    text = sys.stderr if args.json else sys.stdout  # the human-readable lines; stdout holds only JSON with --json
    mode = "quiet" if args.quiet else "auto"  # a bar on a terminal, a line per step otherwise (stderr)
    if args.rcond is not None and args.model is None:
        args.model = _FALLBACK_STRUCTURE["model"]  # a consequent cutoff is for the fuzzy maps only
    _identify_options(args, {k: (_FALLBACK_STRUCTURE[k] if getattr(args, k) is None else getattr(args, k))
                             for k in _FALLBACK_STRUCTURE}).validate()  # every option checked before any work
    with Progress(3, "identify", mode) as bar:  # closed (a bar removed from the terminal) on any error too
        bar.start(f"reading {args.data}")
        tr = _read_io_trace(read_trace, args.data, [args.input, args.output], args)
        bar.step(f"read {tr.n_samples} samples")
        from .ident.health import clean, fit_health, screen, training_ranges
        cols = {args.input: tr[args.input], args.output: tr[args.output]}
        warnings = []
        rep = screen(cols)
        if args.clean:
            cols, rep = clean(cols, rep)
            for line in rep.lines():
                kept = "kept (cannot be repaired)" if "saturated" in line else "interpolated"
                print(f"piezohybrid: cleaned: {line}: {kept}", file=sys.stderr)
            warnings += [f"data screen: {x}" for x in rep.lines() if "saturated" in x]
        else:
            warnings += [f"data screen: {x} (--clean interpolates outliers and non-finite samples)"
                         for x in rep.lines()]
        bar.start("choosing the structure")
        structure = _structure_options(args, cols[args.input], cols[args.output])
        bar.step(f"structure {structure['model']} u{structure['input_lags']} y{structure['output_lags']} "
                 f"d{structure['delay']}")
        opts = _identify_options(args, structure)
        opts.validate()
        bar.start(f"fitting {opts.model}" + (" and refining" if args.refine else ""))
        found = None
        # the search reports each candidate itself; its fits' epochs would drown that
        with fit_progress("quiet" if args.auto else mode):
            if args.auto:
                found = _auto_search(args, opts, cols[args.input], cols[args.output], tr, text)
                model, met, opts = found.model, found.test, found.options
            else:
                model, met = identify_trace(cols[args.input], cols[args.output], tr.dt, opts)
        bar.step(f"fitted {opts.model}" + (", refined" if opts.refine else "") + ", validated")
    model.set_signals(args.input, tr.unit(args.input), args.output, tr.unit(args.output))
    model.training_["source"] = str(args.data)
    unit = tr.unit(args.output) or "output units"
    cut = model.training_.get("rcond")
    cut_text = f", consequent cutoff {cut:g}" if cut is not None else ""
    ref = model.training_.get("refined")
    if ref is not None:
        cut_text += (f", refined for free run: training RMSE {ref['free_run_rmse_before']:.4g} -> "
                     f"{ref['free_run_rmse_after']:.4g}")
    print(f"{opts.model} NARX fitted on {args.data} ({tr.n_samples} samples at dt = {tr.dt:g} s{cut_text}); "
          f"held-out last {args.holdout:.0%}:", file=text)
    _metric_lines(met, unit, text)
    n_fit = fit_length(tr.n_samples, opts.holdout)
    health = fit_health(model, cols[args.input], cols[args.output], n_fit, met)
    model.training_["ranges"] = training_ranges(cols[args.input][:n_fit], cols[args.output][:n_fit])
    warnings += health.problems
    model.training_["health"] = {"problems": warnings, **health.details}
    paths, csv_path = (), None
    if args.out:
        paths = save_model(model, args.out)
        print("model written to " + " and ".join(str(p) for p in paths), file=text)
        if found is not None:
            from .ident.search import write_table
            csv_path = write_table(found.table, paths[0].with_name(paths[0].name[:-len(".json")] + ".search.csv"))
            print(f"search table written to {csv_path}", file=text)
    if args.json:
        spec = model.spec
        _json_out({"data": str(args.data), "n_samples": tr.n_samples, "dt": tr.dt, "model": opts.model,
                   "structure": {"input_lags": spec.input_lags, "output_lags": spec.output_lags, "delay": spec.delay,
                                 "extrema": opts.extrema, "features": spec.feature_names()},
                   "chosen_by": "search" if found is not None else (
                       "given" if None not in (args.model, args.input_lags, args.output_lags, args.delay)
                       else "order estimate"),
                   "holdout": args.holdout, "held_out": met, "unit": tr.unit(args.output) or None,
                   "model_files": [str(p) for p in paths], "search_table": None if csv_path is None else str(csv_path),
                   "warnings": warnings})
    return _report_health(warnings, args.allow_poor, "the model is written, so it can be inspected")


def _budget_arg(text: str) -> tuple[float | None, int | None]:
    """--budget: '120s' (seconds) or '40' (candidates) -> (budget_s, max_candidates)."""
    t = text.strip().lower()
    try:
        if t.endswith("s"):
            value = float(t[:-1])
            if value > 0 and value < float("inf"):
                return value, None
        else:
            value = int(t)
            if value >= 1:
                return None, value
    except ValueError:
        pass
    raise PiezoValueError(f"--budget: expected seconds such as '120s' or a number of candidates such as '40', "
                          f"got {text!r}")


def _auto_search(args, opts, u, y, tr, text=sys.stdout):
    """identify --auto: the structure search of ident.search on the fit part; the test part is the holdout."""
    from .ident.search import search, table_lines
    budget_s, max_candidates = _budget_arg(args.budget)
    print(f"searching the structure on the first {1 - opts.holdout:.0%} of {args.data} (budget "
          f"{args.budget}; scored by free-run error on the last 30 % of that part)", file=text, flush=True)
    found = search(u, y, dt=tr.dt, budget_s=budget_s, max_candidates=max_candidates, test=opts.holdout,
                   base=opts, seed=opts.seed, log=lambda line: print(f"piezohybrid: search: {line}", file=sys.stderr,
                                                                     flush=True))
    if found.test is None:
        raise PiezoValueError("--data: expected finite samples in the held-out test part "
                              "(--clean interpolates non-finite samples)")
    for line in table_lines(found.table, tr.unit(args.output) or ""):
        print("  " + line, file=text)
    print(f"chosen structure: {found.model.training_['search']['chosen']}", file=text)
    return found


def _print_info(model, path) -> None:
    """predict --info: a saved model's structure, signals and its search table."""
    from .ident.search import table_lines
    inner = getattr(model, "model", model)
    spec = inner.spec
    ext = "both" if spec.use_y_ext else ("u" if spec.use_u_ext else "none")
    sig = inner.signals
    print(f"{inner.kind_} NARX model {path}: input lags {spec.input_lags}, output lags {spec.output_lags}, "
          f"delay {spec.delay}, extrema {ext}, dt " + (f"{inner.dt:g} s" if inner.dt is not None else "not recorded"))
    op = getattr(inner, "operator_", None)
    if op is not None:
        print(f"  hysteresis operator {op.kind} of {op.n_basis} elements, form {inner.form_}")
    print(f"  input {sig.get('input_name')} [{sig.get('input_unit') or ''}] -> output {sig.get('output_name')} "
          f"[{sig.get('output_unit') or ''}]")
    found = inner.training_.get("search")
    if not found:
        print("  no structure search recorded (fitted without --auto)")
        return
    print(f"  chosen by the structure search: {found['chosen']} ({len(found['table'])} candidates, "
          f"{found['rounds']} rounds)")
    for line in table_lines(found["table"], sig.get("output_unit") or ""):
        print("  " + line)


def _report_health(warnings, allow_poor: bool, note: str) -> int:
    """Print each finding as a warning; exit code 3 unless --allow-poor."""
    for w in warnings:
        print(f"piezohybrid: warning: poor fit: {w}", file=sys.stderr)
    if warnings and not allow_poor:
        print(f"piezohybrid: warning: exit code 3 ({note}); --allow-poor accepts it", file=sys.stderr)
        return 3
    return 0


#: validate warns when more than this share of a record's free run has a regressor outside its training range.
EXTRAPOLATION_WARN = 0.0


def _extrapolation_text(ext: dict, top: int = 4) -> str:
    """'12.5 % of the free run's 900 samples (y[k-1] 12.5 %, u[k-1] 3 %, ...)': the regressors most often outside."""
    worst = sorted(((f, n) for n, f in ext["per_feature"].items() if f > 0), reverse=True)
    parts = ", ".join(f"{n} {100 * f:.3g} %" for f, n in worst[:top]) + (", ..." if len(worst) > top else "")
    return (f"{100 * ext['overall']:.3g} % of the free run's {ext['n_samples']} samples"
            + (f" ({parts})" if parts else ""))


def cmd_validate(args) -> int:
    """One-step and free-run errors of a saved model on each recording given, its extrapolation and health there."""
    import numpy as np

    from .ident.health import fit_health, screen
    from .ident.modelfile import load_model
    from .ident.narx import NarxModel
    from .ident.validation import RANGES_KEY, validate
    from .ident.workflow import fit_length
    from .io.traces import read_trace
    from .report.progress import Progress
    text = sys.stderr if args.json else sys.stdout
    model = load_model(args.model)
    if not isinstance(model, NarxModel):
        raise PiezoValueError(f"--model: expected a NARX model file, got a {type(model).__name__}")
    meta = model.signals
    in_name = args.input or meta.get("input_name")
    out_name = args.output or meta.get("output_name")
    if not in_name or not out_name:
        raise PiezoValueError("--input/--output: expected the input and output columns (the model file names none)")
    has_ranges = model.training_.get(RANGES_KEY) is not None
    if not has_ranges:
        print("piezohybrid: note: the model file holds no training range of the regressors (saved before it was "
              "recorded): the free run's extrapolation is not checked; fit it again with identify to have it",
              file=sys.stderr)
    if model.training_.get("ranges") is None:
        print("piezohybrid: note: the model file holds no training range (saved before it was recorded): "
              "not checked", file=sys.stderr)
    unit = meta.get("output_unit") or "output units"
    warnings, records = [], []
    several = len(args.data) > 1
    with Progress(len(args.data), "validate", "quiet" if args.quiet else "auto") as bar:
        for path in args.data:
            bar.start(str(path))
            tr = _read_io_trace(read_trace, path, [in_name, out_name], args)
            if model.dt is not None and abs(tr.dt / model.dt - 1.0) > 1e-6:
                raise PiezoValueError(f"--data {path}: sampling interval {tr.dt:g} s differs from the model's "
                                      f"dt = {model.dt:g} s")
            u = _in_model_unit("--input", in_name, tr[in_name], tr.unit(in_name), meta.get("input_unit"))
            y = _in_model_unit("--output", out_name, tr[out_name], tr.unit(out_name), meta.get("output_unit"))
            u, y = np.asarray(u, dtype=float), np.asarray(y, dtype=float)
            met = validate(model, u, y)
            print(f"{model.kind_} NARX model {args.model} on {path} ({tr.n_samples} samples):", file=text)
            _metric_lines(met, unit, text)
            where = f"{path}: " if several else ""
            ext = met["extrapolation"]
            if ext is not None:
                print(f"  free run outside the training range of the regressors: {_extrapolation_text(ext)}",
                      file=text)
                if ext["overall"] > EXTRAPOLATION_WARN:
                    print(f"piezohybrid: warning: {where}extrapolation: the free run leaves the training range of "
                          f"the regressors on {_extrapolation_text(ext)}; the map is used where it was not fitted",
                          file=sys.stderr)
            rec_warn = [f"data screen: {x}" for x in screen({in_name: u, out_name: y}).lines()]
            if met["free_run"]["diverged_at"] is not None:
                rec_warn.append(f"the free run diverged at sample {met['free_run']['diverged_at']}")
            n_fit = fit_length(u.size, 0.3)
            held = validate(model, u[n_fit:], y[n_fit:])
            health = fit_health(model, u, y, n_fit, held, ranges=model.training_.get("ranges"))
            rec_warn += [p for p in health.problems if not (p.startswith("the held-out free run diverged")
                                                            and met["free_run"]["diverged_at"] is not None)]
            warnings += [where + w for w in rec_warn]
            records.append({"data": str(path), "n_samples": tr.n_samples, "one_step": met["one_step"],
                            "free_run": met["free_run"], "extrapolation": ext, "warnings": rec_warn})
            bar.step(f"{path}: free-run RMSE {met['free_run']['rmse']:.4g} {unit}")
    if several:
        worst = max(records, key=lambda r: r["free_run"]["rmse"])
        print(f"free-run RMSE over {len(records)} records: " + ", ".join(
            f"{r['free_run']['rmse']:.4g}" for r in records) + f" {unit} (largest on {worst['data']})", file=text)
    if args.json:
        _json_out({"model": str(args.model), "kind": model.kind_, "unit": meta.get("output_unit"),
                   "training_ranges_recorded": has_ranges, "records": records, "warnings": warnings})
    return _report_health(warnings, args.allow_poor, "the ARX baseline is fitted on the first 70 % of --data")


def _check_model_out(base, inputs) -> None:
    """``identify --out``: the model's JSON and NPZ paths writable and none of the inputs."""
    from .ident.modelfile import model_paths
    from .io.atomic import check_outputs
    jpath, npath = model_paths(base)
    check_outputs([("--out", jpath), ("--out", npath)], inputs)


def cmd_predict(args) -> int:
    import numpy as np

    from .ident.modelfile import load_model
    from .io.trace import Trace
    from .ident.modelfile import model_files
    from .io.traces import read_trace
    if args.info:
        _print_info(load_model(args.model), args.model)
        return 0
    for flag, value in (("--data", args.data), ("--out", args.out)):
        if value is None:
            raise PiezoValueError(f"{flag}: expected a path (needed unless --info), got none")
    jpath, npath = model_files(args.model)
    _check_trace_out("--out", args.out, [("--data", args.data), ("--model", jpath), ("--model", npath)])
    model = load_model(args.model)
    meta = getattr(model, "signals", {})
    in_name = args.input or meta.get("input_name")
    out_name = args.output or meta.get("output_name")
    if not in_name:
        raise PiezoValueError("--input: expected the input column (the model file names none)")
    cols = [in_name] + ([out_name] if out_name else [])
    tr = _read_io_trace(read_trace, args.data, cols, args)
    if model.dt is not None and abs(tr.dt / model.dt - 1.0) > 1e-6:
        raise PiezoValueError(f"--data: sampling interval {tr.dt:g} s differs from the model's dt = {model.dt:g} s "
                              "(give --dt to set the data's interval if its time column is off)")
    if args.mode == "one-step" and not out_name:
        raise PiezoValueError("--mode one-step: expected the measured output column (--output)")
    u_model = _in_model_unit("--input", in_name, tr[in_name], tr.unit(in_name), meta.get("input_unit"))
    y = tr[out_name] if out_name and out_name in tr.names else None
    y_model = None if y is None else _in_model_unit("--output", out_name, y, tr.unit(out_name),
                                                      meta.get("output_unit"))
    pred = model.predict(u_model, y_model, steps_ahead=1 if args.mode == "one-step" else None)
    name = f"{out_name or 'y'}_predicted"
    columns = {in_name: tr[in_name], name: np.asarray(pred, dtype=float)}
    units = {in_name: tr.unit(in_name), name: meta.get("output_unit") or ""}
    if y is not None:
        columns[out_name] = y
        units[out_name] = tr.unit(out_name)
    bad = ~np.isfinite(columns[name])
    if bad.any():
        raise PiezoValueError(f"--model: the {args.mode} prediction diverged at sample {int(np.argmax(bad))}; "
                              f"nothing written")
    path = Trace(columns, units, tr.dt, source=str(args.data)).write(args.out)
    print(f"{args.mode} prediction of {len(pred)} samples written to {path}")
    return 0


def _in_model_unit(flag, name, values, data_unit, model_unit):
    """A recorded column in the unit the model was fitted in: converted if compatible (and said), else refused."""
    import numpy as np

    from .io.units import UNITS
    data_unit = (data_unit or "").strip()
    model_unit = (model_unit or "").strip()
    if data_unit == model_unit:
        return values
    if not data_unit or not model_unit:
        which = "the recording" if not data_unit else "the model"
        print(f"piezohybrid: note: {flag} column {name!r}: {which} gives no unit, so the units are not checked "
              f"(recording {data_unit or '-'}, model {model_unit or '-'})", file=sys.stderr)
        return values
    if data_unit not in UNITS or model_unit not in UNITS or UNITS[data_unit][1] != UNITS[model_unit][1]:
        raise PiezoValueError(f"{flag}: column {name!r} is in {data_unit!r}, the model was fitted in {model_unit!r}: "
                              "the units are not convertible; give the column the model was fitted on")
    factor = UNITS[data_unit][0] / UNITS[model_unit][0]
    print(f"piezohybrid: note: {flag} column {name!r} converted from {data_unit} to the model's {model_unit} "
          f"(x {factor:g})", file=sys.stderr)
    return np.asarray(values, dtype=float) * factor


def _read_io_trace(read_trace, path, columns, args):
    """The trace of ``--data`` with the time options; what the reader notices (a --dt used instead of the
    file's time column) is printed on stderr."""
    options = {"columns": columns, "time_tolerance": args.time_tolerance}
    if args.time_column:
        options["time_column"] = args.time_column
    if args.dt is not None:
        options["dt"] = args.dt
    try:
        tr = read_trace(path, **options)
    except UnicodeDecodeError as exc:
        raise PiezoValueError(f"--data {path}: not UTF-8 text (byte 0x{exc.object[exc.start]:02x} at position "
                              f"{exc.start}); save the file as UTF-8 (e.g. iconv -f latin1 -t utf-8)") from None
    except RecursionError:
        raise PiezoValueError(f"--data {path}: damaged file: its metadata is nested too deeply") from None
    for note in tr.notices:
        print(f"piezohybrid: note: {note}", file=sys.stderr)
    return tr


def _add_time_options(parser) -> None:
    """--time-column, --dt and --time-tolerance of the commands that read a recorded trace."""
    parser.add_argument("--time-column", help="time column (default: a column named 'time' or 't', or the "
                        "file's own time)")
    parser.add_argument("--dt", type=float, help="sampling interval [s]: needed when the file has no time; "
                        "with a time column it is used instead of it (and says so)")
    parser.add_argument("--time-tolerance", type=float, default=0.01, metavar="FRACTION",
                        help="jitter a time column may have, max |step - median step| / median step "
                        "(default 0.01: 1 %%); gaps (missing samples) are errors")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="piezohybrid", description="Hybrid digital control of piezoelectric actuators")
    p.add_argument("--debug", action="store_true", help="show the Python traceback of an error")
    sub = p.add_subparsers(dest="command", required=True)
    sub.add_parser("experiments", help="list experiment ids").set_defaults(func=cmd_experiments)
    r = sub.add_parser("reproduce", help="re-run the thesis's tables and figures on the twin")
    r.add_argument("--only", nargs="+", metavar="ID", help="experiment ids (default: all)")
    r.add_argument("--quick", action="store_true", help="shorter runs (fewer cycles)")
    r.add_argument("--json", action="store_true", help="print the results as JSON")
    r.add_argument("--seed", type=int, default=0, help="noise seed (default 0)")
    r.add_argument("--out", metavar="DIR", help="write results.json, figures and report.html here")
    r.add_argument("--no-figures", action="store_true", help="do not draw figures")
    r.add_argument("--jobs", type=int, default=None, metavar="N",
                   help="experiments run in N parallel processes (default: the cores); results do not depend on N")
    r.add_argument("--quiet", action="store_true", help="no progress on stderr")
    r.set_defaults(func=cmd_reproduce)
    rp = sub.add_parser("report", help="re-render report.html from a saved results.json (runs nothing)")
    rp.add_argument("results", help="results.json written by reproduce --out")
    rp.add_argument("--out", help="HTML file to write (default: report.html beside results.json)")
    rp.set_defaults(func=cmd_report)
    s = sub.add_parser("simulate", help="drive a twin with a reference displacement")
    s.add_argument("--preset", default="nec-ae0505d44h40")
    s.add_argument("--drive", choices=_DRIVES, default="dca")
    s.add_argument("--signal", choices=_SIGNALS, default="sine")
    s.add_argument("--freq", type=float, default=10.0, help="frequency [Hz]")
    s.add_argument("--amplitude", default="5um", help="displacement amplitude, e.g. 5um")
    s.add_argument("--offset", default="5um", help="displacement offset, e.g. 5um")
    s.add_argument("--duration", type=float, default=0.5, help="[s]")
    s.add_argument("--ts", type=float, default=None, help="controller period [s] (default: the preset's)")
    s.add_argument("--c-series", type=float, default=1e-6, help="capacitor insertion [F]")
    s.add_argument("--c-sense", type=float, default=30e-6, help="charge amplifier sensing capacitor [F]")
    s.add_argument("--cutoff", type=float, default=0.5, help="lpf: bias estimator cut-off [Hz]")
    s.add_argument("--eps", type=float, default=3.0, help="leaky: leak rate of 1/(s + eps) [1/s]")
    s.add_argument("--model", help="fused: the charge model file (from 'identify': piezo voltage [V] -> charge [C]); "
                                   "sensorless: the ANN model file (default: the ch6 model, experiments/models/ch6-ann; "
                                   "`identify --model semilinear` writes one)")
    s.add_argument("--wa", default="auto", help="fused: integrator weight w_a in [0, 1] or 'auto' (ch5 eqs 29-31)")
    s.add_argument("--estimator", choices=("fused", "gdcde", "ann"), default="fused",
                   help="sensorless drive's estimate (ch6): complementary fusion, GDCDE alone, ANN alone")
    s.add_argument("--kc", type=float, help="sensorless drive's proportional gain [V/um] (default 230; 5 for "
                                            "--estimator ann, whose held 1 ms estimate is unstable above 10)")
    s.add_argument("--k", type=float, help="sensorless drive's charge-to-displacement gain K [m/C] "
                                           "(default: the twin's 1 / charge_per_metre)")
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--set", action="append", metavar="SECTION.FIELD=VALUE", help="override a preset field")
    s.add_argument("--out", help="write the result (.csv, .mat, .h5 or .hdf5: the format follows the extension)")
    s.set_defaults(func=cmd_simulate)
    pr = sub.add_parser("presets", help="list presets or show one with the source of every value")
    pr.add_argument("--show", metavar="NAME")
    pr.set_defaults(func=cmd_presets)
    i = sub.add_parser("identify", help="fit a NARX model to a recorded trace (CSV, .mat, HDF5)")
    i.add_argument("--data", required=True, help="trace file")
    i.add_argument("--input", required=True, help="input column")
    i.add_argument("--output", required=True, help="output column")
    _add_time_options(i)
    i.add_argument("--model", choices=("anfis", "fuzzy", "semilinear", "arx", "pi", "gpi", "preisach", "boucwen",
                                       "hammerstein"), default=None,
                   help="NARX map (default: arx if the order estimate finds the data linear, else anfis), a "
                        "hysteresis operator alone (pi, gpi: generalised Prandtl-Ishlinskii, preisach, boucwen), or "
                        "hammerstein: --operator through an ARX linear block")
    i.add_argument("--operator", choices=("none", "pi", "gpi", "preisach", "boucwen"), default="none",
                   help="hysteresis operator of --model hammerstein, or an extra regressor of a NARX map")
    i.add_argument("--operator-size", type=int, help="plays (pi, gpi) or Preisach levels (default 20 each)")
    i.add_argument("--input-lags", type=int, default=None, help="r_u: u(k-d) ... u(k-d-r_u) (default: estimated "
                   "from the fit part of the data, and said on stderr)")
    i.add_argument("--output-lags", type=int, default=None, help="r_y: y(k-1) ... y(k-r_y) (default: estimated)")
    i.add_argument("--delay", type=int, default=None, help="d [samples] (default: estimated)")
    i.add_argument("--extrema", choices=("none", "u", "both"), default="none", help="last-extremum features")
    i.add_argument("--threshold", type=float, help="extremum threshold [input units] (default 1 %% of range)")
    i.add_argument("--holdout", type=float, default=0.3, help="fraction at the end kept for validation")
    i.add_argument("--radius", type=float, default=0.5, help="subtractive clustering range of influence")
    i.add_argument("--accept", type=float, default=0.5)
    i.add_argument("--reject", type=float, default=0.15)
    i.add_argument("--epochs", type=int, default=30, help="ANFIS epochs")
    i.add_argument("--hidden", type=int, default=7, help="sigmoid neurons of the semi-linear ANN")
    i.add_argument("--seed", type=int, default=0)
    i.add_argument("--early-stop", type=float, default=0.2, metavar="FRACTION",
                   help="semilinear: tail of the fit part held out from the fit, whose free-run error stops the "
                        "epochs and the --refine iterations and picks the best (default 0.2; 0: fit every sample "
                        "for --max-epochs, refine in five stages, as before)")
    i.add_argument("--max-epochs", type=int, default=None,
                   help="semilinear: one-step epoch budget (default: from the fit's size, rows x weights^2, at most "
                        "200)")
    i.add_argument("--rcond", help="fuzzy/anfis consequent cutoff: a relative singular value in (0, 1), or 'auto' "
                   "(chosen by free-run cross-validation on the fit data); default plain least squares")
    i.add_argument("--refine", action="store_true",
                   help="refine the fitted map for its free-run error on the fit data (output error)")
    i.add_argument("--out", help="model file base path (writes .json and .npz)")
    i.add_argument("--clean", action="store_true", help="interpolate the outliers and non-finite samples the data "
                   "screen finds (each reported) before fitting")
    i.add_argument("--allow-poor", action="store_true", help="exit 0 even when the fit or the data is flagged "
                   "(diverged free run, far outside the training range, worse than ARX; default: exit 3)")
    i.add_argument("--quiet", action="store_true", help="no progress on stderr")
    i.add_argument("--json", action="store_true", help="print the result as JSON on stdout (the text on stderr)")
    i.add_argument("--auto", action="store_true", help="search the structure (lags, delay, extrema, map and its "
                                                         "size, refinement) by free-run error on validation data "
                                                         "cut from the fit part; the other structure options are "
                                                         "ignored")
    i.add_argument("--budget", default="120s", help="--auto: seconds ('120s') or a number of candidates ('40')")
    i.set_defaults(func=cmd_identify)
    pd = sub.add_parser("predict", help="run a saved model on a trace")
    pd.add_argument("--model", required=True, help="model file base path")
    pd.add_argument("--data", help="trace file (needed unless --info)")
    pd.add_argument("--info", action="store_true", help="print the model's structure and its search table, then exit")
    pd.add_argument("--mode", choices=("free-run", "one-step"), default="free-run")
    pd.add_argument("--input", help="input column (default: the one the model was fitted on)")
    pd.add_argument("--output", help="measured output column (initial conditions; needed for one-step)")
    _add_time_options(pd)
    pd.add_argument("--out", help="output trace file (.csv, .mat, .h5): not the --data file (needed unless --info)")
    pd.set_defaults(func=cmd_predict)
    v = sub.add_parser("validate", help="errors and health of a saved model on a recorded trace")
    v.add_argument("--model", required=True, help="model file base path")
    v.add_argument("--data", required=True, nargs="+", metavar="FILE",
                   help="trace file(s): held-out records, each validated in free run")
    v.add_argument("--input", help="input column (default: the one the model was fitted on)")
    v.add_argument("--output", help="output column (default: the one the model was fitted on)")
    _add_time_options(v)
    v.add_argument("--allow-poor", action="store_true", help="exit 0 even when the fit is flagged (default: exit 3)")
    v.add_argument("--json", action="store_true", help="print the results as JSON on stdout (the text on stderr)")
    v.add_argument("--quiet", action="store_true", help="no progress on stderr")
    v.set_defaults(func=cmd_validate)
    b = sub.add_parser("bench", help="speed of the compiled loop against plain Python and python-control")
    b.add_argument("--json", action="store_true")
    b.add_argument("--quick", action="store_true")
    b.add_argument("--quiet", action="store_true", help="no progress on stderr")
    b.set_defaults(func=cmd_bench)
    return p


class Terminated(BaseException):
    """Raised by the SIGTERM handler, so that every write in progress removes its temporary file."""


def _on_sigterm(signum, frame):
    raise Terminated()


_OS_HINTS = {errno.ENOENT: "check the path", errno.EACCES: "check the permissions or choose another path",
             errno.EPERM: "check the permissions or choose another path", errno.ENOSPC: "free some disk space",
             errno.EISDIR: "give a file path, not a folder", errno.ENOTDIR: "a part of the path is a file, not a folder",
             errno.EROFS: "choose a path on a writable file system", errno.EEXIST: "remove it or choose another path"}


def _os_error_line(exc: OSError) -> str:
    """One line for an OS error: the path, what went wrong and what to do."""
    if exc.strerror is None or exc.filename is None:  # raised by piezohybrid with its own message
        return str(exc)
    hint = _OS_HINTS.get(exc.errno, "check the path and the disk")
    where = exc.filename if exc.filename2 is None else f"{exc.filename} -> {exc.filename2}"
    return f"{where}: {exc.strerror}; {hint}"


def main(argv: Sequence[str] | None = None) -> int:
    """Run one command; every error ends in one line on stderr (exit 2: bad input, 1: a bug), unless --debug."""
    parser = build_parser()
    args = parser.parse_args(argv)
    previous = None
    try:
        previous = signal.signal(signal.SIGTERM, _on_sigterm)
    except ValueError:  # not the main thread
        previous = None
    try:
        return args.func(args)
    except (PiezoValueError, PiezoTypeError) as exc:
        return _fail(args, str(exc), 2)
    except OSError as exc:
        return _fail(args, _os_error_line(exc), 2)
    except UnicodeError as exc:
        return _fail(args, f"a file is not UTF-8 text ({exc}); save it as UTF-8", 2)
    except (RecursionError, MemoryError) as exc:
        what = "nested too deeply" if isinstance(exc, RecursionError) else "too large for the memory"
        return _fail(args, f"an input is {what}; check the files given", 2)
    except KeyboardInterrupt:
        print("piezohybrid: interrupted (SIGINT): files being written were left as they were", file=sys.stderr)
        return 130
    except Terminated:
        print("piezohybrid: terminated (SIGTERM): files being written were left as they were", file=sys.stderr)
        return 143
    except Exception as exc:  # a bug: still one line, the traceback with --debug
        return _fail(args, f"internal error {type(exc).__name__}: {exc} (run again with --debug for the traceback "
                     "and please report it)", 1)
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)


def _fail(args, message: str, code: int) -> int:
    """Print the error in one line (the traceback before it with --debug); return the exit code."""
    if getattr(args, "debug", False):
        import traceback
        traceback.print_exc()
    print(f"piezohybrid: error: {' '.join(message.split())}", file=sys.stderr)
    return code


if __name__ == "__main__":
    sys.exit(main())
