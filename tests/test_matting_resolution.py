"""BuildOptions.matting_width: background subtraction on frames area-downsampled first; the
same mattes as the default where the videos are no wider than it."""

from __future__ import annotations

import numpy as np
import pytest

from data_pipelines.total_capture.options import BuildOptions
from tcjax.formats import totalcapture as tc
from tcjax.streams import capture as capture_lib
from tcjax.streams import volumes as volumes_lib


def _mattes(capture, options):
    index = tc.index_capture(capture)
    entry = index.get(1, "walking2")
    inputs = capture_lib.sequence_inputs(entry, index.calibration, options)
    streams = capture_lib.frame_mattes(entry, inputs.matte_source, options,
                                       inputs.alignment.slices, inputs.numbers)
    hw, _ = volumes_lib.working_cameras(inputs.cams, options.matte_width)
    return [[m for m in s] for s in streams], hw


def test_a_matting_width_mattes_the_downsampled_frames(capture):
    """The dummy capture's videos are 128 wide. Matted at 96, the mattes are 96 wide and show the
    same performer (their downsampled mattes correlate), but less of it: the option's documented
    cost (at 64, half the frames lose the performer altogether)."""
    full, hw = _mattes(capture, BuildOptions(matte_width=64))
    small, _ = _mattes(capture, BuildOptions(matte_width=64, matting_width=96))
    assert hw == (36, 64)
    assert full[0][0].shape == (72, 128) and small[0][0].shape == (54, 96)
    down = volumes_lib.downsample_matte
    a = np.stack([[down(m, hw) for m in cam] for cam in full]).astype(float)
    b = np.stack([[down(m, hw) for m in cam] for cam in small]).astype(float)
    assert np.corrcoef(a.ravel(), b.ravel())[0, 1] > 0.7
    assert 0.2 < b.sum() / a.sum() < 0.9


def test_both_routes_agree_where_the_videos_are_no_wider_than_the_working_size(capture):
    video, _ = _mattes(capture, BuildOptions())  # 240 wide working mattes, 128 wide videos
    working, _ = _mattes(capture, BuildOptions(matting_width=240))
    for a, b in zip(video, working, strict=True):
        np.testing.assert_array_equal(np.stack(a), np.stack(b))


def test_a_matting_width_below_the_matte_width_is_named():
    with pytest.raises(ValueError, match="matting_width: expected None or a width of at least"):
        BuildOptions(matte_width=240, matting_width=120)
