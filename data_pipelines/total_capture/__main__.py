"""Build total_capture from a capture on disk:

    python -m data_pipelines.total_capture --manual_dir ROOT --data_dir DIR
        [--config pvh[,pvh_cams1357,...]|all] [--workers N] [--overwrite]
        [--file_format array_record|tfrecord]

``--config`` takes one builder config, several separated by commas, or ``all``: ``pvh`` (every
camera of the capture), ``pvh_cams1357`` / ``pvh_cams2468`` (camera subsets), ``mattes``.

``tfds build`` does the same in principle, but tensorflow-datasets 4.9.10's CLI imports apache_beam
at start-up, which this project does not install. array_record (the default here) is what
``tfds.data_source`` reads without TensorFlow.

``--overwrite`` rebuilds a finished version beside it and swaps the new one in only once it is
finished, so a rebuild that fails or is killed keeps the old dataset. Bad input (every file is
checked before the first frame is processed) ends the command with the list of problems and
exit status 1, without a traceback.
"""

from __future__ import annotations

import logging
import sys
import time

import tensorflow_datasets as tfds
from absl import app, flags

from data_pipelines.total_capture import publish, validate
from data_pipelines.total_capture.total_capture_dataset_builder import Builder
from tcjax.formats import totalcapture as tc
from tcjax.progress import is_terminal

_MANUAL_DIR = flags.DEFINE_string("manual_dir", None, "TotalCapture root (real or synthetic).")
_DATA_DIR = flags.DEFINE_string("data_dir", None, "tfds data directory to build into.")
_CONFIG_NAMES = [c.name for c in Builder.BUILDER_CONFIGS]
_CONFIG = flags.DEFINE_list(
    "config", ["pvh"], f"Builder configs, comma-separated: of {_CONFIG_NAMES}, or 'all'."
)
_WORKERS = flags.DEFINE_integer("workers", None, "Processes (default: CPU count).")
_OVERWRITE = flags.DEFINE_bool(
    "overwrite", False, "Rebuild a finished version (kept until the new one is finished)."
)
_FILE_FORMAT = flags.DEFINE_enum(
    "file_format", "array_record", ["array_record", "tfrecord"], "tfds file format."
)
flags.mark_flags_as_required(["manual_dir", "data_dir"])


def main(argv: list[str]) -> int:
    if len(argv) > 1:
        raise app.UsageError(f"unexpected arguments: {argv[1:]}")
    # Every INFO record (tfds's, through the 'absl' logger, included) on stderr as
    # 'LEVEL logger: message', in place of absl's handler and its WARNING threshold.
    logging.basicConfig(
        level=logging.INFO, format="%(levelname)s %(name)s: %(message)s", force=True
    )
    if not is_terminal(sys.stderr):
        # tfds's bars redraw up to ten times a second, each a record in a log file; the build's
        # own bar (tcjax.progress) and tfds's INFO lines show the progress there.
        tfds.disable_progress_bar()
    mode = (
        tfds.download.GenerateMode.REUSE_CACHE_IF_EXISTS
        if _OVERWRITE.value
        else tfds.download.GenerateMode.REUSE_DATASET_IF_EXISTS
    )
    chosen = _CONFIG_NAMES if _CONFIG.value == ["all"] else _CONFIG.value
    unknown = [c for c in chosen if c not in _CONFIG_NAMES]
    if unknown or not chosen:
        raise app.UsageError(
            f"--config: unknown builder config(s) {unknown}; expected some of {_CONFIG_NAMES}, "
            "comma-separated, or 'all'"
        )
    for config in chosen:
        builder = Builder(
            data_dir=_DATA_DIR.value,
            config=config,
            file_format=_FILE_FORMAT.value,
            num_workers=_WORKERS.value,
        )
        start = time.perf_counter()
        try:
            builder.download_and_prepare(
                download_config=tfds.download.DownloadConfig(
                    manual_dir=_MANUAL_DIR.value,
                    download_mode=mode,
                    compute_stats=tfds.download.ComputeStatsMode.SKIP,
                )
            )
        except (validate.InvalidCaptureError, tc.FormatError, publish.BuildLockedError) as e:
            # Bad input or a busy directory: the message says what to fix; a traceback would not.
            print(f"total_capture/{config}: not built: {e}", file=sys.stderr)
            return 1
        elapsed = time.perf_counter() - start
        counts = {name: split.num_examples for name, split in builder.info.splits.items()}
        print(f"total_capture/{config}: {counts} in {builder.data_dir} ({elapsed:.1f} s)")
    return 0


if __name__ == "__main__":
    app.run(main)
