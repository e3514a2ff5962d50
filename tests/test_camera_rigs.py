"""Any rig and any camera subset: the camera count comes from the capture's calibration, builder
configs keep a subset of the cameras, and a model trained on some views is tested on others.
Captures of 3 and 4 cameras are the committed 8-camera dummy capture cut down. The tests that
build, train and evaluate (7-23 s each on 2 cores) are marked heavy."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
import tensorflow_datasets as tfds

from data_pipelines.total_capture import sequence, skeletons, validate
from data_pipelines.total_capture.options import BuildOptions
from data_pipelines.total_capture.total_capture_dataset_builder import Builder
from experiments import cameras as cameras_experiment
from experiments import demo
from tcjax import evaluate
from tcjax.data import input as tcinput
from tcjax.data import protocol
from tcjax.formats import totalcapture as tc
from tcjax.geometry.cameras import make_camera
from tcjax.streams import pvh
from tcjax.streams import volumes as volumes_lib
from tcjax.training import pipeline
from tests.conftest import DUMMY


def keep_cameras(src: Path, dst: Path, keep: tuple[int, ...]) -> Path:
    """A copy of the capture ``src`` at ``dst`` holding only cameras ``keep`` of its rig,
    renumbered 1..len(keep) in that order: its calibration, videos, mattes and clean plates."""
    shutil.copytree(src, dst)
    cams = tc.read_calibration(dst / "calibration.cal")
    tc.write_calibration(dst / "calibration.cal", [cams[k - 1] for k in keep])
    renames = {old: new for new, old in enumerate(keep, start=1)}
    for path in sorted(dst.rglob("*")):
        for pattern in ("_cam{}.mp4", "_cam{}_matte.mp4", "cam{}.png"):
            for old in range(1, len(cams) + 1):
                suffix = pattern.format(old)
                if path.name.endswith(suffix) and (pattern != "cam{}.png" or path.name == suffix):
                    stem = path.name[: -len(suffix)]
                    if old in renames:
                        target = path.with_name(stem + pattern.format(renames[old]) + ".new")
                        path.rename(target)
                    else:
                        path.unlink()
    for path in sorted(dst.rglob("*.new")):
        path.rename(path.with_suffix(""))
    return dst


def build(capture: Path, data_dir: Path, config: str) -> Builder:
    builder = Builder(data_dir=str(data_dir), config=config, file_format="array_record",
                      num_workers=1)
    builder.download_and_prepare(download_config=tfds.download.DownloadConfig(
        manual_dir=str(capture), compute_stats=tfds.download.ComputeStatsMode.SKIP))
    return builder


def tiny_config(config_module=demo):
    """Every stage for two steps on the dummy capture: its one training take (s1/rom1) is the
    only one, so validation is its tail and there is no cross-fitting."""
    config = config_module.get_config("runlocal")
    config.data.update(val_rule="tail", val_fraction=0.4, folds=0)
    return config


# ----------------------------------------------------------------------------- the index


def test_the_index_names_each_missing_video_by_its_camera(tmp_path):
    capture = keep_cameras(DUMMY, tmp_path / "c4", (1, 2, 3, 4))
    assert tc.index_capture(capture).num_cameras == 4
    (capture / "s1" / "walking2" / "TC_S1_walking2_cam2.mp4").unlink()
    (capture / "s4" / "acting3" / "TC_S4_acting3_cam4.mp4").unlink()
    with pytest.raises(tc.FormatError) as e:
        tc.index_capture(capture)
    message = str(e.value)
    assert message.startswith(f"{capture / 'calibration.cal'}:1: header says 4 cameras")
    assert "TC_S1_walking2_cam2.mp4 (camera 2)" in message
    assert "TC_S4_acting3_cam4.mp4 (camera 4)" in message


def test_a_subset_the_calibration_lacks_is_named_before_anything_is_built(tmp_path):
    capture = keep_cameras(DUMMY, tmp_path / "c4", (1, 2, 3, 4))
    index = tc.index_capture(capture)
    with pytest.raises(validate.InvalidCaptureError,
                       match=r"calibration\.cal:1: cameras: camera 5 was asked for, the "
                             r"calibration has 4"):
        validate.validate_build(index, index.sequences, BuildOptions(cameras=(1, 3, 5, 7)))
    with pytest.raises(ValueError, match="cameras: expected distinct camera numbers"):
        BuildOptions(cameras=(1, 1))


def look_at(centre: np.ndarray, target: np.ndarray) -> np.ndarray:
    """World → camera rotation of a camera at ``centre`` looking at ``target`` (+y up)."""
    z = (target - centre) / np.linalg.norm(target - centre)
    x = np.cross([0.0, 1.0, 0.0], z)
    x /= np.linalg.norm(x)
    return np.stack([x, np.cross(z, x), z])


@pytest.mark.parametrize("azimuths_deg", [(0, 90, 180, 270), (0, 45, 90, 135), (10, 130, 250)],
                         ids=["ring", "one_side", "three"])
def test_the_search_box_is_centred_where_the_cameras_look(azimuths_deg):
    """Four cameras around the area, four on one side of it, three around: the box is centred
    on the point they look at (not on their centres' bounding box) and reaches half their
    distance."""
    target = np.array([1.0, 1.0, -0.5])
    cams = []
    for a in np.deg2rad(azimuths_deg):
        centre = target + np.array([5 * np.cos(a), 1.5, 5 * np.sin(a)])
        R = look_at(centre, target)
        cams.append(make_camera(1000, 1000, 960, 540, R, -R @ centre))
    lo, hi = volumes_lib.search_box(cams, (-0.1, 2.5))
    np.testing.assert_allclose((lo + hi)[[0, 2]] / 2, target[[0, 2]], atol=1e-5)
    np.testing.assert_allclose((hi - lo)[[0, 2]], [5.0, 5.0], atol=1e-5)
    np.testing.assert_allclose([lo[1], hi[1]], [-0.1, 2.5], atol=1e-6)


# ----------------------------------------------------------------------------- subsets


def test_the_named_camera_configs_are_the_published_protocols():
    configs = {c.name: c for c in Builder.BUILDER_CONFIGS}
    assert configs["pvh"].options.cameras is None
    assert configs["pvh_cams1357"].options.cameras == (1, 3, 5, 7)
    assert configs["pvh_cams2468"].options.cameras == (2, 4, 6, 8)
    for name in ("pvh_cams1357", "pvh_cams2468"):
        numbers = ", ".join(map(str, configs[name].options.cameras))
        assert f"cameras {numbers} only" in configs[name].description
        assert "Remelli" in configs[name].description


def test_the_paper_reads_volumes_sampled_as_the_paper_says():
    """pvh_paper: §3.1's 1 cm voxels from full-resolution mattes, what experiments/paper.py
    reads; the pvh config keeps the shortcut the synthetic captures are sized for."""
    from experiments import paper

    options = {c.name: c.options for c in Builder.BUILDER_CONFIGS}
    assert (options["pvh_paper"].pvh_voxel_m, options["pvh_paper"].matte_width) == (0.01, None)
    assert (options["pvh"].pvh_voxel_m, options["pvh"].matte_width) == (0.02, 240)
    assert volumes_lib.matte_size(1080, 1920, None) == (1080, 1920)
    assert volumes_lib.matte_size(1080, 1920, 240) == (135, 240)
    assert paper.get_config().data.name == "total_capture/pvh_paper"


def test_a_subsets_volumes_are_the_pvh_of_those_cameras_mattes(tmp_path):
    """Built from cameras 2, 4, 6, 8 alone, the volumes are what tcjax.streams.pvh carves from those
    four cameras' mattes (taken from the mattes output of all eight), and the example's camera
    arrays are those four cameras of the calibration."""
    index = tc.index_capture(DUMMY)
    entry, calibration = index.get(4, "acting3"), DUMMY / "calibration.cal"
    skeleton = skeletons.subject_skeletons(index, [4])[4]
    subset = (2, 4, 6, 8)
    built = sequence.build_sequence(entry, calibration, skeleton, BuildOptions(cameras=subset),
                                    tmp_path / "subset")
    mattes = sequence.build_sequence(entry, calibration, skeleton,
                                     BuildOptions(output="mattes"), tmp_path / "mattes")
    examples = [ex for _, ex in sequence.frame_examples(built)]
    matte_examples = [ex for _, ex in sequence.frame_examples(mattes)]
    assert protocol.camera_numbers(examples[0]) == subset
    assert protocol.camera_numbers(matte_examples[0]) == tuple(range(1, 9))
    rig = tc.read_calibration(calibration)
    np.testing.assert_array_equal(examples[0]["camera_R"], np.stack([rig[k - 1].R for k in subset]))
    chosen = [k - 1 for k in subset]
    matte_rig = protocol.cameras_from_example(
        {key: (value[chosen] if key.startswith("camera_") and key != "camera_image_hw" else value)
         for key, value in matte_examples[0].items()})
    volumes = np.asarray(pvh.pvh_volume(
        np.stack([ex["mattes"][chosen] for ex in matte_examples]), matte_rig,
        np.stack([ex["volume_centre"] for ex in examples]), float(examples[0]["volume_extent"]),
        BuildOptions().pvh_voxel_m, 30))
    stored = np.stack([ex["volume"] for ex in examples]).astype(float)
    assert np.abs(np.round(volumes * 255) - stored).max() <= 1  # uint8 rounding
    # Four views carve less than eight: the subset's soft hull holds more occupancy.
    full = sequence.build_sequence(entry, calibration, skeleton, BuildOptions(),
                                   tmp_path / "full")
    full_volumes = np.stack([ex["volume"] for _, ex in sequence.frame_examples(full)])
    assert stored.sum() > 1.2 * full_volumes.astype(float).sum() > 0


# ----------------------------------------------------------------------------- any rig, end to end


@pytest.mark.heavy
@pytest.mark.parametrize("keep", [(1, 2, 3, 4), (1, 4, 6)], ids=["4cams", "3cams"])
def test_a_capture_of_any_camera_count_builds_trains_and_evaluates(tmp_path, keep):
    capture = keep_cameras(DUMMY, tmp_path / "capture", keep)
    C = len(keep)
    builder = build(capture, tmp_path / "tfds", "pvh")
    metadata = builder.info.metadata
    assert (metadata["num_cameras"], metadata["cameras"], metadata["capture_cameras"]) == (
        C, list(range(1, C + 1)), C)
    example = tfds.data_source("total_capture/pvh", split="test",
                               data_dir=str(tmp_path / "tfds"))[0]
    assert np.shape(example["camera_intrinsics"]) == (C, 4)
    assert np.shape(example["camera_R"]) == (C, 3, 3)
    assert protocol.camera_numbers(example) == tuple(range(1, C + 1))
    assert np.asarray(example["volume"]).max() > 0

    config = tiny_config()
    config.data.data_dir = str(tmp_path / "tfds")
    pipeline.train_and_evaluate(config, tmp_path / "work")
    with np.load(tmp_path / "work" / "predictions" / "test.npz") as npz:
        assert list(npz["cameras"]) == list(range(1, C + 1))
        assert np.isfinite(npz["fused"]).all()
    result = evaluate.evaluate(tmp_path / "work", tmp_path / "results", capture,
                               evaluate.tfds_source_fn("total_capture/pvh", tmp_path / "tfds"))
    assert f"cameras {', '.join(str(k) for k in range(1, C + 1))}" in result.text
    assert tmp_path / "results" / "skeletons_on_frames.png" in result.pictures


# ----------------------------------------------------------------------------- seen/unseen cameras


def test_dataset_split_reads_another_config_of_the_same_dataset():
    assert tcinput.dataset_split("total_capture/pvh_cams1357", "test") == (
        "total_capture/pvh_cams1357", "test")
    assert tcinput.dataset_split("total_capture/pvh_cams1357", "pvh_cams2468/test") == (
        "total_capture/pvh_cams2468", "test")
    assert tcinput.dataset_split("total_capture/pvh:1.1.0", "pvh_cams2468/test") == (
        "total_capture/pvh_cams2468:1.1.0", "test")
    with pytest.raises(ValueError, match="has none"):
        tcinput.dataset_split("mnist", "other/test")
    with pytest.raises(ValueError, match="expected <split> or <config>/<split>"):
        tcinput.dataset_split("total_capture/pvh", "a/b/test")


@pytest.mark.heavy
def test_trained_on_some_cameras_tested_on_the_others(tmp_path):
    """experiments/cameras.py: every stage trains on cameras 1, 3, 5, 7, predictions are written
    for the test frames through those cameras and through 2, 4, 6, 8, and each evaluation says
    which views it scored."""
    data_dir = tmp_path / "tfds"
    for name in ("pvh_cams1357", "pvh_cams2468"):
        build(DUMMY, data_dir, name)
    config = tiny_config(cameras_experiment)
    config.data.data_dir = str(data_dir)
    pipeline.train_and_evaluate(config, tmp_path / "work")
    predictions = tmp_path / "work" / "predictions"
    with np.load(predictions / "test.npz") as seen, \
            np.load(predictions / "pvh_cams2468" / "test.npz") as unseen:
        assert list(seen["cameras"]) == [1, 3, 5, 7] and list(unseen["cameras"]) == [2, 4, 6, 8]
        np.testing.assert_array_equal(seen["joints"], unseen["joints"])  # the same frames
        assert not np.allclose(seen["pvh"], unseen["pvh"])  # other volumes, other estimates
    texts = {}
    for split in ("test", "pvh_cams2468/test"):
        texts[split] = evaluate.evaluate(tmp_path / "work", tmp_path / split, pictures=False,
                                         split=split).text
    assert "cameras 1, 3, 5, 7" in texts["test"]
    assert "split pvh_cams2468/test" in texts["pvh_cams2468/test"]
    assert "cameras 2, 4, 6, 8" in texts["pvh_cams2468/test"]
    with pytest.raises(FileNotFoundError, match="no predictions of split 'pvh_cams2468/train'"):
        evaluate.evaluate(tmp_path / "work", tmp_path / "x", pictures=False,
                          split="pvh_cams2468/train")
