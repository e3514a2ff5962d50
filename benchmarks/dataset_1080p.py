"""One build worker at the real resolution: frame sets (8 views, 1920×1080) per second, beside
the decode floor measured in the same run.

    python -m benchmarks.dataset_1080p [--frames 16] [--config pvh] [--out results/bench.json]

Writes a synthetic capture of one take (s1/walking2) at 1920×1080 to a temporary directory,
then, in this one process (one worker of the build's pool):

  decode      the take's 8 videos decoded and discarded: the floor of any build;
  decode+matte  the same, each frame set matted against the clean plates as the builder does
              (``sequence.frame_mattes``);
  build       ``sequence.build_sequence`` of the take: decode, matte, downsample, centre, PVH and
              the scratch arrays (the tfds serialisation, measured by dataset_bench, is not in it),
              warm: a first build compiles the PVH, the second is timed.

Each is reported in frame sets per second and as a ratio to the decode floor (issue 15's goal:
the build within 1.5× of it).
"""

from __future__ import annotations

import os
import tempfile
import time
from pathlib import Path

from absl import app, flags

from benchmarks.common import BENCH_JSON, absl_main, update_bench_json
from data_pipelines.total_capture import sequence as sequence_lib
from data_pipelines.total_capture import skeletons
from data_pipelines.total_capture.total_capture_dataset_builder import Builder
from tcjax.formats import totalcapture as tc
from tcjax.synth.capture import SynthConfig, write_capture

_FRAMES = flags.DEFINE_integer("frames", 16, "Frames of the synthetic take.")
_WIDTH = flags.DEFINE_integer("width", 1920, "Video width, pixels.")
_HEIGHT = flags.DEFINE_integer("height", 1080, "Video height, pixels.")
_CONFIG = flags.DEFINE_enum("config", "pvh", [c.name for c in Builder.BUILDER_CONFIGS
                                              if c.options.output == "pvh"],
                            "Builder config whose options the build uses.")
_OUT = flags.DEFINE_string("out", BENCH_JSON, "The JSON file whose dataset_1080p section is "
                           "replaced.")


def _decode(entry: tc.SequenceEntry, cameras: list[int]) -> int:
    """Decodes every frame of the take's videos of ``cameras``; returns the frame sets."""
    streams = [tc.iter_video_frames(entry.video(k)) for k in cameras]
    return sum(1 for _ in zip(*streams, strict=True))


def _decode_and_matte(entry: tc.SequenceEntry, inputs: sequence_lib.SequenceInputs,
                      options) -> int:
    """Decodes and mattes every frame set as the build does; returns the frame sets."""
    streams = sequence_lib.frame_mattes(entry, inputs.matte_source, options,
                                        inputs.alignment.slices, inputs.numbers)
    return sum(1 for _ in zip(*streams, strict=True))


def run_benchmark() -> dict:
    options = next(c.options for c in Builder.BUILDER_CONFIGS if c.name == _CONFIG.value)
    with tempfile.TemporaryDirectory(prefix="dataset_1080p-") as tmp:
        root = Path(tmp) / "capture"
        t0 = time.perf_counter()
        write_capture(root, SynthConfig(subjects=1, sequences=("walking2",), frames=_FRAMES.value,
                                        width=_WIDTH.value, height=_HEIGHT.value))
        print(f"synthetic take {_WIDTH.value}x{_HEIGHT.value}, {_FRAMES.value} frames, in "
              f"{time.perf_counter() - t0:.0f} s")
        index = tc.index_capture(root)
        entry = index.get(1, "walking2")
        inputs = sequence_lib.sequence_inputs(entry, index.calibration, options)
        skeleton = skeletons.subject_skeletons(index, [1])[1]
        seconds = {}
        t = time.perf_counter()
        sets = _decode(entry, list(inputs.numbers))
        seconds["decode"] = time.perf_counter() - t
        t = time.perf_counter()
        _decode_and_matte(entry, inputs, options)
        seconds["decode_matte"] = time.perf_counter() - t
        sequence_lib.build_sequence(entry, index.calibration, skeleton, options,
                                    Path(tmp) / "warm")  # compiles the PVH
        t = time.perf_counter()
        sequence_lib.build_sequence(entry, index.calibration, skeleton, options,
                                    Path(tmp) / "timed")
        seconds["build"] = time.perf_counter() - t
    rates = {k: sets / s for k, s in seconds.items()}
    result = {
        "frame_sets": sets,
        "cameras": len(inputs.numbers),
        "image": [_HEIGHT.value, _WIDTH.value],
        "config": _CONFIG.value,
        "frame_sets_per_s": {k: round(v, 3) for k, v in rates.items()},
        "ratio_to_decode": {k: round(seconds[k] / seconds["decode"], 2) for k in seconds},
        "cpus": os.cpu_count(),
        "note": "one process (one build worker); build = decode, matte, PVH, scratch arrays, "
                "warm; the goal is build within 1.5x of decode",
    }
    update_bench_json("dataset_1080p", result, _OUT.value)
    for k in seconds:
        print(f"dataset_1080p {k:>13}: {rates[k]:6.2f} frame sets/s "
              f"({seconds[k] / seconds['decode']:.1f}x the decode floor)")
    return result


main = absl_main(run_benchmark)


if __name__ == "__main__":
    app.run(main)
