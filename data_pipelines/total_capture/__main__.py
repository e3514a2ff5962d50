"""Build total_capture from a capture on disk:

    python -m data_pipelines.total_capture --manual_dir ROOT --data_dir DIR
        [--config pvh[,pvh_cams1357,...]|all] [--workers N] [--overwrite]
        [--file_format array_record|tfrecord]
        [--beam_pipeline_options runner=DirectRunner,direct_num_workers=2,...]

``--config`` takes one builder config, several separated by commas, or ``all``: ``pvh`` (every
camera of the capture), ``pvh_cams1357`` / ``pvh_cams2468`` (camera subsets), ``mattes``.

``--beam_pipeline_options`` builds the sequences on Apache Beam (the beam extra) instead of the
process pool, as ``tfds build``'s flag of the same name: comma-separated Beam flags without their
``--`` (``runner=DirectRunner,direct_num_workers=2,direct_running_mode=multi_processing``, or a
Dataflow, Spark or Flink runner's; docs/scale.md, "Building the dataset on Apache Beam");
``--workers`` is then unused.
``tfds build data_pipelines/total_capture --file_format array_record`` works too with the beam
extra installed (tensorflow-datasets 4.9.10's CLI imports apache_beam and mlcroissant at start-up,
and writes tfrecord unless told). array_record (the default here) is what ``tfds.data_source``
reads without TensorFlow.

Configs built by one command share the performer centres they find (``sequence.SharedCentres``,
in a directory under ``--data_dir`` that lives as long as the command): configs that read the
mattes anyway build first, and ``crops`` after them reads no mattes (the demo's ``pvh,crops``:
the crops config then skips the matting and the centre search it would do alone). Not on Beam,
whose workers need not share a filesystem.

``--overwrite`` rebuilds a finished version beside it and swaps the new one in only once it is
finished, so a rebuild that fails or is killed keeps the old dataset. Bad input (every file is
checked before the first frame is processed) ends the command with the list of problems and
exit status 1, without a traceback.
"""

from __future__ import annotations

import contextlib
import logging
import os
import shutil
import sys
import tempfile
import time
from collections.abc import Iterator

import tensorflow_datasets as tfds
from absl import app, flags

from data_pipelines.total_capture import publish, validate
from data_pipelines.total_capture.total_capture_dataset_builder import Builder, build_order
from tcjax.formats import totalcapture as tc
from tcjax.util.progress import is_terminal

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
_BEAM_OPTIONS = flags.DEFINE_string(
    "beam_pipeline_options",
    None,
    "Build on Apache Beam with these comma-separated pipeline options (no leading --), e.g. "
    "runner=DirectRunner,direct_num_workers=2,direct_running_mode=multi_processing.",
)
flags.mark_flags_as_required(["manual_dir", "data_dir"])


def beam_options(value: str | None):
    """``--beam_pipeline_options``'s value as Beam ``PipelineOptions`` (None for None), parsed
    as ``tfds build`` parses its flag of that name; UsageError naming the flag when apache_beam
    is not installed or the value is empty."""
    if value is None:
        return None
    if not value.strip():
        raise app.UsageError("--beam_pipeline_options: empty; leave the flag out to use the pool")
    try:
        from apache_beam.options.pipeline_options import PipelineOptions
    except ImportError as e:
        raise app.UsageError(
            "--beam_pipeline_options: apache_beam is not installed; install the beam extra "
            f"(pip install -c constraints.txt -e '.[beam]') ({e})"
        ) from e
    return PipelineOptions(flags=[f"--{opt}" for opt in value.split(",")])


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
        # own bar (tcjax.util.progress) and tfds's INFO lines show the progress there.
        tfds.disable_progress_bar()
    mode = (
        tfds.download.GenerateMode.REUSE_CACHE_IF_EXISTS
        if _OVERWRITE.value
        else tfds.download.GenerateMode.REUSE_DATASET_IF_EXISTS
    )
    pipeline_options = beam_options(_BEAM_OPTIONS.value)
    chosen = _CONFIG_NAMES if _CONFIG.value == ["all"] else _CONFIG.value
    unknown = [c for c in chosen if c not in _CONFIG_NAMES]
    if unknown or not chosen:
        raise app.UsageError(
            f"--config: unknown builder config(s) {unknown}; expected some of {_CONFIG_NAMES}, "
            "comma-separated, or 'all'"
        )
    with _shared_centres(_DATA_DIR.value, len(chosen) > 1 and pipeline_options is None) as shared:
        return _build_configs(build_order(chosen), mode, pipeline_options, shared)


@contextlib.contextmanager
def _shared_centres(data_dir: str, share: bool) -> Iterator[str | None]:
    """A fresh directory under ``data_dir`` for the builds' shared centres, removed afterwards
    (None when not ``share``)."""
    if not share:
        yield None
        return
    os.makedirs(data_dir, exist_ok=True)
    directory = tempfile.mkdtemp(prefix=".shared-centres-", dir=data_dir)
    try:
        yield directory
    finally:
        shutil.rmtree(directory, ignore_errors=True)


def _build_configs(chosen: list[str], mode, pipeline_options, shared_centres_dir: str | None
                   ) -> int:
    for config in chosen:
        builder = Builder(
            data_dir=_DATA_DIR.value,
            config=config,
            file_format=_FILE_FORMAT.value,
            num_workers=_WORKERS.value,
            shared_centres_dir=shared_centres_dir,
        )
        start = time.perf_counter()
        try:
            builder.download_and_prepare(
                download_config=tfds.download.DownloadConfig(
                    manual_dir=_MANUAL_DIR.value,
                    download_mode=mode,
                    compute_stats=tfds.download.ComputeStatsMode.SKIP,
                    beam_options=pipeline_options,
                )
            )
        except (
            validate.InvalidCaptureError, tc.FormatError, publish.BuildLockedError,
            publish.NotLocalPathError,
        ) as e:  # fmt: skip
            # Bad input or a busy directory: the message says what to fix; a traceback would not.
            print(f"total_capture/{config}: not built: {e}", file=sys.stderr)
            return 1
        elapsed = time.perf_counter() - start
        counts = {name: split.num_examples for name, split in builder.info.splits.items()}
        print(f"total_capture/{config}: {counts} in {builder.data_dir} ({elapsed:.1f} s)")
    return 0


if __name__ == "__main__":
    app.run(main)
