"""Given mattes in their three forms (tcjax.formats.totalcapture.mattes) and per-sequence clean
plates: what the builder reads, and what the metadata says it read."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from data_pipelines.total_capture import sequence, skeletons
from data_pipelines.total_capture.options import BuildOptions
from tcjax.formats import totalcapture as tc

MATTES = BuildOptions(output="mattes")


def _mattes(T=5, H=6, W=8, seed=0) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 256, (T, H, W)).astype(np.uint8)


def _write_png_frames(directory, mattes_TxHxW, name="{:06d}.png") -> None:
    directory.mkdir(parents=True)
    for t, m in enumerate(mattes_TxHxW):
        cv2.imwrite(str(directory / name.format(t)), m)


# ----------------------------------------------------------------------------- the three forms


@pytest.mark.parametrize("form", ["png", "png_unpadded", "npz", "npz_compressed", "mp4"])
def test_every_form_reads_the_same_mattes(tmp_path, form):
    truth = _mattes()
    if form.startswith("png"):
        path = tmp_path / "cam1"
        _write_png_frames(path, truth, "{:06d}.png" if form == "png" else "{}.png")
    elif form.startswith("npz"):
        path = tmp_path / "cam1.npz"
        (np.savez_compressed if form == "npz_compressed" else np.savez)(path, mattes=truth)
    else:
        path = tmp_path / "TC_S1_rom1_cam1_matte.mp4"
        tc.write_mattes(path, truth.astype(np.float32) / 255)
    assert tc.matte_format(path) == form.split("_")[0]
    assert tc.matte_frame_count(path) == 5
    got = np.stack(list(tc.iter_given_mattes(path, 1, 4)))
    assert got.shape == (3, 6, 8) and got.dtype == np.float32
    if form == "mp4":  # 8-bit lossy video: close, not equal
        assert np.abs(got * 255 - truth[1:4]).mean() < 12
    else:
        np.testing.assert_array_equal(np.round(got * 255).astype(np.uint8), truth[1:4])


def test_a_bool_npz_is_foreground_one_and_background_zero(tmp_path):
    mask = _mattes() > 127
    np.savez(tmp_path / "cam2.npz", mask)
    got = np.stack(list(tc.iter_given_mattes(tmp_path / "cam2.npz")))
    np.testing.assert_array_equal(got, mask.astype(np.float32))


def test_bad_given_mattes_are_named(tmp_path):
    gap = tmp_path / "gap" / "cam1"
    _write_png_frames(gap, _mattes(T=3))
    (gap / "000001.png").unlink()
    with pytest.raises(tc.FormatError, match=r"gap/cam1: matte frame 1 is missing"):
        tc.matte_frame_count(gap)
    stray = tmp_path / "stray" / "cam1"
    _write_png_frames(stray, _mattes(T=2))
    (stray / "notes.txt").write_text("x")
    with pytest.raises(tc.FormatError, match=r"notes\.txt: not a matte frame"):
        tc.matte_frame_count(stray)
    np.savez(tmp_path / "two.npz", a=_mattes(), b=_mattes())
    with pytest.raises(tc.FormatError, match=r"two\.npz: expected one array"):
        tc.matte_frame_count(tmp_path / "two.npz")
    (tmp_path / "broken.npz").write_bytes(b"not a zip")
    with pytest.raises(tc.FormatError, match=r"broken\.npz: not a readable \.npz"):
        tc.matte_frame_count(tmp_path / "broken.npz")
    np.savez(tmp_path / "float.npz", _mattes().astype(np.float32))
    with pytest.raises(tc.FormatError,
                       match=r"float\.npz: expected one C-ordered .*uint8 or bool, got "
                             r"\(5, 6, 8\) float32"):
        tc.matte_frame_count(tmp_path / "float.npz")
    deep = tmp_path / "deep" / "cam1"
    deep.mkdir(parents=True)
    cv2.imwrite(str(deep / "0.png"), (_mattes(T=1)[0].astype(np.uint16) * 257))
    with pytest.raises(tc.FormatError, match=r"0\.png: expected 8-bit mattes, got uint16"):
        list(tc.iter_given_mattes(deep))


def test_two_forms_for_one_camera_are_refused_by_the_index(capture):
    mattes = capture / "s1" / "rom1" / "mattes"
    _write_png_frames(mattes / "cam3", _mattes(T=5, H=72, W=128))
    np.savez(mattes / "cam3.npz", _mattes(T=5, H=72, W=128))
    with pytest.raises(tc.FormatError, match=r"camera 3's mattes are also in"):
        tc.index_capture(capture)


# ----------------------------------------------------------------------------- in a build


def _build(capture, subject, seq, options, out):
    index = tc.index_capture(capture)
    return sequence.build_sequence(index.get(subject, seq), capture / "calibration.cal",
                                   skeletons.subject_skeletons(index, [subject])[subject],
                                   options, out)


def _stored_mattes(built) -> np.ndarray:
    return np.stack([ex["mattes"] for _, ex in sequence.frame_examples(built)])


def test_given_mattes_of_mixed_forms_are_used_and_recorded(capture, tmp_path):
    """s4/acting3 gets its own mattes (cameras 1–4 as an .npz, 5–8 as PNG frames): the build uses
    them, byte for byte (the working size is the video's, so nothing is resampled), and the
    metadata says so; without them the same sequence is matted against the clean plates."""
    subtracted = _build(capture, 4, "acting3", MATTES, tmp_path / "subtracted")
    assert subtracted.report["mattes"] == "clean_plate:colour_distance"
    plates = _stored_mattes(subtracted)  # (T, 8, 72, 128)
    given = plates.copy()
    given[:, :, :36] = 0  # the top half empty: unlike anything background subtraction gives
    directory = capture / "s4" / "acting3" / "mattes"
    for k in range(1, 9):
        if k <= 4:
            directory.mkdir(exist_ok=True)
            np.savez(directory / f"cam{k}.npz", mattes=given[:, k - 1])
        else:
            _write_png_frames(directory / f"cam{k}", given[:, k - 1])
    built = _build(capture, 4, "acting3", MATTES, tmp_path / "given")
    assert built.report["mattes"] == "given:npz+png"
    assert built.report["matte_files"]["cam1"] == "s4/acting3/mattes/cam1.npz"
    assert built.report["matte_files"]["cam8"] == "s4/acting3/mattes/cam8"
    assert "clean_plates" not in built.report
    np.testing.assert_array_equal(_stored_mattes(built), given)
    assert not np.array_equal(given, plates)
    plates_only = BuildOptions(output="mattes", matte_source="clean_plate")
    forced = _build(capture, 4, "acting3", plates_only, tmp_path / "forced")
    np.testing.assert_array_equal(_stored_mattes(forced), plates)


def test_a_sequences_own_clean_plate_wins_over_the_captures(capture, tmp_path):
    """Camera 3's plate for s1/walking2 alone (here a background of another colour altogether):
    the index resolves it, the build mattes camera 3 against it and the others against the
    capture's plates, and the metadata names the plate each camera used."""
    before = _build(capture, 1, "walking2", MATTES, tmp_path / "before")
    assert before.report["clean_plates"]["cam3"] == "clean_plates/cam3.png"
    own = capture / "s1" / "walking2" / "clean_plates"
    own.mkdir()
    plate = tc.read_clean_plate(capture / "clean_plates" / "cam3.png")
    tc.write_clean_plate(own / "cam3.png", np.full_like(plate, (255, 0, 255)))
    entry = tc.index_capture(capture).get(1, "walking2")
    assert entry.clean_plates[3] == own / "cam3.png"
    assert entry.clean_plates[2] == capture / "clean_plates" / "cam2.png"
    assert tc.index_capture(capture).get(1, "rom1").clean_plates[3] == (
        capture / "clean_plates" / "cam3.png")  # other sequences keep the capture's
    after = _build(capture, 1, "walking2", MATTES, tmp_path / "after")
    assert after.report["clean_plates"]["cam3"] == "s1/walking2/clean_plates/cam3.png"
    assert after.report["clean_plates"]["cam2"] == "clean_plates/cam2.png"
    m_before, m_after = _stored_mattes(before), _stored_mattes(after)
    np.testing.assert_array_equal(np.delete(m_after, 2, axis=1), np.delete(m_before, 2, axis=1))
    assert m_after[:, 2].mean() > m_before[:, 2].mean() + 50  # all of it differs from magenta
