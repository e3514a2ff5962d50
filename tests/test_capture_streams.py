"""tcjax.streams.capture (one sequence's aligned streams and mattes) and the builder's public
one-sequence build (``SequenceBuilder``), which the viewer and the benchmarks use in place of the
builder's per-sequence modules."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from data_pipelines.total_capture import sequence, skeletons
from data_pipelines.total_capture.total_capture_dataset_builder import Builder, SequenceBuilder
from tcjax.formats import totalcapture as tc
from tcjax.streams import capture as capture_lib


def test_the_default_capture_options_are_the_pvh_configs():
    """The viewer reads a sequence under ``CaptureOptions()``: every field it has is the
    ``pvh`` config's, so the recording shows that config's mattes and volumes."""
    pvh = next(c.options for c in Builder.BUILDER_CONFIGS if c.name == "pvh")
    default = capture_lib.CaptureOptions()
    for field in dataclasses.fields(capture_lib.CaptureOptions):
        assert getattr(default, field.name) == getattr(pvh, field.name), field.name


@pytest.mark.parametrize("kwargs, name", [
    ({"matte_source": "net"}, "matte_source"),
    ({"cameras": (1, 1)}, "cameras"),
    ({"matte_width": 240, "matting_width": 120}, "matting_width"),
    ({"align_policy": "middle"}, "align_policy"),
])
def test_capture_options_name_a_bad_field(kwargs, name):
    with pytest.raises(ValueError, match=name):
        capture_lib.CaptureOptions(**kwargs)


def test_sequence_inputs_name_a_camera_the_calibration_lacks(capture):
    index = tc.index_capture(capture)
    with pytest.raises(tc.FormatError, match="camera 9 was asked for"):
        capture_lib.sequence_inputs(index.get(1, "walking2"), index.calibration,
                                    capture_lib.CaptureOptions(cameras=(1, 9)))


def test_read_motion_cuts_every_stream_to_the_aligned_frames(capture):
    index = tc.index_capture(capture)
    entry = index.get(1, "walking2")
    inputs = capture_lib.sequence_inputs(entry, index.calibration, capture_lib.CaptureOptions())
    T = inputs.alignment.num_frames
    per_frame, per_sequence = capture_lib.read_motion(entry, inputs.alignment.slices)
    assert {k: v.shape[0] for k, v in per_frame.items()} == dict.fromkeys(per_frame, T)
    assert per_frame["joints"].shape[1:] == (21, 3)
    assert per_sequence["imu_bone_wxyz"].shape == per_sequence["imu_ref_wxyz"].shape == (13, 4)


def test_the_sequence_builder_builds_as_the_builder_does(capture, tmp_path):
    """``SequenceBuilder`` gives the examples ``sequence.build_sequence`` gives with the
    subject's skeleton of ``skeletons.subject_skeletons`` (what the pool runs)."""
    options = next(c.options for c in Builder.BUILDER_CONFIGS if c.name == "mattes")
    builder = SequenceBuilder(capture, options, subjects=[1])
    entry = builder.index.get(1, "walking2")
    got = list(builder.examples(builder.build(entry, tmp_path / "public")))
    skeleton = skeletons.subject_skeletons(builder.index, [1])[1]
    want = list(sequence.frame_examples(sequence.build_sequence(
        entry, builder.index.calibration, skeleton, options, tmp_path / "direct")))
    assert [k for k, _ in got] == [k for k, _ in want] and got
    for (_, a), (_, b) in zip(got, want, strict=True):
        assert a.keys() == b.keys()
        for key in a:
            np.testing.assert_array_equal(a[key], b[key], err_msg=key)
    pvh = builder.with_options(dataclasses.replace(options, output="pvh"))
    assert pvh.options.output == "pvh" and builder.options.output == "mattes"
    with pytest.raises(KeyError, match="s4"):
        builder.build(builder.index.get(4, "acting3"), tmp_path / "s4")
