"""A build never loses the finished dataset, and bad input fails before any frame is processed
(data_pipelines.total_capture: publish, validate and the builder that uses them)."""

from __future__ import annotations

import logging
import os
import shutil
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
import tensorflow_datasets as tfds

from data_pipelines.total_capture import pool, publish, sequence, validate
from data_pipelines.total_capture.options import BuildOptions
from data_pipelines.total_capture.total_capture_dataset_builder import Builder
from tcjax.formats import totalcapture as tc
from tests.conftest import DUMMY

REPO = Path(__file__).resolve().parents[1]
DUMMY_SPLITS = {"train": 5, "test": 10, "test_seen": 5, "test_unseen": 5}
OVERWRITE = tfds.download.GenerateMode.REUSE_CACHE_IF_EXISTS  # what `--overwrite` maps to
VERSION = str(Builder.VERSION)  # the version directory a build writes


def _prepare(data_dir: Path, manual_dir: Path, mode=OVERWRITE) -> Builder:
    builder = Builder(
        data_dir=str(data_dir), config="mattes", file_format="array_record", num_workers=1
    )
    builder.download_and_prepare(
        download_config=tfds.download.DownloadConfig(
            manual_dir=str(manual_dir), download_mode=mode,
            compute_stats=tfds.download.ComputeStatsMode.SKIP,
        )
    )  # fmt: skip
    return builder


def _config_dir(data_dir: Path) -> Path:
    return data_dir / "total_capture" / "mattes"


def _snapshot(data_dir: Path) -> dict[str, bytes]:
    version = _config_dir(data_dir) / VERSION
    return {p.name: p.read_bytes() for p in sorted(version.iterdir())}


def _split_sizes(data_dir: Path) -> dict[str, int]:
    sources = tfds.data_source("total_capture/mattes", data_dir=str(data_dir))
    return {name: len(source) for name, source in sources.items()}


@pytest.fixture(scope="module")
def finished(tmp_path_factory) -> tuple[Path, Path]:
    """(capture, data_dir): a copy of dummy_data and a finished mattes dataset built from it."""
    root = tmp_path_factory.mktemp("finished")
    shutil.copytree(DUMMY, root / "capture")
    _prepare(root / "tfds", root / "capture", tfds.download.GenerateMode.REUSE_DATASET_IF_EXISTS)
    return root / "capture", root / "tfds"


@pytest.fixture
def copies(finished, tmp_path) -> tuple[Path, Path]:
    """Private copies of ``finished``, to corrupt or rebuild."""
    capture, data_dir = finished
    shutil.copytree(capture, tmp_path / "capture")
    shutil.copytree(data_dir, tmp_path / "tfds")
    return tmp_path / "capture", tmp_path / "tfds"


# ----------------------------------------------------------------------------- rebuilds


def test_a_rebuild_that_fails_keeps_the_finished_dataset(copies, monkeypatch):
    capture, data_dir = copies
    before = _snapshot(data_dir)
    real = sequence.frame_examples

    def failing(built):
        for i, item in enumerate(real(built)):
            if i == 2:
                raise OSError(28, "No space left on device")  # as a full disk mid-write
            yield item

    monkeypatch.setattr(sequence, "frame_examples", failing)
    with pytest.raises(OSError, match="No space left"):
        _prepare(data_dir, capture)
    assert _snapshot(data_dir) == before
    assert [p.name for p in _config_dir(data_dir).iterdir()] == [VERSION]
    assert _split_sizes(data_dir) == DUMMY_SPLITS


_KILLED_MID_BUILD = r"""
import os, signal, sys
import tensorflow_datasets as tfds
from data_pipelines.total_capture import sequence
from data_pipelines.total_capture.total_capture_dataset_builder import Builder

real = sequence.frame_examples
def killed(built):
    for i, item in enumerate(real(built)):
        if i == 2:
            os.kill(os.getpid(), signal.SIGKILL)
        yield item
sequence.frame_examples = killed
Builder(data_dir=sys.argv[2], config="mattes", file_format="array_record", num_workers=1
        ).download_and_prepare(
    download_config=tfds.download.DownloadConfig(
        manual_dir=sys.argv[1], download_mode=tfds.download.GenerateMode.REUSE_CACHE_IF_EXISTS))
"""


@pytest.mark.heavy  # 9-10 s on 2 cores: a build in a process of its own, killed
def test_a_rebuild_killed_outright_keeps_the_finished_dataset_and_the_next_clears_up(
    copies, caplog
):
    """``kill -9`` in the middle of writing a rebuild: the finished dataset is untouched, the
    killed build's directories (its scratch space inside) stay behind until the next build,
    which removes them, logging each, and puts its own dataset at the version's path."""
    capture, data_dir = copies
    before = _snapshot(data_dir)
    run = subprocess.run(
        [sys.executable, "-c", _KILLED_MID_BUILD, str(capture), str(data_dir)],
        capture_output=True, text=True, cwd=REPO, timeout=300,
        env={**os.environ, "PYTHONPATH": str(REPO)},
    )  # fmt: skip
    assert run.returncode == -9, run.stderr[-3000:]
    assert _snapshot(data_dir) == before
    assert _split_sizes(data_dir) == DUMMY_SPLITS
    leftovers = [p for p in _config_dir(data_dir).iterdir() if p.name != VERSION]
    assert leftovers and all(p.name.startswith("incomplete.") for p in leftovers)
    assert any((p / "scratch").is_dir() for p in leftovers)

    shutil.rmtree(capture / "s4")  # the next build's input differs: test_unseen goes
    with caplog.at_level(logging.INFO, logger=publish.__name__):
        builder = _prepare(data_dir, capture)
    for p in leftovers:
        assert f"removing {p} (left by a build that did not finish)" in caplog.text
    assert [p.name for p in _config_dir(data_dir).iterdir()] == [VERSION]
    assert builder.data_dir == str(_config_dir(data_dir) / VERSION)
    expected = {"train": 5, "test": 5, "test_seen": 5}
    assert _split_sizes(data_dir) == expected
    reread = tfds.builder("total_capture/mattes", data_dir=str(data_dir))
    assert {k: v.num_examples for k, v in reread.info.splits.items()} == expected
    for name in ("dataset_info.json", "features.json", "metadata.json"):
        text = (_config_dir(data_dir) / VERSION / name).read_text()
        assert "incomplete" not in text and str(data_dir) not in text, name


def test_without_an_atomic_exchange_the_old_version_is_renamed_aside_and_restored(
    copies, monkeypatch
):
    """Where renameat2 cannot exchange, the swap takes two renames; a build killed between them
    leaves the old version as ``superseded.<version>``, which the next build puts back."""
    capture, data_dir = copies
    monkeypatch.setattr(publish, "_exchange", lambda a, b: False)
    _prepare(data_dir, capture)
    assert [p.name for p in _config_dir(data_dir).iterdir()] == [VERSION]
    assert _split_sizes(data_dir) == DUMMY_SPLITS

    version = _config_dir(data_dir) / VERSION
    (version / "marker").write_text("the old version")  # a new build would not have it
    before = _snapshot(data_dir)
    os.rename(version, version.with_name(f"superseded.{VERSION}"))  # killed between the renames
    _prepare(data_dir, capture, tfds.download.GenerateMode.REUSE_DATASET_IF_EXISTS)
    assert [p.name for p in _config_dir(data_dir).iterdir()] == [VERSION]
    assert _snapshot(data_dir) == before  # restored, then reused as it is


def test_a_second_build_of_the_same_config_is_refused_while_one_runs(copies):
    capture, data_dir = copies
    before = _snapshot(data_dir)
    with publish.build_lock(_config_dir(data_dir)):
        with pytest.raises(publish.BuildLockedError, match="another build"):
            _prepare(data_dir, capture)
    assert _snapshot(data_dir) == before


# ----------------------------------------------------------------------------- validation


def _corrupt_line(path: Path, line: int) -> None:
    """Replaces the second number of 1-based ``line`` with a word."""
    lines = path.read_text().splitlines()
    lines[line - 1] = lines[line - 1].replace(lines[line - 1].split()[1], "garbage", 1)
    path.write_text("\n".join(lines) + "\n")


def test_bad_input_fails_before_any_sequence_is_built_naming_every_file(copies, monkeypatch):
    """Two corrupt files, one in the last sequence built: the build stops at index time, names
    both (file and line), builds nothing and leaves the finished dataset untouched."""
    capture, data_dir = copies
    before = _snapshot(data_dir)
    _corrupt_line(capture / "s1" / "walking2" / "gt_skel_gbl_pos.txt", 3)
    _corrupt_line(capture / "s4" / "acting3" / "s4_acting3_calib_imu_ref.txt", 2)
    stores, real_store = [], pool.SequenceStore  # the store builds sequences; made after checks

    def recording(*args, **kwargs):
        stores.append(args)
        return real_store(*args, **kwargs)

    monkeypatch.setattr(pool, "SequenceStore", recording)
    with pytest.raises(validate.InvalidCaptureError) as e:
        _prepare(data_dir, capture)
    message = str(e.value)
    assert "2 problem(s)" in message
    assert f"s1/walking2: {capture}/s1/walking2/gt_skel_gbl_pos.txt:3: " in message
    assert f"s4/acting3: {capture}/s4/acting3/s4_acting3_calib_imu_ref.txt:2: " in message
    assert stores == []
    assert _snapshot(data_dir) == before


def _rewrite_video(path: Path, size_wh: tuple[int, int]) -> None:
    frames = [cv2.resize(f, size_wh) for f in tc.read_video(path)]
    tc.write_video(path, frames)


MATTES = BuildOptions(output="mattes")


def _validate(capture: Path, options: BuildOptions = MATTES) -> None:
    index = tc.index_capture(capture)
    validate.validate_build(index, index.sequences, options)


def test_the_committed_dummy_capture_is_valid():
    _validate(DUMMY)
    _validate(DUMMY, BuildOptions(output="pvh"))


def test_a_video_and_plate_of_another_size_than_the_calibration_are_named(copies):
    """Video and clean plate agree (256×144) but the calibration says 128×72: the build would
    resize the mattes without a word; validation names both files, both sizes and the line."""
    capture, _ = copies
    seq = capture / "s1" / "walking2"
    _rewrite_video(seq / "TC_S1_walking2_cam2.mp4", (256, 144))
    plate = tc.read_clean_plate(capture / "clean_plates" / "cam2.png")
    tc.write_clean_plate(seq / "clean_plates" / "cam2.png", cv2.resize(plate, (256, 144)))
    with pytest.raises(validate.InvalidCaptureError) as e:
        _validate(capture)
    message = str(e.value)
    assert "2 problem(s)" in message
    calib = f"{capture}/calibration.cal:9"  # camera 2's 'min_row max_row min_col max_col'
    for name, what in (("TC_S1_walking2_cam2.mp4", "video"), ("clean_plates/cam2.png",
                                                             "clean plate")):  # fmt: skip
        assert (
            f"s1/walking2: {seq}/{name}: {what} of camera 2 is 256x144 pixels, but {calib} "
            "gives camera 2 an image of 128x72"
        ) in message


def test_given_matte_videos_of_another_size_are_named(copies):
    capture, _ = copies
    seq = capture / "s4" / "acting3"
    for k in range(1, 9):
        width = 96 if k == 5 else 128  # another aspect ratio: the matte would be stretched
        mattes = np.zeros((5, 72, width), np.float32)
        tc.write_mattes(seq / "mattes" / f"TC_S4_acting3_cam{k}_matte.mp4", mattes)
    with pytest.raises(validate.InvalidCaptureError, match="1 problem") as e:
        _validate(capture)
    assert (
        f"s4/acting3: {seq}/mattes/TC_S4_acting3_cam5_matte.mp4: matte video of camera 5 is "
        "96x72 pixels"
    ) in str(e.value)


def test_unreadable_or_missing_files_are_named_once(copies):
    """A capture-wide clean plate that does not decode is named once (not per sequence), without
    a sequence; a missing video is found earlier still, by the index, naming its camera."""
    capture, _ = copies
    (capture / "clean_plates" / "cam7.png").write_bytes(b"not a png")
    _corrupt_line(capture / "s1" / "rom1" / "gt_skel_gbl_ori.txt", 4)
    with pytest.raises(validate.InvalidCaptureError) as e:
        _validate(capture)
    lines = str(e.value).splitlines()[1:]
    assert lines[0].startswith(f"  s1/rom1: {capture}/s1/rom1/gt_skel_gbl_ori.txt:4: ")
    assert lines[1:] == [f"  {capture}/clean_plates/cam7.png: OpenCV cannot decode this image"]
    (capture / "s1" / "rom1" / "TC_S1_rom1_cam3.mp4").unlink()
    with pytest.raises(tc.FormatError, match=r"calibration\.cal:1: header says 8 cameras, but 1 "
                       r"video\(s\) of them are missing: .*TC_S1_rom1_cam3\.mp4 \(camera 3\)"):
        _validate(capture)


def test_a_bucket_url_is_refused_naming_the_argument(tmp_path):
    """OpenCV, the build lock and the swap need POSIX paths; a gs:// manual_dir or data_dir is
    refused before anything is read or created (docs/failures.md)."""
    with pytest.raises(publish.NotLocalPathError, match=r"^data_dir: gs://bucket/tfds is a URL"):
        publish.require_local("gs://bucket/tfds", "data_dir")
    publish.require_local(tmp_path, "data_dir")  # a path passes
    builder = Builder(data_dir=str(tmp_path / "tfds"), config="mattes", num_workers=1)
    with pytest.raises(publish.NotLocalPathError, match=r"^manual_dir: gs://bucket/TotalCapture"):
        builder.download_and_prepare(
            download_config=tfds.download.DownloadConfig(manual_dir="gs://bucket/TotalCapture")
        )
    assert not (tmp_path / "tfds").exists()
