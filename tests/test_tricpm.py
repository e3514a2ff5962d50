"""Tri-CPM in the pipeline: the CPM task's evaluation pass from belief maps to 3-D joints, the
runs cpm, lstm_tricpm and fusion_tricpm on tiny data, and the per-view detections they leave for
the evaluation's pictures."""

from __future__ import annotations

import json
import shutil

import cv2
import jax.numpy as jnp
import numpy as np
import pytest

from experiments import demo
from tcjax import evaluate
from tcjax.data import input as tcinput
from tcjax.evaluation import figures, tricpm_views
from tcjax.formats import totalcapture as tc
from tcjax.streams import heatmaps, tricpm
from tcjax.training import pipeline, stages
from tests.fake_capture import FakeCapture, FakeCrops


def _beliefs_of_truth(crops: FakeCrops, rows, sigma_px: float, stride: int = 8):
    """``(B·C, 1, S/8, S/8, J+1)``: the ideal belief maps of the ground truth in every view of
    the examples ``rows``, views of one frame together (the order ``infer`` reshapes to)."""
    examples = [crops[int(r)] for r in rows]
    uv = np.concatenate([e["joints_2d_crop"] for e in examples])
    visible = np.concatenate([e["joints_visible"] for e in examples])
    size = crops.crop_size // stride
    return heatmaps.gaussian_targets(jnp.asarray(uv), jnp.asarray(visible), size, stride,
                                     sigma_px)[:, None]


def test_perfect_belief_maps_triangulate_to_the_ground_truth():
    """The conventions end to end: crop pixels → the box → full-image pixels → each view's
    camera from the batch arrays → DLT with rejection → joints relative to the centre."""
    crops = FakeCrops(FakeCapture(subjects=(1,), sequences=("walking1",), num_frames=3),
                      crop_size=64)
    config = demo.get_config("runlocal")
    task = stages.cpm_task(config.cpm, 21)
    source = tcinput.CropFrameSource(crops, np.arange(3))
    batch = {k: jnp.asarray(np.stack([source[i][k] for i in range(3)]))
             for k in source[0]}
    beliefs = _beliefs_of_truth(crops, range(3), sigma_px=4.0)

    def perfect_model(x):
        assert x.shape == (3 * 4, 64, 64, 3)
        return beliefs

    got = np.asarray(task.infer(perfect_model, batch, None))
    seen = np.stack([crops[i]["joints_visible"].sum(0) for i in range(3)])  # views per joint
    assert (seen >= 2).mean() > 0.9
    error_mm = 1000 * np.linalg.norm(got - np.asarray(batch["targets"]), axis=-1)
    assert np.median(error_mm[seen >= 2]) < 2.0
    assert np.all(error_mm[seen >= 2] < 20.0)
    # A joint fewer than two views see is put at the volume centre, never NaN.
    assert np.all(np.isfinite(got)) and np.all(got[seen < 2] == 0.0)


def test_the_cpm_trains_on_single_views_and_its_loss_is_zero_on_perfect_maps():
    crops = FakeCrops(FakeCapture(subjects=(1,), sequences=("walking1",), num_frames=2),
                      crop_size=32)
    views = tcinput.CropViewSource(crops, np.array([1, 0]), num_views=4)
    assert len(views) == 8
    record = views[5]  # example 0, view 1
    np.testing.assert_array_equal(record["uv"], crops[0]["joints_2d_crop"][1])
    np.testing.assert_array_equal(record["crop"], crops[0]["crops"][1])
    task = stages.cpm_task(demo.get_config("runlocal").cpm, 21)
    batch = {"crop": jnp.asarray(record["crop"])[None], "uv": jnp.asarray(record["uv"])[None],
             "visible": jnp.asarray(record["visible"])[None]}
    perfect = heatmaps.gaussian_targets(batch["uv"], batch["visible"] > 0, (4, 4), 8,
                                        float(task.key.sigma_px))[:, None]
    assert float(task.loss(perfect, batch)) == pytest.approx(0.0, abs=1e-6)
    assert float(task.loss(perfect + 0.1, batch)) > 0


def test_matching_rows_finds_each_frame_in_another_order_and_marks_the_missing():
    a = tcinput.FrameIndex(np.array([1, 1, 2]), np.array(["x", "x", "y"]), np.array([0, 1, 0]))
    b = tcinput.FrameIndex(np.array([2, 1]), np.array(["y", "x"]), np.array([0, 1]))
    np.testing.assert_array_equal(tcinput.matching_rows(a, b), [-1, 1, 0])


@pytest.fixture(scope="module")
def tricpm_run(tmp_path_factory):
    """Every stage and Tri-CPM's, cross-fitted, on the fake capture and its crops: 28 s on 2
    cores, so the tests that read it are marked heavy."""
    workdir = tmp_path_factory.mktemp("tricpm")
    frames = {"train": FakeCapture(subjects=(1, 2), num_frames=8, seed=0),
              "test": FakeCapture(subjects=(4,), sequences=("walking2", "acting3"),
                                  num_frames=7, seed=1)}
    crops = {split: FakeCrops(f, crop_size=32) for split, f in frames.items()}
    config = demo.get_config("runlocal")
    config.data.val_takes = ("s1/acting1",)
    config.stages = ("pvh", "lstm", "fusion", "tricpm")
    summary = pipeline.train_and_evaluate(config, workdir, frames.__getitem__,
                                          crops.__getitem__)
    return workdir, summary, config, crops


@pytest.mark.heavy
def test_tricpm_trains_cross_fitted_and_writes_its_three_streams(tricpm_run, tmp_path):
    workdir, summary, config, crops = tricpm_run
    assert {"cpm", "cpm/fold0", "cpm/fold1", "lstm_tricpm", "lstm_tricpm/fold0",
            "lstm_tricpm/fold1", "fusion_tricpm"} <= set(summary["stages"])
    with np.load(workdir / "predictions" / "test.npz") as npz:
        for stream in ("tri_cpm", "tri_cpm_tsp", "fused_tricpm"):
            assert npz[stream].shape == (14, 21, 3) and np.isfinite(npz[stream]).all()
        keys = list(npz.files)
    assert keys.index("mean_pose") < keys.index("cameras")  # appended streams keep places
    # No fold run of the CPM predicts a take it trained on (tcjax.training.folds).
    train = tcinput.FrameArrays(workdir / "cache" / "train")
    fold0 = np.load(next((workdir / "cpm" / "fold0" / "estimates").glob("train.step*.npy")))
    predicted = np.isfinite(fold0).all(axis=(1, 2))
    takes = {f"s{s}/{q}" for s, q in zip(train["subject"][:][predicted],
                                          train["sequence"][:][predicted], strict=True)}
    assert takes and "s1/acting1" not in takes
    result = evaluate.evaluate(workdir, tmp_path / "out", resamples=20)
    table = json.loads((tmp_path / "out" / "metrics.json").read_text())
    assert {"tri_cpm", "tri_cpm_tsp", "fused_tricpm"} <= set(table)
    assert "| Tri-CPM-TSP |" in result.text
    # Without --capture there are no camera frames to draw the detections on.
    assert "tri_cpm_rejection.png" in {p.name for p in result.pictures}
    assert "tri_cpm_views.png" not in {p.name for p in result.pictures}


@pytest.mark.heavy
def test_the_views_left_for_the_pictures_triangulate_to_the_stream(tricpm_run):
    """The detections of predictions/test.tri_cpm_views.npz, triangulated again through the
    crops examples' cameras, give the tri_cpm stream and the rejection the file records."""
    workdir, _, config, crops = tricpm_run
    views = tricpm_views.read_views(tricpm_views.views_path(workdir, "test"))
    with np.load(workdir / "predictions" / "test.npz") as npz:
        stream, centre = npz["tri_cpm"], npz["centre"]
        index = list(zip(npz["subject"], npz["sequence"], npz["frame"], strict=True))
    assert len(views) == len(index) == 14  # the crops dataset has every test frame
    assert views.detections_FxCxJx3.shape == (14, 4, 21, 3) and views.camera_numbers == (1, 2,
                                                                                          3, 4)
    assert (views.a, views.b) == (pytest.approx(config.cpm.a), pytest.approx(config.cpm.b))
    for i, row in enumerate(views.row_F):
        assert index[row] == (views.subject_F[i], views.sequence_F[i], views.frame_F[i])
    test = crops["test"]
    by_key = {(int(test[k]["subject"]), test[k]["sequence"].decode(), int(test[k]["frame"])): k
              for k in range(len(test))}
    examples = [test[by_key[(int(s), str(q), int(f))]] for s, q, f in
                zip(views.subject_F, views.sequence_F, views.frame_F, strict=True)]
    batch = {k: jnp.asarray(np.stack([e[k] for e in examples])) for k in tcinput.CAMERA_KEYS}
    again = tricpm.triangulate_frames(tricpm.cameras_of_batch(batch),
                                      jnp.asarray(views.detections_FxCxJx3), views.a, views.b)
    points = np.asarray(again.points)
    expect = np.where(np.isfinite(points), points, centre[views.row_F][:, None, :])
    np.testing.assert_allclose(stream[views.row_F], expect, atol=1e-4)
    np.testing.assert_array_equal(np.asarray(again.inliers), views.inliers_FxJxC)
    np.testing.assert_allclose(np.asarray(again.weights), views.weights_FxJxC, atol=1e-5)


@pytest.mark.heavy
def test_the_views_picture_draws_a_frames_detections_on_its_videos(tricpm_run, tmp_path):
    workdir, _, _, crops = tricpm_run
    test = crops["test"].frames
    rows = sorted((test.keys[i][2], i) for i in range(len(test))
                  if test.keys[i][:2] == (4, "walking2"))
    root = tmp_path / "capture"  # S4 walking2, the sequence the pictures follow
    cams = crops["test"].cams
    root.mkdir()
    tc.write_calibration(tc.calibration_path(root), cams)
    paths = tc.sequence_paths(root, 4, "walking2", num_cameras=len(cams))
    paths.directory.mkdir(parents=True)
    tc.write_vicon_positions(paths.gt_pos, np.stack([test[i]["joints"] for _, i in rows]))
    for path in paths.videos:
        tc.write_video(path, [np.zeros((240, 240, 3), np.uint8)] * len(rows))
    result = evaluate.evaluate(workdir, tmp_path / "out", root, resamples=20)
    assert {"tri_cpm_rejection.png", "tri_cpm_views.png"} <= {p.name for p in result.pictures}
    # The middle one of the take's 7 frames, on its four views: the file's detections drawn.
    views = tricpm_views.read_views(tricpm_views.views_path(workdir, "test"))
    (mid,) = views.rows_of(4, "walking2", [3])
    truth = test[rows[3][1]]["joints"][None]
    images, numbers = evaluate.capture_images(root, 4, "walking2", np.array([3]), truth, 7,
                                              views.camera_numbers, num_shown=8)
    assert numbers == [1, 2, 3, 4]
    found = views.detections_FxCxJx3[mid]
    expect = figures.draw_detections_on_frames(
        images[0], found[..., :2], found[..., 2], views.inliers_FxJxC[mid].swapaxes(0, 1),
        tmp_path / "expect.png",
        labels_C=["S4 walking2 #3 cam 1", "cam 2", "cam 3", "cam 4"])
    np.testing.assert_array_equal(cv2.imread(str(tmp_path / "out" / "tri_cpm_views.png")),
                                  cv2.imread(str(expect)))


@pytest.mark.heavy
def test_predictions_without_the_crops_dataset_write_the_views_already_made(tricpm_run,
                                                                             tmp_path):
    """A later run of other stages opens no crops dataset: the CPM's views made with its
    estimates are written again, and a workdir whose CPM made none gets its predictions
    without them."""
    workdir, _, config, crops = tricpm_run
    sources = {split: c.frames for split, c in crops.items()}
    copy = tmp_path / "work"
    shutil.copytree(workdir, copy)
    views = copy / "predictions" / "test.tri_cpm_views.npz"
    views.unlink()
    written = pipeline._Pipeline(config, copy, sources).write_predictions()
    assert [p.name for p in written] == ["test.npz", "test.tri_cpm_views.npz"]
    assert views.is_file()
    for made in (copy / "cpm" / "estimates").glob("*.views.npz"):
        made.unlink()
    views.unlink()
    written = pipeline._Pipeline(config, copy, sources).write_predictions()
    assert [p.name for p in written] == ["test.npz"] and not views.exists()


def test_tricpm_without_a_crops_dataset_says_which(tmp_path):
    frames = {"train": FakeCapture(subjects=(1, 2), num_frames=8, seed=0),
              "test": FakeCapture(subjects=(4,), num_frames=7, seed=1)}
    config = demo.get_config("runlocal")
    config.data.val_takes = ("s1/acting1",)
    config.stages = ("tricpm",)
    config.data.data_dir = str(tmp_path / "nowhere")
    with pytest.raises(FileNotFoundError, match="total_capture/crops"):
        pipeline.train_and_evaluate(config, tmp_path / "w", frames.__getitem__)
