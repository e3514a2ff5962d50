"""One build worker at the real resolution: frame sets (8 views, 1920×1080) per second, beside
the decode floor measured in the same run.

    python -m benchmarks.dataset_1080p [--frames 16] [--config pvh] [--out results/bench.json]

Writes a synthetic capture of one take (s1/walking2) at 1920×1080 to a temporary directory,
then, in this one process (one worker of the build's pool):

  decode        the take's 8 videos decoded and discarded: the floor of any build;
  decode_matte  the same, each frame set matted against the clean plates as the builder does
                (``tcjax.streams.capture.frame_mattes``, which the builder runs);
  build         the builder's own build of the take, through its public face
                (``total_capture_dataset_builder.SequenceBuilder``, the function its pool runs
                on each sequence, so the number is what a build worker does): decode, matte,
                downsample, centre, PVH and the scratch arrays (the tfds serialisation, measured
                by dataset_bench, is not in it), warm: a first build compiles the PVH;
the last two with matting at the video's width (the default) and at each of
``--matting_widths`` (``BuildOptions.matting_width``: frames area-downsampled before matting).
Each is reported in frame sets per second and as a ratio to the decode floor (the goal: the
build within 1.5× of it); and, of each width's volumes, how many ground-truth joints lie in an
occupied voxel (as pvh_sampling) and how far they differ from the full width's.
"""

from __future__ import annotations

import dataclasses
import os
import tempfile
import time
from pathlib import Path

import numpy as np
from absl import app, flags

from benchmarks.common import BENCH_JSON, absl_main, joint_occupancy, update_bench_json
from data_pipelines.total_capture.total_capture_dataset_builder import Builder, SequenceBuilder
from tcjax.formats import totalcapture as tc
from tcjax.streams import capture as capture_lib
from tcjax.synth.capture import SynthConfig, write_capture

_FRAMES = flags.DEFINE_integer("frames", 16, "Frames of the synthetic take.")
_WIDTH = flags.DEFINE_integer("width", 1920, "Video width, pixels.")
_HEIGHT = flags.DEFINE_integer("height", 1080, "Video height, pixels.")
_CONFIG = flags.DEFINE_enum("config", "pvh", [c.name for c in Builder.BUILDER_CONFIGS
                                              if c.options.output == "pvh"],
                            "Builder config whose options the build uses.")
_MATTING_WIDTHS = flags.DEFINE_list(
    "matting_widths", ["960", "480", "240"], "Matting widths compared with the video's own "
    "(BuildOptions.matting_width).")
_OUT = flags.DEFINE_string("out", BENCH_JSON, "The JSON file whose dataset_1080p section is "
                           "replaced.")


def _decode(entry: tc.SequenceEntry, cameras: list[int]) -> int:
    """Decodes every frame of the take's videos of ``cameras``; returns the frame sets."""
    streams = [tc.iter_video_frames(entry.video(k)) for k in cameras]
    return sum(1 for _ in zip(*streams, strict=True))


def _decode_and_matte(entry: tc.SequenceEntry, inputs: capture_lib.SequenceInputs,
                      options) -> int:
    """Decodes and mattes every frame set as the build does; returns the frame sets."""
    streams = capture_lib.frame_mattes(entry, inputs.matte_source, options,
                                       inputs.alignment.slices, inputs.numbers)
    return sum(1 for _ in zip(*streams, strict=True))


def _quality(built: Path, options) -> dict[str, float]:
    """Of one build's stored volumes (``built``: its ``BuiltSequence.directory``, one ``<key>.npy``
    per per-frame key): the mean occupancy of the voxel holding each ground-truth joint, and the
    fraction of joints whose voxel is occupied (≥ 0.1), as pvh_sampling."""
    volumes = np.load(built / "volume.npy").astype(np.float32) / 255.0
    centres, joints = np.load(built / "volume_centre.npy"), np.load(built / "joints.npy")
    occupancy = np.stack([joint_occupancy(v, c, options.extent_m, j)
                          for v, c, j in zip(volumes, centres, joints, strict=True)])
    return {"joint_occupancy": round(float(occupancy.mean()), 4),
            "joints_inside": round(float((occupancy >= 0.1).mean()), 4)}


def run_benchmark() -> dict:
    base = next(c.options for c in Builder.BUILDER_CONFIGS if c.name == _CONFIG.value)
    widths = sorted({int(w) for w in _MATTING_WIDTHS.value if int(w) < _WIDTH.value},
                    reverse=True)
    routes = {str(_WIDTH.value): base} | {
        str(w): dataclasses.replace(base, matting_width=w) for w in widths}
    with tempfile.TemporaryDirectory(prefix="dataset_1080p-") as tmp:
        root = Path(tmp) / "capture"
        t0 = time.perf_counter()
        write_capture(root, SynthConfig(subjects=1, sequences=("walking2",), frames=_FRAMES.value,
                                        width=_WIDTH.value, height=_HEIGHT.value))
        print(f"synthetic take {_WIDTH.value}x{_HEIGHT.value}, {_FRAMES.value} frames, in "
              f"{time.perf_counter() - t0:.0f} s")
        builder = SequenceBuilder(root, base, subjects=[1])  # measures the skeleton, untimed
        builders = {width: builder.with_options(options) for width, options in routes.items()}
        index = builder.index
        entry = index.get(1, "walking2")
        inputs = capture_lib.sequence_inputs(entry, index.calibration, base)
        seconds, quality = {}, {}
        t = time.perf_counter()
        sets = _decode(entry, list(inputs.numbers))
        seconds["decode"] = time.perf_counter() - t
        builder.build(entry, Path(tmp) / "warm")  # compiles the PVH
        for width, options in routes.items():
            t = time.perf_counter()
            _decode_and_matte(entry, inputs, options)
            seconds[f"decode_matte_{width}"] = time.perf_counter() - t
            t = time.perf_counter()
            built = builders[width].build(entry, Path(tmp) / width)
            seconds[f"build_{width}"] = time.perf_counter() - t
            quality[width] = _quality(built.directory, options)
        full = np.load(Path(tmp) / str(_WIDTH.value) / "volume.npy").astype(np.float32) / 255
        volume_diff = {w: round(float(np.abs(
            np.load(Path(tmp) / w / "volume.npy").astype(np.float32) / 255 - full).mean()), 5)
            for w in routes}
    rates = {k: sets / s for k, s in seconds.items()}
    result = {
        "frame_sets": sets,
        "cameras": len(inputs.numbers),
        "image": [_HEIGHT.value, _WIDTH.value],
        "config": _CONFIG.value,
        "frame_sets_per_s": {k: round(v, 3) for k, v in rates.items()},
        "ratio_to_decode": {k: round(seconds[k] / seconds["decode"], 2) for k in seconds},
        "pvh_quality_by_matting_width": quality,
        "volume_mean_abs_diff_to_full_width": volume_diff,
        "cpus": os.cpu_count(),
        "note": "one process (one build worker); build = decode, matte, PVH, scratch arrays, "
                "warm; keys end in the matting width (BuildOptions.matting_width; the video's "
                "own is the default); the goal is build within 1.5x of decode",
    }
    update_bench_json("dataset_1080p", result, _OUT.value)
    for k in seconds:
        print(f"dataset_1080p {k:>17}: {rates[k]:6.2f} frame sets/s "
              f"({seconds[k] / seconds['decode']:.1f}x the decode floor)")
    for width, q in quality.items():
        print(f"dataset_1080p matting at {width:>4} px: joints inside "
              f"{100 * q['joints_inside']:.1f} %, mean joint occupancy {q['joint_occupancy']:.3f}"
              f", volumes differ from full width by {volume_diff[width]} (mean |difference|)")
    return result


main = absl_main(run_benchmark)


if __name__ == "__main__":
    app.run(main)
