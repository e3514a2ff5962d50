"""Build scaling of total_capture: the process pool and Apache Beam's DirectRunner, each with 1 and
2 workers, on one capture in one run.

    python -m benchmarks.dataset_scaling [--frames 40] [--width 480 --height 270]
        [--workers 1,2] [--config pvh] [--out results/bench.json]

Writes the synthetic capture of ``dataset_bench`` (one subject; rom1, walking1 for train, walking2,
acting3 for test: four sequences) to a temporary directory, then builds it into a fresh data dir
(array_record) once per row, end to end as ``dataset_bench`` times it (worker start-up and jit
compilation included):

  pool N        ``Builder(num_workers=N)``: N spawned processes (1: in this process);
  beam N        ``--beam_pipeline_options=runner=DirectRunner,direct_num_workers=N,
                direct_running_mode=multi_processing``: N Beam SDK worker processes.

Each row is frame sets per second (each sequence's frame sets counted once, though the test
sequences are written to three splits), its ratio to the pool with 1 worker, and the CPU seconds
the build took in this process and its finished children (the pool's workers, the Beam SDK
workers): on a machine shared with other jobs wall time moves with their load, CPU time much
less. The load average before and after is printed with the rows. The elements are whole
sequences, so no row can use more workers than the capture has sequences.
"""

from __future__ import annotations

import os
import resource
import tempfile
import time
from pathlib import Path

import tensorflow_datasets as tfds
from absl import app, flags

from benchmarks.common import BENCH_JSON, absl_main, update_bench_json
from data_pipelines.total_capture.total_capture_dataset_builder import Builder
from tcjax.synth.capture import SynthConfig, write_capture

_FRAMES = flags.DEFINE_integer("frames", 40, "Frames per synthetic sequence.")
_WIDTH = flags.DEFINE_integer("width", 480, "Width of the synthetic videos, pixels.")
_HEIGHT = flags.DEFINE_integer("height", 270, "Height of the synthetic videos, pixels.")
_WORKERS = flags.DEFINE_list("workers", ["1", "2"], "Worker counts of each path's rows.")
_CONFIG = flags.DEFINE_enum("config", "pvh", [c.name for c in Builder.BUILDER_CONFIGS],
                            "Builder config.")
_OUT = flags.DEFINE_string("out", BENCH_JSON,
                           "The JSON file whose dataset_scaling section is replaced.")


SEQUENCES = ("rom1", "walking1", "walking2", "acting3")  # dataset_bench's: 2 train, 2 test


def beam_flags(workers: int) -> str:
    """The ``--beam_pipeline_options`` value of a DirectRunner with ``workers`` processes."""
    return f"runner=DirectRunner,direct_num_workers={workers},direct_running_mode=multi_processing"


def cpu_seconds() -> float:
    """User + system CPU seconds of this process and its waited-for children so far."""
    own, children = (resource.getrusage(w) for w in (resource.RUSAGE_SELF,
                                                      resource.RUSAGE_CHILDREN))
    return own.ru_utime + own.ru_stime + children.ru_utime + children.ru_stime


def build_seconds(capture: Path, data_dir: Path, config: str, path: str, workers: int
                  ) -> tuple[float, float, int]:
    """(wall seconds, CPU seconds, frame sets) of one build of ``capture`` by ``path`` ('pool'
    or 'beam')."""
    beam_options = None
    if path == "beam":
        from apache_beam.options.pipeline_options import PipelineOptions

        beam_options = PipelineOptions(flags=[f"--{f}" for f in beam_flags(workers).split(",")])
    builder = Builder(data_dir=str(data_dir), config=config, file_format="array_record",
                      num_workers=workers)
    start, cpu = time.perf_counter(), cpu_seconds()
    builder.download_and_prepare(
        download_config=tfds.download.DownloadConfig(
            manual_dir=str(capture), compute_stats=tfds.download.ComputeStatsMode.SKIP,
            beam_options=beam_options,
        )
    )
    seconds, cpu = time.perf_counter() - start, cpu_seconds() - cpu
    frame_sets = sum(s["num_frames"] for s in builder.info.metadata["sequences"].values())
    return seconds, cpu, frame_sets


def scaling_rows(times: dict[str, tuple[float, float]], frame_sets: int) -> list[dict]:
    """One row per build ('pool 1', 'beam 2', ...: (wall, CPU) seconds): frame sets/s, × 'pool
    1', and CPU seconds per frame set."""
    base = frame_sets / times["pool 1"][0] if "pool 1" in times else None
    rows = []
    for name, (s, cpu) in times.items():
        rate = frame_sets / s
        rows.append({"build": name, "seconds": round(s, 2), "frames_per_s": round(rate, 3),
                     "vs_pool_1": None if base is None else round(rate / base, 2),
                     "cpu_s_per_frame_set": round(cpu / frame_sets, 3)})
    return rows


def run_benchmark() -> dict:
    """Writes the capture, builds it once per row, prints the rows side by side and writes the
    ``dataset_scaling`` section."""
    workers = [int(w) for w in _WORKERS.value]
    if not workers or min(workers) < 1:
        raise app.UsageError(f"--workers: expected positive integers, got {_WORKERS.value}")
    times: dict[str, tuple[float, float]] = {}
    counts = set()
    load_before = os.getloadavg()[0]
    with tempfile.TemporaryDirectory(prefix="dataset_scaling-") as tmp:
        capture = Path(tmp) / "capture"
        t0 = time.perf_counter()
        write_capture(capture, SynthConfig(subjects=1, sequences=SEQUENCES, frames=_FRAMES.value,
                                           width=_WIDTH.value, height=_HEIGHT.value),
                      workers=os.cpu_count() or 1)
        print(f"synthetic capture {_WIDTH.value}x{_HEIGHT.value}, 4 sequences × {_FRAMES.value} "
              f"frames in {time.perf_counter() - t0:.1f} s")
        for path in ("pool", "beam"):
            for n in workers:
                name = f"{path} {n}"
                s, cpu, frame_sets = build_seconds(capture, Path(tmp) / name.replace(" ", "_"),
                                                   _CONFIG.value, path, n)
                times[name] = (s, cpu)
                counts.add(frame_sets)
                print(f"  {name}: {s:.1f} s, {cpu:.1f} CPU s", flush=True)
    load_after = os.getloadavg()[0]
    if len(counts) != 1:
        raise RuntimeError(f"the builds counted different frame sets: {sorted(counts)}")
    frame_sets = counts.pop()
    rows = scaling_rows(times, frame_sets)
    print(f"total_capture/{_CONFIG.value} build scaling: {frame_sets} frame sets of 4 sequences "
          f"({_WIDTH.value}x{_HEIGHT.value}), {os.cpu_count()} CPUs, load average "
          f"{load_before:.1f} before, {load_after:.1f} after")
    print(f"  {'build':<28} {'seconds':>8} {'frame sets/s':>13} {'× pool 1':>9} "
          f"{'CPU s/frame set':>16}")
    for row in rows:
        path, n = row["build"].split()
        label = f"pool, {n} workers" if path == "pool" else f"Beam DirectRunner, {n} workers"
        ratio = "" if row["vs_pool_1"] is None else f"{row['vs_pool_1']:.2f}"
        print(f"  {label:<28} {row['seconds']:>8.1f} {row['frames_per_s']:>13.2f} {ratio:>9} "
              f"{row['cpu_s_per_frame_set']:>16.3f}")
    result = {
        "rows": rows,
        "frame_sets": frame_sets,
        "image": [_HEIGHT.value, _WIDTH.value],
        "config": _CONFIG.value,
        "cpus": os.cpu_count(),
        "load_average": [round(load_before, 2), round(load_after, 2)],
        "note": "end to end per build (worker start-up and jit included); beam: DirectRunner, "
                "multi_processing",
    }
    update_bench_json("dataset_scaling", result, _OUT.value)
    return result


main = absl_main(run_benchmark)


if __name__ == "__main__":
    app.run(main)
