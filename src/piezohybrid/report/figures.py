"""Figures of the experiments, drawn with matplotlib's object API (no global pyplot state).

Each function returns a ``matplotlib.figure.Figure``; displacements are shown in micrometres.
"""
from __future__ import annotations

import numpy as np
from matplotlib.figure import Figure

UM = 1e6


def _fig(ncols: int = 1, nrows: int = 1, width: float = 6.4, height: float = 4.0):
    fig = Figure(figsize=(width * ncols, height * nrows), layout="constrained")
    axes = fig.subplots(nrows, ncols, squeeze=False)
    return fig, axes.ravel()


def creep_figure(t, x_voltage, x_dca) -> Figure:
    """Displacement after a 40 V step under voltage drive and the DCA [t in s, x in m]."""
    fig, (ax,) = _fig()
    ax.plot(t, np.asarray(x_voltage) * UM, label="voltage drive")
    ax.plot(t, np.asarray(x_dca) * UM, label="DCA")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("displacement [um]")
    ax.set_title("Creep after a 40 V step (twin)")
    ax.legend()
    ax.grid(True, alpha=0.3)
    return fig


def loops_figure(loops) -> Figure:
    """Hysteresis loops: ``loops`` is a list of (reference, displacement [m], label, reference unit)."""
    fig, axes = _fig(ncols=len(loops), width=4.8)
    for ax, (u, x, label, unit) in zip(axes, loops):
        scale = UM if unit == "m" else 1.0
        ax.plot(np.asarray(u) * scale, np.asarray(x) * UM, lw=0.8)
        ax.set_xlabel("displacement reference [um]" if unit == "m" else f"amplifier output [{unit}]")
        ax.set_ylabel("displacement [um]")
        ax.set_title(label)
        ax.grid(True, alpha=0.3)
    return fig


def triangle_figure(traces) -> Figure:
    """Triangle tracking: ``traces[(drive, um)] = (t, reference, displacement)``; errors in % of range."""
    ranges = sorted({um for _, um in traces})
    fig, axes = _fig(ncols=len(ranges), width=4.5)
    for ax, um in zip(axes, ranges):
        for drive in ("voltage", "dca"):
            if (drive, um) not in traces:
                continue
            t, ref, x = traces[(drive, um)]
            a = np.vstack([ref, np.ones_like(ref)]).T
            coef, *_ = np.linalg.lstsq(a, x, rcond=None)
            err = (x - a @ coef) / np.ptp(x) * 100
            ax.plot(t - t[0], err, label=drive)
        ax.set_title(f"{um} um, 5 Hz")
        ax.set_xlabel("time [s]")
        ax.set_ylabel("error [% of range]")
        ax.grid(True, alpha=0.3)
        ax.legend()
    return fig


def xy_figure(curves, xlabel: str, ylabel: str) -> Figure:
    """One panel per key of ``curves`` (key -> (x, y)), both normalised to their range."""
    keys = list(curves)
    fig, axes = _fig(ncols=len(keys), width=3.6)
    for ax, key in zip(axes, keys):
        x, y = curves[key]
        ax.plot((x - np.mean(x)) / np.ptp(x), (y - np.mean(y)) / np.ptp(y), lw=0.8)
        ax.set_title(f"{key} Hz")
        ax.set_xlabel(f"{xlabel} (normalised)")
        ax.set_ylabel(f"{ylabel} (normalised)")
        ax.grid(True, alpha=0.3)
    return fig


def comparison_figure(metrics: dict, published: dict, title: str) -> Figure:
    """Bar chart of the twin's metrics beside the published values (metrics with a published value only)."""
    names = [k for k in metrics if k in published and published[k] is not None]
    fig, (ax,) = _fig(width=max(6.4, 0.5 * len(names) + 2))
    if names:
        idx = np.arange(len(names))
        ax.bar(idx - 0.2, [metrics[n] for n in names], 0.4, label="twin")
        ax.bar(idx + 0.2, [published[n] for n in names], 0.4, label="thesis")
        ax.set_xticks(idx)
        ax.set_xticklabels(names, rotation=60, ha="right", fontsize=7)
        ax.legend()
    ax.set_title(title)
    ax.grid(True, axis="y", alpha=0.3)
    return fig


def free_run_figure(y, panels, dt: float, title: str) -> Figure:
    """Measured output and free-run predictions: ``panels[name] = {label: prediction}`` [y units, dt in s].

    Predictions that leave five times the measured range are cut at that level so a
    diverging run stays visible without hiding the others.
    """
    names = list(panels)
    fig, axes = _fig(ncols=len(names), width=4.6)
    t = np.arange(np.asarray(y).size) * dt
    span = 5.0 * float(np.ptp(y))
    mid = float(np.mean(y))
    for ax, name in zip(axes, names):
        ax.plot(t, y, "k", lw=1.2, label="measured")
        for label, p in panels[name].items():
            p = np.clip(np.nan_to_num(np.asarray(p), nan=mid + span, posinf=mid + span, neginf=mid - span),
                        mid - span, mid + span)
            ax.plot(t, p, lw=0.8, label=label)
        ax.set_ylim(mid - 0.8 * np.ptp(y), mid + 0.8 * np.ptp(y))
        ax.set_title(f"{title}: {name}")
        ax.set_xlabel("time [s]")
        ax.set_ylabel("displacement [um]")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7)
    return fig


def hybrid_figure(ns, twin: dict, published: dict) -> Figure:
    """MAE against N per frequency: ``twin[f] = (mae_alone, [mae per N])``, ``published`` alike [um]."""
    freqs = list(twin)
    fig, axes = _fig(ncols=len(freqs), width=3.6)
    for ax, f in zip(axes, freqs):
        for data, style, who in ((twin, "o-", "twin"), (published, "s--", "thesis")):
            alone, per_n = data[f]
            line, = ax.plot(ns, per_n, style, label=f"{who} hybrid")
            ax.axhline(alone, color=line.get_color(), ls=":", label=f"{who} fuzzy alone")
        ax.set_title(f"{f} Hz")
        ax.set_xlabel("N [samples]")
        ax.set_ylabel("MAE [um]")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7)
    return fig


def hybrid_sweep_figure(sweep: dict, published_cuts: dict) -> Figure:
    """The hybrid's cut [%] against the accumulated share of the model's error, one marker per cutoff.

    ``sweep[cutoff][f]`` holds ``mae_um_fuzzy``, ``onestep_mae_um`` and ``improvement_pct``
    (see ``experiments.ch4``); the share is 1 - one-step MAE / free-run MAE. ``published_cuts[f]``
    [%] are drawn as horizontal lines, one colour per frequency. Non-finite points are left out.
    """
    fig, (ax,) = _fig(width=6.0)
    freqs = sorted({f for per_f in sweep.values() for f in per_f}, key=float)
    markers = "osD^vP*X"
    colours = {}
    for f in freqs:
        line, = ax.plot([], [], "-", label=f"{f} Hz")
        colours[f] = line.get_color()
        cut = published_cuts.get(int(f), published_cuts.get(f))
        if cut is not None:
            ax.axhline(cut, color=colours[f], ls=":", lw=1)
    for m, (tag, per_f) in zip(markers, sweep.items()):
        for f in freqs:
            row = per_f.get(f)
            if row is None or row["improvement_pct"] is None:
                continue
            alone, one = row["mae_um_fuzzy"], row["onestep_mae_um"]
            if not (np.isfinite(alone) and np.isfinite(one) and alone > 0):
                continue
            ax.plot(1.0 - one / alone, row["improvement_pct"], m, color=colours[f], ms=6)
        ax.plot([], [], m, color="0.4", label=f"rcond {tag}")
    ax.set_xlabel("accumulated share of the free-run error, 1 - one-step MAE / free-run MAE")
    ax.set_ylabel("MAE cut at the best N [%]")
    ax.set_title("Hybrid velocity: cut against accumulated error (dotted: thesis cuts)", fontsize=9)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7, ncol=2)
    return fig


def horizon_figure(horizons, curves: dict, title: str, unit: str = "um") -> Figure:
    """Prediction error against horizon (the error-accumulation picture): ``curves[label] = errors``.

    ``horizons`` [samples]; errors [``unit``]; both axes logarithmic; non-finite
    errors (a diverged prediction) are left out of their curve.
    """
    fig, (ax,) = _fig()
    h = np.asarray(horizons, dtype=float)
    for label, e in curves.items():
        e = np.asarray(e, dtype=float)
        ok = np.isfinite(e) & (e > 0)
        ax.plot(h[ok], e[ok], "o-", ms=3, label=label)
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("horizon [samples]")
    ax.set_ylabel(f"RMSE [{unit}]")
    ax.set_title(title)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7, ncol=3)
    return fig


def drift_figure(traces: dict, x_range: float) -> Figure:
    """ch5-drift: displacement against time per drive and the slow error [m]; ``traces[name] = (t, x, t_slow, e_slow)``."""
    fig, (ax, ax2) = _fig(nrows=2, height=3.4)
    for name, (t, x, ts_, es) in traces.items():
        ax.plot(t, np.asarray(x) * UM, lw=0.5, label=name)
        ax2.plot(ts_, np.asarray(es) * UM, label=name)
    ax.set_ylabel("displacement [um]")
    ax.set_title("10 Hz sine with the ADC offset on (twin, ch5 Fig 5)")
    ax2.axhspan(-0.1 * x_range * UM, 0.1 * x_range * UM, color="0.9", label="10 % of range")
    ax2.set_ylabel("slow error [um]")
    ax2.set_xlabel("time [s]")
    for a in (ax, ax2):
        a.grid(True, alpha=0.3)
        a.legend(fontsize=7, ncol=3)
    return fig


def fusion_mse_figure(w, mse_eq, mse_sim, w_opt: float) -> Figure:
    """ch5-fusion-weight: MSE of the fused charge against w_a, eqs 29-31 and simulation [C^2] (ch5 Fig 6)."""
    fig, (ax,) = _fig()
    x = 1.0 - np.asarray(w, dtype=float)
    ax.loglog(np.maximum(x, 1e-6), mse_eq, "o-", label="eqs 29-31, twin statistics")
    ax.loglog(np.maximum(x, 1e-6), mse_sim, "s--", label="closed-loop simulation")
    ax.axvline(1.0 - w_opt, color="k", lw=0.8, label=f"optimum w_a = {w_opt:.5g}")
    ax.set_xlabel("1 - w_a")
    ax.set_ylabel("MSE of the fused charge [C^2]")
    ax.set_title("Fusion weight (twin, ch5 Fig 6)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    return fig


def drift_tracking_figure(traces: dict) -> Figure:
    """ch5-tracking: reference, model alone and fused per frequency; ``traces[key] = {t, ref, model, fused, dca}`` [m]."""
    fig, axes = _fig(ncols=len(traces), width=4.6)
    for ax, (key, tr) in zip(axes, traces.items()):
        ax.plot(tr["t"], tr["ref"] * UM, "k", lw=1.2, label="desired")
        for name in ("model", "fused"):
            ax.plot(tr["t"], tr[name] * UM, lw=0.8, label=name)
        ax.set_title(key.replace("f", "").replace("p", ".") + " Hz")
        ax.set_xlabel("time [s]")
        ax.grid(True, alpha=0.3)
    axes[0].set_ylabel("displacement [um]")
    axes[0].legend(fontsize=7)
    return fig


def decaying_triangle_figure(runs: dict, ref) -> Figure:
    """ch5-decaying-triangle: desired and actual displacement of each scenario; ``runs[name] = (t, x, per_s)`` [m]."""
    fig, (ax,) = _fig(width=8.0)
    t0 = next(iter(runs.values()))[0]
    ax.plot(t0, np.asarray(ref) * UM, "k", lw=1.2, label="desired")
    for name, (t, x, _) in runs.items():
        ax.plot(t, np.asarray(x) * UM, lw=0.7, label=name)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("displacement [um]")
    ax.set_title("Decaying 5 Hz triangle (twin, ch5 Fig 10)")
    ax.grid(True, alpha=0.3)
    ax.legend()
    return fig


def tracking_figure(traces) -> Figure:
    """Tracking per frequency (ch6 Fig 7): ``traces[(system, f)] = (t, reference, displacement)`` [s, m, m]."""
    freqs = sorted({f for _, f in traces})
    systems = list(dict.fromkeys(s for s, _ in traces))
    ncols = min(4, len(freqs))
    nrows = -(-len(freqs) // ncols)
    fig, axes = _fig(ncols=ncols, nrows=nrows, width=3.6, height=3.0)
    for ax, f in zip(axes, freqs):
        drawn = False
        for s in systems:
            if (s, f) not in traces:
                continue
            t, ref, x = traces[(s, f)]
            if not drawn:
                ax.plot(t - t[0], np.asarray(ref) * UM, "k--", lw=0.8, label="reference")
                drawn = True
            ax.plot(t - t[0], np.asarray(x) * UM, lw=0.8, label=s)
        ax.set_title(f"{f:g} Hz")
        ax.set_xlabel("time [s]")
        ax.set_ylabel("displacement [um]")
        ax.grid(True, alpha=0.3)
    axes[0].legend(fontsize=7, loc="lower left")  # "best" searches every point: slow on long traces
    for ax in axes[len(freqs):]:
        ax.set_visible(False)
    return fig


def frequency_response_figure(freqs, gain, phase_deg, title: str) -> Figure:
    """Gain [um/V] and phase [deg] against frequency [Hz] (ch6 Fig 9)."""
    fig, (a1, a2) = _fig(ncols=2, width=4.5)
    a1.semilogx(freqs, np.asarray(gain) * UM, "o-")
    a1.set_ylabel("gain [um/V]")
    a2.semilogx(freqs, phase_deg, "o-")
    a2.set_ylabel("phase lag [deg]")
    for ax in (a1, a2):
        ax.set_xlabel("frequency [Hz]")
        ax.grid(True, which="both", alpha=0.3)
    fig.suptitle(title)
    return fig
