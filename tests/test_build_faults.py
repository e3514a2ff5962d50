"""Faults while building the total_capture dataset: a full disk, a worker killed by a signal, a
sequence without a performer, calibration takes with unusable frames
(data_pipelines.total_capture.scratch, sequence, pool, skeletons)."""

from __future__ import annotations

import errno
import logging
import os
import signal
import time
from pathlib import Path

import numpy as np
import pytest

from data_pipelines.total_capture import pool, scratch, sequence, skeletons
from data_pipelines.total_capture.options import BuildOptions
from tcjax.data import protocol
from tcjax.formats import totalcapture as tc
from tcjax.geometry import rotations
from tcjax.geometry.skeleton import TOTALCAPTURE_21
from tcjax.streams import pvh
from tcjax.streams import volumes as volumes_lib
from tests.oracles import kinematics_numpy

MATTES = BuildOptions(output="mattes")


def _build(root: Path, subject: int, name: str, out_dir: Path, options=MATTES):
    index = tc.index_capture(root)
    skeleton = skeletons.subject_skeletons(index, [subject])[subject]
    return sequence.build_sequence(
        index.get(subject, name), index.calibration, skeleton, options, out_dir
    )


# ----------------------------------------------------------------------------- a full disk


def test_scratch_arrays_are_what_np_save_writes(tmp_path):
    rng = np.random.default_rng(0)
    array = rng.integers(0, 255, (7, 8, 3, 5), dtype=np.uint8)
    with scratch.ArrayWriter(tmp_path / "a.npy", np.uint8, array.shape) as writer:
        for start in range(0, 7, 3):  # in chunks, as the build writes them
            writer.append(array[start : start + 3])
    np.save(tmp_path / "b.npy", array)
    assert (tmp_path / "a.npy").read_bytes() == (tmp_path / "b.npy").read_bytes()
    scratch.save_array(tmp_path / "c.npy", array.astype(np.float32))
    np.testing.assert_array_equal(np.load(tmp_path / "c.npy"), array)


def test_a_full_disk_is_an_error_naming_the_scratch_file(capture, tmp_path, monkeypatch):
    """ENOSPC while reserving or while writing a scratch file is an OSError naming it (a store
    into a memory map would be SIGBUS instead), and the half-built sequence is removed."""

    def no_space(*args):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(os, "posix_fallocate", no_space)
    with pytest.raises(OSError, match=r"reserving space .*No space left.*joints\.npy"):
        _build(capture, 1, "rom1", tmp_path / "s1")
    assert not (tmp_path / "s1").exists()

    monkeypatch.undo()
    real = scratch._write_all

    def full_at_mattes(file, data):
        if Path(file.name).name == "mattes.npy":
            no_space()
        real(file, data)

    monkeypatch.setattr(scratch, "_write_all", full_at_mattes)
    with pytest.raises(OSError, match=r"writing a scratch array: No space left.*mattes\.npy") as e:
        _build(capture, 1, "rom1", tmp_path / "s2")
    assert e.value.errno == errno.ENOSPC
    assert not (tmp_path / "s2").exists()


def test_a_split_that_cannot_fit_is_refused_before_any_build(capture, tmp_path, monkeypatch):
    index = tc.index_capture(capture)
    entries = [index.get(1, "rom1"), index.get(4, "acting3")]
    store = pool.SequenceStore(
        index.calibration, skeletons.subject_skeletons(index, (1, 4)), MATTES,
        tmp_path / "scratch", {protocol.sequence_label(e): 1 for e in entries},
    )  # fmt: skip
    monkeypatch.setattr(scratch, "free_bytes", lambda directory: 1000)
    with pytest.raises(OSError, match=r"1,000 free.*'.*scratch'") as e:
        next(store.iter_built(entries))
    assert e.value.errno == errno.ENOSPC
    # One sequence in scratch at a time (one process): 5 frames of 8 mattes of 72×128 bytes,
    # and 10 stored examples' uncompressed keys; nothing was built.
    needed = int(str(e.value).split("at least ")[1].split(" bytes")[0].replace(",", ""))
    assert 5 * 8 * 72 * 128 + 10 * 2000 < needed < 10 * 8 * 72 * 128
    assert not list((tmp_path / "scratch").iterdir())
    store.close()
    assert pool.peak_scratch_bytes([5], [1, 7, 3], in_flight=2) == 5 + 7 + 3


# ----------------------------------------------------------------------------- a dead worker


def die_building_walking2(entry, calibration, skeleton, options, out_dir, progress=None):
    """A build (``build_sequence``'s signature) whose process is killed on s1/walking2, as the
    kernel's OOM killer or SIGBUS would. Other sequences wait far longer than a spawned worker
    takes to start (seconds on a loaded machine), so the pool breaks, and its remaining workers
    are terminated, while they wait."""
    if entry.sequence == "walking2":
        os.kill(os.getpid(), signal.SIGKILL)
    time.sleep(120.0)
    raise AssertionError("the pool should have broken before this")


@pytest.mark.heavy  # two worker processes start (and import the builder) to be killed
def test_a_worker_killed_by_a_signal_names_its_sequence(capture, tmp_path):
    index = tc.index_capture(capture)
    entries = [index.get(1, "walking2"), index.get(1, "rom1")]
    store = pool.SequenceStore(
        index.calibration, skeletons.subject_skeletons(index, (1,)), MATTES, tmp_path / "scratch",
        {protocol.sequence_label(e): 1 for e in entries}, num_workers=2,
        build=die_building_walking2,
    )  # fmt: skip
    with pytest.raises(pool.SequenceBuildError, match=r"s1/walking2.*worker process died"):
        list(store.iter_built(entries))
    store.close()


# ----------------------------------------------------------------------------- no performer


def test_a_sequence_without_a_performer_is_an_error_naming_it(capture, tmp_path):
    nowhere = BuildOptions(output="mattes", search_y_m=(20.0, 21.0))  # a box above the ceiling
    with pytest.raises(ValueError, match=r"s1/rom1: no performer found in any of its 5 frames"):
        _build(capture, 1, "rom1", tmp_path / "s", nowhere)
    assert not (tmp_path / "s").exists()


def test_many_frames_without_a_performer_warn_with_the_count(
    capture, tmp_path, monkeypatch, caplog
):
    real = pvh.find_performer_centre

    def lose_two(*args, **kwargs):
        centres = np.array(real(*args, **kwargs))
        centres[:2] = np.nan
        return centres

    monkeypatch.setattr(pvh, "find_performer_centre", lose_two)
    with caplog.at_level(logging.WARNING, logger=volumes_lib.logger.name):
        built = _build(capture, 1, "rom1", tmp_path / "s")
    assert built.report["frames_without_performer"] == 2
    assert "s1/rom1: NO PERFORMER FOUND in 2 of 5 frames (40%" in caplog.text
    with pytest.raises(ValueError, match="max_missing_centre_fraction"):
        BuildOptions(max_missing_centre_fraction=1.5)
    with pytest.raises(ValueError, match="centre_height_m: expected None or a height"):
        BuildOptions(centre_height_m=float("nan"))


def test_the_dummy_capture_finds_its_performer(capture, tmp_path, caplog):
    """Every dummy sequence finds the performer in every frame (so no build of it warns)."""
    with caplog.at_level(logging.WARNING, logger=volumes_lib.logger.name):
        for subject, name in ((1, "rom1"), (1, "walking2"), (4, "acting3")):
            built = _build(capture, subject, name, tmp_path / f"s{subject}_{name}")
            assert built.report["frames_without_performer"] == 0, built.label
    assert "NO PERFORMER" not in caplog.text


# ----------------------------------------------------------------------------- skeletons


def _posed(T: int = 6, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    J = TOTALCAPTURE_21.num_joints
    R_local = np.asarray(rotations.axis_angle_to_matrix(rng.normal(0, 0.6, (T, J, 3))), np.float64)
    R_global, joints = kinematics_numpy.forward_kinematics(
        R_local, rng.normal(0, 1, (T, 3)), TOTALCAPTURE_21.offsets, TOTALCAPTURE_21.parents
    )
    return joints.astype(np.float32), np.array(rotations.matrix_to_quat_wxyz(R_global), np.float32)


def test_rest_offsets_leave_out_frames_with_nan_or_a_zero_quaternion(caplog):
    joints, quats = _posed()
    good = skeletons.rest_offsets(
        joints[[0, 2, 4, 5]], quats[[0, 2, 4, 5]], TOTALCAPTURE_21.parents
    )
    quats[1, 7] = 0.0  # Vicon lost a joint: 0 0 0 0
    joints[3, 2, 1] = np.nan
    with caplog.at_level(logging.WARNING, logger=skeletons.logger.name):
        offsets = skeletons.rest_offsets(joints, quats, TOTALCAPTURE_21.parents, label="s2 (rom1)")
    assert np.isfinite(offsets).all()
    np.testing.assert_array_equal(offsets, good)
    assert "s2 (rom1): 2 of 6 frames" in caplog.text

    quats[:, 0] = np.nan
    with pytest.raises(ValueError, match=r"s2 \(rom1\): none of the 6 frames"):
        skeletons.rest_offsets(joints, quats, TOTALCAPTURE_21.parents, label="s2 (rom1)")


def test_a_calibration_take_with_a_zero_quaternion_names_subject_and_take(
    capture, monkeypatch, caplog
):
    """Frames read with a zero quaternion (as a reader allowing them gives) are left out of the
    subject's skeleton, logged naming the take; a take with no usable frame is an error."""
    real = tc.read_vicon_orientations
    zeroed = {"frames": [1]}

    def with_zeros(path, *args, **kwargs):
        ori = real(path, *args, **kwargs)
        ori.quat_wxyz_TxJx4[zeroed["frames"]] = 0.0
        return ori

    monkeypatch.setattr(tc, "read_vicon_orientations", with_zeros)
    index = tc.index_capture(capture)
    with caplog.at_level(logging.WARNING, logger=skeletons.logger.name):
        skeleton = skeletons.subject_skeletons(index, [1])[1]
    assert np.isfinite(skeleton.offsets).all()
    assert "s1/rom1: 1 of 5 frames" in caplog.text

    zeroed["frames"] = slice(None)
    with pytest.raises(ValueError, match=r"s1 \(rom1\): none of the 5 frames"):
        skeletons.subject_skeletons(index, [1])
