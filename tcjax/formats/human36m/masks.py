"""``MySegmentsMat/ground_truth_bs/<stem>.<camera>.mat``: the release's foreground masks.

The files are MATLAB v7.3, that is HDF5 behind a 512-byte MATLAB header. ``Masks`` is a 1×N cell
array: HDF5 stores it as an (N, 1) dataset of object references (MATLAB_class 'cell') to the
frames, which live under ``#refs#``; each frame is an H×W logical array, which HDF5 holds
column-major, so h5py sees it as (W, H) and it must be transposed (the pitfall tests check it
against mat73, which transposes itself). As read elsewhere: ``f[f['Masks'][i][0]]`` then ``.T``
(public H36M loaders); MATLAB code reads ``Masks{i}``. Frames are read one at a time by index,
so a 1000×1000×N file is never loaded whole (mat73 would). h5py is the optional extra
``.[h36m]``, imported when a file is read.
"""

from __future__ import annotations

import time
from collections.abc import Iterable, Iterator
from pathlib import Path

import numpy as np

from tcjax.formats.totalcapture.errors import FormatError, PathLike
from tcjax.util import files

MASK_KEY = "Masks"


def _h5py():
    try:
        import h5py
    except ImportError as e:  # pragma: no cover - the extra is in dev
        raise ImportError("reading Human3.6M's .mat masks needs h5py: pip install -e '.[h36m]'"
                          ) from e
    return h5py


def _open(path: PathLike):
    h5py = _h5py()
    if not Path(path).is_file():
        raise FormatError(path, None, "file not found")
    try:
        f = h5py.File(str(path), "r")
    except OSError as e:
        raise FormatError(path, None, f"not a MATLAB v7.3 (HDF5) file ({e}); older .mat "
                          "versions are not what the release ships") from e
    if MASK_KEY not in f:
        keys = list(f.keys())
        f.close()
        raise FormatError(path, None, f"no variable {MASK_KEY!r} (variables: {keys})")
    cells = f[MASK_KEY]
    if not (isinstance(cells, h5py.Dataset) and h5py.check_ref_dtype(cells.dtype) is not None):
        f.close()
        raise FormatError(path, None, f"variable {MASK_KEY!r}: expected a cell array (HDF5 "
                          "object references)")
    return f


def _refs(path: PathLike, f) -> np.ndarray:
    refs = np.asarray(f[MASK_KEY][()])
    if refs.ndim != 2 or 1 not in refs.shape:
        raise FormatError(path, None, f"variable {MASK_KEY!r}: expected a 1×N cell array, got "
                          f"HDF5 shape {refs.shape}")
    return refs.reshape(-1)


def mask_frame_count(path: PathLike) -> int:
    """Frames N of a masks file (its cell array's length; no frame is read)."""
    with _open(path) as f:
        return len(_refs(path, f))


def _frame(path: PathLike, f, refs: np.ndarray, i: int) -> np.ndarray:
    try:
        data = f[refs[i]]
        frame = np.asarray(data[()])
    except Exception as e:
        raise FormatError(path, None, f"{MASK_KEY}{{{i + 1}}} (1-based, as MATLAB): the "
                          f"reference cannot be followed ({e})") from e
    if frame.ndim != 2:
        raise FormatError(path, None, f"{MASK_KEY}{{{i + 1}}}: expected a 2-D array, got "
                          f"shape {frame.shape}")
    return frame.T != 0  # column-major (W, H) → (H, W)


def iter_masks(path: PathLike, indices: Iterable[int] | None = None) -> Iterator[np.ndarray]:
    """The masks of frames ``indices`` (0-based; default all), each (H, W) bool in image
    orientation (row = v, column = u). FormatError naming the file and the frame (1-based, as
    MATLAB) on a broken reference, a frame of another size, or an index past the end."""
    with _open(path) as f:
        refs = _refs(path, f)
        shape = None
        for i in range(len(refs)) if indices is None else indices:
            if not 0 <= i < len(refs):
                raise FormatError(path, None, f"{MASK_KEY}: frame {i} (0-based) asked for, the "
                                  f"file has {len(refs)}")
            mask = _frame(path, f, refs, int(i))
            if shape is not None and mask.shape != shape:
                raise FormatError(path, None, f"{MASK_KEY}{{{i + 1}}}: shape {mask.shape}, the "
                                  f"frames before it {shape}")
            shape = mask.shape
            yield mask


def read_masks(path: PathLike, indices: Iterable[int] | None = None) -> np.ndarray:
    """``iter_masks`` stacked: (K, H, W) bool."""
    return np.stack(list(iter_masks(path, indices)))


def _matlab_header() -> bytes:
    """The 128 bytes MATLAB writes at the start of a v7.3 file's 512-byte user block: text,
    padding, version 0x0200 and the endian indicator 'IM' (little-endian)."""
    text = ("MATLAB 7.3 MAT-file, Platform: GLNXA64, Created on: "
            f"{time.strftime('%a %b %d %H:%M:%S %Y', time.gmtime(0))} HDF5 schema 1.00 .")
    return text.encode("ascii").ljust(116, b" ") + b"\0" * 8 + b"\x00\x02IM"


def write_masks(path: PathLike, masks_NxHxW: Iterable[np.ndarray]) -> int:
    """Writes masks as the release's ``.mat``: MATLAB v7.3 header, ``Masks`` a 1×N cell of
    H×W logicals (stored column-major under ``#refs#``); atomically. Returns N."""
    h5py = _h5py()
    with files.atomic_path(path, suffix=".mat") as tmp:
        with h5py.File(str(tmp), "w", userblock_size=512) as f:
            refs_group = f.create_group("#refs#")
            refs, shape = [], None
            for i, mask in enumerate(masks_NxHxW):
                mask = np.asarray(mask)
                if mask.ndim != 2 or (shape is not None and mask.shape != shape):
                    raise ValueError(f"masks_NxHxW[{i}]: expected one (H, W) shape, got "
                                     f"{mask.shape} after {shape}")
                shape = mask.shape
                d = refs_group.create_dataset(f"m{i}", data=(mask != 0).T.astype(np.uint8),
                                              compression="gzip", compression_opts=1)
                d.attrs["MATLAB_class"] = np.bytes_("logical")
                d.attrs["MATLAB_int_decode"] = np.int32(1)
                refs.append(d.ref)
            if not refs:
                raise ValueError("masks_NxHxW: expected at least one mask")
            cells = f.create_dataset(MASK_KEY, data=np.array(refs, h5py.ref_dtype).reshape(-1, 1),
                                     dtype=h5py.ref_dtype)
            cells.attrs["MATLAB_class"] = np.bytes_("cell")
        with open(tmp, "r+b") as raw:
            raw.write(_matlab_header())
    return len(refs)
