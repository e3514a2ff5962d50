"""How the PVH is sampled, compared on one capture: the builder's ``pvh`` shortcut (2 cm voxels
from mattes at most 240 pixels wide) against ``pvh_paper`` (§3.1: 1 cm voxels from full-resolution
mattes), or any two builder configs.

    python -m benchmarks.pvh_sampling [--capture DIR] [--sequences s1/walking2,s1/acting3]
        [--configs pvh,pvh_paper] [--width 960 --height 540 --frames 20] [--out results/bench.json]

Without ``--capture`` it first writes a synthetic capture of one subject (rom1, walking2, acting3)
at ``--width``×``--height`` to a temporary directory. Each config builds the same sequences in
this process, by the builder's own per-sequence build through its public face
(``total_capture_dataset_builder.SequenceBuilder``: decoding, matting, centre finding, PVH, as a
build worker does, so the cost is a build's); its first sequence includes jit compilation, so
the build cost is reported per frame over the others.

Per config, on the stored 30³ volumes (occupancy in [0, 1]) and the ground-truth joints:
  s_per_frame        build seconds per frame set (wall, after the first sequence)
  joint_occupancy    mean occupancy of the voxel holding each ground-truth joint
  joints_inside      fraction of joints whose voxel is occupied (≥ ``--occupied``)
Between the first config and each other: ``mean_abs_diff`` of the volumes over all voxels and
over the voxels occupied in either, and the mean distance between their performer centres (mm).
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import numpy as np
from absl import app, flags

from benchmarks.common import BENCH_JSON, absl_main, joint_occupancy, update_bench_json
from data_pipelines.total_capture.total_capture_dataset_builder import Builder, SequenceBuilder
from tcjax.formats import totalcapture as tc
from tcjax.synth.capture import SynthConfig, write_capture

_CONFIG_NAMES = [c.name for c in Builder.BUILDER_CONFIGS if c.options.output == "pvh"]
_CAPTURE = flags.DEFINE_string("capture", None, "An existing capture root (default: synthesise).")
_SEQUENCES = flags.DEFINE_list("sequences", ["s1/walking2", "s1/acting3"],
                               "Sequences compared, sN/<name>.")
_CONFIGS = flags.DEFINE_list("configs", ["pvh", "pvh_paper"],
                             f"Builder configs compared (the first the reference): {_CONFIG_NAMES}")
_WIDTH = flags.DEFINE_integer("width", 960, "Width of the synthetic videos, pixels.")
_HEIGHT = flags.DEFINE_integer("height", 540, "Height of the synthetic videos, pixels.")
_FRAMES = flags.DEFINE_integer("frames", 20, "Frames per synthetic sequence.")
_OCCUPIED = flags.DEFINE_float("occupied", 0.1, "Occupancy from which a voxel counts as occupied.")
_OUT = flags.DEFINE_string("out", BENCH_JSON, "The JSON file whose pvh_sampling section is "
                           "replaced.")


def build_all(capture: Path, entries, options, scratch: Path) -> dict[str, np.ndarray | list]:
    """Builds ``entries`` under ``options``; their volumes (N, G, G, G) in [0, 1], centres,
    extents, joints, and each sequence's (seconds, frames)."""
    builder = SequenceBuilder(capture, options, {e.subject for e in entries})  # untimed
    scratch.mkdir(parents=True)
    out: dict[str, list] = {"volume": [], "volume_centre": [], "joints": [], "timing": []}
    for i, entry in enumerate(entries):
        start = time.perf_counter()
        built = builder.build(entry, scratch / f"{i}")
        out["timing"].append((time.perf_counter() - start, built.num_frames))
        for _, example in builder.examples(built):
            for key in ("volume", "volume_centre", "joints"):
                out[key].append(np.asarray(example[key]))
        extent = float(built.constants["volume_extent"])
    arrays = {k: np.stack(out[k]) for k in ("volume", "volume_centre", "joints")}
    arrays["volume"] = arrays["volume"].astype(np.float32) / 255
    return {**arrays, "extent": extent, "timing": out["timing"]}


def run_benchmark() -> dict:
    configs = {c.name: c for c in Builder.BUILDER_CONFIGS}
    unknown = [c for c in _CONFIGS.value if c not in _CONFIG_NAMES]
    if unknown or len(_CONFIGS.value) < 2:
        raise app.UsageError(f"--configs: expected two or more of {_CONFIG_NAMES}, got "
                             f"{_CONFIGS.value}")
    with tempfile.TemporaryDirectory(prefix="pvh_sampling-") as tmp:
        capture = Path(_CAPTURE.value) if _CAPTURE.value else Path(tmp) / "capture"
        if not _CAPTURE.value:
            write_capture(capture, SynthConfig(subjects=1, sequences=("rom1", "walking2",
                                                                      "acting3"),
                                               frames=_FRAMES.value, width=_WIDTH.value,
                                               height=_HEIGHT.value))  # fmt: skip
        index = tc.index_capture(capture)
        entries = []
        for label in _SEQUENCES.value:
            subject, _, name = label.partition("/")
            entries.append(index.get(int(subject.lstrip("sS")), name))
        cam = tc.read_calibration(tc.calibration_path(capture))[0]
        built = {name: build_all(capture, entries, configs[name].options, Path(tmp) / name)
                 for name in _CONFIGS.value}

    reference = _CONFIGS.value[0]
    result: dict = {"image": [int(cam.height), int(cam.width)], "sequences": _SEQUENCES.value,
                    "frames": int(len(built[reference]["volume"])),
                    "occupied_from": _OCCUPIED.value, "configs": {}}
    for name, b in built.items():
        options = configs[name].options
        occupancy = np.stack([joint_occupancy(v, c, b["extent"], j) for v, c, j in
                              zip(b["volume"], b["volume_centre"], b["joints"], strict=True)])
        later = b["timing"][1:] or b["timing"]
        entry = {
            "pvh_voxel_m": options.pvh_voxel_m,
            "matte_width": options.matte_width,
            "s_per_frame": round(sum(s for s, _ in later) / sum(n for _, n in later), 4),
            "first_sequence_s": round(b["timing"][0][0], 2),
            "joint_occupancy": round(float(occupancy.mean()), 4),
            "joints_inside": round(float((occupancy >= _OCCUPIED.value).mean()), 4),
        }
        if name != reference:
            ref = built[reference]
            either = (ref["volume"] >= _OCCUPIED.value) | (b["volume"] >= _OCCUPIED.value)
            diff = np.abs(b["volume"] - ref["volume"])
            entry |= {
                "mean_abs_diff": round(float(diff.mean()), 5),
                "mean_abs_diff_occupied": round(float(diff[either].mean()), 4),
                "centre_shift_mm": round(float(1e3 * np.linalg.norm(
                    b["volume_centre"] - ref["volume_centre"], axis=1).mean()), 2),
            }
        result["configs"][name] = entry
    update_bench_json("pvh_sampling", result, _OUT.value)
    print(f"{result['frames']} frame sets of {', '.join(_SEQUENCES.value)} at "
          f"{cam.width}x{cam.height}; occupied from {_OCCUPIED.value}")
    for name, e in result["configs"].items():
        versus = (f", vs {reference}: |Δ| {e['mean_abs_diff']:.5f} (occupied "
                  f"{e['mean_abs_diff_occupied']:.4f}), centres {e['centre_shift_mm']:.1f} mm"
                  if name != reference else "")
        print(f"  {name:>10}: {e['s_per_frame']:.3f} s/frame, joint occupancy "
              f"{e['joint_occupancy']:.3f}, joints inside {100 * e['joints_inside']:.1f} %"
              + versus)
    return result


main = absl_main(run_benchmark)


if __name__ == "__main__":
    app.run(main)
