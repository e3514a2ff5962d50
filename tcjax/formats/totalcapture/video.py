"""Videos, mattes and clean plates: ``TC_SN_<seq>_camK.mp4``, our matte videos and plate PNGs.

Frames are HxWx3 uint8 BGR (OpenCV's order), mattes HxW float32 in [0, 1]. Videos are written with
OpenCV's 'mp4v' codec, same input same bytes; mattes as grey mp4v videos (8 bits, lossy); clean
plates as lossless PNG.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from pathlib import Path

import cv2
import numpy as np

from tcjax.formats.totalcapture.errors import FormatError, PathLike
from tcjax.util import files


def _open_video(path: PathLike) -> cv2.VideoCapture:
    if not Path(path).is_file():
        raise FormatError(path, None, "file not found")
    cap = cv2.VideoCapture(str(path))
    if not cap.isOpened():
        raise FormatError(
            path, None, "OpenCV cannot open this video (damaged, truncated or not a video?)"
        )
    return cap


def video_frame_count(path: PathLike) -> int:
    """Frames in a video, from the container's header (cheap: nothing is decoded).

    Exact for files written by ``write_video``; for other encoders it is the container's claim.
    """
    cap = _open_video(path)
    try:
        return int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
    finally:
        cap.release()


def video_fps(path: PathLike) -> float:
    """Frame rate stored in the container, frames per second."""
    cap = _open_video(path)
    try:
        return float(cap.get(cv2.CAP_PROP_FPS))
    finally:
        cap.release()


def _check_decoded_all(path: PathLike, cap: cv2.VideoCapture, decoded_to: int) -> None:
    """FormatError unless decoding (which stopped at 0-based frame ``decoded_to``) reached the
    container's frame count; a container that declares no count (0) is taken at its word."""
    declared = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
    if 0 < declared and decoded_to < declared:
        raise FormatError(
            path,
            None,
            f"the container declares {declared} frames, but only {decoded_to} could be decoded "
            f"(frame {decoded_to} fails): the file is damaged or truncated; download or copy it "
            "again",
        )


def iter_video_frames(
    path: PathLike, start: int = 0, stop: int | None = None
) -> Iterator[np.ndarray]:
    """Decodes frames ``start .. stop-1`` (0-based) one at a time, each HxWx3 uint8 BGR.

    Frames before ``start`` are grabbed without being converted (cheaper than decoding into arrays;
    seeking is not exact in mp4). A video that ends before ``stop`` raises FormatError; so does
    one that, read to its end (``stop`` None), decodes fewer frames than its container declares
    (``video_frame_count``): a damaged or truncated file never passes for a short one.
    """
    if start < 0 or (stop is not None and stop < start):
        raise ValueError(f"start, stop: expected 0 <= start <= stop, got {start}, {stop}")
    cap = _open_video(path)
    try:
        for i in range(start):
            if not cap.grab():
                raise FormatError(path, None, f"video ends at frame {i}, before start={start}")
        i = start
        while stop is None or i < stop:
            ok, frame = cap.read()
            if not ok:
                if stop is not None:
                    raise FormatError(path, None, f"video ends at frame {i}, before stop={stop}")
                _check_decoded_all(path, cap, i)
                return
            yield frame
            i += 1
    finally:
        cap.release()


def read_video(path: PathLike, start: int = 0, stop: int | None = None) -> np.ndarray:
    """Decodes ``TC_SN_<seq>_camK.mp4`` frames ``start .. stop-1`` (``stop`` None: to the end, all
    the frames the container declares, else FormatError) into TxHxWx3 uint8 BGR.

    Mind the memory: a full real sequence is tens of GB; use ``iter_video_frames`` for those.
    """
    frames = list(iter_video_frames(path, start, stop))
    if not frames:
        raise FormatError(path, None, f"no frames decoded in [{start}, {stop})")
    return np.stack(frames)


def _check_frame(name: str, frame: np.ndarray, shape: tuple[int, ...] | None) -> np.ndarray:
    frame = np.asarray(frame)
    if frame.dtype != np.uint8:
        raise ValueError(f"{name}: expected dtype uint8, got {frame.dtype}")
    if shape is not None and frame.shape != shape:
        raise ValueError(f"{name}: expected shape {shape}, got {frame.shape}")
    return frame


def write_video(
    path: PathLike, frames: Iterable[np.ndarray], fps: float = 60.0, *, is_color: bool = True
) -> int:
    """Encodes frames (each HxWx3 uint8 BGR, or HxW uint8 when ``is_color`` is False) with
    OpenCV's 'mp4v' codec; returns the number written. Same input, same bytes.

    ``frames`` may be a TxHxWx3 array or any iterable (so long videos need not sit in memory).
    """
    if fps <= 0:
        raise ValueError(f"fps: expected a positive rate, got {fps}")
    channels = (3,) if is_color else ()
    with files.atomic_path(path, suffix=Path(path).suffix) as tmp:
        writer = None
        shape = None
        n = 0
        try:
            for frame in frames:
                frame = _check_frame(f"frames[{n}]", frame, shape)
                if writer is None:
                    if frame.ndim != 2 + len(channels) or frame.shape[2:] != channels:
                        want = "HxWx3" if is_color else "HxW"
                        raise ValueError(f"frames[0]: expected {want}, got {frame.shape}")
                    shape = frame.shape
                    h, w = frame.shape[:2]
                    if h % 2 or w % 2:
                        # mp4v stores yuv420: FFmpeg silently crops odd sizes to even ones, so the
                        # decoded video would no longer match its clean plate or calibration.
                        raise ValueError(
                            f"frames[0]: mp4v needs an even width and height, got {w}x{h} ({path})"
                        )
                    writer = cv2.VideoWriter(
                        str(tmp), cv2.VideoWriter_fourcc(*"mp4v"), fps, (w, h), is_color
                    )
                    if not writer.isOpened():
                        raise OSError(f"{path}: OpenCV cannot open an mp4v writer")
                writer.write(np.ascontiguousarray(frame))
                n += 1
        finally:
            if writer is not None:
                writer.release()
        if n == 0:
            raise ValueError("frames: expected at least one frame, got none")
    return n


def iter_matte_frames(
    path: PathLike, start: int = 0, stop: int | None = None
) -> Iterator[np.ndarray]:
    """Decodes a matte video frame by frame, each HxW float32 in [0, 1]."""
    for frame in iter_video_frames(path, start, stop):
        # Grey was encoded as YUV; the decoded channels agree up to rounding, so take their mean.
        yield (frame.mean(axis=-1, dtype=np.float32) / np.float32(255)).astype(np.float32)


def read_mattes(path: PathLike, start: int = 0, stop: int | None = None) -> np.ndarray:
    """Decodes ``mattes/TC_SN_<seq>_camK_matte.mp4`` into TxHxW float32 in [0, 1]."""
    mattes = list(iter_matte_frames(path, start, stop))
    if not mattes:
        raise FormatError(path, None, f"no frames decoded in [{start}, {stop})")
    return np.stack(mattes)


def write_mattes(path: PathLike, mattes: Iterable[np.ndarray], fps: float = 60.0) -> int:
    """Encodes soft mattes (each HxW float in [0, 1]) as a grey mp4v video, 8 bits (lossy)."""

    def quantised() -> Iterator[np.ndarray]:
        for i, m in enumerate(mattes):
            m = np.asarray(m)
            if m.ndim != 2 or not np.issubdtype(m.dtype, np.floating):
                raise ValueError(f"mattes[{i}]: expected HxW float, got {m.shape} {m.dtype}")
            if not (np.all(m >= 0) and np.all(m <= 1)):
                raise ValueError(f"mattes[{i}]: expected values in [0, 1]")
            yield np.round(m * 255).astype(np.uint8)

    return write_video(path, quantised(), fps, is_color=False)


def read_clean_plate(path: PathLike) -> np.ndarray:
    """Reads a clean plate (the empty scene seen by one camera), HxWx3 uint8 BGR."""
    if not Path(path).is_file():
        raise FormatError(path, None, "file not found")
    image = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if image is None:
        raise FormatError(path, None, "OpenCV cannot decode this image")
    return image


def write_clean_plate(path: PathLike, image_HxWx3: np.ndarray) -> None:
    """Writes a clean plate, HxWx3 uint8 BGR, as lossless PNG."""
    image = _check_frame("image_HxWx3", image_HxWx3, None)
    if image.ndim != 3 or image.shape[2] != 3:
        raise ValueError(f"image_HxWx3: expected HxWx3, got {image.shape}")
    ok, data = cv2.imencode(".png", image)
    if not ok:
        raise OSError(f"{path}: OpenCV cannot encode the image")
    files.write_bytes(path, data.tobytes())
