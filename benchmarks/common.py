"""Helpers shared by the benchmarks: timing and the results/bench.json file they all write."""

from __future__ import annotations

import json
import os
import resource
import statistics
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np
from absl import app

from tcjax.util import files

BENCH_JSON = "results/bench.json"


def update_bench_json(section: str, values: Mapping[str, Any], path: str | os.PathLike = BENCH_JSON
                      ) -> dict[str, Any]:
    """Replaces ``section`` of the JSON file at ``path`` with ``values``, keeping other sections.

    Creates the parent directories. The write is atomic (``tcjax.util.files``), so a concurrent
    reader sees the old file or the new one, never half. Returns the whole merged document.
    """
    path = Path(path)
    data: dict[str, Any] = {}
    if path.exists() and path.stat().st_size > 0:
        with path.open() as f:
            data = json.load(f)
        if not isinstance(data, dict):
            raise ValueError(f"path: {path} holds a JSON {type(data).__name__}, not an object")
    data[section] = dict(values)
    files.write_text(path, json.dumps(data, indent=2, sort_keys=True) + "\n")
    return data


def time_calls(fn: Callable[[], Any], repeats: int) -> list[float]:
    """Wall-clock seconds of ``repeats`` calls of ``fn`` (which must block until done)."""
    return [t for t, _ in time_calls_cpu(fn, repeats)]


def time_calls_cpu(fn: Callable[[], Any], repeats: int) -> list[tuple[float, float]]:
    """(wall, process CPU) seconds of each of ``repeats`` calls of ``fn``.

    CPU time sums all of this process's threads; on a machine shared with other jobs it moves
    far less than wall time, so it is worth reporting beside it.
    """
    out = []
    for _ in range(repeats):
        wall, cpu = time.perf_counter(), time.process_time()
        fn()
        out.append((time.perf_counter() - wall, time.process_time() - cpu))
    return out


def median_ms(times: list[float]) -> float:
    return 1e3 * statistics.median(times)


def peak_rss_mb() -> float:
    """Peak resident memory of this process so far, MiB (Linux reports ru_maxrss in KiB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def absl_main(run: Callable[[], Any]) -> Callable[[list[str]], None]:
    """A ``main(argv)`` for ``absl.app.run`` that refuses positional arguments and calls ``run()``
    (which reads the flags), returning None: absl exits with main's return value."""

    def main(argv: list[str]) -> None:
        if len(argv) > 1:
            raise app.UsageError(f"unexpected arguments: {argv[1:]}")
        run()

    return main


def joint_occupancy(volume_GxGxG: np.ndarray, centre_3: np.ndarray, extent: float,
                    joints_Jx3: np.ndarray) -> np.ndarray:
    """Occupancy (J,) of the voxel holding each joint (world x, y, z axes; 0 outside the cube)."""
    G = volume_GxGxG.shape[0]
    index = np.floor((joints_Jx3 - centre_3) / (extent / G) + G / 2).astype(int)
    inside = np.all((index >= 0) & (index < G), axis=1)
    out = np.zeros(len(joints_Jx3), np.float32)
    i = index[inside]
    out[inside] = volume_GxGxG[i[:, 0], i[:, 1], i[:, 2]]
    return out
