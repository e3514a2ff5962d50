"""benchmarks.common: the results/bench.json merge every benchmark writes through."""

from __future__ import annotations

import json

import pytest

from benchmarks.common import update_bench_json


def test_update_bench_json_merges_sections_atomically(tmp_path):
    path = tmp_path / "new" / "dir" / "bench.json"
    update_bench_json("pvh", {"jax_ms_per_frame": 30.0}, path)
    update_bench_json("convnet", {"step_ms": 12.0}, path)
    merged = update_bench_json("pvh", {"jax_ms_per_frame": 25.0, "speedup": 150.0}, path)
    on_disk = json.loads(path.read_text())
    assert on_disk == merged == {
        "pvh": {"jax_ms_per_frame": 25.0, "speedup": 150.0},
        "convnet": {"step_ms": 12.0},
    }
    assert sorted(p.name for p in path.parent.iterdir()) == ["bench.json"]  # no temp files left


def test_update_bench_json_refuses_a_non_object(tmp_path):
    path = tmp_path / "bench.json"
    path.write_text("[1, 2]")
    with pytest.raises(ValueError, match="not an object"):
        update_bench_json("pvh", {}, path)
    assert path.read_text() == "[1, 2]"
