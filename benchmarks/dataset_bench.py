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

import os
import tempfile
import time
from pathlib import Path

import tensorflow_datasets as tfds
from absl import app, flags

from benchmarks.common import BENCH_JSON, absl_main, peak_rss_mb, update_bench_json
from data_pipelines.total_capture.total_capture_dataset_builder import Builder
from tcjax.formats import totalcapture as tc
from tcjax.synth.capture import SynthConfig, write_capture

_CAPTURE = flags.DEFINE_string("capture", None, "An existing capture root (default: synthesise).")
_FRAMES = flags.DEFINE_integer("frames", 40, "Frames per synthetic sequence.")
_WIDTH = flags.DEFINE_integer("width", 480, "Width of the synthetic videos, pixels.")
_HEIGHT = flags.DEFINE_integer("height", 270, "Height of the synthetic videos, pixels.")
_WORKERS = flags.DEFINE_integer("workers", os.cpu_count() or 1, "Build processes.")
_CONFIG = flags.DEFINE_enum("config", "pvh", [c.name for c in Builder.BUILDER_CONFIGS],
                            "Builder config.")
_OUT = flags.DEFINE_string("out", BENCH_JSON, "The JSON file whose dataset section is replaced.")

_SEQUENCES = ("rom1", "walking1", "walking2", "acting3")


def write_synthetic(out: Path, frames: int, width: int, height: int, workers: int) -> None:
    write_capture(
        out,
        SynthConfig(subjects=1, sequences=_SEQUENCES, frames=frames, width=width, height=height),
        workers=workers,
    )


def build(capture: Path, data_dir: Path, config: str, workers: int) -> tuple[float, dict]:
    """Seconds of one build, and the dataset's per-sequence metadata."""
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


def run_benchmark() -> dict:
    """Builds the capture (``--capture`` or a synthetic one) once, timed; returns and writes the
    ``dataset`` section."""
    frames, width, height, workers = _FRAMES.value, _WIDTH.value, _HEIGHT.value, _WORKERS.value
    with tempfile.TemporaryDirectory(prefix="dataset_bench-") as tmp:
        capture = None if _CAPTURE.value is None else Path(_CAPTURE.value)
        if capture is None:
            capture = Path(tmp) / "capture"
            t0 = time.perf_counter()
            write_synthetic(capture, frames, width, height, workers)
            print(f"synthetic capture {width}x{height}, {len(_SEQUENCES)} sequences × "
                  f"{frames} frames in {time.perf_counter() - t0:.1f} s")
        cam = tc.read_calibration(tc.calibration_path(capture))[0]
        image = [cam.height, cam.width]
        seconds, sequences = build(capture, Path(tmp) / "tfds", _CONFIG.value, workers)

    frame_sets = sum(s["num_frames"] for s in sequences.values())
    result = {
        "frames_per_s": round(frame_sets / seconds, 3),
        "frame_sets": frame_sets,
        "sequences": len(sequences),
        "seconds": round(seconds, 2),
        "workers": workers,
        "config": _CONFIG.value,
        "image": image,
        "cpus": os.cpu_count(),
        "peak_rss_mb_main": round(peak_rss_mb(), 1),
        "note": "end to end: decode, matte, PVH, tfds write; includes worker start and jit compile",
    }
    update_bench_json("dataset", result, _OUT.value)
    print(f"total_capture/{_CONFIG.value}: {frame_sets} frame sets of {len(sequences)} sequences "
          f"({image[1]}x{image[0]}) in {seconds:.1f} s with {workers} workers: "
          f"{result['frames_per_s']:.2f} frame sets/s")
    return result


main = absl_main(run_benchmark)


if __name__ == "__main__":
    app.run(main)
