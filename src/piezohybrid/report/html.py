"""The reproduction report: results.json, one PNG per figure, and report.html side by side with the thesis."""
from __future__ import annotations

import html
import json
from pathlib import Path

from ..io.atomic import atomic_path, atomic_write_text


def _row(name: str, value, pub) -> str:
    v = "-" if value is None else f"{value:.4g}"
    p = "-" if pub is None else f"{pub:.4g}"
    ratio = "-" if (value is None or pub in (None, 0)) else f"{value / pub:.3g}"
    return f"<tr><td>{html.escape(name)}</td><td>{v}</td><td>{p}</td><td>{ratio}</td></tr>"


def write_report(results, out_dir: Path, figures: bool = True) -> Path:
    """Write ``results.json``, figures and ``report.html`` into ``out_dir``; return the report's path."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    data = {"experiments": [r.to_dict() for r in results]}
    atomic_write_text(out_dir / "results.json", json.dumps(data, indent=2))
    parts = ["<!doctype html><html><head><meta charset='utf-8'><title>piezohybrid reproduction</title>",
             "<style>body{font-family:sans-serif;max-width:1100px;margin:auto}table{border-collapse:collapse}"
             "td,th{border:1px solid #ccc;padding:2px 8px;text-align:right}td:first-child{text-align:left}</style>",
             "</head><body><h1>Hybrid digital control of piezoelectric actuators: the thesis re-run on the twin</h1>",
             "<p>Every number here was measured on piezohybrid's digital twin, not on the thesis's rigs; the "
             "thesis's published values stand beside them.</p>"]
    for res in results:
        parts.append(f"<h2 id='{html.escape(res.id)}'>{html.escape(res.id)}: {html.escape(res.title)}</h2>")
        parts.append("<table><tr><th>metric</th><th>twin</th><th>thesis</th><th>twin/thesis</th></tr>")
        parts += [_row(k, v, res.published.get(k)) for k, v in res.metrics.items()]
        parts.append("</table><ul>" + "".join(f"<li>{html.escape(n)}</li>" for n in res.notes) + "</ul>")
        if figures and res.figures is not None:
            for name, fig in res.figures().items():
                fname = f"{res.id}-{name}.png"
                with atomic_path(out_dir / fname) as tmp:
                    fig.savefig(tmp, dpi=110, format="png")
                parts.append(f"<img src='{fname}' style='max-width:100%'>")
    parts.append("</body></html>")
    path = out_dir / "report.html"
    atomic_write_text(path, "\n".join(parts))
    return path
