"""A workdir is never silently reused for other data or another config, bad settings and a missing
dataset are refused before anything is written, and reruns survive a damaged summary and redo
metrics lines once (tcjax.training.workdir, tcjax.training.pipeline, tcjax.training.trainer)."""

from __future__ import annotations

import json
import logging
import shutil
from pathlib import Path

import pytest

from tcjax.data import input as tcinput
from tcjax.training import pipeline
from tcjax.training import workdir as tcworkdir
from tests.fake_capture import FakeCapture
from tests.helpers import tiny_config


def sources(seed: int = 0) -> dict[str, FakeCapture]:
    return {"train": FakeCapture(subjects=(1, 2), num_frames=8, seed=seed),
            "test": FakeCapture(subjects=(4,), num_frames=7, seed=seed + 1)}


def pvh_config(num_steps: int = 1):
    config = tiny_config()
    config.stages = ("pvh",)
    config.pvh.train.update(num_steps=num_steps, eval_every_steps=1)
    return config


@pytest.fixture(scope="module")
def pvh_workdir(tmp_path_factory) -> Path:
    """The ConvNet trained for one step on the fake capture of seed 0 (12 s on 2 cores: the tests
    that read it are marked heavy)."""
    workdir = tmp_path_factory.mktemp("pvh") / "work"
    pipeline.train_and_evaluate(pvh_config(), workdir, sources().__getitem__)
    return workdir


@pytest.fixture
def copy(pvh_workdir, tmp_path) -> Path:
    return Path(shutil.copytree(pvh_workdir, tmp_path / "work"))


def _snapshot(workdir: Path) -> dict[str, int]:
    return {str(p.relative_to(workdir)): p.stat().st_mtime_ns
            for p in workdir.rglob("*") if p.is_file()}


@pytest.mark.heavy
def test_another_dataset_is_refused_naming_what_differs(copy):
    before = _snapshot(copy)
    # Same subjects, sequences and frame counts: only the examples' content differs.
    with pytest.raises(ValueError, match=r"(?s)another dataset or config.*"
                       r"dataset\.splits\.train\.first_last_sha256: \"\w+\" \(stored\) → "
                       r"\"\w+\" \(now\).*delete .*work.*or choose another --workdir"):
        pipeline.train_and_evaluate(pvh_config(), copy, sources(seed=5).__getitem__)
    assert _snapshot(copy) == before


@pytest.mark.heavy
def test_another_config_is_refused_naming_the_key(copy):
    config = pvh_config()
    config.pvh.train.learning_rate = 2e-3
    config.lstm.model.hidden_size = 6
    with pytest.raises(ValueError) as error:
        pipeline.train_and_evaluate(config, copy, sources().__getitem__)
    message = str(error.value)
    assert "pvh.train.learning_rate: 0.001 (stored) → 0.002 (now)" in message
    assert "lstm.model.hidden_size: 4 (stored) → 6 (now)" in message
    assert "dataset." not in message


def test_run_control_keys_may_change_between_runs(tmp_path):
    config = pvh_config()
    tcworkdir.check_and_record(tmp_path, tcworkdir.fingerprint(config, sources()))
    config.stages = ("lstm", "fusion")
    config.data.update(data_dir="elsewhere", worker_count=2, cache_batch_size=7,
                       eval_splits=("test", "test_seen"))
    for section in ("pvh", "lstm", "fusion"):
        config[section].train.update(num_steps=50, eval_every_steps=5, log_every_steps=5,
                                     eval_batch_size=8)
    more = dict(sources(), test_seen=FakeCapture(subjects=(3,), num_frames=3))
    tcworkdir.check_and_record(tmp_path, tcworkdir.fingerprint(config, more))
    stored = json.loads((tmp_path / "fingerprint.json").read_text())
    assert set(stored["dataset"]["splits"]) == {"train", "test", "test_seen"}
    # Every split read so far stays checked.
    with pytest.raises(ValueError, match=r"splits\.test_seen\.num_examples: 6 \(stored\) → 4"):
        tcworkdir.check_and_record(tmp_path, tcworkdir.fingerprint(
            config, {"test_seen": FakeCapture(subjects=(3,), num_frames=2)}))


@pytest.mark.heavy
def test_outputs_without_a_fingerprint_are_refused(copy, tmp_path):
    (copy / "fingerprint.json").unlink()
    with pytest.raises(ValueError, match=r"holds training outputs \(cache, predictions, pvh, "
                       r"summary.json\) but no fingerprint.json"):
        pipeline.train_and_evaluate(pvh_config(), copy, sources().__getitem__)
    sweep_point = tmp_path / "point"
    sweep_point.mkdir()
    (sweep_point / "job.log").write_text("started\n")
    tcworkdir.check_and_record(sweep_point, tcworkdir.fingerprint(pvh_config(), sources()))
    assert (sweep_point / "fingerprint.json").exists()


@pytest.mark.heavy
def test_a_cut_short_summary_is_read_as_absent(copy, caplog):
    (copy / "summary.json").write_text('{"stages": {"pvh": {"best_st')
    with caplog.at_level(logging.WARNING, logger="tcjax.training.pipeline"):
        summary = pipeline.train_and_evaluate(pvh_config(), copy, sources().__getitem__)
    assert "summary.json: not JSON" in caplog.text
    assert json.loads((copy / "summary.json").read_text()) == summary
    assert summary["stages"]["pvh"]["best_step"] == 1


@pytest.mark.heavy
def test_a_resumed_run_logs_each_step_once(copy):
    metrics = copy / "pvh" / "metrics.jsonl"
    # A run killed after logging step 2, before its checkpoint, mid-way through a line.
    with metrics.open("a") as f:
        f.write(json.dumps({"step": 2, "loss": 1.0, "mpjpe_mm": 1.0}) + "\n")
        f.write('{"step": 2, "val_mp')
    pipeline.train_and_evaluate(pvh_config(num_steps=2), copy, sources().__getitem__)
    lines = [json.loads(x) for x in metrics.read_text().splitlines()]
    assert [x["step"] for x in lines if "loss" in x] == [1, 2]
    assert [x["step"] for x in lines if "val_mpjpe_mm" in x] == [1, 2]
    assert lines[2]["loss"] != 1.0


@pytest.mark.parametrize("key, value, message", [
    ("pvh.train.batch_size", 0, "pvh.train.batch_size: expected a positive integer, got 0"),
    ("lstm.train.num_steps", -3, "lstm.train.num_steps: expected a positive integer, got -3"),
    ("fusion.train.eval_every_steps", 0, "fusion.train.eval_every_steps: expected a positive"),
    ("pvh.train.learning_rate", -1e-3, "pvh.train.learning_rate: expected a positive number"),
    ("lstm.look_back", 0, "lstm.look_back: expected a positive integer, got 0"),
    ("data.val_fraction", 0.0, r"data.val_fraction: expected a fraction in \(0, 1\)"),
    ("data.val_fraction", 1.0, r"data.val_fraction: expected a fraction in \(0, 1\)"),
    ("data.val_rule", "random", r"data.val_rule: expected one of \('takes', 'tail'\)"),
    ("data.val_takes", ("s9/rom1",), r"'s9/rom1' is not a training take"),
    ("data.folds", 1, r"data.folds: expected 0 \(no cross-fitting\) or an integer >= 2"),
    ("data.folds", 9, r"data.folds=9: only 3 training takes"),
    ("imu.placement", "hips", r"imu.placement: expected one of \('joint_mean', 'root', 'vi"),
    ("lstm.inputs", "deltas", r"lstm.inputs: expected one of \('window', 'motion'\)"),
    ("fusion.model.gate", "soft", r"fusion.model.gate: expected one of \('none', 'per_joint'"),
    ("pvh.train.optimizer", "sgd", r"pvh.train.optimizer: expected one of \('rmsprop', 'adam'"),
    ("data.fold_steps", "half", r"data.fold_steps: expected one of \('same_epochs', 'same_s"),
    ("pvh.shift_m", (0.1, -0.1, 0.1),
     r"pvh.shift_m: expected three numbers of metres >= 0 \(world x, y, z\), got \(0.1, -0.1"),
    ("pvh.scale_jitter", 1.0, r"pvh.scale_jitter: expected a fraction in \[0, 1\), got 1.0"),
    ("pvh.heading_band_m", (0.4, -0.25),
     r"pvh.heading_band_m: expected \(low, high\) metres above the volume centre with low"),
    ("pvh.model.kernel_init", "glorot", r"pvh.model.kernel_init: expected one of \('lecun_norm"),
    ("pvh.model.conv_impl", "fft", r"pvh.model.conv_impl: expected one of \('xla', 'gemm'"),
    ("data.worker_count", -1, "data.worker_count: expected an integer >= 0"),
    ("data.cache_batch_size", 0, "data.cache_batch_size: expected a positive integer"),
])
def test_nonsense_settings_are_refused_before_anything_is_written(tmp_path, key, value, message):
    config = tiny_config()
    section, name = key.rsplit(".", 1)
    config_node = config
    for part in section.split("."):
        config_node = config_node[part]
    config_node[name] = value
    if key == "data.val_fraction":
        config.data.val_rule = "tail"  # the rule it belongs to
    with pytest.raises(ValueError, match=message):
        pipeline.train_and_evaluate(config, tmp_path / "work", sources().__getitem__)
    assert not (tmp_path / "work").exists()


def test_a_missing_dataset_says_where_it_looked_and_writes_nothing(tmp_path):
    config = tiny_config()
    config.data.data_dir = str(tmp_path / "tfds")
    expected = str(tmp_path / "tfds" / "total_capture" / "pvh" / "<version>" / "dataset_info.json")
    with pytest.raises(FileNotFoundError) as error:
        pipeline.train_and_evaluate(config, tmp_path / "work", None)
    assert expected in str(error.value) and "does not exist" in str(error.value)
    assert "make dataset" in str(error.value) and "Available datasets" not in str(error.value)
    assert not (tmp_path / "work").exists()
    (tmp_path / "tfds").mkdir()
    with pytest.raises(FileNotFoundError, match="has no total_capture/pvh/<version>"):
        tcinput.check_built("total_capture/pvh", tmp_path / "tfds")
    version = tmp_path / "tfds" / "total_capture" / "pvh" / "1.0.0"
    version.mkdir(parents=True)
    (version / "dataset_info.json").write_text("{}")
    tcinput.check_built("total_capture/pvh", tmp_path / "tfds")
    tcinput.check_built("total_capture/pvh:1.0.0", tmp_path / "tfds")
    with pytest.raises(FileNotFoundError, match=r"holds only the versions \['1.0.0'\]"):
        tcinput.check_built("total_capture/pvh:2.0.0", tmp_path / "tfds")
