"""The vision-only protocol of Human3.6M (experiments/h36m.py, tcjax.evaluation.table2): the
pipeline on a
dataset without IMUs, takes named by action, and Table 2."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from experiments import h36m
from tcjax import evaluate
from tcjax.data import input as tcinput
from tcjax.evaluation import table2
from tcjax.training import pipeline
from tests.fake_capture import FakeActionCapture, FakeCapture

TRAIN_TAKES = (("Walking", 1), ("Eating", 2), ("Photo", 1))
TEST_TAKES = (("Walking", 1), ("Photo", 2))


def sources():
    return {"train": FakeActionCapture(subjects=(1, 5), takes=TRAIN_TAKES, num_frames=6),
            "test": FakeActionCapture(subjects=(9,), takes=TEST_TAKES, num_frames=7, seed=1)}


def tiny_config():
    config = h36m.get_config("runlocal")
    config.data.val_takes = ("s1/Eating 2",)
    return config


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """The vision stages trained on the fake release (25 s on 2 cores: its tests are heavy)."""
    workdir = tmp_path_factory.mktemp("h36m")
    summary = pipeline.train_and_evaluate(tiny_config(), workdir, sources().__getitem__)
    return workdir, summary


def test_the_config_validates_on_every_actions_second_take_spread_over_the_subjects():
    config = h36m.get_config()
    assert h36m.ACTIONS == table2.ACTIONS
    assert config.stages == ("pvh", "lstm") and config.data.name == "human36m/pvh"
    subjects = [int(t.split("/")[0][1:]) for t in config.data.val_takes]
    actions = [t.split("/")[1].rsplit(" ", 1) for t in config.data.val_takes]
    assert sorted(a for a, _ in actions) == sorted(table2.ACTIONS)
    assert {n for _, n in actions} == {"2"}
    assert {s: subjects.count(s) for s in h36m.TRAIN_SUBJECTS} == dict.fromkeys(
        h36m.TRAIN_SUBJECTS, 3)
    pipeline.check_config(h36m.get_config("demo"))


def test_a_take_is_named_by_its_action_not_its_file_stem():
    example = FakeActionCapture(takes=(("Photo", 2),))[0]
    assert example["sequence"] == b"TakingPhoto 2"
    assert tcinput.take_name(example) == "Photo 2"
    assert tcinput.take_name(FakeCapture()[0]) in ("walking1", "acting1")
    tcinput.check_example(example)
    half = {k: v for k, v in example.items() if k != "subaction"}
    with pytest.raises(ValueError, match="'subaction'"):
        tcinput.check_example(half)


@pytest.mark.heavy
def test_the_vision_stages_train_without_imus_and_write_table2s_streams(trained):
    workdir, summary = trained
    assert sorted(summary["stages"]) == ["lstm_pvh", "pvh", "pvh/fold0", "pvh/fold1"]
    with np.load(workdir / "predictions" / "test.npz") as npz:
        keys = set(npz.files)
        assert {"pvh", "pvh_tsp", "mean_pose", "action"} <= keys
        assert not keys & {"imu", "imu_tsp", "fused", "average"}
        assert sorted(set(npz["action"].tolist())) == ["Photo", "Walking"]
        assert sorted(set(npz["sequence"].tolist())) == ["Photo 2", "Walking 1"]
        assert npz["pvh"].shape == (14, 17, 3)
    # Cross-fitting by take: the out-of-fold stream covers every training take but the
    # validation take, which the full run predicts.
    cache = tcinput.FrameArrays(workdir / "cache" / "train")
    assert set(cache["sequence"][:].tolist()) == {"Walking 1", "Eating 2", "Photo 1"}


def test_stages_that_need_imus_are_refused_on_a_dataset_without_them(tmp_path):
    config = tiny_config()
    config.stages = ("pvh", "fusion")
    with pytest.raises(ValueError, match=r"\['fusion'\] need the IMU stream"):
        pipeline.train_and_evaluate(config, tmp_path / "w", sources().__getitem__)
    assert not (tmp_path / "w").exists()


@pytest.mark.heavy
def test_evaluate_writes_table2_per_action_with_the_papers_rows(trained, tmp_path):
    workdir, _ = trained
    result = evaluate.evaluate(workdir, tmp_path / "out", resamples=50)
    table = json.loads((tmp_path / "out" / "metrics.json").read_text())
    assert set(table) == {"pvh", "pvh_tsp", "mean_pose"}
    for row in table.values():
        assert list(row) == [*table2.ACTIONS, "mean"]
        present = [row[a] for a in table2.ACTIONS if row[a] is not None]
        assert len(present) == 2 and row["mean"] == pytest.approx(np.mean(present))
    assert "PVH-TSP (paper) | 92.7" in result.text and "| W.Toget. |" in result.text
    claims = json.loads((tmp_path / "out" / "claims.json").read_text())
    assert [c["claim"] for c in claims["claims"]] == [
        "PVH-TSP beats PVH", "PVH beats Mean pose", "PVH-TSP beats Mean pose"]
    assert claims["takes"] == 2
    assert {p.name for p in result.pictures} == {"per_joint_errors.png", "error_over_time.png"}


def test_action_table_scores_each_action_and_averages_the_actions_unweighted():
    truth = np.zeros((4, 2, 3))
    pred = truth.copy()
    pred[:3, :, 0] = 0.010   # three Walking frames 10 mm off
    pred[3, :, 0] = 0.040    # one Eating frame 40 mm off
    table = table2.action_table({"pvh": pred}, truth, ["Walking"] * 3 + ["Eating"])
    assert table["pvh"]["Walking"] == pytest.approx(10.0)
    assert table["pvh"]["Eating"] == pytest.approx(40.0)
    assert table["pvh"]["mean"] == pytest.approx(25.0)  # frame-weighted would be 17.5
    assert math.isnan(table["pvh"]["Sitting"])
    with pytest.raises(ValueError, match="'Jumping'"):
        table2.action_table({"pvh": pred}, truth, ["Walking"] * 3 + ["Jumping"])


def test_the_papers_rows_have_one_value_per_column_and_its_tri_cpm_mean_is_its_cells_mean():
    assert all(len(v) == len(table2.COLUMNS) for v in table2.PAPER.values())
    tri_cpm = table2.PAPER["Tri-CPM (paper)"]
    assert np.mean(tri_cpm[:-1]) == pytest.approx(tri_cpm[-1], abs=0.05)


@pytest.fixture(scope="module")
def h36m_built(tmp_path_factory):
    """The human36m builder's pvh and crops configs of its dummy_data (S1 trains, S11 tests)."""
    pytest.importorskip("cdflib", reason="the .[h36m] extra")
    import tensorflow_datasets as tfds

    from data_pipelines.human36m.human36m_dataset_builder import Builder

    data_dir = tmp_path_factory.mktemp("tfds")
    dummy = Path(__file__).resolve().parents[1] / "data_pipelines" / "human36m" / "dummy_data"
    for config in ("pvh", "crops"):
        Builder(data_dir=str(data_dir), config=config,
                file_format="array_record").download_and_prepare(
            download_config=tfds.download.DownloadConfig(
                manual_dir=str(dummy), compute_stats=tfds.download.ComputeStatsMode.SKIP))
    return data_dir


@pytest.mark.heavy  # 42 s on 2 cores: two configs built, four stages trained
def test_the_builders_examples_train_table2s_streams_tri_cpm_included(h36m_built, tmp_path):
    """The contract between the human36m builder and the pipeline, on the builder's own output:
    volumes and crops of one take matched by action and sub-action, the vision stages and
    Tri-CPM trained without IMUs, and Table 2 written with the Tri-CPM rows."""
    config = h36m.get_config("runlocal")
    config.stages = ("pvh", "lstm", "tricpm")
    config.data.update(data_dir=str(h36m_built), val_takes=("s1/Photo 2",))
    workdir = tmp_path / "w"
    summary = pipeline.train_and_evaluate(config, workdir)
    assert {"pvh", "lstm_pvh", "cpm", "lstm_tricpm"} <= set(summary["stages"])
    assert not {"lstm_imu", "fusion", "fusion_tricpm"} & set(summary["stages"])
    cache = tcinput.FrameArrays(workdir / "cache" / "train")
    assert set(cache["sequence"][:].tolist()) == {"Directions 1", "Directions 2", "Photo 1",
                                                 "Photo 2"}
    result = evaluate.evaluate(workdir, tmp_path / "out", resamples=20)
    table = json.loads((tmp_path / "out" / "metrics.json").read_text())
    assert {"pvh", "pvh_tsp", "tri_cpm", "tri_cpm_tsp", "mean_pose"} == set(table)
    assert table["tri_cpm"]["Directions"] is not None and table["tri_cpm"]["Sitting"] is None
    assert "| Tri-CPM-TSP |" in result.text
