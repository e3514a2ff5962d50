"""tcjax.training.concurrent_runs: runs at once (``--jobs``) train what one after another trains."""

from __future__ import annotations

import json

import numpy as np
import pytest

from tcjax.training import concurrent_runs, pipeline
from tests.helpers import fake_sources, tiny_config


def test_core_slots_split_the_cores_evenly_and_refuse_more_jobs_than_cores():
    assert concurrent_runs.core_slots(2, cores=[0, 1]) == [(0,), (1,)]
    assert concurrent_runs.core_slots(3, cores=range(8)) == [(0, 1, 2), (3, 4, 5), (6, 7)]
    assert concurrent_runs.core_slots(1, cores=[3, 5]) == [(3, 5)]
    for jobs in (0, 3):
        with pytest.raises(ValueError, match="jobs: expected 1 to 2"):
            concurrent_runs.core_slots(jobs, cores=[0, 1])


def test_prerequisites_follow_the_streams_a_stage_reads():
    reads = {"pvh": set(), "lstm_pvh": {"pvh"}, "lstm_imu": {"imu", "pvh"},
             "fusion": {"pvh_tsp", "imu_tsp"}, "fusion_tricpm": {"tri_cpm_tsp", "imu_tsp"}}
    writers = {"pvh": "pvh", "pvh_tsp": "lstm_pvh", "imu_tsp": "lstm_imu", "fused": "fusion"}
    needs = concurrent_runs.prerequisites(reads, writers)
    assert needs == {"pvh": set(), "lstm_pvh": {"pvh"}, "lstm_imu": {"pvh"},
                     "fusion": {"lstm_pvh", "lstm_imu"},
                     # tri_cpm_tsp's writer is not among these runs: read from the workdir.
                     "fusion_tricpm": {"lstm_imu"}}


def test_runs_start_by_depth_so_the_roots_train_beside_each_other():
    needs = {"pvh": set(), "lstm_pvh": {"pvh"}, "lstm_imu": {"pvh"},
             "fusion": {"lstm_pvh", "lstm_imu"}, "cpm": set(), "lstm_tricpm": {"cpm"},
             "fusion_tricpm": {"lstm_tricpm", "lstm_imu"}}
    assert concurrent_runs.depths(needs) == {
        "pvh": 0, "cpm": 0, "lstm_pvh": 1, "lstm_imu": 1, "lstm_tricpm": 1, "fusion": 2,
        "fusion_tricpm": 2}
    runs = ["pvh/fold0", "pvh/fold1", "pvh", "lstm_pvh", "lstm_imu", "fusion", "cpm/fold0",
            "cpm", "lstm_tricpm", "fusion_tricpm"]  # training order
    steps = {"pvh": 1000, "cpm": 600, "fusion": 2000}  # the others 400, fold runs half
    order = concurrent_runs.start_order(
        runs, lambda run: run.split("/")[0], needs,
        lambda run: steps.get(run.split("/")[0], 400) // (2 if "/" in run else 1))
    assert order == ["pvh", "cpm", "pvh/fold0", "pvh/fold1", "cpm/fold0", "lstm_pvh",
                     "lstm_imu", "lstm_tricpm", "fusion", "fusion_tricpm"]
    with pytest.raises(ValueError, match="a cycle"):
        concurrent_runs.depths({"a": {"b"}, "b": {"a"}})


def test_the_pipeline_knows_the_imu_stream_placed_on_vision_waits_for_the_convnet(tmp_path):
    config = tiny_config()
    pipe, selected = pipeline._open_pipeline(config, tmp_path, fake_sources().__getitem__,
                                             fake_sources().__getitem__)
    needs = pipe.prerequisites(selected)
    assert needs["lstm_imu"] == {"pvh"}
    config.imu.placement = "joint_mean"
    pipe.config = config
    assert pipe.prerequisites(selected)["lstm_imu"] == set()


def test_two_jobs_train_the_same_runs_to_the_same_results(tmp_path):
    """Every run of the three stages in processes of their own, two at a time: the same best
    steps, validation errors and predictions as one after another in this process."""
    sources = fake_sources()
    one = pipeline.train_and_evaluate(tiny_config(), tmp_path / "one", sources.__getitem__)
    two = pipeline.train_and_evaluate(tiny_config(), tmp_path / "two", sources.__getitem__,
                                      jobs=2)
    assert list(two["stages"]) == list(one["stages"]) and len(one["stages"]) == 10
    for name, result in one["stages"].items():
        assert two["stages"][name]["best_step"] == result["best_step"], name
        np.testing.assert_allclose(two["stages"][name]["val_mpjpe_mm"],
                                   result["val_mpjpe_mm"], rtol=1e-5, err_msg=name)
    assert json.loads((tmp_path / "two" / "summary.json").read_text()) == two
    with (np.load(tmp_path / "one" / "predictions" / "test.npz") as a,
          np.load(tmp_path / "two" / "predictions" / "test.npz") as b):
        assert a.files == b.files
        for key in a.files:
            if a[key].dtype.kind == "f":
                np.testing.assert_allclose(b[key], a[key], rtol=1e-5, atol=1e-6, err_msg=key)
            else:
                np.testing.assert_array_equal(b[key], a[key], err_msg=key)


def test_jobs_refuse_sources_a_run_process_cannot_be_handed(tmp_path):
    sources = fake_sources()
    with pytest.raises(ValueError, match="source_fn cannot be handed"):
        pipeline.train_and_evaluate(tiny_config(), tmp_path, lambda s: sources[s], jobs=2)
    with pytest.raises(ValueError, match="jobs: expected at least 1"):
        pipeline.train_and_evaluate(tiny_config(), tmp_path, sources.__getitem__, jobs=0)
    assert not (tmp_path / "summary.json").exists()


def test_a_failing_run_stops_the_others_and_names_itself(tmp_path):
    config = tiny_config()
    config.pvh.train.learning_rate = 1e30  # the first update makes the next loss non-finite
    # The ConvNet's run on all takes starts first, beside a fold run: either fails first (a
    # non-finite loss, or, for a fold run of one step, its non-finite validation error).
    with pytest.raises(concurrent_runs.RunFailed,
                       match=r"^pvh(/fold\d)?: (FloatingPointError|ValueError): .*(nan|inf)"):
        pipeline.train_and_evaluate(config, tmp_path, fake_sources().__getitem__, jobs=2)


def test_jobs_refuse_a_gpu_and_many_jax_processes(monkeypatch):
    sources = fake_sources()
    monkeypatch.setattr(pipeline.jax, "default_backend", lambda: "gpu")
    with pytest.raises(ValueError, match="on gpu they would share one device"):
        pipeline._check_jobs(2, sources.__getitem__, sources.__getitem__)
    pipeline._check_jobs(1, sources.__getitem__, sources.__getitem__)  # one job: anywhere
    monkeypatch.setattr(pipeline.jax, "process_count", lambda: 2)
    with pytest.raises(ValueError, match="with 2 JAX processes"):
        pipeline._check_jobs(2, sources.__getitem__, sources.__getitem__)
