"""Build total_capture from a capture on disk:

    python -m data_pipelines.total_capture --manual_dir ROOT --data_dir DIR
        [--config pvh|mattes|all] [--workers N] [--overwrite] [--file_format array_record|tfrecord]

``tfds build`` does the same in principle, but tensorflow-datasets 4.9.10's CLI imports apache_beam
at start-up, which this project does not install. array_record (the default here) is what
``tfds.data_source`` reads without TensorFlow.
"""

from __future__ import annotations

import argparse
import logging
import sys
import time
from collections.abc import Sequence


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="python -m data_pipelines.total_capture", description=__doc__)
    p.add_argument("--manual_dir", required=True, help="TotalCapture root (real or synthetic)")
    p.add_argument("--data_dir", required=True, help="tfds data directory to build into")
    p.add_argument("--config", default="pvh", choices=("pvh", "mattes", "all"))
    p.add_argument("--workers", type=int, default=None, help="processes (default: CPU count)")
    p.add_argument("--overwrite", action="store_true", help="rebuild a finished version")
    p.add_argument("--file_format", default="array_record", choices=("array_record", "tfrecord"))
    return p.parse_args(argv)


def main(argv: Sequence[str] | None = None) -> int:
    args = parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    import tensorflow_datasets as tfds  # deferred: --help should not pay for it

    from data_pipelines.total_capture.total_capture_dataset_builder import Builder

    mode = (
        tfds.download.GenerateMode.REUSE_CACHE_IF_EXISTS
        if args.overwrite
        else tfds.download.GenerateMode.REUSE_DATASET_IF_EXISTS
    )
    configs = [c.name for c in Builder.BUILDER_CONFIGS] if args.config == "all" else [args.config]
    for config in configs:
        builder = Builder(
            data_dir=args.data_dir,
            config=config,
            file_format=args.file_format,
            num_workers=args.workers,
        )
        start = time.perf_counter()
        builder.download_and_prepare(
            download_config=tfds.download.DownloadConfig(
                manual_dir=args.manual_dir,
                download_mode=mode,
                compute_stats=tfds.download.ComputeStatsMode.SKIP,
            )
        )
        elapsed = time.perf_counter() - start
        counts = {name: split.num_examples for name, split in builder.info.splits.items()}
        print(f"total_capture/{config}: {counts} in {builder.data_dir} ({elapsed:.1f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
