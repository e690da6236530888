"""The one stage runner and the one progress protocol (monostereo.pipeline.stages).

References: the semantics of reconstruct's ``--from`` (docs/reconstruction.md): a stage before
``--from`` is reused only when the digest of its inputs is the recorded one, a missing record
is an error naming ``--from``; the records are the CRC/SHA-checked folders of ``save_stage``.
The simulation's frames are compared byte for byte with a second, reused run.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

from monostereo.cli.common import progress_line
from monostereo.errors import ConfigError, DataError
from monostereo.pipeline.stages import ProgressEvent, StageRunner, chained_digests

STAGES = ((1, "first"), (2, "second"))


@dataclass
class Rec:
    values: np.ndarray
    note: str


def _run(out, parts, *, start=1, missing="error", events=None):
    calls = []

    def stage(name, v):
        def fn():
            calls.append(name)
            return Rec(np.full(3, v), name)
        return fn

    digests = chained_digests(STAGES, parts)
    with StageRunner(out, command="test", stages=STAGES, classes={"first": Rec, "second": Rec}, digests=digests,
                     start=start, missing=missing, progress=None if events is None else events.append) as r:
        a = r.run("first", stage("first", 1.0))
        b = r.run("second", stage("second", a.values[0] + 1.0))
    return r, calls, b


def test_resume_reuses_only_stages_with_unchanged_inputs(tmp_path):
    """--from 2 with the same inputs reuses stage 1 (not called, record read back); a changed
    input of stage 1 reruns it although --from 2 was asked; --from 1 reruns everything."""
    parts = {"first": {"k": 1}, "second": {"j": 2}}
    r, calls, b = _run(tmp_path, parts)
    assert calls == ["first", "second"] and r.reused == [] and b.values[0] == 2.0
    events = []
    r, calls, b = _run(tmp_path, parts, start=2, events=events)
    assert calls == ["second"] and r.reused == ["first"] and r.rerun == ["second"] and b.values[0] == 2.0
    assert r.records["first"].note == "first"
    assert [e.kind for e in events] == ["message", "start", "end"]  # "reused", then stage 2
    r, calls, _ = _run(tmp_path, {**parts, "first": {"k": 5}}, start=2)
    assert calls == ["first", "second"] and r.start == 1 and r.requested == 2
    r, calls, _ = _run(tmp_path, parts, start=1)
    assert calls == ["first", "second"]
    assert r.summary()["stages_rerun"] == ["first", "second"]


def test_missing_record_is_an_error_or_a_rerun(tmp_path):
    """Without records, --from 2 is a DataError naming --from (reconstruct's semantics); with
    missing="rerun" (a pipeline's implicit resume) stage 1 runs; --from 3 of 2 stages is refused."""
    parts = {"first": 1}
    with pytest.raises(DataError, match="--from 1"):
        _run(tmp_path, parts, start=2)
    _, calls, _ = _run(tmp_path, parts, start=2, missing="rerun")
    assert calls == ["first", "second"]
    with pytest.raises(ConfigError, match=r"--from 3: give a stage number 1-2 \(1 first, 2 second\)"):
        _run(tmp_path, parts, start=3)


def test_progress_lines_of_the_one_protocol():
    """The CLI's plain lines: stage ends with their time, messages, items; no line at a start."""
    assert progress_line(ProgressEvent("simulate", "render", 1, 2, done=1, items=3)) == "[1/2] render 1/3"
    assert progress_line(ProgressEvent("spin", "tracks", 1, 4, message="reused")) == "[1/4] tracks: reused"
    assert progress_line(ProgressEvent("demo", "job", seconds=1.5)) == "job           1.50 s"
    assert progress_line(ProgressEvent("demo", "job")) is None


@pytest.mark.slow
def test_simulate_from_2_reuses_the_frames_byte_for_byte(tmp_path):
    """A second simulation of the same scene with --from 2 reuses the render stage (its frames
    identical byte for byte, reported reused); a changed scene key renders again."""
    from monostereo.pipeline.simulate import simulate_default

    events = []
    kw = dict(size=64, render={"samples_per_pixel": 1}, check_points={"count": 5})
    simulate_default(tmp_path / "s", **kw)
    first = (tmp_path / "s" / "frame_01.png").read_bytes()
    simulate_default(tmp_path / "s", start=2, progress=events.append, **kw)
    assert (tmp_path / "s" / "frame_01.png").read_bytes() == first
    said = [e.message for e in events if e.kind == "message"]
    assert "reused: render; rerun: truth" in said
    events.clear()
    simulate_default(tmp_path / "s", start=2, progress=events.append, **{**kw, "terrain": {"sun_elevation_deg": 20.0}})
    assert "reused: none; rerun: render, truth" in [e.message for e in events if e.kind == "message"]
    assert [e.done for e in events if e.kind == "item"] == [1, 2]


def test_item_records_resume_only_the_unfinished_items_of_the_same_inputs(tmp_path):
    """A stage that fans out keeps each finished item (stages.ItemRecords): a rerun with the same
    digest gets them back (CRC-checked records), another digest or a damaged record reruns the
    item, and clear() removes them; without an output folder nothing is kept."""
    from monostereo.pipeline.stages import ItemRecords

    kept = ItemRecords(tmp_path, "work", "digest-a", item="tile")
    for k in (1, 3):
        kept.save(k, Rec(np.full(2, float(k)), f"item {k}"))
    done = ItemRecords(tmp_path, "work", "digest-a", item="tile").finished([1, 2, 3], Rec)
    assert sorted(done) == [1, 3] and done[3].values.tolist() == [3.0, 3.0] and done[1].note == "item 1"
    assert ItemRecords(tmp_path, "work", "digest-b", item="tile").finished([1, 2, 3], Rec) == {}
    npy = tmp_path / "stages" / "work" / "stages" / "03_tile" / "values.npy"
    npy.write_bytes(npy.read_bytes()[:-8] + b"\x00" * 8)  # a damaged item reruns
    assert sorted(ItemRecords(tmp_path, "work", "digest-a", item="tile").finished([1, 2, 3], Rec)) == [1]
    kept.clear()
    assert not (tmp_path / "stages" / "work").exists()
    nowhere = ItemRecords(None, "work", "digest-a")
    nowhere.save(1, Rec(np.zeros(1), "x"))
    assert nowhere.finished([1], Rec) == {}


def test_file_writers_are_joined_before_the_records(tmp_path):
    """A stage's files submitted to the runner's writer pool are complete when the runner closes
    (the pool is joined first), and a runner without writers has none."""
    import time

    def slow_write(path):
        time.sleep(0.2)
        path.write_text("done")
        return path

    with StageRunner(tmp_path, command="test", stages=STAGES, classes={"first": Rec, "second": Rec},
                     digests=chained_digests(STAGES, {}), writers=2) as r:
        future = r.writers.submit(slow_write, tmp_path / "file.txt")
        r.run("first", lambda: Rec(np.zeros(1), "first"))
    assert future.done() and (tmp_path / "file.txt").read_text() == "done"
    with StageRunner(tmp_path, command="test", stages=STAGES, classes={"first": Rec, "second": Rec},
                     digests=chained_digests(STAGES, {})) as r:
        assert r.writers is None
