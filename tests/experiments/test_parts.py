"""Experiments split into parts (experiments/base.py split_experiment, run_many): the parts run as tasks of their
own in the workers, are combined in the order the experiment names them (not the order they finish), and the
entries equal a serial run's apart from the wall times; a split experiment of the thesis (ch4-fuzzy-orders,
nine structures) gives the same results.json with --jobs 2 as with --jobs 1."""
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from piezohybrid import cli
from piezohybrid.errors import PiezoValueError
from piezohybrid.experiments import REGISTRY, ExperimentResult, get, ids
from piezohybrid.experiments.base import run_many, split_experiment, task_count

TOY = "ch9-toy-parts"


def _toy_parts(quick):
    return ["a", "b", "c"] if quick else ["a", "b", "c", "d"]


def _toy_part(key, quick, seed):
    if key == "a":
        time.sleep(0.3)  # the first part finishes last with two workers
    return {"key": key, "value": seed * 10 + "abcd".index(key), "pid": os.getpid()}


@pytest.fixture
def toy(monkeypatch):
    """A split experiment registered for the test (forked workers see it); its result lists the parts in the
    order combine received them."""
    ids()  # every module registered before the registry is saved
    monkeypatch.delitem(REGISTRY, TOY, raising=False)
    before = dict(REGISTRY)

    @split_experiment(TOY, "toy split experiment", _toy_parts, _toy_part)
    def toy_combine(parts, quick=False, seed=0):
        order = list(parts)
        metrics = {f"v_{k}": float(p["value"]) for k, p in parts.items()}
        return ExperimentResult(TOY, "toy", metrics, params={"order": order,
                                                             "pids": sorted({p["pid"] for p in parts.values()})})
    yield toy_combine
    REGISTRY.clear()
    REGISTRY.update(before)


def _rerun_in_a_fresh_process(request) -> bool:
    """True if this test was run again, and passed, in a fresh interpreter: this process has started numba's
    OpenMP threads (another test ran a parallel kernel here), so run_many would not fork its workers, and the
    test is about the workers. The fresh run is the test itself (a pytest of this one test id)."""
    from piezohybrid.experiments.base import fork_safe
    if fork_safe():
        return False
    root = Path(__file__).resolve().parents[2]
    r = subprocess.run([sys.executable, "-m", "pytest", "-q", "-n", "0", "-p", "no:cacheprovider", request.node.nodeid],
                       cwd=root, capture_output=True, text=True, timeout=1800)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    return True



def test_a_split_experiment_runs_its_parts_serially_in_order(toy):
    exp = get(TOY)
    assert exp.part_keys(True) == ["a", "b", "c"] and exp.part_keys(False) == ["a", "b", "c", "d"]
    r = toy(quick=True, seed=2)  # the decorated name is the serial run
    assert r.params["order"] == ["a", "b", "c"]
    assert r.metrics == {"v_a": 20.0, "v_b": 21.0, "v_c": 22.0}
    assert get(TOY).run(quick=False, seed=1).metrics == {"v_a": 10.0, "v_b": 11.0, "v_c": 12.0, "v_d": 13.0}


def test_workers_run_the_parts_and_combine_them_in_their_order(toy, request):
    if _rerun_in_a_fresh_process(request):
        return
    seen, parts_seen, serial_parts = [], [], []
    serial = run_many([TOY, "ch3-sensing-resistor"], quick=False, seed=3, figures=False, jobs=1,
                      part_progress=lambda eid, key, wall: serial_parts.append((eid, key)))
    parallel = run_many([TOY, "ch3-sensing-resistor"], quick=False, seed=3, figures=False, jobs=2,
                        progress=lambda eid, e: seen.append(eid),
                        part_progress=lambda eid, key, wall: parts_seen.append((eid, key, wall)))
    assert sorted(seen) == sorted([TOY, "ch3-sensing-resistor"])  # one progress call per experiment
    assert sorted(k for _, k, _ in parts_seen) == ["a", "b", "c", "d"] and {e for e, _, _ in parts_seen} == {TOY}
    assert dict((k, w) for _, k, w in parts_seen)["a"] >= 0.3   # its wall time: the part sleeps 0.3 s
    assert serial_parts == [(TOY, "a"), (TOY, "b"), (TOY, "c"), (TOY, "d")]   # in their order, one after another
    assert task_count([TOY, "ch3-sensing-resistor"]) == 6 and task_count([TOY], quick=True) == 4
    assert [e["id"] for e in parallel] == [TOY, "ch3-sensing-resistor"]
    for e in serial + parallel:
        e.pop("wall_time_s")
    pids = parallel[0]["params"].pop("pids")
    serial[0]["params"].pop("pids")
    assert len(pids) == 2 and os.getpid() not in pids  # the parts ran in both workers, not here
    assert parallel[0]["params"]["order"] == ["a", "b", "c", "d"]  # "a" finished last, combined first
    assert parallel == serial


def test_a_failing_part_is_reported_as_the_experiments_error(monkeypatch):
    ids()  # every module registered before the registry is saved
    monkeypatch.delitem(REGISTRY, TOY, raising=False)
    before = dict(REGISTRY)

    def bad_part(key, quick, seed):
        raise PiezoValueError(f"part {key}: expected to fail, got called")
    try:
        split_experiment(TOY, "toy", _toy_parts, bad_part)(lambda parts, quick=False, seed=0: None)
        with pytest.raises(PiezoValueError, match="part a: expected to fail"):
            run_many([TOY], quick=True, figures=False, jobs=2)
        with pytest.raises(PiezoValueError, match="registered twice"):
            split_experiment(TOY, "again", _toy_parts, bad_part)(lambda parts, quick=False, seed=0: None)
    finally:
        REGISTRY.clear()
        REGISTRY.update(before)


def test_the_thesis_experiments_that_are_split_name_their_parts():
    assert get("ch4-fuzzy-orders").part_keys(True) == [f"ry{ry}_{e}" for ry in (1, 2, 3)
                                                      for e in ("none", "uex", "both")]
    assert get("ch4-hybrid-velocity").part_keys(False) == ["r0", "r1", "r2", "r3", "r4"]
    assert get("ch4-hybrid-velocity").part_keys(True) == ["r0"]
    assert get("ch6-lowest-frequency").part_keys(False) == ["chargeamp", "gdcde", "ann", "fused"]
    assert get("ch6-tracking").part_keys(False) == ["sine", "triangle"]
    assert get("ch6-tracking").part_keys(True) == ["sine"]
    with pytest.raises(PiezoValueError, match=r"part: expected one of \['ry1_none'"):
        get("ch4-fuzzy-orders").run_part("ry4_none", True, 0)


def _without_wall_times(entries):
    for e in entries:
        e.pop("wall_time_s")
    return entries


def test_fuzzy_orders_jobs_2_gives_the_results_of_jobs_1(capsys, tmp_path, request):
    """The nine structures of ch4.2 Table 1 as parts in two workers: results.json equal to the serial run's
    apart from the wall times (the fits, free runs and horizon curves, bit for bit)."""
    if _rerun_in_a_fresh_process(request):
        return
    runs = {}
    # --jobs 2 first: numba's OpenMP threading layer cannot be forked once this process has run a parallel
    # kernel (the serial run's subclust potentials), so the workers are forked before it
    for jobs in ("2", "1"):
        out_dir = tmp_path / f"j{jobs}"
        code = cli.main(["reproduce", "--only", "ch4-fuzzy-orders", "--quick", "--json", "--jobs", jobs,
                         "--no-figures", "--out", str(out_dir)])
        out, err = capsys.readouterr()
        assert code == 0, err
        saved = json.loads((out_dir / "results.json").read_text(encoding="utf-8"))
        runs[jobs] = (_without_wall_times(json.loads(out)["experiments"]), _without_wall_times(saved["experiments"]))
    assert runs["1"] == runs["2"]
    assert runs["1"][0][0]["params"]["rules"]  # the structures' results are there


def test_experiments_run_with_one_blas_thread_and_the_count_is_restored():
    """numpy's and scipy's OpenBLAS (this venv's wheels) report one thread inside the block and their own
    count after it; a least-squares solve inside equals one made in a process started with one thread."""
    import numpy as np
    import scipy.linalg

    from piezohybrid.experiments.base import _openblas_libraries, single_threaded_blas
    libs = _openblas_libraries()
    if not libs:
        pytest.skip("no OpenBLAS loaded (another BLAS): nothing to set")
    before = [get_() for _, get_ in libs]
    for set_, _ in libs:
        set_(2)
    try:
        with single_threaded_blas() as n:
            assert n == len(libs) and [get_() for _, get_ in libs] == [1] * n
            rng = np.random.default_rng(0)
            A, y = rng.normal(size=(300, 20)), rng.normal(size=300)
            inside = scipy.linalg.lstsq(A, y, lapack_driver="gelsd")[0]
        assert [get_() for _, get_ in libs] == [2] * len(libs)
    finally:
        for (set_, _), k in zip(libs, before):
            set_(k)
    np.testing.assert_allclose(inside, np.linalg.lstsq(A, y, rcond=None)[0], rtol=1e-10)


def test_a_process_that_started_openmp_threads_runs_the_experiments_itself(toy, monkeypatch, capsys):
    """Forking after GNU OpenMP's threads started would abort the workers: run_many then runs the tasks in this
    process, says so on stderr, and gives the same entries."""
    import numba
    import numpy as np

    from piezohybrid.experiments import base

    @numba.njit(parallel=True)
    def total(a):
        s = 0.0
        for i in numba.prange(a.size):
            s += a[i]
        return s
    assert total(np.ones(8)) == 8.0  # the threading layer is started now
    assert base.fork_safe() == (numba.threading_layer() != "omp")
    monkeypatch.setattr(base, "fork_safe", lambda: False)
    first = run_many([TOY], quick=True, seed=2, figures=False, jobs=2)
    assert "one after another in this process" in capsys.readouterr().err
    assert first[0]["params"]["pids"] == [os.getpid()]  # the parts ran here
    again = run_many([TOY], quick=True, seed=2, figures=False, jobs=1)
    for e in first + again:
        e.pop("wall_time_s")
    assert first == again
