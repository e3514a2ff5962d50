"""tcjax.training.records: each Source's records, the frames that have one, and the Feed's
windows and crops."""

from __future__ import annotations

import numpy as np
import pytest

from tcjax.data import input as tcinput
from tcjax.training import stages
from tcjax.training.records import Feed, Source, cache_splits
from tests.fake_capture import FakeCapture, FakeCrops


@pytest.fixture(scope="module")
def feed(tmp_path_factory):
    """Two takes of 6 frames, the last 2 of each held out; a crops dataset of the first take
    alone."""
    cache = tmp_path_factory.mktemp("cache")
    source = FakeCapture(subjects=(1,), sequences=("walking1", "acting1"), num_frames=6)
    crops = FakeCrops(FakeCapture(subjects=(1,), sequences=("walking1",), num_frames=6),
                      crop_size=16)
    frames = cache_splits(cache, {"train": source}, batch_size=4, worker_count=0, what="test")
    crop_frames = cache_splits(cache / "crops", {"train": crops}, batch_size=4, worker_count=0,
                               what="test")
    held_out = frames["train"]["frame"][:] >= 4
    return Feed({"train": source}, frames, "train", held_out, {"train": crops}, crop_frames,
                "total_capture/crops")


def _index(feed):
    index = feed.frames["train"].index()
    return [(str(q), int(f)) for q, f in zip(index.sequence, index.frame, strict=True)]


def test_volume_records_are_the_dataset_examples_of_the_rows(feed):
    records = Source.VOLUME.records(feed, "train", np.array([3, 0]), look_back=1)
    assert len(records) == 2
    assert records[0]["frame"] == feed.sources["train"][3]["frame"]
    assert Source.VOLUME.records(feed, "train", None, look_back=1) is feed.sources["train"]
    assert isinstance(Source.VOLUME.operations[0], tcinput.VolumeRecord)
    assert Source.WINDOWS.operations == () == Source.CROPS.operations
    assert Source.VOLUME.has_record(feed, "train").all()


def test_windows_end_at_their_frame_and_validation_never_looks_back_into_training(feed):
    keys = _index(feed)
    windows = feed.windows("train", 3)
    for row, window in enumerate(windows):
        assert window[-1] == row
        assert {keys[r][0] for r in window} == {keys[row][0]}  # within the take
        if feed.held_out[row]:
            assert feed.held_out[window].all(), (row, window)
    arrays = [np.arange(len(keys) * 63, dtype=np.float32).reshape(len(keys), 21, 3)]
    records = Source.WINDOWS.records(feed, "train", np.array([5]), look_back=3, arrays=arrays)
    assert records[0]["inputs"].shape == (3, 1, 21, 3)
    centre = feed.frames["train"]["centre"][5]  # relative to the window's last frame
    np.testing.assert_allclose(records[0]["inputs"][:, 0], arrays[0][windows[5]] - centre,
                               rtol=1e-6)


def test_crop_records_are_views_for_training_and_frames_after(feed):
    has = Source.CROPS.has_record(feed, "train")
    keys = _index(feed)
    assert has.tolist() == [q == "walking1" for q, _ in keys]
    rows = np.flatnonzero(has)[:2]
    views = Source.CROPS.records(feed, "train", rows, look_back=1, training=True)
    assert len(views) == 2 * 4 and views[1]["crop"].shape == (16, 16, 3)
    whole = Source.CROPS.records(feed, "train", rows, look_back=1)
    assert len(whole) == 2 and whole[0]["crops"].shape == (4, 16, 16, 3)
    crop_example = feed.crop_sources["train"][int(feed.crop_rows["train"][rows[0]])]
    assert (str(crop_example["sequence"], "ascii"), int(crop_example["frame"])) == keys[rows[0]]


def test_crops_never_opened_are_named_and_needed_by_the_cpm_alone(feed):
    bare = Feed(feed.sources, feed.frames, "train", feed.held_out, crops_name="total_capture/crops")
    with pytest.raises(FileNotFoundError, match=r"no crops dataset .*total_capture/crops"):
        Source.CROPS.has_record(bare, "train")
    needing = [stage.name for stage in stages.STAGES if stage.source.needs_crops]
    assert needing == ["cpm"]
    assert [s for s in Source if s.has_views] == [Source.CROPS]


def test_a_stage_reads_streams_exactly_when_its_records_are_their_windows():
    pvh = stages.STAGES[0]
    for source, reads in ((Source.VOLUME, (stages.Stream.PVH,)), (Source.WINDOWS, ())):
        with pytest.raises(ValueError, match="reads streams exactly when"):
            stages.Stage("x", "pvh", reads, stages.Stream.PVH, pvh.make_task, pvh.look_back,
                         source)
    assert stages.STAGES[1].source == "windows"  # a StrEnum: compares as its value
