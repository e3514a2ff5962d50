"""benchmarks.temporal_headroom: the causal mean of a take's last frames."""

import numpy as np
import pytest

from benchmarks.temporal_headroom import causal_mean


def test_the_causal_mean_stays_inside_each_take_and_ignores_row_order():
    # Two takes of 4 frames, rows shuffled; the estimate of frame f of take t is 10·t + f.
    takes = np.array(["a", "b", "a", "b", "a", "a", "b", "b"])
    frames = np.array([3, 0, 0, 2, 2, 1, 1, 3])
    values = np.where(takes == "a", 0, 10) + frames
    est = np.broadcast_to(values[:, None, None], (8, 2, 3)).astype(np.float32)
    np.testing.assert_array_equal(causal_mean(est, takes, frames, 1), est)
    got = causal_mean(est, takes, frames, 3)[:, 0, 0]
    # Frame f averages frames max(0, f-2)..f of its own take only.
    want = np.array([np.mean(np.arange(max(0, f - 2), f + 1)) for f in frames])
    np.testing.assert_allclose(got, np.where(takes == "a", 0, 10) + want)
    with pytest.raises(ValueError, match="length"):
        causal_mean(est, takes, frames, 0)
