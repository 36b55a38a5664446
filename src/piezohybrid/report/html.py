"""The reproduction report: results.json, each figure as PNG and SVG, and one self-contained report.html.

The HTML is rendered from ``templates/report.html.j2`` (jinja2, autoescaped); its
figures are embedded as data URIs, so the file needs no network and no files
beside it. Re-rendering (:func:`render_saved`) reads results.json and the PNGs
it names, so a report can be rebuilt without running anything.
"""
from __future__ import annotations

import base64
import datetime as _dt
import io
import json
import math
import os
import platform
import subprocess
import sys
from pathlib import Path
from typing import Any, Iterable

from ..errors import PiezoValueError
from ..experiments import bands as B
from ..io.atomic import atomic_write_bytes, atomic_write_text
from .captions import caption

RESULTS_FORMAT = "piezohybrid-results"


def draw_figures(figs: dict[str, Any]) -> list[dict[str, Any]]:
    """Each matplotlib figure as {name, png, svg} (bytes; PNG at 110 dpi)."""
    out = []
    for name, fig in figs.items():
        png, svg = io.BytesIO(), io.BytesIO()
        fig.savefig(png, dpi=110, format="png")
        fig.savefig(svg, format="svg", metadata={"Date": None})
        out.append({"name": name, "png": png.getvalue(), "svg": svg.getvalue()})
    return out


def entry_of(result, figures: bool = True) -> dict[str, Any]:
    """The report entry of an ExperimentResult (see experiments.base.run_one), its figures drawn here."""
    entry = result.to_dict()
    entry.setdefault("wall_time_s", result.params.get("wall_time_s"))
    if figures and result.figures is not None:
        entry["figures"] = draw_figures(result.figures())
    return entry


def provenance(entries: Iterable[dict[str, Any]], jobs: int | None = None) -> dict[str, Any]:
    """What produced the results: versions, commit, date, machine, seeds, presets and wall times."""
    import numba
    import numpy

    from .. import __version__
    entries = list(entries)
    # one name per distinct preset as used over all experiments: an entry's 'name#2' is only its own second
    # variant, so the variants are renumbered here in the order the entries first use them
    presets: dict[str, str] = {}
    for e in entries:
        for name, h in (e.get("presets") or {}).items():
            if h in presets.values():
                continue
            base, k = name.split("#")[0], 2
            key = base
            while key in presets:
                key, k = f"{base}#{k}", k + 1
            presets[key] = h
    return {"piezohybrid": __version__, "git_commit": _git_commit(),
            "date_utc": _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%d %H:%M:%S UTC"),
            "python": platform.python_version(), "numpy": numpy.__version__, "numba": numba.__version__,
            "platform": platform.platform(), "cpu": _cpu(), "cores": os.cpu_count(), "jobs": jobs,
            "seeds": sorted({e.get("seed") for e in entries if e.get("seed") is not None}),
            "quick": sorted({bool(e.get("quick")) for e in entries if "quick" in e}),
            "presets": dict(sorted(presets.items())),
            "wall_time_s": {e["id"]: e.get("wall_time_s") for e in entries}}


def _git_commit() -> str | None:
    """The commit of the source tree the package was imported from, if it is a git checkout."""
    here = Path(__file__).resolve().parent
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], cwd=here, capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return None
    if out.returncode != 0:
        return None
    dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=here,
                           capture_output=True, text=True, timeout=10).stdout.strip()
    return out.stdout.strip() + (" (with uncommitted changes)" if dirty else "")


def _cpu() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def write_report(results, out_dir: Path, figures: bool = True, provenance_info: dict | None = None) -> Path:
    """Write results.json, each figure as ``{id}-{name}.png`` and ``.svg``, and report.html into ``out_dir``.

    ``results``: ExperimentResults or entries of experiments.base.run_one. Returns the report's path.
    """
    entries = [r if isinstance(r, dict) else entry_of(r, figures) for r in results]
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    prov = provenance_info or provenance(entries)
    saved = []
    for e in entries:
        e = dict(e)
        figs = e.pop("figures", None)
        if not figures:
            figs = None
        if figs:
            e["figure_files"] = []
            for f in figs:
                base = f"{e['id']}-{f['name']}"
                atomic_write_bytes(out_dir / f"{base}.png", f["png"])
                atomic_write_bytes(out_dir / f"{base}.svg", f["svg"])
                e["figure_files"].append({"name": f["name"], "png": f"{base}.png", "svg": f"{base}.svg"})
        e["verdicts"] = B.judge(e)
        saved.append(e)
    data = {"format": RESULTS_FORMAT, "version": 1, "provenance": prov, "experiments": saved}
    atomic_write_text(out_dir / "results.json", json.dumps(data, indent=2, allow_nan=False))
    return _render(data, out_dir, out_dir / "report.html")


def render_saved(results_json: Path, out: Path | None = None) -> Path:
    """Re-render report.html from a saved results.json (and the PNGs beside it) without running anything.

    ``out``: the HTML file to write (default: report.html beside results.json).
    """
    results_json = Path(results_json)
    try:
        data = json.loads(results_json.read_text(encoding="utf-8"))
    except json.JSONDecodeError as exc:
        raise PiezoValueError(f"{results_json}: expected a results.json, got invalid JSON ({exc})") from None
    if not isinstance(data, dict) or not isinstance(data.get("experiments"), list):
        raise PiezoValueError(f"{results_json}: expected a results.json with an 'experiments' list, got "
                              f"{type(data).__name__}")
    data.setdefault("provenance", {})
    out = results_json.parent / "report.html" if out is None else Path(out)
    return _render(data, results_json.parent, out)


def _fmt(v) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        return str(v)
    return f"{v:.4g}"


def _ratio(v, p) -> str:
    if not isinstance(v, (int, float)) or not isinstance(p, (int, float)) or p == 0 or v is None:
        return "-"
    if not math.isfinite(v):
        return "-"
    return f"{v / p:.3g}"


def _data_uri(path: Path) -> str | None:
    try:
        raw = path.read_bytes()
    except OSError:
        return None
    return "data:image/png;base64," + base64.b64encode(raw).decode("ascii")


def _what_was_run(e: dict[str, Any]) -> list[tuple[str, str]]:
    """The scalar parameters of a run (drive, preset, signal, sampling as the experiment records them)."""
    rows = [(k, _fmt(v)) for k, v in (e.get("params") or {}).items()
            if v is None or isinstance(v, (int, float, str, bool))]
    rows += [(f"preset {name}", f"sha256 {h}") for name, h in (e.get("presets") or {}).items()]
    if "seed" in e:
        rows.append(("seed", str(e["seed"])))
    if "quick" in e:
        rows.append(("mode", "quick" if e["quick"] else "full"))
    return rows


def _render(data: dict[str, Any], fig_dir: Path, out: Path) -> Path:
    import jinja2
    env = jinja2.Environment(loader=jinja2.PackageLoader("piezohybrid.report", "templates"),
                             autoescape=True, undefined=jinja2.StrictUndefined, trim_blocks=True,
                             lstrip_blocks=True)
    env.filters["fmt"] = _fmt
    sections = []
    for e in data["experiments"]:
        verdicts = B.judge(e)
        by_metric = {r["metric"]: r for r in verdicts}
        rows = []
        for name, value in (e.get("metrics") or {}).items():
            pub = (e.get("published") or {}).get(name)
            band = by_metric.get(name)
            rows.append({"name": name, "twin": _fmt(value), "thesis": _fmt(pub), "ratio": _ratio(value, pub),
                         "band": band["band"] if band else "", "verdict": band["verdict"] if band else "",
                         "reason": f"{band['kind']}: {band['reason']}" if band else ""})
        figs = []
        for f in e.get("figure_files") or []:
            uri = _data_uri(fig_dir / f["png"])
            if uri is not None:
                figs.append({"name": f["name"], "uri": uri, "png": f["png"], "svg": f["svg"],
                             "caption": caption(e["id"], f["name"])})
        headline = [r for r in verdicts if r["headline"]] or [r for r in verdicts if r["verdict"] != B.NOT_JUDGED][:2]
        sections.append({"id": e["id"], "anchor": "exp-" + e["id"], "title": e.get("title", ""),
                         "rows": rows, "notes": e.get("notes") or [], "figures": figs, "run": _what_was_run(e),
                         "verdicts": verdicts, "headline": headline, "overall": B.overall(verdicts),
                         "wall_time_s": e.get("wall_time_s")})
    prov = data.get("provenance") or {}
    prov_rows = [(k, v if isinstance(v, str) else json.dumps(v)) for k, v in prov.items()
                 if k not in ("presets", "wall_time_s")]
    text = env.get_template("report.html.j2").render(sections=sections, provenance=prov_rows,
                                                    presets=(prov.get("presets") or {}),
                                                    generator=f"piezohybrid, Python {sys.version.split()[0]}")
    out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out, text)
    return out
