"""Build human36m from a release (real or synthetic) on disk:

    python -m data_pipelines.human36m --manual_dir ROOT --data_dir DIR [--config pvh[,crops]]
        [--overwrite]

array_record, as total_capture's (what ``tfds.data_source`` reads without TensorFlow). Bad input
ends the command with the file at fault and exit status 1, without a traceback.
"""

from __future__ import annotations

import logging
import sys
import time

import tensorflow_datasets as tfds
from absl import app, flags

from data_pipelines.human36m.human36m_dataset_builder import Builder
from tcjax.formats import human36m as h36m

_MANUAL_DIR = flags.DEFINE_string("manual_dir", None, "Human3.6M release root.")
_DATA_DIR = flags.DEFINE_string("data_dir", None, "tfds data directory to build into.")
_NAMES = [c.name for c in Builder.BUILDER_CONFIGS]
_CONFIG = flags.DEFINE_list("config", ["pvh"], f"Builder configs, of {_NAMES}.")
_OVERWRITE = flags.DEFINE_bool("overwrite", False, "Rebuild a finished version.")
flags.mark_flags_as_required(["manual_dir", "data_dir"])


def main(argv: list[str]) -> int:
    if len(argv) > 1:
        raise app.UsageError(f"unexpected arguments: {argv[1:]}")
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s",
                        force=True)
    tfds.disable_progress_bar()
    unknown = [c for c in _CONFIG.value if c not in _NAMES]
    if unknown:
        raise app.UsageError(f"--config: unknown {unknown}; expected some of {_NAMES}")
    mode = (tfds.download.GenerateMode.REUSE_CACHE_IF_EXISTS if _OVERWRITE.value
            else tfds.download.GenerateMode.REUSE_DATASET_IF_EXISTS)
    for config in _CONFIG.value:
        builder = Builder(data_dir=_DATA_DIR.value, config=config, file_format="array_record")
        start = time.perf_counter()
        try:
            builder.download_and_prepare(download_config=tfds.download.DownloadConfig(
                manual_dir=_MANUAL_DIR.value, download_mode=mode,
                compute_stats=tfds.download.ComputeStatsMode.SKIP))
        except h36m.FormatError as e:
            print(f"human36m/{config}: not built: {e}", file=sys.stderr)
            return 1
        counts = {name: s.num_examples for name, s in builder.info.splits.items()}
        print(f"human36m/{config}: {counts} in {builder.data_dir} "
              f"({time.perf_counter() - start:.1f} s)")
    return 0


if __name__ == "__main__":
    app.run(main)
