"""PVH at the paper's scale: jit-compiled tcjax.streams.pvh against the plain NumPy oracle, same
process.

    python -m benchmarks.pvh_bench [--frames 9] [--oracle_frames 1] [--out results/bench.json]

Scene: 8 cameras at 1920×1080 on a 4 m circle around a 4×4 m area (OpenCV distortion on), a
person of 15 capsules at three poses/positions, soft mattes ray-cast exactly
(tcjax/testing/scenes.py). Volume: a 2 m cube at 1 cm (200³ = 8 M voxels) centred by
``find_performer_centre``, filtered down to 30³. The JAX path is timed after a warm-up call over
``--frames`` calls cycling through the three frames (median, wall clock); the oracle over
``--oracle_frames`` frames. Both outputs are compared on the first frame.
"""

from __future__ import annotations

import os
import time

import jax
import numpy as np
from absl import app, flags

from benchmarks.common import (
    BENCH_JSON,
    absl_main,
    median_ms,
    peak_rss_mb,
    time_calls,
    time_calls_cpu,
    update_bench_json,
)
from tcjax.geometry import cameras as cm
from tcjax.streams import pvh
from tcjax.testing import pvh_numpy as oracle
from tcjax.testing import scenes

_FRAMES = flags.DEFINE_integer("frames", 9, "Timed jit calls (after warm-up).")
_ORACLE_FRAMES = flags.DEFINE_integer("oracle_frames", 1, "Timed NumPy oracle frames.")
_OUT = flags.DEFINE_string("out", BENCH_JSON, "The JSON file whose pvh section is replaced.")

EXTENT, VOXEL, OUT = 2.0, 0.01, 30
SEARCH_LO, SEARCH_HI = (-2.0, 0.0, -2.0), (2.0, 2.2, 2.0)
POSES = [((0.4, 0.0, -0.3), 0.5), ((-0.9, 0.0, 0.6), 0.0), ((1.1, 0.0, 1.0), 1.0)]


def scene() -> tuple[dict, np.ndarray]:
    """The rig (camera dict) and mattes (3, 8, 1080, 1920) float32 of three frames."""
    cams = scenes.ring_rig(n_cams=8, radius=4.0, width=1920, height=1080)
    frames = [scenes.render_mattes(cams, scenes.human_capsules(root=root, arm_raise=raise_))
              for root, raise_ in POSES]
    return cams, np.stack(frames)


def time_jax(cams_np: dict, mattes: np.ndarray) -> dict:
    """The jitted path over ``--frames`` calls after a warm-up: centres, the first volume,
    wall and CPU seconds per call, compile seconds, peak RSS and XLA's memory analysis."""
    cameras = cm.camera_from_dict(cams_np)
    frames = [jax.device_put(m) for m in mattes]

    def centre(i: int) -> jax.Array:
        return pvh.find_performer_centre(frames[i], cameras, SEARCH_LO, SEARCH_HI)

    centres = np.stack([np.asarray(centre(i)) for i in range(3)])  # the first call compiles
    centre_ms = median_ms(time_calls(lambda: centre(0).block_until_ready(), 3))

    def run(i: int) -> jax.Array:
        return pvh.pvh_volume(frames[i % 3], cameras, centres[i % 3], EXTENT, VOXEL, OUT)

    t0 = time.perf_counter()
    first = np.asarray(run(0))
    compile_s = time.perf_counter() - t0
    calls = iter(range(10**9))
    wall_cpu = time_calls_cpu(lambda: run(next(calls)).block_until_ready(), _FRAMES.value)
    rss = peak_rss_mb()
    # XLA's own account of the working memory one frame needs (beyond its inputs and output).
    mem = jax.jit(lambda m, c: pvh.pvh_volume(m, cameras, c, EXTENT, VOXEL, OUT)).lower(
        frames[0], centres[0]).compile().memory_analysis()
    return {"centres": centres, "centre_ms": centre_ms, "first": first, "compile_s": compile_s,
            "wall": [w for w, _ in wall_cpu], "cpu": [c for _, c in wall_cpu], "rss": rss,
            "mem": mem}


def time_oracle(cams_np: dict, mattes: np.ndarray, centres: np.ndarray
                ) -> tuple[list[float], list[float], np.ndarray]:
    """Wall and CPU seconds of the NumPy oracle on ``--oracle_frames`` frames, and its first
    volume."""
    oracle_times, oracle_cpu, ref = [], [], None
    for i in range(_ORACLE_FRAMES.value):
        start, cpu = time.perf_counter(), time.process_time()
        vol = oracle.pvh_volume(mattes[i % 3], cams_np, centres[i % 3], EXTENT, VOXEL, OUT)
        oracle_times.append(time.perf_counter() - start)
        oracle_cpu.append(time.process_time() - cpu)
        ref = vol if ref is None else ref
    return oracle_times, oracle_cpu, ref


def print_table(values: dict, jax_ms: float, np_ms: float, jax_min_s: float, jax_rss: float
                ) -> None:
    print(f"{'':24s}{'ms/frame':>12s}{'CPU ms':>10s}")
    print(f"{'jax (jit, sparse)':24s}{jax_ms:12.1f}{values['jax_cpu_ms_per_frame']:10.1f}"
          f"   (min wall {1e3 * jax_min_s:.1f})")
    print(f"{'numpy oracle':24s}{np_ms:12.1f}{values['numpy_cpu_ms_per_frame']:10.1f}")
    print(f"speed-up {np_ms / jax_ms:.0f}× (wall), max |jax − oracle| = "
          f"{values['max_abs_diff']:.2e}, load average {values['load_average_1min']} on "
          f"{values['cpu_cores']} cores")
    print(f"peak RSS {jax_rss:.0f} MiB after the jax part ({peak_rss_mb():.0f} MiB with the "
          f"oracle), XLA temporaries "
          f"{values['xla_temp_mb']} MiB; written to {_OUT.value}")


def run_benchmark() -> dict:
    """Times both paths on the scene as the flags say; returns and writes the ``pvh`` section."""
    t0 = time.perf_counter()
    cams_np, mattes = scene()
    print(f"scene: {mattes.shape} mattes in {time.perf_counter() - t0:.1f} s")
    jx = time_jax(cams_np, mattes)
    oracle_times, oracle_cpu, ref = time_oracle(cams_np, mattes, jx["centres"])
    jax_ms, np_ms = median_ms(jx["wall"]), median_ms(oracle_times)
    values = {
        "jax_ms_per_frame": round(jax_ms, 2),
        "jax_ms_min": round(1e3 * min(jx["wall"]), 2),
        "jax_cpu_ms_per_frame": round(median_ms(jx["cpu"]), 2),
        "numpy_ms_per_frame": round(np_ms, 1),
        "numpy_cpu_ms_per_frame": round(median_ms(oracle_cpu), 1),
        "speedup": round(np_ms / jax_ms, 1),
        "voxels": int(round(EXTENT / VOXEL)) ** 3,
        "views": int(mattes.shape[1]),
        "image": [int(mattes.shape[2]), int(mattes.shape[3])],
        "out_size": OUT,
        "max_abs_diff": float(np.abs(jx["first"] - ref).max()),
        "compile_s": round(jx["compile_s"], 1),
        "centre_ms_per_frame": round(jx["centre_ms"], 1),
        "peak_rss_mb_jax": round(jx["rss"], 1),
        "peak_rss_mb": round(peak_rss_mb(), 1),
        "xla_temp_mb": round(jx["mem"].temp_size_in_bytes / 2**20, 1) if jx["mem"] else None,
        "jax_frames": _FRAMES.value,
        "numpy_frames": _ORACLE_FRAMES.value,
        "device": jax.devices()[0].device_kind,
        "cpu_cores": os.cpu_count(),
        "load_average_1min": round(os.getloadavg()[0], 2),
    }
    update_bench_json("pvh", values, _OUT.value)
    print_table(values, jax_ms, np_ms, min(jx["wall"]), jx["rss"])
    return values


main = absl_main(run_benchmark)


if __name__ == "__main__":
    app.run(main)
