"""Progress on stderr (report/progress.py): a tqdm bar on a terminal, one line per step otherwise, nothing when
quiet; and through the CLI, `reproduce --json` keeps stdout valid JSON with the progress on stderr."""
import io
import json

import pytest

from piezohybrid import cli
from piezohybrid.report.progress import Progress


class _Tty(io.StringIO):
    def isatty(self):
        return True


def test_lines_when_not_a_terminal():
    s = io.StringIO()
    with Progress(3, "job", stream=s) as p:
        assert p.mode == "lines"
        for label in ("a", "b", "c"):
            p.start(label)
            p.step(label)
    lines = s.getvalue().splitlines()
    assert [line.split(" (")[0] for line in lines] == ["job: [1/3] a", "job: [2/3] b", "job: [3/3] c"]
    assert all(line.endswith("s elapsed)") for line in lines)


def test_bar_on_a_terminal_and_nothing_when_quiet():
    s = _Tty()
    with Progress(2, "job", stream=s) as p:
        assert p.mode == "bar"
        p.step("a")
        p.step("b")
    out = s.getvalue()
    assert "\r" in out and "job" in out and "2/2" in out and "100%" in out
    q = _Tty()
    with Progress(2, "job", mode="quiet", stream=q) as p:
        p.step("a")
    assert q.getvalue() == ""
    with pytest.raises(ValueError, match="expected auto, bar, lines or quiet, got 'loud'"):
        Progress(1, "x", mode="loud")


IDS = ["ch3-sensing-resistor", "ch3-charge-displacement"]


def _run(capsys, *argv):
    code = cli.main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def test_reproduce_json_stdout_is_json_and_progress_is_on_stderr(capsys):
    code, out, err = _run(capsys, "reproduce", "--only", *IDS, "--quick", "--json", "--jobs", "1")
    assert code == 0
    data = json.loads(out)  # nothing but the JSON document
    assert [e["id"] for e in data["experiments"]] == IDS
    lines = err.strip().splitlines()
    assert [line.split(" (")[0] for line in lines] == [f"reproduce: [{i}/2] {eid}" for i, eid in enumerate(IDS, 1)]
    code, out, err = _run(capsys, "reproduce", "--only", *IDS[:1], "--json", "--quiet")
    assert code == 0 and err == "" and json.loads(out)["experiments"][0]["id"] == IDS[0]


def _without_wall_times(data):
    for e in data["experiments"]:
        e.pop("wall_time_s")
    return data


def test_reproduce_jobs_2_gives_the_results_of_jobs_1(capsys, tmp_path):
    """Two quick experiments in two processes: results.json equal to the serial run's apart from wall times
    (and the provenance's date and jobs)."""
    runs = {}
    for jobs in ("1", "2"):
        out_dir = tmp_path / f"j{jobs}"
        code, out, err = _run(capsys, "reproduce", "--only", *IDS, "--quick", "--json", "--jobs", jobs,
                              "--out", str(out_dir))
        assert code == 0, err
        saved = json.loads((out_dir / "results.json").read_text(encoding="utf-8"))
        assert saved["provenance"]["jobs"] == int(jobs)
        runs[jobs] = (_without_wall_times(json.loads(out)), _without_wall_times(saved)["experiments"])
        assert {p.name for p in out_dir.glob("*.png")} == {"ch3-charge-displacement-loops.png"}
    assert runs["1"] == runs["2"]
    code, out, err = _run(capsys, "reproduce", "--only", IDS[0], "--jobs", "0")
    assert code == 2 and "--jobs: expected an integer >= 1, got 0" in err


# --- bench (issue 16 item 4): one progress step per measurement on stderr, --json stdout stays JSON ----------
def _stub_bench(monkeypatch):
    """The bench's measurements replaced by fixed numbers (no timing runs): the progress wiring alone."""
    import numba

    from piezohybrid import bench
    comp = {"kernel_s_per_step": 2e-7, "simulate_s_per_step": 2.5e-7, "handwritten_s_per_step": 1.8e-7,
            "simulated_s": 1.0}
    batch = {"batch_setup_s_per_member": 2e-4, "single_s_per_member_step": 2e-7,
             "single_sim_s_per_member_step": 1.8e-7, "batch_gain_sweep_s_per_member_step": 5e-8,
             "single_gain_sweep_s_per_member_step": 2e-7}
    for threads in {1, numba.get_num_threads()}:
        for kernel in bench.BATCH_KERNELS:
            batch[f"batch_{kernel}_{threads}_threads_s_per_member_step"] = 5e-8
            batch[f"batch_{kernel}_{threads}_threads_sim_s_per_member_step"] = 4e-8
    monkeypatch.setattr(bench, "bench_compiled", lambda duration: dict(comp))
    monkeypatch.setattr(bench, "bench_python", lambda steps: 1e-4)
    monkeypatch.setattr(bench, "bench_control_python", lambda steps: 2e-4)
    monkeypatch.setattr(bench, "bench_control", lambda steps: 2e-5)
    monkeypatch.setattr(bench, "bench_user_drive", lambda d: {"builtin_s_per_step": 2e-7, "user_s_per_step": 2e-7})
    monkeypatch.setattr(bench, "bench_batch", lambda members, steps: dict(batch))
    monkeypatch.setattr(bench, "bench_fused", lambda d: {"dca_s_per_step": 2e-7, "fused_s_per_step": 3e-7})
    monkeypatch.setattr(bench, "bench_cold_start", lambda: 1.0)
    return bench


def test_bench_progress_is_on_stderr_one_line_per_measurement_and_quiet_is_silent(capsys, monkeypatch):
    bench = _stub_bench(monkeypatch)
    code, out, err = _run(capsys, "bench", "--json", "--quick")
    assert code == 0
    report = json.loads(out)  # nothing but the JSON document on stdout
    assert report["results"]["compiled_vs_python"] == pytest.approx(1e-4 / 2.5e-7)
    lines = err.strip().splitlines()
    n = bench.BENCH_STEPS
    assert n == 1 + 4 * bench.ROUNDS + 4
    assert [line.split("] ")[0] for line in lines] == [f"bench: [{i}/{n}" for i in range(1, n + 1)]
    assert lines[0].startswith(f"bench: [1/{n}] compiled loop") and lines[-1].startswith(f"bench: [{n}/{n}] cold start")
    code, out, err = _run(capsys, "bench", "--json", "--quick", "--quiet")
    assert code == 0 and err == "" and json.loads(out)["results"]
    code, out, err = _run(capsys, "bench", "--quick")  # the text table on stdout, the progress beside it
    assert code == 0 and "compiled_vs_python" in out and "bench: [" not in out and len(err.splitlines()) == n
