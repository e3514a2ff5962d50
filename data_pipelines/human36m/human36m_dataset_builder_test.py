"""human36m dataset: the tfds harness on dummy_data/.

dummy_data/ is a synthetic release in Human3.6M's layout (S1 for train, S11 for test; actions
Directions and Photo, both sub-actions; 12 pose frames, 64 × 64 / 64 × 66 pixels)::

    python -m tcjax.synth.human36m --out dummy_data --subjects 1,11 --actions Directions,Photo \
        --frames 12 --width 64 --height 64

S1 spells Photo ``TakingPhoto`` (renamed), S11 ``Directions`` has the release's corrupt video
(skipped), and some views are 1 or 3 frames short (trimmed): train is 4 sequences, test 3.
"""

import pytest

# The harness's build of both builder configs takes 16-19 s on 2 cores: the module runs in
# `make test-heavy`, not `make test`.
pytestmark = pytest.mark.heavy

pytest.importorskip("dill", reason="tfds.testing needs dill (add it to the dev extra)")
pytest.importorskip("cdflib", reason="the .[h36m] extra")

import tensorflow_datasets as tfds  # noqa: E402

from data_pipelines.human36m import human36m_dataset_builder  # noqa: E402


class Human36mTest(tfds.testing.DatasetBuilderTestCase):
    """Both configs build from the manual dir and give the protocol's splits."""

    DATASET_CLASS = human36m_dataset_builder.Builder
    SPLITS = {"train": 10, "test": 7}


if __name__ == "__main__":
    tfds.testing.test_main()
