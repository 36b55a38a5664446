"""Tests of the reproduction report (report/html.py) and the figures (report/figures.py).

``write_report`` runs on real quick results of two experiments (one without and
one with figures); the files are checked for content: results.json against
``to_dict``, the HTML table rows against the metrics and the published values,
and one PNG (by its magic bytes) per figure the result draws. The figure
functions are checked on synthetic data whose plotted values are known.
"""
import base64
import html
import json
import re

import numpy as np
import pytest
from matplotlib.figure import Figure

from piezohybrid.experiments import ExperimentResult, get
from piezohybrid.report import figures as F
from piezohybrid.report.html import write_report

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
IDS = ("ch3-sensing-resistor", "ch3-charge-displacement")


@pytest.fixture(scope="module")
def results():
    return [get(eid).run(quick=True) for eid in IDS]


@pytest.fixture(scope="module")
def report_dir(results, tmp_path_factory):
    out = tmp_path_factory.mktemp("report") / "nested" / "dir"
    path = write_report(results, out)
    assert path == out / "report.html"
    return out


def _rows(html_text):
    """{(section id, metric): (twin, thesis, ratio, band, verdict)} of the report's per-experiment tables."""
    out = {}
    for section in re.split(r'<h2 id="exp-', html_text)[1:]:
        sid = html.unescape(section.split('"', 1)[0])
        for name, twin, pub, ratio, band, verdict in re.findall(
                r'<tr class="metric"><td>([^<]*)</td><td>([^<]*)</td><td>([^<]*)</td><td>([^<]*)</td>'
                r'<td>([^<]*)</td><td class="[^"]*">([^<]*)</td>', section):
            out[(sid, html.unescape(name))] = (twin, pub, ratio, html.unescape(band), verdict)
    return out


def _summary(html_text):
    """{(experiment, metric): (twin, thesis, band, verdict)} of the summary table."""
    table = html_text.split('<table class="summary">', 1)[1].split("</table>", 1)[0]
    out, current = {}, None
    for row in re.findall(r'<tr class="summary-row" data-experiment="([^"]*)">(.*?)</tr>', table, re.S):
        eid, body = html.unescape(row[0]), row[1]
        cells = re.findall(r"<td[^>]*>(.*?)</td>", body, re.S)
        if cells and "summary-link" in cells[0]:
            cells = cells[1:]
        out[(eid, html.unescape(cells[0]))] = tuple(html.unescape(c) for c in cells[1:5])
        current = eid
    assert current is not None
    return out


def test_results_json_is_valid_and_holds_the_metrics(report_dir, results):
    text = (report_dir / "results.json").read_text(encoding="utf-8")
    data = json.loads(text, parse_constant=lambda c: pytest.fail(f"non-strict JSON constant {c}"))
    assert [e["id"] for e in data["experiments"]] == list(IDS)
    for entry, res in zip(data["experiments"], results):
        expected = json.loads(json.dumps(res.to_dict()))
        assert {k: entry[k] for k in expected} == expected
        assert set(entry["metrics"]) == set(res.metrics)
        for k, v in res.metrics.items():
            assert entry["metrics"][k] == pytest.approx(v, rel=1e-15)
    assert data["experiments"][0]["published"] == {"rs_ohm": 50.0, "min_frequency_hz": 3.0}
    prov = data["provenance"]
    import numba
    import platform
    assert prov["numpy"] == np.__version__ and prov["numba"] == numba.__version__
    assert prov["python"] == platform.python_version() and prov["piezohybrid"] == "0.1.0"
    assert set(prov["wall_time_s"]) == set(IDS)


def test_report_html_has_ids_metrics_and_published_values(report_dir, results):
    text = (report_dir / "report.html").read_text(encoding="utf-8")
    assert text.startswith("<!doctype html>") and text.rstrip().endswith("</html>")
    rows = _rows(text)
    for res in results:
        assert f'id="exp-{res.id}"' in text and res.title in text
        for name, value in res.metrics.items():
            twin, pub, ratio, _band, _verdict = rows[(res.id, name)]
            assert float(twin) == pytest.approx(value, rel=1e-3)
            if name in res.published:
                assert float(pub) == pytest.approx(res.published[name], rel=1e-3)
                assert float(ratio) == pytest.approx(value / res.published[name], rel=5e-3)  # 3 digits
            else:
                assert pub == "-" and ratio == "-"
        for note in res.notes:
            assert note in html.unescape(text)
    assert rows[("ch3-sensing-resistor", "rs_ohm")][1] == "50"
    assert rows[("ch3-sensing-resistor", "min_frequency_hz")][1] == "3"


def test_figures_as_png_and_svg_beside_the_report_and_embedded_in_it(report_dir, results):
    expected = set()
    for res in results:
        if res.figures is not None:
            expected |= {f"{res.id}-{name}" for name in res.figures()}
    assert expected == {"ch3-charge-displacement-loops"}
    assert {p.stem for p in report_dir.glob("*.png")} == expected == {p.stem for p in report_dir.glob("*.svg")}
    html_text = (report_dir / "report.html").read_text(encoding="utf-8")
    uris = re.findall(r'<img src="([^"]*)"', html_text)
    assert len(uris) == len(expected)
    for name, uri in zip(sorted(expected), uris):
        data = (report_dir / f"{name}.png").read_bytes()
        assert data[:8] == PNG_MAGIC and len(data) > 1000
        prefix = "data:image/png;base64,"
        assert uri.startswith(prefix) and base64.b64decode(uri[len(prefix):]) == data  # embedded, the same bytes
        svg = (report_dir / f"{name}.svg").read_text(encoding="utf-8")
        assert "<svg" in svg and svg.rstrip().endswith("</svg>")
    # self-contained: nothing is fetched (no URL, no file reference in src or href)
    assert not re.search(r'(src|href)="(?!data:|#)', html_text)
    assert "http://" not in html_text.replace("http://www.w3.org", "") and "https://" not in html_text
    assert not list(report_dir.glob("*.tmp*"))  # atomic writes leave no temporary files


def test_no_figures_and_rewrite(results, tmp_path):
    write_report(results, tmp_path, figures=False)
    assert not list(tmp_path.glob("*.png")) and not list(tmp_path.glob("*.svg"))
    assert "<img" not in (tmp_path / "report.html").read_text(encoding="utf-8")
    # writing again into the same directory replaces the files
    write_report(results[:1], tmp_path, figures=False)
    data = json.loads((tmp_path / "results.json").read_text(encoding="utf-8"))
    assert [e["id"] for e in data["experiments"]] == ["ch3-sensing-resistor"]


def test_html_escapes_text_and_survives_nan(tmp_path):
    res = ExperimentResult("x-<b>", "a & b", {"m": float("nan"), "z": 1.0}, {"m": 2.0, "z": 0.0},
                           ["<script>alert(1)</script>"])
    write_report([res], tmp_path)
    text = (tmp_path / "report.html").read_text(encoding="utf-8")
    assert "<script>" not in text and "&lt;script&gt;" in text
    assert "a &amp; b" in text and "x-&lt;b&gt;" in text
    rows = _rows(text)
    assert rows[("x-<b>", "z")][:3] == ("1", "0", "-")  # no division by a zero thesis value
    assert rows[("x-<b>", "m")][:3] == ("-", "2", "-")
    data = json.loads((tmp_path / "results.json").read_text(encoding="utf-8"))
    assert data["experiments"][0]["metrics"]["m"] is None


# --- verdicts: the report's against an independent check of the numbers against the bands ---------------
def _stub_results():
    """One result per experiment that declares bands, each banded metric placed by a fixed pattern inside,
    just outside or missing, so every verdict occurs."""
    from piezohybrid.experiments.bands import BANDS
    out = []
    for i, (eid, per) in enumerate(sorted(BANDS.items())):
        if eid == IDS[0]:
            continue  # its real quick result is in the same report
        metrics, published = {}, {}
        for j, (name, b) in enumerate(per.items()):
            lo, hi = b.lo, b.hi
            where = (i + j) % 4
            if where == 3:
                continue  # missing metric
            if lo is None and hi is None:
                metrics[name] = 1.0
            elif where == 0:  # inside
                metrics[name] = lo if hi is None else (hi if lo is None else 0.5 * (lo + hi))
            elif where == 1:  # above
                metrics[name] = (hi + abs(hi) * 0.01 + 1e-6) if hi is not None else lo + 1.0
            else:  # below
                metrics[name] = (lo - abs(lo) * 0.01 - 1e-6) if lo is not None else hi - 1.0
            published[name] = 2.0
        metrics["unbanded"] = 3.0
        out.append(ExperimentResult(eid, f"stub {eid}", metrics, published))
    return out


def _independent(band_lo, band_hi, value):
    if band_lo is None and band_hi is None:
        return "not judged"
    if value is None:
        return "missing"
    ok = (band_lo is None or value >= band_lo) and (band_hi is None or value <= band_hi)
    return "pass" if ok else "fail"


def test_report_verdicts_equal_an_independent_check_of_the_numbers(tmp_path, results):
    from piezohybrid.experiments.bands import BANDS
    stubs = _stub_results()
    write_report(stubs + list(results[:1]), tmp_path, figures=False)
    text = (tmp_path / "report.html").read_text(encoding="utf-8")
    rows, summary = _rows(text), _summary(text)
    seen = set()
    for res in stubs + list(results[:1]):
        per = BANDS[res.id]
        verdicts = []
        for name, b in per.items():
            expected = _independent(b.lo, b.hi, res.metrics.get(name))
            verdicts.append(expected)
            if name in res.metrics:
                assert rows[(res.id, name)][4] == expected, (res.id, name)
            if b.headline:
                assert summary[(res.id, name)][3] == expected, (res.id, name)
            seen.add(expected)
        if res.id != IDS[0]:
            assert rows[(res.id, "unbanded")][3:] == ("", "")  # no band, no verdict
        overall = ("fail" if "fail" in verdicts else "missing" if "missing" in verdicts
                   else "pass" if "pass" in verdicts else "not judged")
        after_link = text.split(f'href="#exp-{res.id}"', 1)[1]
        assert after_link.split('class="overall ', 1)[1].split('"', 1)[0] == overall, res.id
    assert seen == {"pass", "fail", "missing", "not judged"}
    # the real quick result of the sensing-resistor rule lands in both its bands
    assert rows[("ch3-sensing-resistor", "rs_ohm")][4] == "pass"
    assert rows[("ch3-sensing-resistor", "min_frequency_hz")][4] == "pass"


def test_summary_links_to_every_section(report_dir):
    text = (report_dir / "report.html").read_text(encoding="utf-8")
    links = re.findall(r'class="summary-link" href="#([^"]*)"', text)
    assert links == [f"exp-{eid}" for eid in IDS]
    for anchor in links:
        assert text.count(f'id="{anchor}"') == 1


def test_report_rerenders_from_saved_results_without_running(report_dir, tmp_path, monkeypatch, capsys):
    """`piezohybrid report results.json` rebuilds the same HTML; no experiment runs (each would raise)."""
    import shutil

    from piezohybrid import cli
    from piezohybrid.experiments import REGISTRY, Experiment, ids

    def boom(**kw):
        raise AssertionError("an experiment ran")
    for eid in ids():
        monkeypatch.setitem(REGISTRY, eid, Experiment(eid, "x", boom))
    saved = tmp_path / "saved"
    shutil.copytree(report_dir, saved)
    (saved / "report.html").unlink()
    assert cli.main(["report", str(saved / "results.json")]) == 0
    assert "report written to" in capsys.readouterr().out
    assert (saved / "report.html").read_text(encoding="utf-8") == (report_dir / "report.html").read_text(
        encoding="utf-8")
    other = tmp_path / "elsewhere" / "r.html"
    assert cli.main(["report", str(saved / "results.json"), "--out", str(other)]) == 0
    assert other.read_text(encoding="utf-8") == (report_dir / "report.html").read_text(encoding="utf-8")
    (saved / "bad.json").write_text("[1, 2]", encoding="utf-8")
    assert cli.main(["report", str(saved / "bad.json")]) == 2
    assert "expected a results.json with an 'experiments' list" in capsys.readouterr().err


def test_run_one_records_the_presets_as_used_and_the_seed():
    from piezohybrid import Twin
    from piezohybrid.experiments.base import preset_hash, run_one
    e = run_one("ch3-sensing-resistor", quick=True, seed=3, figures=False)
    assert e["presets"] == {"nec-ae0505d44h40": preset_hash(Twin("nec-ae0505d44h40").preset.values)}
    assert e["seed"] == 3 and e["quick"] is True and e["wall_time_s"] >= 0
    # an override changes the hash
    assert preset_hash(Twin("nec-ae0505d44h40", {"sensing.sensing_resistor": 51.0}).preset.values) != \
        e["presets"]["nec-ae0505d44h40"]


# --- figure functions -----------------------------------------------------------------------------
def test_creep_figure():
    t = np.linspace(0, 1, 50)
    xv, xq = 1e-6 * (1 + t), 2e-6 * np.ones_like(t)
    fig = F.creep_figure(t, xv, xq)
    assert isinstance(fig, Figure) and len(fig.axes) == 1
    lines = fig.axes[0].get_lines()
    np.testing.assert_allclose(lines[0].get_ydata(), xv * 1e6)
    np.testing.assert_allclose(lines[1].get_ydata(), xq * 1e6)


def test_loops_figure_one_axis_per_loop():
    u = np.linspace(0, 1e-5, 30)
    loops = [(u * 1e6, u, "voltage drive", "V"), (u, u, "DCA", "m"), (u, 2 * u, "third", "m")]
    fig = F.loops_figure(loops)
    assert isinstance(fig, Figure) and len(fig.axes) == 3
    assert fig.axes[0].get_xlabel() == "amplifier output [V]"
    np.testing.assert_allclose(fig.axes[1].get_lines()[0].get_xdata(), u * 1e6)  # metres shown in um
    np.testing.assert_allclose(fig.axes[2].get_lines()[0].get_ydata(), 2 * u * 1e6)
    assert len(F.loops_figure(loops[:1]).axes) == 1


def test_triangle_figure_error_of_an_affine_response_is_zero():
    t = np.linspace(0, 0.4, 200)
    ref = np.abs((t * 10) % 2 - 1) * 4e-6
    traces = {}
    for um in (4, 8, 20):
        traces[("voltage", um)] = (t, ref, 2 * ref + 1e-6 + 1e-8 * np.sin(40 * t))
        traces[("dca", um)] = (t, ref, 0.5 * ref - 3e-7)
    fig = F.triangle_figure(traces)
    assert isinstance(fig, Figure) and len(fig.axes) == 3
    for ax in fig.axes:
        volt, dca = ax.get_lines()
        np.testing.assert_allclose(dca.get_ydata(), 0.0, atol=1e-9)
        assert 0 < np.max(np.abs(volt.get_ydata())) < 0.2  # the 10 nm ripple of a ~9 um range, in %


def test_xy_figure_normalised_panels():
    x = np.linspace(-3, 5, 40)
    curves = {1: (x, 7 * x + 2), 20: (x, x**2), 100: (x, -x), 500: (x, np.sin(x))}
    fig = F.xy_figure(curves, "charge [C]", "displacement [m]")
    assert isinstance(fig, Figure) and len(fig.axes) == 4
    for ax in fig.axes:
        line = ax.get_lines()[0]
        assert np.ptp(line.get_xdata()) == pytest.approx(1.0)
        assert np.ptp(line.get_ydata()) == pytest.approx(1.0)
        assert abs(np.mean(line.get_ydata())) < 1e-12
    assert fig.axes[0].get_title() == "1 Hz"


def test_comparison_figure_bars_only_for_published_metrics():
    fig = F.comparison_figure({"a": 1.0, "b": 2.0, "c": 3.0}, {"a": 1.5, "c": None, "d": 9.0}, "cmp")
    assert isinstance(fig, Figure) and len(fig.axes) == 1
    ax = fig.axes[0]
    heights = sorted(p.get_height() for p in ax.patches)
    assert heights == [1.0, 1.5]
    assert ax.get_title() == "cmp"
    empty = F.comparison_figure({"a": 1.0}, {}, "none")
    assert len(empty.axes) == 1 and not empty.axes[0].patches


def test_experiment_figures_have_the_expected_axes(results):
    figs = results[1].figures()
    assert set(figs) == {"loops"}
    assert isinstance(figs["loops"], Figure) and len(figs["loops"].axes) == 4  # 1, 20, 100, 500 Hz


def test_free_run_figure_keeps_diverging_runs_visible_and_finite():
    y = np.sin(np.linspace(0, 6, 300))
    bad = y.copy()
    bad[150:] = np.inf
    bad[100] = np.nan
    fig = F.free_run_figure(y, {"a": {"good": y, "bad": bad}, "b": {"good": y}}, 1e-3, "t")
    axes = fig.get_axes()
    assert len(axes) == 2
    lines = axes[0].get_lines()
    assert len(lines) == 3  # measured + two predictions
    cut = lines[2].get_ydata()
    assert np.all(np.isfinite(cut)) and cut.max() <= 5 * np.ptp(y) + np.mean(y) + 1e-12
    np.testing.assert_allclose(lines[1].get_xdata()[-1], 299e-3)


def test_hybrid_figure_one_panel_per_frequency_with_both_sources():
    ns = list(range(2, 9))
    twin = {15: (0.5, [0.4] * 7), 75: (1.0, [0.9] * 7)}
    pub = {15: (0.6, [0.45] * 7), 75: (1.6, [0.85] * 7)}
    fig = F.hybrid_figure(ns, twin, pub)
    axes = fig.get_axes()
    assert [a.get_title() for a in axes] == ["15 Hz", "75 Hz"]
    labels = [line.get_label() for line in axes[1].get_lines()]
    assert "twin hybrid" in labels and "thesis hybrid" in labels
    hyb = [line for line in axes[1].get_lines() if line.get_label() == "thesis hybrid"][0]
    np.testing.assert_allclose(hyb.get_ydata(), [0.85] * 7)


def test_hybrid_sweep_figure_places_each_point_at_its_share_and_cut():
    sweep = {"0.001": {"15": {"mae_um_fuzzy": 0.2, "onestep_mae_um": 0.15, "improvement_pct": 20.0},
                       "75": {"mae_um_fuzzy": float("inf"), "onestep_mae_um": 0.3, "improvement_pct": None}},
             "0.1": {"15": {"mae_um_fuzzy": 0.4, "onestep_mae_um": 0.1, "improvement_pct": 60.0},
                     "75": {"mae_um_fuzzy": 0.5, "onestep_mae_um": 0.5, "improvement_pct": -5.0}}}
    fig = F.hybrid_sweep_figure(sweep, {15: 27.0, 75: 47.0})
    (ax,) = fig.get_axes()
    pts = sorted((float(ln.get_xdata()[0]), float(ln.get_ydata()[0])) for ln in ax.get_lines()
                 if len(ln.get_xdata()) == 1)
    # share = 1 - one-step / free run; the diverged 75 Hz point at cutoff 0.001 is left out
    np.testing.assert_allclose(pts, [(0.0, -5.0), (0.25, 20.0), (0.75, 60.0)])
    cuts = sorted(float(ln.get_ydata()[0]) for ln in ax.get_lines() if ln.get_linestyle() == ":")
    assert cuts == [27.0, 47.0]


def test_horizon_figure_log_axes_and_diverged_points_left_out():
    h = [1, 10, 100, 1000]
    fig = F.horizon_figure(h, {"a": [0.01, 0.05, 0.2, 0.3], "b": [0.02, float("inf"), float("nan"), 1.0]}, "t")
    (ax,) = fig.get_axes()
    assert ax.get_xscale() == "log" and ax.get_yscale() == "log"
    a, b = ax.get_lines()
    np.testing.assert_allclose(a.get_xdata(), h)
    np.testing.assert_allclose(b.get_xdata(), [1, 1000])
    np.testing.assert_allclose(b.get_ydata(), [0.02, 1.0])


def test_free_run_figure_cuts_only_beyond_five_ranges():
    """A prediction inside the measured range is drawn unchanged; inf is drawn at mean + 5 ranges."""
    y = np.sin(np.linspace(0, 6, 300))
    bad = 1.5 * y
    bad[200:] = np.inf
    fig = F.free_run_figure(y, {"a": {"good": y, "bad": bad}}, 1e-3, "t")
    _, good, cut = fig.get_axes()[0].get_lines()
    np.testing.assert_array_equal(good.get_ydata(), y)
    np.testing.assert_allclose(cut.get_ydata()[:200], 1.5 * y[:200])
    np.testing.assert_allclose(cut.get_ydata()[200:], np.mean(y) + 5 * np.ptp(y))
