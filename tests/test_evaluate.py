"""tcjax.evaluate (and tcjax.evaluation.scoring under it) on a tiny fake workdir whose predictions
have known
errors."""

from __future__ import annotations

import json
import logging
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from tcjax import evaluate
from tcjax.data.protocol import camera_arrays, cameras_from_example
from tcjax.evaluation import scoring, tables, tricpm_views
from tcjax.formats import totalcapture as tc
from tcjax.geometry import metrics
from tcjax.geometry.cameras import look_at, make_camera, scale_image
from tcjax.geometry.skeleton import EVAL_16, TOTALCAPTURE_21
from tests.helpers import FRAMES, OFFSET_MM, pred_arrays, pred_workdir


def _mask(arrays, subjects, sequence=None):
    m = np.isin(arrays["subject"], subjects)
    return m if sequence is None else m & (arrays["sequence"] == sequence)


def test_metrics_json_has_the_table_shape_and_the_scorer_values(tmp_path):
    arrays = pred_arrays()
    result = evaluate.evaluate(pred_workdir(tmp_path, arrays), tmp_path / "out")
    table = json.loads((tmp_path / "out" / "metrics.json").read_text())
    assert list(table) == [s for s in tables.STREAMS if s not in tables.OPTIONAL_STREAMS]
    truth = arrays["joints"]
    for stream, row in table.items():
        assert list(row) == list(tables.COLUMNS)
        pred = arrays[stream]
        for col, subjects, seq in (("seen/W2", [1], "walking2"), ("unseen/A3", [4], "acting3")):
            m = _mask(arrays, subjects, seq)
            assert row[col] == pytest.approx(metrics.mpjpe(pred[m], truth[m]), rel=1e-9)
        assert row["seen/FS3"] is None and row["unseen/FS3"] is None  # no freestyle3 frames
        assert row["mean"] == pytest.approx(metrics.mpjpe(pred, truth), rel=1e-9)
        if stream != "imu":
            assert row["mean"] == pytest.approx(OFFSET_MM[stream], rel=1e-4)
    idx16 = TOTALCAPTURE_21.indices(EVAL_16)
    table16 = json.loads((tmp_path / "out" / "joints16" / "metrics.json").read_text())
    assert table16["imu"]["mean"] == pytest.approx(
        metrics.mpjpe(arrays["imu"][:, idx16], truth[:, idx16]), rel=1e-9)
    extra = json.loads((tmp_path / "out" / "extra_metrics.json").read_text())
    unseen = _mask(arrays, [4])
    assert extra["frames"] == {"scored": len(truth), "total": len(truth), "left_out": {},
                               "seen": int((~unseen).sum()), "unseen": int(unseen.sum())}
    imu = extra["joints21"]["imu"]
    assert imu["pa_mpjpe"]["unseen"] == pytest.approx(
        metrics.pa_mpjpe(arrays["imu"][unseen], truth[unseen]), rel=1e-9)
    assert imu["root_relative_mpjpe"]["seen"] == pytest.approx(
        metrics.root_relative_mpjpe(arrays["imu"][~unseen], truth[~unseen]), rel=1e-9)
    # A constant offset moves the root with the rest: root-relative error vanishes.
    assert extra["joints21"]["pvh"]["root_relative_mpjpe"]["all"] == pytest.approx(0, abs=1e-3)
    for name in ("table.md", "table.csv", "evaluation.md", "claims.json",
                 "per_joint_errors.png", "error_over_time.png"):
        assert (tmp_path / "out" / name).is_file(), name
    assert [p.name for p in result.pictures] == ["per_joint_errors.png", "error_over_time.png"]
    assert all(f"- {p}" in result.text for p in result.pictures)
    assert "| Fused | 20.0 |" in (tmp_path / "out" / "table.md").read_text()


def test_claims_are_measured_not_asserted(tmp_path):
    evaluate.evaluate(pred_workdir(tmp_path, pred_arrays()), tmp_path / "out", pictures=False)
    claims = json.loads((tmp_path / "out" / "claims.json").read_text())
    got = {(c["stream"], c["baseline"]): c["holds"] for c in claims["claims"]}
    # IMU-TSP (45 mm) is worse than IMU (about 40 mm plus noise): that claim fails here.
    assert got == {("pvh_tsp", "pvh"): True, ("imu_tsp", "imu"): False,
                   ("fused", "pvh_tsp"): True, ("fused", "imu_tsp"): True,
                   ("fused", "average"): True}
    fused = next(c for c in claims["claims"] if c["baseline"] == "average")
    assert fused["stream_mm"] == pytest.approx(20.0, rel=1e-4)
    assert fused["margin_mm"] == pytest.approx(15.0, rel=1e-4)
    assert claims["frames"] == 2 * FRAMES


def test_a_stream_not_trained_is_absent_and_logged(tmp_path, caplog):
    arrays = pred_arrays(streams=("pvh", "imu"))
    with caplog.at_level(logging.WARNING, logger="tcjax.evaluation.scoring"):
        result = evaluate.evaluate(pred_workdir(tmp_path, arrays), tmp_path / "out", pictures=False)
    table = json.loads((tmp_path / "out" / "metrics.json").read_text())
    assert list(table) == ["pvh", "imu"]
    assert "Fused" not in (tmp_path / "out" / "table.md").read_text()
    assert any("fused" in r.message and "fusion" in r.message for r in caplog.records)
    assert any("pvh_tsp" in r.message and "lstm" in r.message for r in caplog.records)
    assert ("Not in the predictions, so not in the tables: PVH-TSP, IMU-TSP, Average, Fused, "
            "Mean pose." in result.text)
    claims = json.loads((tmp_path / "out" / "claims.json").read_text())["claims"]
    assert [c["holds"] for c in claims] == [None] * len(scoring.CLAIMS)


def test_the_mean_pose_is_the_last_row_of_every_table(tmp_path):
    evaluate.evaluate(pred_workdir(tmp_path, pred_arrays()), tmp_path / "out", pictures=False)
    for table_dir in (tmp_path / "out", tmp_path / "out" / "joints16"):
        rows = (table_dir / "table.md").read_text().splitlines()
        assert rows[-1].startswith("| Mean pose | 150.0 |"), table_dir
        table = json.loads((table_dir / "metrics.json").read_text())
        assert list(table)[-1] == "mean_pose" and list(table["mean_pose"]) == list(tables.COLUMNS)
        assert table["mean_pose"]["mean"] == pytest.approx(150.0, rel=1e-4)
    extra = json.loads((tmp_path / "out" / "extra_metrics.json").read_text())
    assert extra["joints21"]["mean_pose"]["mpjpe"]["all"] == pytest.approx(150.0, rel=1e-4)


def test_a_workdir_from_before_the_mean_pose_is_scored_without_it(tmp_path, caplog):
    arrays = pred_arrays(streams=tuple(s for s in OFFSET_MM if s != "mean_pose"))
    with caplog.at_level(logging.WARNING, logger="tcjax.evaluation.scoring"):
        result = evaluate.evaluate(pred_workdir(tmp_path, arrays), tmp_path / "out", pictures=False)
    table = json.loads((tmp_path / "out" / "metrics.json").read_text())
    assert list(table) == [s for s in tables.STREAMS[:-1] if s not in tables.OPTIONAL_STREAMS]
    assert "mean_pose" not in table
    assert "Mean pose" not in (tmp_path / "out" / "table.md").read_text()
    assert result.scores.extra["missing_streams"] == ["mean_pose"]
    assert any("mean_pose" in r.message for r in caplog.records)


def test_frames_not_finite_are_left_out_of_every_stream(tmp_path):
    arrays = pred_arrays()
    arrays["imu"][3, 7] = np.nan  # a lost IMU frame
    evaluate.evaluate(pred_workdir(tmp_path, arrays), tmp_path / "out", pictures=False)
    table = json.loads((tmp_path / "out" / "metrics.json").read_text())
    keep = np.arange(len(arrays["frame"])) != 3
    assert table["pvh"]["mean"] == pytest.approx(
        metrics.mpjpe(arrays["pvh"][keep], arrays["joints"][keep]), rel=1e-9)
    extra = json.loads((tmp_path / "out" / "extra_metrics.json").read_text())
    assert extra["frames"]["left_out"] == {"imu": 1}
    assert extra["frames"]["scored"] == len(keep) - 1


def test_seen_and_unseen_halves_give_the_union_table(tmp_path):
    arrays = pred_arrays()
    union = evaluate.evaluate(pred_workdir(tmp_path / "a", arrays), tmp_path / "a_out",
                              pictures=False)
    seen = _mask(arrays, [1])
    workdir = pred_workdir(tmp_path / "b", {k: v[seen] for k, v in arrays.items()}, "test_seen")
    pred_workdir(tmp_path / "b", {k: v[~seen] for k, v in arrays.items()}, "test_unseen")
    halves = evaluate.evaluate(workdir, tmp_path / "b_out", pictures=False)
    assert halves.scores.table21 == union.scores.table21


def test_a_bad_workdir_is_named(tmp_path, capsys):
    missing = tmp_path / "nowhere"
    with pytest.raises(FileNotFoundError, match=str(missing)):
        evaluate.evaluate(missing, tmp_path / "out")
    (tmp_path / "empty").mkdir()
    with pytest.raises(FileNotFoundError, match=r"empty/predictions/test\.npz"):
        evaluate.evaluate(tmp_path / "empty", tmp_path / "out")
    assert evaluate.run(["evaluate", f"--workdir={missing}"]) == 1
    assert str(missing) in capsys.readouterr().err
    assert evaluate.run(["evaluate", "--out=x"]) == 2  # --workdir is required
    assert "--workdir" in capsys.readouterr().err
    broken = pred_arrays()
    broken["pvh"] = broken["pvh"][:, :3]
    with pytest.raises(ValueError, match=r"test\.npz: pvh: expected shape \(20, 21, 3\)"):
        evaluate.evaluate(pred_workdir(tmp_path, broken), tmp_path / "out", pictures=False)


def test_main_prints_the_tables_and_pictures(tmp_path, capsys):
    workdir = pred_workdir(tmp_path, pred_arrays())
    out = tmp_path / "out"
    code = evaluate.run(["evaluate", f"--workdir={workdir}", f"--out={out}", "--nopictures"])
    printed = capsys.readouterr().out
    assert code == 0
    assert tables.format_table(scoring.score(scoring.load_predictions(workdir)).table21) \
        in printed
    assert "Pictures" not in printed and not (out / "per_joint_errors.png").exists()
    assert printed.strip() == (out / "evaluation.md").read_text().strip()


# --- pictures from a capture and a dataset ---------------------------------------------------


W, H = 64, 48


def _write_capture(root, truth_FxJx3, video_frames):
    """A two-camera capture of S4 walking2: calibration, ground truth, videos; its cameras."""
    cams = []
    for position in ((0.0, 1.0, 4.0), (4.0, 1.2, 0.0)):
        R, t = look_at(position, (0.0, 1.0, 0.0))
        cams.append(make_camera(40.0, 40.0, (W - 1) / 2, (H - 1) / 2, R, t, width=W, height=H))
    root.mkdir(parents=True)
    tc.write_calibration(tc.calibration_path(root), cams)
    paths = tc.sequence_paths(root, 4, "walking2", num_cameras=2)
    paths.directory.mkdir(parents=True)
    tc.write_vicon_positions(paths.gt_pos, truth_FxJx3)
    for k, path in enumerate(paths.videos):
        tc.write_video(path, [np.full((H, W, 3), _grey(i, k), np.uint8)
                              for i in range(video_frames)])
    return cams


def _grey(frame, camera):
    """The flat grey of a video frame, so a test can tell which frame was decoded."""
    return 40 + 25 * frame + 10 * camera


def _source(arrays, cams):
    """Dataset examples of the prediction rows, carrying the capture's cameras ``cams``."""
    volume = np.zeros((30, 30, 30), np.uint8)
    volume[10:20, 5:25, 12:18] = 255
    keys = camera_arrays(cams)
    return [{"subject": int(s), "sequence": str(q).encode(), "frame": int(f), "volume": volume,
             "volume_centre": np.float32([0.0, 1.0, 0.0]), "volume_extent": np.float32(2.4)}
            | keys
            for s, q, f in zip(arrays["subject"], arrays["sequence"], arrays["frame"],
                               strict=True)]


def test_pictures_on_camera_frames_and_the_volume(tmp_path):
    arrays = pred_arrays()
    s4 = _mask(arrays, [4], "walking2")
    cams = _write_capture(tmp_path / "capture", arrays["joints"][s4], FRAMES)
    tc.calibration_path(tmp_path / "capture").unlink()  # the cameras come from the examples
    workdir = pred_workdir(tmp_path, arrays)
    source = _source(arrays, cams)
    asked = []

    def source_fn(split):
        asked.append(split)
        return source

    out = tmp_path / "out"
    result = evaluate.evaluate(workdir, out, tmp_path / "capture", source_fn)
    names = [p.name for p in result.pictures]
    assert names == ["per_joint_errors.png", "error_over_time.png", "skeletons_on_frames.png",
                     "pvh_volume.png"]
    assert asked == ["test"]
    grid = cv2.imread(str(out / "skeletons_on_frames.png"))
    assert grid.shape == (3 * H, 2 * W, 3)  # 3 frames × 2 cameras, tiles at the video's size
    assert cv2.imread(str(out / "pvh_volume.png")) is not None
    # Without capture and dataset, the pictures the earlier run drew from them are removed.
    again = evaluate.evaluate(workdir, out)
    assert [p.name for p in again.pictures] == ["per_joint_errors.png", "error_over_time.png"]
    assert not (out / "skeletons_on_frames.png").exists()
    assert not (out / "pvh_volume.png").exists()


def test_frames_cut_at_the_start_are_found(tmp_path, caplog):
    """The dataset kept the last FRAMES frames ('end' alignment): videos are 2 frames longer."""
    arrays = pred_arrays()
    s4 = _mask(arrays, [4], "walking2")
    truth = arrays["joints"][s4]
    long_truth = np.concatenate([truth[:2] + 1.0, truth])
    cams = _write_capture(tmp_path / "capture", long_truth, FRAMES + 2)
    rig = cameras_from_example(camera_arrays(cams))
    frames = np.array([1, 2, 3])
    got = evaluate.capture_frames(tmp_path / "capture", 4, "walking2", frames, truth[frames],
                                  FRAMES, rig)
    assert got is not None
    images, shown, numbers = got
    assert images.shape == (3, 2, H, W, 3) and numbers == [1, 2]
    np.testing.assert_array_equal(shown.R, rig.R)
    for i, f in enumerate(frames):
        for c in range(2):
            assert abs(float(np.median(images[i, c])) - _grey(f + 2, c)) < 4
    # A capture whose ground truth is not the predictions' is refused, with a logged reason.
    with caplog.at_level(logging.WARNING, logger="tcjax.evaluate"):
        assert evaluate.capture_frames(tmp_path / "capture", 4, "walking2", frames,
                                       truth[frames] + 0.01, FRAMES, rig) is None
    assert any("does not match" in r.message for r in caplog.records)
    assert evaluate.capture_frames(tmp_path / "capture", 5, "walking2", frames, truth[frames],
                                   FRAMES, rig) is None
    # A mattes dataset's cameras describe the matte grid: they are scaled back to the video's.
    matte_rig = cameras_from_example(camera_arrays([scale_image(c, 0.5) for c in cams]))
    _, shown, _ = evaluate.capture_frames(tmp_path / "capture", 4, "walking2", frames,
                                          truth[frames], FRAMES, matte_rig)
    assert (shown.width, shown.height) == (W, H)
    for name in ("fx", "fy", "cx", "cy"):
        np.testing.assert_allclose(getattr(shown, name), getattr(rig, name), rtol=1e-6)
    # A camera-subset dataset (its examples hold camera 2 alone) draws on camera 2's video.
    only2 = cameras_from_example(camera_arrays([cams[1]], numbers=(2,)))
    images, shown, numbers = evaluate.capture_frames(tmp_path / "capture", 4, "walking2", frames,
                                                     truth[frames], FRAMES, only2, (2,))
    assert images.shape == (3, 1, H, W, 3) and numbers == [2]
    np.testing.assert_array_equal(shown.R, only2.R)
    assert abs(float(np.median(images[0, 0])) - _grey(frames[0] + 2, 1)) < 4


def test_the_evaluation_imports_nothing_of_training_or_models():
    """It reads files only: no module of tcjax.training or tcjax.models comes with it."""
    code = ("import importlib, pkgutil, sys\n"
            "import tcjax.evaluate, tcjax.evaluation\n"
            "for m in pkgutil.iter_modules(tcjax.evaluation.__path__):\n"
            "    importlib.import_module(f'tcjax.evaluation.{m.name}')\n"
            "print(sorted(m for m in sys.modules\n"
            "             if m.startswith(('tcjax.training', 'tcjax.models'))))\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=False, cwd=Path(__file__).resolve().parents[1])
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.strip() == "[]"


def test_tricpm_views_that_are_not_the_documented_file_are_named(tmp_path, caplog):
    path = tricpm_views.views_path(tmp_path, "test")
    path.parent.mkdir(parents=True)
    F, C, J = 3, 2, 21
    arrays = {"subject": np.full(F, 4), "sequence": np.array(["walking2"] * F),
              "frame": np.arange(F), "row": np.arange(F),
              "detections": np.zeros((F, C, J, 3), np.float32),
              "inliers": np.zeros((F, J, C), bool),
              "reprojection_px": np.zeros((F, J, C), np.float32),
              "weights": np.zeros((F, J, C), np.float32),
              "camera_numbers": np.array([1, 2], np.int32), "a": np.float32(0.5),
              "b": np.float32(-5.0)}
    np.savez(path, **arrays)
    views = tricpm_views.read_views(path)
    assert views.rows_of(4, "Walking2", [2, 7, 0]).tolist() == [2, 0]
    np.savez(path, **(arrays | {"weights": np.zeros((F, C, J), np.float32)}))
    with pytest.raises(ValueError, match=r"test.tri_cpm_views.npz: weights: expected shape "
                                         r"\(3, 21, 2\)"):
        tricpm_views.read_views(path)
    np.savez(path, **{k: v for k, v in arrays.items() if k != "row"})
    with pytest.raises(ValueError, match=r"tri_cpm_views.npz: missing array\(s\) \['row'\]"):
        tricpm_views.read_views(path)
    # Predictions with the Tri-CPM stream and no views file: no Tri-CPM picture, and why.
    with_tricpm = pred_arrays(streams=("pvh",))
    with_tricpm["tri_cpm"] = with_tricpm["pvh"] + np.float32(0.01)
    workdir = pred_workdir(tmp_path / "w", with_tricpm)
    with caplog.at_level(logging.WARNING, logger="tcjax.evaluate"):
        result = evaluate.evaluate(workdir, tmp_path / "out", resamples=20)
    assert "tri_cpm_rejection.png" not in {p.name for p in result.pictures}
    assert any("tri_cpm_views.npz is missing" in r.message for r in caplog.records)
