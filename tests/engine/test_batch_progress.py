"""Progress of batch runs (engine/batch.py, issue 16 item 4): one compiled call and one progress step per chunk
of members, never per sample; every member's record equals the one-call run bit for bit, whatever the kernel
and however the chunks cut the blocks of 8; the lines go to stderr only, nothing with "quiet"."""
import io

import pytest

from piezohybrid import signals
from piezohybrid.drive import DCA, VoltageDrive
from piezohybrid.engine.batch import simulate_batch
from piezohybrid.errors import PiezoTypeError, PiezoValueError
from piezohybrid.report.progress import Progress


@pytest.fixture(scope="module")
def members(stack):
    """20 members whose sensing resistor and DCA gain differ: blocks of 8 cut unevenly by chunks of 8 or 12."""
    return [(stack.with_overrides({"sensing.sensing_resistor": 40.0 + 2.0 * i}), DCA(gain_fraction=0.3 + 0.02 * i))
            for i in range(20)]


@pytest.fixture(scope="module")
def ref(stack):
    return signals.sine(0.004, stack.sample_time, 100.0, 3e-6, offset=3e-6)


class _Steps:
    def __init__(self):
        self.labels = []

    def step(self, label):
        self.labels.append(label)


@pytest.mark.parametrize("kernel", ["stack8", "members", "auto"])
@pytest.mark.parametrize("chunk", [8, 12, 20, 64])
def test_chunked_runs_equal_one_call_member_by_member(members, ref, kernel, chunk, assert_batches_equal):
    kw = dict(reference_kind="displacement", seed=4, record=("x_sensor", "v_amp", "vs_meas"), kernel=kernel)
    whole = simulate_batch(members, ref, **kw)
    steps = _Steps()
    parts = simulate_batch(members, ref, progress=steps, chunk=chunk, **kw)
    assert_batches_equal(whole, parts)
    assert (parts.kernel, parts.kernel_note, parts.rerun) == (whole.kernel, whole.kernel_note, whole.rerun)
    n = -(-20 // chunk)  # ceil: the last chunk holds the rest
    ends = [min(20, (i + 1) * chunk) for i in range(n)]
    assert steps.labels == [f"members {b}/20 ({whole.kernel})" for b in ends]


def test_auto_keeps_its_note_when_it_falls_back(stack, ref, assert_batches_equal):
    """A batch stack8 does not cover (the voltage drive): every chunk runs the members kernel, and the
    result says why, as the one-call run does."""
    members = [(stack.with_overrides({"sensing.sensing_resistor": 40.0 + i}), VoltageDrive()) for i in range(5)]
    whole = simulate_batch(members, ref, seed=1)
    parts = simulate_batch(members, ref, seed=1, progress=_Steps(), chunk=2)
    assert_batches_equal(whole, parts)
    assert parts.kernel == whole.kernel == "members" and parts.kernel_note == whole.kernel_note != ""


def test_progress_lines_go_to_stderr_only_and_quiet_prints_nothing(members, ref, capsys):
    simulate_batch(members, ref, reference_kind="displacement", progress="lines", chunk=8)
    out, err = capsys.readouterr()
    assert out == ""
    assert [line.split(" (")[0] for line in err.splitlines()] == [
        "batch: [1/3] members 8/20", "batch: [2/3] members 16/20", "batch: [3/3] members 20/20"]
    simulate_batch(members, ref, reference_kind="displacement", progress="quiet", chunk=8)
    assert capsys.readouterr() == ("", "")
    simulate_batch(members, ref, reference_kind="displacement")  # no progress asked: nothing either
    assert capsys.readouterr() == ("", "")


def test_a_progress_object_of_the_projects_kind(members, ref):
    s = io.StringIO()
    with Progress(2, "sweep", mode="lines", stream=s) as bar:
        simulate_batch(members[:16], ref, reference_kind="displacement", progress=bar, chunk=8)
    assert [line.split(" (")[0] for line in s.getvalue().splitlines()] == [
        "sweep: [1/2] members 8/16", "sweep: [2/2] members 16/16"]


def test_bad_progress_and_chunk_are_refused_naming_the_field(members, ref):
    with pytest.raises(PiezoTypeError, match="progress: expected None, a progress mode or an object with step"):
        simulate_batch(members[:2], ref, reference_kind="displacement", progress=3)
    with pytest.raises(ValueError, match="expected auto, bar, lines or quiet, got 'loud'"):
        simulate_batch(members[:2], ref, reference_kind="displacement", progress="loud")
    with pytest.raises(PiezoValueError, match="chunk"):
        simulate_batch(members[:2], ref, reference_kind="displacement", progress=_Steps(), chunk=0)
