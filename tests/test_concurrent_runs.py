"""tcjax.training.concurrent_runs: runs at once (``--jobs``) train what one after another trains."""

from __future__ import annotations

import json

import numpy as np
import pytest

from tcjax.training import concurrent_runs, pipeline
from tests import concurrent_targets
from tests.helpers import fake_sources, tiny_config


def test_core_slots_split_the_cores_evenly_and_refuse_more_jobs_than_cores():
    assert concurrent_runs.core_slots(2, cores=[0, 1]) == [(0,), (1,)]
    assert concurrent_runs.core_slots(3, cores=range(8)) == [(0, 1, 2), (3, 4, 5), (6, 7)]
    assert concurrent_runs.core_slots(1, cores=[3, 5]) == [(3, 5)]
    for jobs in (0, 3):
        with pytest.raises(ValueError, match="jobs: expected 1 to 2"):
            concurrent_runs.core_slots(jobs, cores=[0, 1])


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


def _stage(run: str) -> str:
    return run.split("/")[0]


def _payload(directory, needs, runs):
    """A run's payload for tests.concurrent_targets.record: the runs of the stages it needs."""
    def payload(run):
        after = [r.replace("/", "_") for r in runs if _stage(r) in needs[_stage(run)]]
        return str(directory), run.replace("/", "_"), after
    return payload


def test_runs_start_when_their_prerequisites_finish_each_worker_on_its_own_cores(tmp_path):
    runs = ["a/fold0", "a", "b", "c"]
    needs = {"a": set(), "b": set(), "c": {"a", "b"}}
    prepared, finished = [], []
    concurrent_runs.train_concurrently(
        runs, _stage, needs, steps_of=lambda run: 1, prepare=prepared.append,
        target=concurrent_targets.record, payload=_payload(tmp_path, needs, runs),
        finished=finished.append, jobs=2)
    assert sorted(prepared) == sorted(finished) == sorted(runs) and finished[-1] == "c"
    done = [json.loads(p.read_text()) for p in tmp_path.glob("*.done")]
    assert len(done) == 4
    cores = {}
    for d in done:
        assert cores.setdefault(d["pid"], d["cores"]) == d["cores"]  # a worker stays pinned
    assert sorted(sum(cores.values(), [])) == sorted({c for v in cores.values() for c in v})
    assert [len(v) for v in cores.values()] <= [len(s) for s in concurrent_runs.core_slots(2)]


def test_a_failing_target_stops_the_others_and_a_lambda_is_refused(tmp_path):
    needs = {"a": set(), "boom": set()}
    with pytest.raises(concurrent_runs.RunFailed, match=r"^boom: RuntimeError: boom went off"):
        concurrent_runs.train_concurrently(
            ["boom", "a"], _stage, needs, steps_of=lambda run: 1, prepare=lambda run: None,
            target=concurrent_targets.record, payload=_payload(tmp_path, needs, ["boom", "a"]),
            finished=lambda run: None, jobs=1)
    assert not (tmp_path / "a.done").exists()  # the one worker stopped at boom
    with pytest.raises(ValueError, match="target: .* cannot be sent to a worker process"):
        concurrent_runs.train_concurrently(
            ["a"], _stage, {"a": set()}, steps_of=lambda run: 1, prepare=lambda run: None,
            target=lambda payload: None, payload=lambda run: run, finished=lambda run: None,
            jobs=1)


@pytest.mark.heavy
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


@pytest.mark.heavy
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
