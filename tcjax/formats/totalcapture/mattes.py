"""Given mattes: foreground masks a capture ships per sequence and camera, in one of three forms.

A capture may give its own mattes instead of clean plates (Human3.6M ships masks; a user with a
segmentation model has them). Per sequence, camera K's mattes are one of (our layout; the real
TotalCapture download has none)::

    <root>/sN/<seq>/mattes/TC_SN_<seq>_camK_matte.mp4   a grey video (8 bits, lossy)
    <root>/sN/<seq>/mattes/camK/<frame>.png             one 8-bit PNG per frame, named by its
                                                        frame number (000000.png, 000001.png, …
                                                        or 0.png, 1.png, …), from 0, no gaps
    <root>/sN/<seq>/mattes/camK.npz                     one array (frames, H, W), uint8 or bool

Values: uint8 0..255 (255 = foreground; a soft matte may use the values between), bool, or for a
PNG any 8-bit grey or colour image (colour channels are averaged). Every form is read as HxW
float32 in [0, 1], the soft matte that the PVH multiplies over views. A mask of 0/1 uint8 (a
label image) reads as almost empty: scale it to 0/255 or store it as bool.
"""

from __future__ import annotations

import re
import zipfile
from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np

from tcjax.formats.totalcapture.errors import FormatError, PathLike
from tcjax.formats.totalcapture.video import iter_matte_frames, video_frame_count

MATTE_FORMATS = ("mp4", "png", "npz")
"""The forms of given mattes, as ``matte_format`` names them."""

_FRAME_RE = re.compile(r"^(\d+)\.png$", re.IGNORECASE)


def matte_format(path: PathLike) -> str:
    """'mp4' (a matte video), 'png' (a directory of PNG frames) or 'npz', from ``path``."""
    path = Path(path)
    if path.is_dir():
        return "png"
    suffix = path.suffix.lower()
    if suffix in (".mp4", ".npz"):
        return suffix[1:]
    raise FormatError(path, None, f"not a given matte: expected one of {MATTE_FORMATS} "
                      "(a .mp4, a directory of PNG frames, or a .npz)")


def _png_frames(directory: Path) -> list[Path]:
    """The PNG frames of ``directory`` in frame order; FormatError naming the first missing
    frame number, or a file that is not ``<frame>.png``."""
    numbered: dict[int, Path] = {}
    for child in sorted(directory.iterdir()):
        m = _FRAME_RE.match(child.name)
        if not m or not child.is_file():
            raise FormatError(child, None, "not a matte frame: expected <frame number>.png "
                              "(e.g. 000000.png) in a camera's matte directory")
        frame = int(m.group(1))
        if frame in numbered:
            raise FormatError(child, None, f"frame {frame} is also {numbered[frame].name!r}")
        numbered[frame] = child
    for expected, frame in enumerate(sorted(numbered)):
        if frame != expected:
            raise FormatError(directory, None, f"matte frame {expected} is missing (frames go "
                              f"from 0 without gaps; the next present is {frame})")
    return [numbered[f] for f in sorted(numbered)]


def _npz_member(path: Path) -> str:
    with zipfile.ZipFile(path) as z:
        names = [n for n in z.namelist() if n.endswith(".npy")]
    if len(names) != 1:
        raise FormatError(path, None, f"expected one array (frames, H, W), got {len(names)}: "
                          f"{[n[:-4] for n in names]}")
    return names[0]


_HEADER_READERS = {(1, 0): np.lib.format.read_array_header_1_0,
                   (2, 0): np.lib.format.read_array_header_2_0}


def _read_npy_header(path: Path, f) -> tuple[tuple[int, ...], np.dtype]:
    """(shape, dtype) from the ``.npy`` header at the start of the open member ``f``, left just
    after it; FormatError unless it is one C-ordered (frames, H, W) array of uint8 or bool."""
    version = np.lib.format.read_magic(f)
    if version not in _HEADER_READERS:
        raise FormatError(path, None, f".npy format version {version} is not read here; save "
                          "with numpy.savez (version 1.0 or 2.0)")
    shape, fortran, dtype = _HEADER_READERS[version](f)
    if len(shape) != 3 or fortran or dtype not in (np.dtype(np.uint8), np.dtype(np.bool_)):
        raise FormatError(path, None, "expected one C-ordered (frames, H, W) array of uint8 or "
                          f"bool, got {shape} {dtype}{' (Fortran order)' if fortran else ''}")
    return shape, dtype


def _npz_header(path: Path) -> tuple[tuple[int, ...], np.dtype]:
    """(shape, dtype) of the one array of a matte ``.npz``, from its header (nothing decoded)."""
    try:
        with zipfile.ZipFile(path) as z, z.open(_npz_member(path)) as f:
            return _read_npy_header(path, f)
    except FormatError:
        raise
    except (zipfile.BadZipFile, ValueError, OSError) as e:  # numpy's header errors: ValueError
        raise FormatError(path, None, f"not a readable .npz: {e}") from e


def _iter_npz(path: Path, start: int, stop: int | None) -> Iterator[np.ndarray]:
    """Frames ``start..stop`` of a matte ``.npz`` read one at a time from the archive (a long
    full-HD take never sits in memory whole)."""
    try:
        with zipfile.ZipFile(path) as z, z.open(_npz_member(path)) as f:
            (n, h, w), dtype = _read_npy_header(path, f)
            first, last, _ = slice(start, stop).indices(n)
            frame_bytes = h * w * dtype.itemsize
            f.seek(f.tell() + first * frame_bytes)
            for _ in range(first, last):
                data = f.read(frame_bytes)
                if len(data) != frame_bytes:
                    raise FormatError(path, None, f"the array is cut short: its header says "
                                      f"{n} frames of {h}x{w}")
                yield _as_matte(path, np.frombuffer(data, dtype).reshape(h, w))
    except (zipfile.BadZipFile, OSError) as e:
        raise FormatError(path, None, f"not a readable .npz: {e}") from e


def matte_frame_count(path: PathLike) -> int:
    """Frames of given mattes (any of ``MATTE_FORMATS``), from headers and names only."""
    path = Path(path)
    kind = matte_format(path)
    if kind == "mp4":
        return video_frame_count(path)
    if kind == "png":
        return len(_png_frames(path))
    return _npz_header(path)[0][0]


def _as_matte(path: PathLike, image: np.ndarray) -> np.ndarray:
    if image.dtype == np.bool_:
        return image.astype(np.float32)
    if image.dtype != np.uint8:
        raise FormatError(path, None, f"expected 8-bit mattes, got {image.dtype}")
    if image.ndim == 3:
        image = image.mean(axis=-1, dtype=np.float32)
    return (image.astype(np.float32) / np.float32(255)).astype(np.float32)


def iter_given_mattes(
    path: PathLike, start: int = 0, stop: int | None = None
) -> Iterator[np.ndarray]:
    """Frames ``start..stop`` of given mattes (any of ``MATTE_FORMATS``), each HxW float32 in
    [0, 1]; FormatError naming the file when one cannot be read or its size changes."""
    path = Path(path)
    kind = matte_format(path)
    if kind == "mp4":
        yield from iter_matte_frames(path, start, stop)
        return
    if kind == "png":
        frames = _png_frames(path)[start:stop]
        shape = None
        for frame in frames:
            image = cv2.imread(str(frame), cv2.IMREAD_UNCHANGED)
            if image is None:
                raise FormatError(frame, None, "OpenCV cannot decode this image")
            if shape is not None and image.shape[:2] != shape:
                raise FormatError(frame, None, f"is {image.shape[:2]}, the frames before it "
                                  f"{shape}")
            shape = image.shape[:2]
            yield _as_matte(frame, image[..., :3] if image.ndim == 3 else image)
        return
    yield from _iter_npz(path, start, stop)
