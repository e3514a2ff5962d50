"""total_capture dataset: the tfds harness on dummy_data/.

dummy_data/ is a synthetic capture in TotalCapture's layout, pruned to three sequences (s1/rom1 for
train, s1/walking2 for test and test_seen, s4/acting3 for test and test_unseen) of 5 frames, 128×72:

    python -m tcjax.synth --out /tmp/dummy --subjects 4 --frames 5 --width 128 --height 72 \
        --sequences rom1,walking2,acting3
    then keep calibration.cal, clean_plates/, s1/rom1, s1/walking2 and s4/acting3.
"""

import pytest

# The harness's build of every builder config of the dummy capture takes 43 s on 2 cores: the
# module runs in `make test-heavy`, not `make test`.
pytestmark = pytest.mark.heavy

# tfds.testing imports dill, which tensorflow-datasets does not install; say so rather than error.
pytest.importorskip("dill", reason="tfds.testing needs dill (add it to the dev extra)")

import tensorflow_datasets as tfds  # noqa: E402

from data_pipelines.total_capture import total_capture_dataset_builder  # noqa: E402


class TotalCaptureTest(tfds.testing.DatasetBuilderTestCase):
    """Both configs build from the manual dir and give the paper's splits."""

    DATASET_CLASS = total_capture_dataset_builder.Builder
    SPLITS = {"train": 5, "test": 10, "test_seen": 5, "test_unseen": 5}
    # test is the union of test_seen and test_unseen, as in the paper's protocol.
    OVERLAPPING_SPLITS = ["test", "test_seen", "test_unseen"]

    def _make_builder(self, config=None):
        # In-process: three 5-frame sequences do not pay for starting worker processes.
        return self.dataset_class(
            data_dir=self.tmp_dir, config=config, version=self.VERSION, num_workers=1
        )


if __name__ == "__main__":
    tfds.testing.test_main()
