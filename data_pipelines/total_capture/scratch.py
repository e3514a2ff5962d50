"""A sequence's scratch arrays: their size before a build, and writing them so a full disk is an
error naming the file.

A store into a memory map on a full filesystem kills the process with SIGBUS, which a worker pool
can only report as a dead worker. So scratch ``.npy`` files are written front to back with
ordinary file writes (``ArrayWriter``: the header from ``np.lib.format``, then the rows, after
``os.posix_fallocate`` reserved the whole file where the filesystem supports it), and only read
back through read-only memory maps. Any ``OSError`` on the way (``ENOSPC``, ``EDQUOT``...) is
raised again naming the file. The files are byte for byte what ``np.save`` writes.

``frame_bytes`` and ``check_free_space`` size a build before it starts: a split that cannot fit
is refused with the directory, the free and the needed bytes.
"""

from __future__ import annotations

import contextlib
import errno
import os
import shutil
from pathlib import Path
from types import TracebackType

import numpy as np

from tcjax.data.protocol import example_spec

PER_FRAME_KEYS = ("volume_centre", "imu_quat_wxyz", "imu_acc", "joints", "joint_quat_wxyz")
"""The per-frame keys every scratch directory holds, besides the output's (``OUTPUT_KEYS``)."""

OUTPUT_KEYS = {"pvh": ("volume",), "mattes": ("mattes",),
               "crops": ("crops", "crop_boxes", "joints_2d", "joints_2d_crop", "joints_visible")}
"""The per-frame keys each output adds to a scratch directory."""

COMPRESSED_KEYS = ("volume", "mattes", "crops")
"""Keys the dataset stores zlib-compressed: their size on disk is unknown until written."""

HEADER_BYTES = 128
"""Bytes of a scratch file's ``.npy`` header (version 1.0, padded; these shapes are short)."""

_NO_FALLOCATE = (errno.EOPNOTSUPP, errno.ENOSYS, errno.EINVAL)  # filesystem can't: just write


def frame_bytes(
    output: str, grid_size: int, matte_hw: tuple[int, int], num_cameras: int,
    crop_px: int = 64,
) -> tuple[int, int]:
    """(scratch, stored) bytes per frame set: the scratch files' rows, and a lower bound of one
    stored example (its uncompressed keys; the zlib-compressed ``COMPRESSED_KEYS`` count 0).

    Args:
      output: 'pvh', 'mattes' or 'crops' (``BuildOptions.output``).
      grid_size: voxels along each edge of the volume.
      matte_hw: (h, w) pixels of the working mattes (``tcjax.streams.volumes.matte_size``).
      num_cameras: C, the cameras of the dataset's examples.
      crop_px: the crops' side (``BuildOptions.crop_px``).
    """
    spec = example_spec(output, grid_size, num_cameras, crop_px)
    if output == "mattes":
        spec["mattes"] = ((num_cameras, *matte_hw), spec["mattes"][1])

    def size(key: str) -> int:
        shape, dtype = spec[key]
        return int(np.prod(shape, dtype=np.int64)) * dtype.itemsize

    scratch = sum(size(k) for k in (*PER_FRAME_KEYS, *OUTPUT_KEYS[output]))
    stored = sum(size(k) for k in spec if k not in COMPRESSED_KEYS)
    return scratch, stored


def scratch_bytes(
    num_frames: int, output: str, grid_size: int, matte_hw: tuple[int, int], num_cameras: int,
    crop_px: int = 64,
) -> int:
    """Bytes of one sequence's scratch directory: ``num_frames`` rows and a header per file."""
    per_frame, _ = frame_bytes(output, grid_size, matte_hw, num_cameras, crop_px)
    files = len(PER_FRAME_KEYS) + len(OUTPUT_KEYS[output])
    return num_frames * per_frame + files * HEADER_BYTES


def free_bytes(directory: Path) -> int:
    """Bytes available to this user on the filesystem holding ``directory`` (which exists)."""
    return int(shutil.disk_usage(directory).free)


def check_free_space(directory: Path, needed: int, what: str) -> None:
    """OSError (ENOSPC) naming ``directory`` unless its filesystem has ``needed`` bytes free;
    ``what`` says what they are for."""
    free = free_bytes(directory)
    if free < needed:
        raise OSError(
            errno.ENOSPC,
            f"not enough free space: {what} need at least {needed:,} bytes, the filesystem has "
            f"{free:,} free; free {needed - free:,} bytes there or build into a --data_dir on a "
            "larger disk",
            str(directory),
        )


def _named(error: OSError, path: Path, doing: str) -> OSError:
    """``error`` (from a write) again, naming ``path`` and what was being done."""
    reason = error.strerror or str(error)
    return OSError(error.errno, f"{doing}: {reason}", str(path))


class ArrayWriter:
    """A (T, ...) ``.npy`` file written front to back by ordinary writes; a context manager.

    ``append(rows)`` writes the next rows; ``close`` checks that all T rows came. Opening
    reserves the whole file with ``os.posix_fallocate`` where the filesystem supports it, so a
    full disk fails before any work. Every ``OSError`` is raised again naming the file.
    """

    def __init__(self, path: Path, dtype: np.dtype, shape: tuple[int, ...]):
        self.path = Path(path)
        self.dtype = np.dtype(dtype)
        self.shape = tuple(int(n) for n in shape)
        self.row_shape = self.shape[1:]
        self.rows = 0
        header = {
            "descr": np.lib.format.dtype_to_descr(self.dtype),
            "fortran_order": False,
            "shape": self.shape,
        }
        try:
            self._file = open(self.path, "wb")  # noqa: SIM115 (closed by close/__exit__)
        except OSError as e:
            raise _named(e, self.path, "creating a scratch array") from e
        data_bytes = int(np.prod(self.shape, dtype=np.int64)) * self.dtype.itemsize
        try:
            np.lib.format.write_array_header_1_0(self._file, header)
            self._file.flush()
            _preallocate(self._file.fileno(), self._file.tell() + data_bytes)
        except OSError as e:
            _close_quietly(self._file)
            raise _named(e, self.path, "reserving space for a scratch array") from e

    def append(self, rows: np.ndarray) -> None:
        """Writes ``rows`` (n, *shape[1:]) of ``dtype`` after those already written."""
        rows = np.ascontiguousarray(rows, self.dtype)
        if rows.shape[1:] != self.row_shape or self.rows + len(rows) > self.shape[0]:
            raise ValueError(
                f"{self.path}: expected rows of shape {self.row_shape}, at most "
                f"{self.shape[0] - self.rows} more, got {rows.shape}"
            )
        try:
            _write_all(self._file, memoryview(rows).cast("B"))
        except OSError as e:
            raise _named(e, self.path, "writing a scratch array") from e
        self.rows += len(rows)

    def close(self) -> None:
        """Flushes and closes the file; ValueError unless all rows were written."""
        if self._file.closed:
            return
        try:
            self._file.close()
        except OSError as e:
            raise _named(e, self.path, "writing a scratch array") from e
        if self.rows != self.shape[0]:
            raise ValueError(f"{self.path}: {self.rows} of {self.shape[0]} rows were written")

    def __enter__(self) -> ArrayWriter:
        return self

    def __exit__(
        self, kind: type | None, error: BaseException | None, tb: TracebackType | None
    ) -> None:
        if kind is None:
            self.close()
        else:  # the error in flight is the one to report, not the missing rows
            _close_quietly(self._file)


def save_array(path: Path, array: np.ndarray) -> None:
    """Writes ``array`` (T, ...) to ``path`` as ``np.save`` would, through ``ArrayWriter``."""
    array = np.asarray(array)
    with ArrayWriter(path, array.dtype, array.shape) as writer:
        writer.append(array)


def _close_quietly(file) -> None:
    """Closes ``file`` after an error; a second error from flushing its buffer is not news."""
    with contextlib.suppress(OSError):
        file.close()


def _preallocate(fd: int, size: int) -> None:
    """Reserves ``size`` bytes for the open file ``fd`` (ENOSPC now rather than mid-build);
    nothing where the platform or filesystem cannot."""
    fallocate = getattr(os, "posix_fallocate", None)
    if fallocate is None:
        return
    try:
        fallocate(fd, 0, size)
    except OSError as e:
        if e.errno not in _NO_FALLOCATE:
            raise


def _write_all(file, data: memoryview) -> None:
    """Writes all of ``data`` to the binary ``file`` (buffered writes may be partial on a raw
    file; a full disk raises OSError)."""
    while len(data):
        n = file.write(data)
        data = data[n:]
