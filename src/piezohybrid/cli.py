"""Command line: ``piezohybrid experiments | reproduce | report | simulate | presets | identify | predict | bench``."""
from __future__ import annotations

import argparse
import json
import sys
import time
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
    from .experiments.base import default_jobs, run_many
    from .report.html import provenance, write_report
    from .report.progress import Progress
    chosen = args.only or ids()
    for eid in chosen:
        get(eid)  # validate every id before running anything
    jobs = default_jobs() if args.jobs is None else args.jobs
    if jobs < 1:
        raise PiezoValueError(f"--jobs: expected an integer >= 1, got {jobs}")
    with Progress(len(chosen), "reproduce", "quiet" if args.quiet else "auto") as bar:
        bar.start(chosen[0] if len(chosen) == 1 or jobs == 1 else f"{min(jobs, len(chosen))} jobs")
        entries = run_many(chosen, quick=args.quick, seed=args.seed, figures=bool(args.out) and not args.no_figures,
                           jobs=jobs, progress=lambda eid, e: bar.step(f"{eid} ({e['wall_time_s']:.1f} s)"),
                           cost=_earlier_wall_times(args.out))
    if args.json:
        print(json.dumps({"experiments": [_public(e) for e in entries]}, indent=2))
    else:
        for e in entries:
            _print_result(ExperimentResult(e["id"], e["title"], e["metrics"], e["published"]))
    if args.out:
        path = write_report(entries, Path(args.out), figures=not args.no_figures,
                            provenance_info=provenance(entries, jobs=jobs))
        print(f"report written to {path}", file=sys.stderr if args.json else sys.stdout)
    return 0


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
        pub = res.published.get(name)
        pub_s = f"{pub:12.4g}" if pub is not None else f"{'-':>12s}"
        print(f"   {name:34s} {value:12.4g} {pub_s}")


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


_DRIVES = ("voltage", "dca", "capacitor_insertion", "charge_amp", "comstock")
_SIGNALS = ("sine", "triangle", "step", "chirp")


def cmd_simulate(args) -> int:
    import numpy as np

    from . import drive as drives
    from . import signals as sg
    from .engine.runner import simulate
    from .plant.twin import Twin
    twin = Twin(args.preset, _parse_set(args.set))
    ts = twin.sample_time if args.ts is None else args.ts
    amp = _quantity("--amplitude", args.amplitude)
    offset = _quantity("--offset", args.offset)
    ref = _signal(sg, args.signal, args.duration, ts, args.freq, amp, offset)
    drive = {"voltage": lambda: drives.VoltageDrive(), "dca": lambda: drives.DCA(),
             "capacitor_insertion": lambda: drives.CapacitorInsertion(args.c_series),
             "charge_amp": lambda: drives.ChargeAmplifier(args.c_sense),
             "comstock": lambda: drives.Comstock(args.c_sense)}[args.drive]()
    res = simulate(twin, drive, ref, reference_kind="displacement", ts=ts, seed=args.seed)
    x = res["x_sensor"]
    print(f"{args.drive} on {twin.preset.name}: {res.n_samples} samples at {ts:g} s; "
          f"displacement range {np.ptp(x) * 1e6:.4g} um; events: "
          f"{', '.join(e.message for e in res.events) or 'none'}")
    if args.out:
        out = Path(args.out)
        (res.to_hdf5 if out.suffix in (".h5", ".hdf5") else res.to_csv)(out)
        print(f"written {out}")
    return 0


def _quantity(flag: str, text: str) -> float:
    from .io.units import scale
    parts = text.replace("um", " um").replace("nm", " nm").replace("mm", " mm").split()
    try:
        value = float(parts[0])
    except (ValueError, IndexError):
        raise PiezoValueError(f"{flag}: expected a length such as '5um', got {text!r}") from None
    if len(parts) < 2:
        raise PiezoValueError(f"{flag}: expected a length with its unit such as '5um', got {text!r}")
    unit = parts[1]
    if unit not in ("m", "mm", "um", "nm"):
        raise PiezoValueError(f"{flag}: expected a unit m, mm, um or nm, got {unit!r}")
    return value * scale(unit)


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
    report = run_bench(quick=args.quick)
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


def cmd_identify(args) -> int:
    from .ident.modelfile import save_model
    from .ident.workflow import IdentifyOptions, identify_trace
    from .io.traces import read_trace
    from .report.progress import Progress
    # a bar on a terminal only: the per-step lines off a terminal would mix with the notices on stderr that
    # tests/io/test_recordings.py reads (left for its owner)
    bar = Progress(2, "identify", "bar" if sys.stderr.isatty() and not args.quiet else "quiet")
    bar.start(f"reading {args.data}")
    tr = _read_io_trace(read_trace, args.data, [args.input, args.output], args)
    bar.step(f"read {tr.n_samples} samples")
    bar.start(f"fitting {args.model}" + (" and refining" if args.refine else ""))
    opts = IdentifyOptions(model=args.model, input_lags=args.input_lags, output_lags=args.output_lags,
                           delay=args.delay, extrema=args.extrema, threshold=args.threshold, holdout=args.holdout,
                           radius=args.radius, accept=args.accept, reject=args.reject, epochs=args.epochs,
                           hidden=args.hidden, seed=args.seed, rcond=_rcond_arg(args.rcond), refine=args.refine)
    try:
        model, met = identify_trace(tr[args.input], tr[args.output], tr.dt, opts)
        bar.step(f"fitted {args.model}" + (", refined" if args.refine else "") + ", validated")
    finally:
        bar.close()
    model.set_signals(args.input, tr.unit(args.input), args.output, tr.unit(args.output))
    model.training_["source"] = str(args.data)
    unit = tr.unit(args.output) or "output units"
    cut = model.training_.get("rcond")
    cut_text = f", consequent cutoff {cut:g}" if cut is not None else ""
    ref = model.training_.get("refined")
    if ref is not None:
        cut_text += (f", refined for free run: training RMSE {ref['free_run_rmse_before']:.4g} -> "
                     f"{ref['free_run_rmse_after']:.4g}")
    print(f"{args.model} NARX fitted on {args.data} ({tr.n_samples} samples at dt = {tr.dt:g} s{cut_text}); "
          f"held-out last {args.holdout:.0%}:")
    for mode in ("one_step", "free_run"):
        m = met[mode]
        div = f"  (diverged at sample {m['diverged_at']})" if m.get("diverged_at") is not None else ""
        print(f"  {mode:9s} MAE {m['mae']:.6g} {unit}  RMSE {m['rmse']:.6g} {unit}  NRMSE {m['nrmse']:.4g}  "
              f"max {m['max_error']:.6g} {unit}{div}")
    if args.out:
        paths = save_model(model, args.out)
        print("model written to " + " and ".join(str(p) for p in paths))
    return 0


def cmd_predict(args) -> int:
    import numpy as np

    from .ident.modelfile import load_model
    from .io.trace import Trace
    from .io.traces import read_trace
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
    y = tr[out_name] if out_name and out_name in tr.names else None
    pred = model.predict(tr[in_name], y, steps_ahead=1 if args.mode == "one-step" else None)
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


def _read_io_trace(read_trace, path, columns, args):
    """The trace of ``--data`` with the time options; what the reader notices (a --dt used instead of the
    file's time column) is printed on stderr."""
    options = {"columns": columns, "time_tolerance": args.time_tolerance}
    if args.time_column:
        options["time_column"] = args.time_column
    if args.dt is not None:
        options["dt"] = args.dt
    tr = read_trace(path, **options)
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
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--set", action="append", metavar="SECTION.FIELD=VALUE", help="override a preset field")
    s.add_argument("--out", help="write the result (.csv or .h5)")
    s.set_defaults(func=cmd_simulate)
    pr = sub.add_parser("presets", help="list presets or show one with the source of every value")
    pr.add_argument("--show", metavar="NAME")
    pr.set_defaults(func=cmd_presets)
    i = sub.add_parser("identify", help="fit a NARX model to a recorded trace (CSV, .mat, HDF5)")
    i.add_argument("--data", required=True, help="trace file")
    i.add_argument("--input", required=True, help="input column")
    i.add_argument("--output", required=True, help="output column")
    _add_time_options(i)
    i.add_argument("--model", choices=("anfis", "fuzzy", "semilinear", "arx"), default="anfis")
    i.add_argument("--input-lags", type=int, default=2, help="r_u: u(k-d) ... u(k-d-r_u)")
    i.add_argument("--output-lags", type=int, default=3, help="r_y: y(k-1) ... y(k-r_y)")
    i.add_argument("--delay", type=int, default=1, help="d [samples]")
    i.add_argument("--extrema", choices=("none", "u", "both"), default="none", help="last-extremum features")
    i.add_argument("--threshold", type=float, help="extremum threshold [input units] (default 1 %% of range)")
    i.add_argument("--holdout", type=float, default=0.3, help="fraction at the end kept for validation")
    i.add_argument("--radius", type=float, default=0.5, help="subtractive clustering range of influence")
    i.add_argument("--accept", type=float, default=0.5)
    i.add_argument("--reject", type=float, default=0.15)
    i.add_argument("--epochs", type=int, default=30, help="ANFIS epochs")
    i.add_argument("--hidden", type=int, default=7, help="sigmoid neurons of the semi-linear ANN")
    i.add_argument("--seed", type=int, default=0)
    i.add_argument("--rcond", help="fuzzy/anfis consequent cutoff: a relative singular value in (0, 1), or 'auto' "
                   "(chosen by free-run cross-validation on the fit data); default plain least squares")
    i.add_argument("--refine", action="store_true",
                   help="refine the fitted map for its free-run error on the fit data (output error)")
    i.add_argument("--out", help="model file base path (writes .json and .npz)")
    i.add_argument("--quiet", action="store_true", help="no progress on stderr")
    i.set_defaults(func=cmd_identify)
    pd = sub.add_parser("predict", help="run a saved model on a trace")
    pd.add_argument("--model", required=True, help="model file base path")
    pd.add_argument("--data", required=True)
    pd.add_argument("--mode", choices=("free-run", "one-step"), default="free-run")
    pd.add_argument("--input", help="input column (default: the one the model was fitted on)")
    pd.add_argument("--output", help="measured output column (initial conditions; needed for one-step)")
    _add_time_options(pd)
    pd.add_argument("--out", required=True, help="output trace file (.csv, .mat, .h5)")
    pd.set_defaults(func=cmd_predict)
    b = sub.add_parser("bench", help="speed of the compiled loop against plain Python and python-control")
    b.add_argument("--json", action="store_true")
    b.add_argument("--quick", action="store_true")
    b.set_defaults(func=cmd_bench)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except (PiezoValueError, PiezoTypeError, FileNotFoundError) as exc:
        print(f"piezohybrid: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
