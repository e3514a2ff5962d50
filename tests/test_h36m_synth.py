"""The synthetic Human3.6M release (tcjax.synth.human36m) read back through the readers and the
builder's per-sequence planning: the camera convention (joints projected onto the masks), the
renames, the corrupt S11 video, the trimmed frames, the two image sizes."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("cdflib", reason="the .[h36m] extra (cdflib, h5py, mat73)")

from data_pipelines.human36m import sequence  # noqa: E402
from data_pipelines.human36m.options import BuildOptions  # noqa: E402
from tcjax.data.protocol_h36m import CAMERA_IDS, H36M_17  # noqa: E402
from tcjax.formats import human36m as h36m  # noqa: E402
from tcjax.formats import totalcapture as tc  # noqa: E402
from tcjax.geometry import cameras as cameras_lib  # noqa: E402
from tcjax.synth import human36m as synth  # noqa: E402

DUMMY = Path(__file__).resolve().parents[1] / "data_pipelines" / "human36m" / "dummy_data"


@pytest.fixture(scope="module")
def index():
    return h36m.index_release(DUMMY)


def test_stems_follow_the_release(index):
    stems = {(e.subject, e.stem): e for e in index.sequences}
    assert set(stems) == {(1, "Directions"), (1, "Directions 1"), (1, "TakingPhoto"),
                          (1, "TakingPhoto 1"), (11, "Directions"), (11, "Directions 1"),
                          (11, "Photo"), (11, "Photo 1")}  # fmt: skip
    assert stems[(1, "TakingPhoto 1")].action == "Photo"
    assert stems[(1, "TakingPhoto 1")].subaction == 2
    assert synth.RELEASE_STEMS[5]["Discussion"] == ("Discussion 2", "Discussion 3")
    assert all(len(set(v)) == 2 for s in synth.RELEASE_STEMS.values() for v in s.values())


def test_the_corrupt_video_is_unreadable_and_skipped(index):
    corrupt = h36m.video_path(DUMMY, 11, "Directions", "54138969")
    with pytest.raises(tc.FormatError, match="cannot open this video"):
        tc.video_frame_count(corrupt)
    entry = next(e for e in index.sequences if e.label == "S11/Directions")
    data = h36m.load_camera_json(index.camera_file)
    plan, why = sequence.plan_sequence(entry, index.camera_file, data)
    assert plan is None and "corrupt" in why
    report = sequence.sequence_report(None, entry, why, BuildOptions())
    assert report["skipped"] == why


def test_frame_counts_are_trimmed_and_views_differ_in_size(index):
    data = h36m.load_camera_json(index.camera_file)
    trimmed = 0
    for entry in index.sequences:
        plan, why = sequence.plan_sequence(entry, index.camera_file, data)
        if plan is None:
            continue
        report = sequence.sequence_report(plan, entry, None, BuildOptions())
        trimmed += bool(report["trimmed_frames"])
        assert plan.num_frames == min(plan.lengths.values())
        assert [(c.height, c.width) for c in plan.cams] == [(66, 64), (64, 64), (64, 64),
                                                            (66, 64)]
        assert plan.common_hw == (64, 64)
        if entry.renamed:
            assert report["renamed"] == "TakingPhoto → Photo"
    assert trimmed >= 2  # the writer shortens some views by 1 or 3 frames


def test_joints_project_onto_the_masks_through_the_read_cameras(index):
    """The camera convention end to end: poses (mm, +z up) and cameras (JSON) read back into
    tcjax's world, the joints projected with distortion, land on the silhouettes."""
    entry = next(e for e in index.sequences if e.label == "S1/TakingPhoto 1")
    data = h36m.load_camera_json(index.camera_file)
    plan, _ = sequence.plan_sequence(entry, index.camera_file, data)
    joints = h36m.read_d3_positions(entry.pose)[:, list(H36M_17.source_indices)]
    hits = total = 0
    for cam, cam_id in zip(plan.cams, CAMERA_IDS, strict=True):
        masks = h36m.read_masks(entry.masks[cam_id])
        for t in range(len(masks)):
            uv, depth = cameras_lib.project(sequence.jax_free_camera(cam), joints[t])
            uv = np.round(np.asarray(uv)).astype(int)
            inside = (uv >= 0).all(1) & (uv < [cam.width, cam.height]).all(1)
            assert (np.asarray(depth) > 0).all()
            total += int(inside.sum())
            hits += int(masks[t][uv[inside, 1], uv[inside, 0]].sum())
    assert total > 0.9 * len(CAMERA_IDS) * plan.lengths["pose"] * 17 * 0.9
    assert hits >= 0.95 * total, (hits, total)


def test_the_cameras_surround_the_area_at_head_height():
    rig = synth.make_rig(synth.H36MSynthConfig(), 9)
    centres = np.stack([np.asarray(cameras_lib.camera_centre(c)) for c in rig])
    assert np.all((1.3 < centres[:, 1]) & (centres[:, 1] < 1.8))
    assert [(c.height, c.width) for c in rig] == [(202, 200), (200, 200), (200, 200), (202, 200)]


def test_crops_hold_the_joints_and_the_performer(index):
    """Config crops on one sequence: the box from the masks' centre holds the joints, which
    project into the crop where the performer is (brighter than the dark room is not assumed:
    the joints' crop pixels are compared with the crop's own silhouette, the mask cropped)."""
    from data_pipelines.human36m import crops as h36m_crops
    from tcjax.streams import crops

    entry = next(e for e in index.sequences if e.label == "S11/Photo 1")
    plan, _ = sequence.plan_sequence(entry, index.camera_file,
                                     h36m.load_camera_json(index.camera_file))
    options = BuildOptions(output="crops", crop_px=32)
    examples = list(h36m_crops.crop_examples(plan, options))
    assert [int(e["frame"]) for _, e in examples] == list(range(0, plan.num_frames, 5))
    for _, ex in examples:
        assert ex["crops"].shape == (4, 32, 32, 3) and ex["joints_visible"].mean() > 0.9
        for c, cam_id in enumerate(CAMERA_IDS):
            mask = h36m.read_masks(entry.masks[cam_id], [int(ex["frame"])])[0]
            cropped = crops.crop_image(mask.astype(np.uint8)[..., None] * 255,
                                       ex["crop_boxes"][c], 32)[..., 0]
            uv = np.round(ex["joints_2d_crop"][c][ex["joints_visible"][c]]).astype(int)
            uv = np.clip(uv, 0, 31)
            assert (cropped[uv[:, 1], uv[:, 0]] > 0).mean() > 0.8


def test_a_missing_or_unreadable_file_fails_naming_it(tmp_path):
    import shutil

    root = tmp_path / "release"
    shutil.copytree(DUMMY, root)
    h36m.mask_path(root, 1, "Directions", "58860488").unlink()
    bad_video = h36m.video_path(root, 11, "Photo", "55011271")
    bad_video.write_bytes(b"\0" * 100)  # not the known corrupt one: an error, not a skip
    index = h36m.index_release(root)
    data = h36m.load_camera_json(index.camera_file)
    by = {e.label: e for e in index.sequences}
    missing = h36m.mask_path(root, 1, "Directions", "58860488")
    with pytest.raises(tc.FormatError, match=f"^{missing}: file not found"):
        sequence.plan_sequence(by["S1/Directions"], index.camera_file, data)
    with pytest.raises(tc.FormatError, match=f"^{bad_video}: OpenCV cannot open"):
        sequence.plan_sequence(by["S11/Photo"], index.camera_file, data)
