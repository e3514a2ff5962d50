"""The total_capture builder's logic: the paper's splits, the per-frame example, and building
sequences of a capture (data_pipelines.total_capture, tcjax.data.protocol)."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import cv2
import jax
import numpy as np
import pytest

from data_pipelines.total_capture import pool, sequence, skeletons
from data_pipelines.total_capture.options import BuildOptions
from tcjax.data import protocol
from tcjax.formats import totalcapture as tc
from tcjax.geometry import rotations
from tcjax.geometry.cameras import make_camera, project
from tcjax.geometry.skeleton import TOTALCAPTURE_21
from tcjax.streams import volumes as volumes_lib
from tests.oracles import kinematics_numpy

# ----------------------------------------------------------------------------- protocol


def _pairs(split: str) -> set[tuple[int, str]]:
    subjects, sequences = protocol.PROTOCOL[split]
    return {(s, q) for s in subjects for q in sequences}


def test_protocol_is_the_papers():
    assert len(_pairs("train")) == 3 * 9
    assert _pairs("test") == _pairs("test_seen") | _pairs("test_unseen")
    assert not _pairs("test_seen") & _pairs("test_unseen")
    assert not _pairs("train") & _pairs("test")
    assert {s for s, _ in _pairs("test_unseen")} == {4, 5}
    assert {q for _, q in _pairs("test")} == {"walking2", "freestyle3", "acting3"}


# ----------------------------------------------------------------------------- pure helpers


def test_rest_offsets_recovers_the_skeleton_despite_an_outlier_frame():
    rng = np.random.default_rng(0)
    T, J = 7, TOTALCAPTURE_21.num_joints
    R_local = np.asarray(rotations.axis_angle_to_matrix(rng.normal(0, 0.6, (T, J, 3))), np.float64)
    R_global, joints = kinematics_numpy.forward_kinematics(
        R_local, rng.normal(0, 1, (T, 3)), TOTALCAPTURE_21.offsets, TOTALCAPTURE_21.parents
    )
    quat = np.asarray(rotations.matrix_to_quat_wxyz(R_global))
    joints[3, 9] += 0.5  # a mislabelled marker in one frame
    offsets = skeletons.rest_offsets(joints, quat, TOTALCAPTURE_21.parents)
    assert offsets.dtype == np.float32
    np.testing.assert_allclose(offsets, TOTALCAPTURE_21.offsets, atol=1e-5)


def test_rest_offsets_rejects_mismatched_shapes():
    with pytest.raises(ValueError, match="joint_quat_wxyz_TxJx4"):
        skeletons.rest_offsets(
            np.zeros((4, 21, 3)), np.zeros((5, 21, 4)), TOTALCAPTURE_21.parents
        )


def test_matte_size_keeps_aspect_and_never_upsamples():
    assert volumes_lib.matte_size(1080, 1920, 240) == (135, 240)
    assert volumes_lib.matte_size(54, 96, 240) == (54, 96)


def test_downsample_matte_is_the_block_mean():
    rng = np.random.default_rng(1)
    matte = rng.uniform(0, 1, (4, 6)).astype(np.float32)
    small = volumes_lib.downsample_matte(matte, (2, 3))
    blocks = matte.reshape(2, 2, 3, 2).mean(axis=(1, 3))
    np.testing.assert_array_equal(small, np.round(blocks * 255).astype(np.uint8))
    np.testing.assert_array_equal(
        volumes_lib.downsample_matte(matte, (4, 6)), np.round(matte * 255).astype(np.uint8)
    )


def test_camera_keys_are_enough_for_opencv():
    """The example's camera keys reproduce tcjax's projection through cv2.projectPoints."""
    rng = np.random.default_rng(2)
    R = np.asarray(rotations.axis_angle_to_matrix(rng.normal(0, 0.3, 3)))
    cams = [
        make_camera(1280 + k, 1275, 950, 530, R, [0.1 * k, -0.2, 5.0], [0.03, 0, 0, 0, 0])
        for k in range(2)
    ]
    keys = protocol.camera_arrays(cams)
    assert keys["camera_intrinsics"].shape == (2, 4)
    np.testing.assert_array_equal(keys["camera_image_hw"], [1080, 1920])
    X = rng.normal(0, 0.5, (5, 3))
    for k, cam in enumerate(cams):
        fx, fy, cx, cy = keys["camera_intrinsics"][k]
        K = np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1]], np.float64)
        rvec, _ = cv2.Rodrigues(keys["camera_R"][k].astype(np.float64))
        uv_cv, _ = cv2.projectPoints(
            X, rvec, keys["camera_t"][k].astype(np.float64), K, keys["camera_dist"][k].astype(
                np.float64)
        )
        np.testing.assert_allclose(uv_cv[:, 0], np.asarray(project(cam, X)[0]), atol=1e-2)
    back = protocol.cameras_from_example(keys)
    assert protocol.camera_numbers(keys) == (1, 2)
    assert protocol.camera_numbers(protocol.camera_arrays(cams, (7, 3))) == (7, 3)
    with pytest.raises(ValueError, match="numbers: expected 2 distinct"):
        protocol.camera_arrays(cams, (3, 3))
    np.testing.assert_allclose(np.asarray(back.R), np.stack([c.R for c in cams]), atol=1e-7)
    np.testing.assert_allclose(np.asarray(back.fx), [1280, 1281])
    assert (back.height, back.width) == (1080, 1920)


def test_fill_missing_centres_carries_the_last_found():
    c = np.array([[np.nan] * 3, [1, 2, 3], [np.nan] * 3, [4, 5, 6]], np.float32)
    out = volumes_lib.fill_missing_centres(c, np.zeros(3))
    np.testing.assert_array_equal(out, [[0, 0, 0], [1, 2, 3], [1, 2, 3], [4, 5, 6]])


def test_search_box_lies_inside_the_camera_ring():
    R = np.eye(3)
    # Cameras at (±4, 2, ±4): centre = -Rᵀt, so t = -centre.
    cams = [
        make_camera(1000, 1000, 960, 540, R, -np.array([x, 2.0, z]))
        for x in (-4.0, 4.0)
        for z in (-4.0, 4.0)
    ]
    lo, hi = volumes_lib.search_box(cams, (-0.1, 2.5))
    np.testing.assert_allclose(lo, [-2, -0.1, -2], atol=1e-6)
    np.testing.assert_allclose(hi, [2, 2.5, 2], atol=1e-6)


@pytest.mark.parametrize(
    "kwargs, name",
    [
        ({"output": "video"}, "output"),
        ({"matte_source": "net"}, "matte_source"),
        ({"matting_method": "magic"}, "matting_method"),
        ({"align_policy": "middle"}, "align_policy"),
        ({"grid_size": 0}, "grid_size"),
        ({"pvh_voxel_m": 3.0}, "pvh_voxel_m"),
    ],
)
def test_build_options_reject_bad_values(kwargs, name):
    with pytest.raises(ValueError, match=name):
        BuildOptions(**kwargs)


def test_frame_examples_follow_the_spec(tmp_path):
    spec = protocol.example_spec("pvh", grid_size=4, num_cameras=3)
    T = 3
    rng = np.random.default_rng(3)
    per_frame = {"volume_centre", "imu_quat_wxyz", "imu_acc", "joints", "joint_quat_wxyz",
                 "volume"}  # fmt: skip
    for key in per_frame:
        shape, dtype = spec[key]
        np.save(tmp_path / f"{key}.npy", rng.uniform(0, 9, (T, *shape)).astype(dtype))
    constants = {
        k: np.ones(shape, dtype)
        for k, (shape, dtype) in spec.items()
        if k not in per_frame and k not in ("subject", "frame", "num_frames")
    }
    built = sequence.BuiltSequence(2, "acting3", T, tmp_path, constants, {})
    examples = list(sequence.frame_examples(built))
    assert [k for k, _ in examples] == [f"s2_acting3_{t:06d}" for t in range(T)]
    for t, (_, ex) in enumerate(examples):
        assert set(ex) == set(spec) | {"sequence"}
        assert ex["sequence"] == "acting3" and ex["frame"] == t and ex["num_frames"] == T
        for key, (shape, dtype) in spec.items():
            assert np.shape(ex[key]) == shape and np.asarray(ex[key]).dtype == dtype, key
    np.testing.assert_array_equal(examples[1][1]["joints"], np.load(tmp_path / "joints.npy")[1])

    np.save(tmp_path / "imu_acc.npy", np.zeros((T + 1, 13, 3), np.float32))
    with pytest.raises(ValueError, match="imu_acc.npy: expected 3 frames, got 4"):
        list(sequence.frame_examples(built))


# ----------------------------------------------------------------------------- on a capture

REPO = Path(__file__).resolve().parents[1]
DUMMY_SPLITS = {"train": 5, "test": 10, "test_seen": 5, "test_unseen": 5}
MATTES = BuildOptions(output="mattes")


def _entry(root: Path, subject: int, sequence: str) -> tc.SequenceEntry:
    return tc.index_capture(root).get(subject, sequence)


def _skeleton(root: Path, subject: int) -> skeletons.SubjectSkeleton:
    return skeletons.subject_skeletons(tc.index_capture(root), [subject])[subject]


def _scale_ground_truth(directory: Path, factor: float) -> None:
    """Rewrites a sequence's Vicon positions scaled about the origin (a taller subject)."""
    path = directory / "gt_skel_gbl_pos.txt"
    pos = tc.read_vicon_positions(path)
    tc.write_vicon_positions(path, pos.joints_TxJx3 * factor, pos.names)


def test_skeletons_come_from_range_of_motion_takes_only(capture, tmp_path):
    """s1's skeleton is measured on its rom1; s4 (no rom take) gets the mean of the measured
    subjects; changing a test sequence's ground truth changes neither, nor the example's
    ``bone_offsets`` built from it: nothing at test time reads the test frames' ground truth."""
    index = tc.index_capture(capture)
    before = skeletons.subject_skeletons(index, [4, 1])
    assert before[1].source == "rom1" and before[4].source == "mean of s1"
    rom = index.get(1, "rom1")
    expected = skeletons.rest_offsets(
        tc.read_vicon_positions(rom.path("gt_pos")).joints_TxJx3,
        tc.read_vicon_orientations(rom.path("gt_ori")).quat_wxyz_TxJx4,
        TOTALCAPTURE_21.parents,
    )
    np.testing.assert_allclose(before[1].offsets, expected, atol=1e-6)
    np.testing.assert_allclose(before[4].offsets, expected, atol=1e-6)
    # The offsets are the subject's bones, not a generic skeleton.
    assert np.abs(expected - TOTALCAPTURE_21.offsets).max() > 1e-3

    _scale_ground_truth(capture / "s4" / "acting3", 1.3)
    _scale_ground_truth(capture / "s1" / "walking2", 1.3)
    after = skeletons.subject_skeletons(tc.index_capture(capture), [1, 4])
    for subject in (1, 4):
        np.testing.assert_array_equal(after[subject].offsets, before[subject].offsets)
    built = sequence.build_sequence(
        _entry(capture, 4, "acting3"), capture / "calibration.cal", after[4], MATTES,
        tmp_path / "s",
    )  # fmt: skip
    np.testing.assert_array_equal(built.constants["bone_offsets"], before[4].offsets)
    assert built.report["skeleton"] == "mean of s1"

    # The rom take scaled: the skeleton follows it (it is what the offsets are measured on).
    _scale_ground_truth(capture / "s1" / "rom1", 1.3)
    scaled = _skeleton(capture, 1)
    np.testing.assert_allclose(scaled.offsets, 1.3 * before[1].offsets, rtol=1e-4, atol=1e-6)


def test_a_calibration_take_with_streams_of_different_lengths_uses_the_common_frames(capture):
    rom = _entry(capture, 1, "rom1")
    ori = tc.read_vicon_orientations(rom.path("gt_ori"))
    tc.write_vicon_orientations(rom.path("gt_ori"), ori.quat_wxyz_TxJx4[:3], ori.names)
    expected = skeletons.rest_offsets(
        tc.read_vicon_positions(rom.path("gt_pos")).joints_TxJx3[:3], ori.quat_wxyz_TxJx4[:3],
        TOTALCAPTURE_21.parents,
    )
    np.testing.assert_array_equal(_skeleton(capture, 1).offsets, expected)


def test_without_any_calibration_take_the_skeleton_is_the_default(capture):
    shutil.rmtree(capture / "s1" / "rom1")
    by_subject = skeletons.subject_skeletons(tc.index_capture(capture), [1, 4])
    for subject in (1, 4):
        assert by_subject[subject].source == "default"
        np.testing.assert_array_equal(
            by_subject[subject].offsets, TOTALCAPTURE_21.offsets.astype(np.float32)
        )


def _builder(data_dir: Path, config: str = "mattes", num_workers: int = 1):
    from data_pipelines.total_capture.total_capture_dataset_builder import Builder

    return Builder(data_dir=str(data_dir), config=config, num_workers=num_workers)


def _prepare(builder, manual_dir: Path) -> None:
    import tensorflow_datasets as tfds

    builder.download_and_prepare(
        download_config=tfds.download.DownloadConfig(
            manual_dir=str(manual_dir), compute_stats=tfds.download.ComputeStatsMode.SKIP
        )
    )


def test_mattes_align_streams_and_match_the_cameras(capture, tmp_path):
    """A stream one frame short is cut to, and counted; ground-truth trunk joints projected with
    the example's cameras land on the foreground of the stored mattes (limbs are thinner than a
    pixel at 128×72, so they are left out)."""
    entry = _entry(capture, 1, "rom1")
    imu = tc.read_xsens(entry.path("imu"))
    tc.write_xsens(entry.path("imu"), imu.quat_wxyz_TxSx4[:4], imu.acc_TxSx3[:4])
    entry = _entry(capture, 1, "rom1")

    built = sequence.build_sequence(
        entry, capture / "calibration.cal", _skeleton(capture, 1), MATTES, tmp_path / "s"
    )
    assert built.num_frames == 4
    report = built.report
    assert report["stream_frames"]["imu"] == 4 and report["stream_frames"]["cam1"] == 5
    assert report["dropped_frames"]["cam1"] == 1 and report["dropped_frames"]["imu"] == 0
    assert report["mattes"] == "clean_plate:colour_distance"

    examples = [ex for _, ex in sequence.frame_examples(built)]
    assert [ex["frame"] for ex in examples] == [0, 1, 2, 3]
    cams = protocol.cameras_from_example(examples[0])
    trunk = list(TOTALCAPTURE_21.indices(
        ["Hips", "Spine", "Spine1", "Spine2", "Spine3", "Neck", "RightShoulder", "LeftShoulder"]
    ))  # fmt: skip
    hits = []
    for ex in examples:
        assert ex["mattes"].shape == (8, 72, 128) and ex["mattes"].dtype == np.uint8
        np.testing.assert_array_equal(ex["imu_quat_wxyz"], imu.quat_wxyz_TxSx4[ex["frame"]])
        for c in range(8):
            cam = jax.tree.map(lambda a, c=c: a[c], cams)
            uv = np.asarray(project(cam, ex["joints"][trunk])[0])
            u, v = np.round(uv).astype(int).T
            inside = (u >= 0) & (u < 128) & (v >= 0) & (v < 72)
            hits.extend(ex["mattes"][c, v[inside], u[inside]] > 127)
    assert len(hits) > 100 and np.mean(hits) > 0.8


def test_a_missing_file_is_named(capture, tmp_path):
    (capture / "s4" / "acting3" / "s4_acting3_Xsens.sensors").unlink()
    with pytest.raises(tc.FormatError, match=r"s4_acting3_Xsens\.sensors: file not found"):
        sequence.build_sequence(
            _entry(capture, 4, "acting3"), capture / "calibration.cal", _skeleton(capture, 4),
            MATTES, tmp_path / "s",
        )


def test_a_missing_clean_plate_is_named(capture, tmp_path):
    (capture / "clean_plates" / "cam3.png").unlink()
    with pytest.raises(tc.FormatError, match=r"cam3\.png: missing clean plate of camera 3"):
        sequence.build_sequence(
            _entry(capture, 1, "rom1"), capture / "calibration.cal", _skeleton(capture, 1),
            MATTES, tmp_path / "s",
        )


def test_a_corrupt_file_stops_the_build_naming_it(capture, tmp_path):
    """Raised in a worker process (the test split's two sequences build in parallel), the error
    names the file and line, and the build leaves nothing behind, not even its temporary dir."""
    path = capture / "s1" / "walking2" / "gt_skel_gbl_pos.txt"
    lines = path.read_text().splitlines()
    lines[2] = lines[2].replace(lines[2].split()[4], "garbage", 1)
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(pool.SequenceBuildError, match=r"s1/walking2: .*gt_skel_gbl_pos\.txt:3"):
        _prepare(_builder(tmp_path / "tfds", num_workers=2), capture)
    assert not list((tmp_path / "tfds" / "total_capture" / "mattes").iterdir())


def test_an_interrupted_build_leaves_nothing_finished_and_a_rerun_completes(
    capture, tmp_path, monkeypatch
):
    data_dir = tmp_path / "tfds"
    real = sequence.frame_examples

    def interrupted(built):
        for i, item in enumerate(real(built)):
            if i == 2:
                raise KeyboardInterrupt  # as Ctrl-C in the middle of writing the train split
            yield item

    monkeypatch.setattr(sequence, "frame_examples", interrupted)
    with pytest.raises(KeyboardInterrupt):
        _prepare(_builder(data_dir), capture)
    version_dir = data_dir / "total_capture" / "mattes"
    version = str(_builder(data_dir).VERSION)  # the directory a finished build leaves
    assert not (version_dir / version).exists()
    assert not list(version_dir.glob("incomplete*"))  # tfds removed its temporary directory

    monkeypatch.setattr(sequence, "frame_examples", real)
    builder = _builder(data_dir)
    _prepare(builder, capture)
    assert {k: v.num_examples for k, v in builder.info.splits.items()} == DUMMY_SPLITS
    assert sorted(p.name for p in (version_dir / version).iterdir() if p.is_dir()) == []


@pytest.mark.heavy  # 11 s on 2 cores: the worker processes start and import the builder
def test_worker_processes_build_what_this_process_builds(capture, tmp_path):
    index = tc.index_capture(capture)
    entries = [index.get(1, "rom1"), index.get(4, "acting3")]
    labels = {protocol.sequence_label(e): 1 for e in entries}
    stores = {
        n: pool.SequenceStore(
            index.calibration, skeletons.subject_skeletons(index, (1, 4)), MATTES,
            tmp_path / f"scratch{n}", labels, num_workers=n,
        )
        for n in (1, 2)
    }
    out = {}
    for n, store in stores.items():
        out[n] = {
            built.label: [ex for _, ex in sequence.frame_examples(built)]
            for built in store.iter_built(entries)
        }
        assert not list((tmp_path / f"scratch{n}").iterdir())  # each used once, then deleted
        store.close()
    assert out[1].keys() == out[2].keys() == set(labels)
    for label, examples in out[1].items():
        for a, b in zip(examples, out[2][label], strict=True):
            assert a.keys() == b.keys()
            for key in a:
                np.testing.assert_array_equal(a[key], b[key], err_msg=f"{label} {key}")
    assert stores[2].reports == stores[1].reports


_TF_FREE = r"""
import importlib.machinery, json, sys

class HideTensorFlow:
    # As if TensorFlow were not installed: find_spec finds nothing, so `import tensorflow` fails
    # with ModuleNotFoundError. (Setting sys.modules["tensorflow"] = None would not do: tfds 4.9.10
    # reads `"tensorflow" in sys.modules` as "TensorFlow is loaded" and then fails on import.)
    def __init__(self, finder):
        self.finder = finder
    def find_spec(self, name, path=None, target=None):
        if name == "tensorflow" or name.startswith("tensorflow."):
            return None
        find = getattr(self.finder, "find_spec", None)
        return find(name, path, target) if find else None
    def invalidate_caches(self):
        getattr(self.finder, "invalidate_caches", lambda: None)()

sys.meta_path[:] = [HideTensorFlow(f) for f in sys.meta_path]
try:
    import tensorflow  # noqa: F401
    raise SystemExit("tensorflow is still importable")
except ModuleNotFoundError:
    pass

import numpy as np
import tensorflow_datasets as tfds
from data_pipelines.total_capture.total_capture_dataset_builder import Builder

manual_dir, data_dir = sys.argv[1], sys.argv[2]
Builder(data_dir=data_dir, config="pvh", file_format="array_record", num_workers=1
        ).download_and_prepare(download_config=tfds.download.DownloadConfig(manual_dir=manual_dir))
sources = tfds.data_source("total_capture/pvh", data_dir=data_dir)
hips, spine = 0, 2
out = {"lengths": {k: len(v) for k, v in sources.items()}, "frames": []}
for i in range(len(sources["test"])):
    ex = sources["test"][i]
    idx = np.rint((ex["joints"][spine] - ex["volume_centre"]) / ex["volume_voxel_size"] + 14.5)
    idx = np.clip(idx.astype(int), 0, 29)
    out["frames"].append({
        "key": [ex["subject"], ex["sequence"].decode(), ex["frame"]],
        "centre_to_hips_m": float(np.linalg.norm(ex["volume_centre"] - ex["joints"][hips])),
        "centre_height_m": float(ex["volume_centre"][1]),
        "volume_at_spine": int(ex["volume"][tuple(idx)]),
        "volume_p99": float(np.percentile(ex["volume"], 99)),
        "volume_occupied": float((ex["volume"] > 0).mean()),
    })
out["example"] = {k: [list(np.shape(v)), type(v).__name__ if np.isscalar(v) or isinstance(v, bytes)
                      else str(v.dtype)] for k, v in sources["train"][0].items()}
metadata = tfds.builder("total_capture/pvh", data_dir=data_dir).info.metadata
out["skipped"] = metadata["skipped_sequences"]

# The mattes config's examples give the pvh config's volumes through tcjax.streams.pvh (on-the-fly
# PVH).
from pathlib import Path
from data_pipelines.total_capture import sequence, skeletons
from data_pipelines.total_capture.options import BuildOptions
from tcjax.data import protocol
from tcjax.streams import pvh
from tcjax.formats import totalcapture as tc
index = tc.index_capture(manual_dir)
built = sequence.build_sequence(
    index.get(4, "acting3"), Path(manual_dir) / "calibration.cal",
    skeletons.subject_skeletons(index, [4])[4], BuildOptions(output="mattes"),
    Path(data_dir) / "mattes_scratch")
matte_examples = [ex for _, ex in sequence.frame_examples(built)]
volumes = np.asarray(pvh.pvh_volume(
    np.stack([ex["mattes"] for ex in matte_examples]),
    protocol.cameras_from_example(matte_examples[0]),
    np.stack([ex["volume_centre"] for ex in matte_examples]),
    float(matte_examples[0]["volume_extent"]), metadata["build_options"]["pvh_voxel_m"], 30))
stored = {ex["frame"]: ex["volume"] for ex in (sources["test_unseen"][i] for i in range(5))}
out["on_the_fly_max_diff"] = max(
    int(np.abs(np.round(v * 255) - stored[t].astype(float)).max()) for t, v in enumerate(volumes))
out["tensorflow_loaded"] = "tensorflow" in sys.modules
print(json.dumps(out))
"""


@pytest.mark.heavy  # 14 s on 2 cores: the pvh config built and read in a fresh process
def test_builds_and_reads_without_tensorflow(capture, tmp_path):
    """array_record build and tfds.data_source read in a process where TensorFlow cannot be
    imported; the volumes hold the performer around a centre found without ground truth, and
    the mattes config reproduces them through tcjax.streams.pvh."""
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    run = subprocess.run(
        [sys.executable, "-c", _TF_FREE, str(capture), str(tmp_path / "tfds")],
        capture_output=True, text=True, env=env, cwd=REPO, timeout=600,
    )  # fmt: skip
    assert run.returncode == 0, run.stderr[-3000:]
    out = json.loads(run.stdout.strip().splitlines()[-1])
    assert out["tensorflow_loaded"] is False
    assert out["lengths"] == DUMMY_SPLITS
    spec = protocol.example_spec(num_cameras=8)
    for key, (shape, dtype) in spec.items():
        got_shape, got_type = out["example"][key]
        assert tuple(got_shape) == shape, key
        assert got_type in (dtype.name, "int", "float"), (key, got_type)
    assert out["example"]["sequence"] == [[], "bytes"]
    assert "s2/walking2" in out["skipped"]["test_seen"] and "s5/acting3" in out["skipped"]["test"]
    frames = out["frames"]
    assert sorted(f["key"][0] for f in frames) == [1] * 5 + [4] * 5
    assert max(f["centre_to_hips_m"] for f in frames) < 0.3
    # Horizontally the mattes' centroid; vertically the fixed height above the floor.
    assert {round(f["centre_height_m"], 6) for f in frames} == {BuildOptions().centre_height_m}
    # Soft mattes a few pixels wide multiply to faint occupancy, but it is the body's: the voxel at
    # the spine is brighter than 99 % of the cube, and most of the cube is empty.
    assert np.mean([f["volume_at_spine"] > f["volume_p99"] for f in frames]) > 0.8
    assert max(f["volume_occupied"] for f in frames) < 0.1
    assert out["on_the_fly_max_diff"] <= 1  # uint8 rounding


def test_crops_hold_the_performer_and_their_joints_triangulate_back(capture, tmp_path):
    """The crops config end to end: the stored 2-D joints are the ground truth projected with
    the example's own cameras (tcjax.geometry.cameras.project, not the builder's cv2 path), their
    crop pixels follow the box (tcjax.streams.heatmaps.image_to_crop), most joints are in the crops,
    and ideal belief maps at the crop joints triangulate (tcjax.streams.tricpm) back to the ground
    truth."""
    from tcjax.streams import heatmaps, tricpm

    options = BuildOptions(output="crops", crop_px=64)
    built = sequence.build_sequence(_entry(capture, 1, "walking2"), capture / "calibration.cal",
                                    _skeleton(capture, 1), options, tmp_path / "s")
    examples = [ex for _, ex in sequence.frame_examples(built)]
    ex = examples[2]
    assert ex["crops"].shape == (8, 64, 64, 3) and ex["crops"].dtype == np.uint8
    assert ex["crops"].max() > 0 and "volume" not in ex
    cams = protocol.cameras_from_example(ex)
    for c in range(8):
        cam = jax.tree.map(lambda a, c=c: a[c], cams)
        np.testing.assert_allclose(ex["joints_2d"][c], np.asarray(project(cam, ex["joints"])[0]),
                                   atol=0.05)
        np.testing.assert_allclose(
            ex["joints_2d_crop"][c],
            np.asarray(heatmaps.image_to_crop(ex["joints_2d"][c][None], ex["crop_boxes"][c][None],
                                              64))[0], atol=1e-3)
    assert ex["joints_visible"].mean() > 0.8
    batch = {k: np.stack([e[k] for e in examples]) for k in
             ("crop_boxes", "camera_intrinsics", "camera_dist", "camera_R", "camera_t")}
    uv = np.stack([e["joints_2d_crop"] for e in examples]).reshape(-1, 21, 2)
    visible = np.stack([e["joints_visible"] for e in examples]).reshape(-1, 21)
    beliefs = heatmaps.gaussian_targets(uv, visible, 8, 8, 2.0)[:, None]
    crops = np.stack([e["crops"] for e in examples])
    found = tricpm.detect(lambda x: beliefs, crops, batch["crop_boxes"])
    points = tricpm.triangulate_frames(tricpm.cameras_of_batch(batch), found, 0.5, -4.0).points
    truth = np.stack([e["joints"] for e in examples])
    error_mm = 1000 * np.linalg.norm(np.asarray(points) - truth, axis=-1)
    assert np.nanmedian(error_mm) < 5.0 and np.isfinite(error_mm).mean() > 0.9


def test_configs_built_together_find_the_centres_once_and_crops_read_no_mattes(
        capture, tmp_path, monkeypatch):
    """A pvh build saves its performer centres (sequence.SharedCentres); a crops build under
    the same centre options reads them and no mattes, a pvh build reads them and searches for
    none, and both write exactly what they write alone."""
    entry, calibration = _entry(capture, 1, "walking2"), capture / "calibration.cal"
    skeleton = _skeleton(capture, 1)
    pvh_options, crops_options = BuildOptions(output="pvh"), BuildOptions(output="crops")

    def examples(built):
        return built.report, [ex for _, ex in sequence.frame_examples(built)]

    alone = {o.output: examples(sequence.build_sequence(entry, calibration, skeleton, o,
                                                        tmp_path / f"alone_{o.output}"))
             for o in (pvh_options, crops_options)}
    shared = sequence.SharedCentres(tmp_path / "centres")
    shared.directory.mkdir()
    first = sequence.build_sequence(entry, calibration, skeleton, pvh_options,
                                    tmp_path / "first", centres=shared)
    assert len(list(shared.directory.glob("s1_walking2.*.npy"))) == 1
    assert shared.load(entry, BuildOptions(output="crops", centre_threshold=0.2), 10) is None

    def must_not_run(*args, **kwargs):
        raise AssertionError("the shared centres should have spared this")

    monkeypatch.setattr(sequence, "find_centres", must_not_run)
    second = sequence.build_sequence(entry, calibration, skeleton, pvh_options,
                                     tmp_path / "second", centres=shared)
    monkeypatch.setattr(sequence, "frame_mattes", must_not_run)
    crops = sequence.build_sequence(entry, calibration, skeleton, crops_options,
                                    tmp_path / "crops", centres=shared)
    for output, built in (("pvh", first), ("pvh", second), ("crops", crops)):
        report, got = examples(built)
        assert report == alone[output][0]
        assert len(got) == len(alone[output][1]) == built.num_frames
        for a, b in zip(got, alone[output][1], strict=True):
            assert a.keys() == b.keys()
            for key in a:
                np.testing.assert_array_equal(a[key], b[key], err_msg=f"{output}: {key}")


def test_a_build_of_several_configs_puts_crops_last():
    from data_pipelines.total_capture.total_capture_dataset_builder import build_order

    assert build_order(["crops", "pvh", "crops_paper", "mattes"]) == [
        "pvh", "mattes", "crops", "crops_paper"]
