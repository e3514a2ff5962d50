"""Build throughput of the tfds builder total_capture: frame sets (8 views) per second, end to end.

    python -m benchmarks.dataset_bench [--capture DIR] [--frames 40] [--width 480 --height 270]
        [--workers N] [--config pvh] [--out results/bench.json]

Without ``--capture`` it first writes a synthetic capture (one subject; rom1 and walking1 for
train, walking2 and acting3 for test, so each split has two sequences to build in parallel) to a
temporary directory. The timed part is ``download_and_prepare`` into a fresh data dir, array_record:
decoding, background subtraction, downsampling, centre finding, PVH, serialisation and the tfds
writes, including worker start-up and jit compilation. Frame sets are counted once, though the
test sequences are written to three splits.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

from benchmarks.common import BENCH_JSON, peak_rss_mb, update_bench_json
from tcjax.formats import totalcapture as tc

_SEQUENCES = ("rom1", "walking1", "walking2", "acting3")


def write_synthetic(out: Path, frames: int, width: int, height: int, workers: int) -> None:
    from tcjax.synth.capture import SynthConfig, write_capture

    write_capture(
        out,
        SynthConfig(subjects=1, sequences=_SEQUENCES, frames=frames, width=width, height=height),
        workers=workers,
    )


def build(capture: Path, data_dir: Path, config: str, workers: int) -> tuple[float, dict]:
    """Seconds of one build, and the dataset's per-sequence metadata."""
    import tensorflow_datasets as tfds

    from data_pipelines.total_capture.total_capture_dataset_builder import Builder

    builder = Builder(
        data_dir=str(data_dir), config=config, file_format="array_record", num_workers=workers
    )
    start = time.perf_counter()
    builder.download_and_prepare(
        download_config=tfds.download.DownloadConfig(
            manual_dir=str(capture), compute_stats=tfds.download.ComputeStatsMode.SKIP
        )
    )
    return time.perf_counter() - start, dict(builder.info.metadata["sequences"])


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--capture", type=Path, help="an existing capture root (default: synthesise)")
    ap.add_argument("--frames", type=int, default=40, help="frames per synthetic sequence")
    ap.add_argument("--width", type=int, default=480)
    ap.add_argument("--height", type=int, default=270)
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--config", default="pvh", choices=("pvh", "mattes"))
    ap.add_argument("--out", default=BENCH_JSON)
    args = ap.parse_args(argv)

    with tempfile.TemporaryDirectory(prefix="dataset_bench-") as tmp:
        capture = args.capture
        if capture is None:
            capture = Path(tmp) / "capture"
            t0 = time.perf_counter()
            write_synthetic(capture, args.frames, args.width, args.height, args.workers)
            print(f"synthetic capture {args.width}x{args.height}, {len(_SEQUENCES)} sequences × "
                  f"{args.frames} frames in {time.perf_counter() - t0:.1f} s")
        cam = tc.read_calibration(tc.calibration_path(capture))[0]
        image = [cam.height, cam.width]
        seconds, sequences = build(capture, Path(tmp) / "tfds", args.config, args.workers)

    frame_sets = sum(s["num_frames"] for s in sequences.values())
    result = {
        "frames_per_s": round(frame_sets / seconds, 3),
        "frame_sets": frame_sets,
        "sequences": len(sequences),
        "seconds": round(seconds, 2),
        "workers": args.workers,
        "config": args.config,
        "image": image,
        "cpus": os.cpu_count(),
        "peak_rss_mb_main": round(peak_rss_mb(), 1),
        "note": "end to end: decode, matte, PVH, tfds write; includes worker start and jit compile",
    }
    update_bench_json("dataset", result, args.out)
    print(f"total_capture/{args.config}: {frame_sets} frame sets of {len(sequences)} sequences "
          f"({image[1]}x{image[0]}) in {seconds:.1f} s with {args.workers} workers: "
          f"{result['frames_per_s']:.2f} frame sets/s")
    return result


if __name__ == "__main__":
    main()
