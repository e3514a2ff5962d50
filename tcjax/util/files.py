"""Atomic file writes: a killed run leaves the old file or the new one, never half of either.

Every writer in tcjax (dataset files, tables, pictures, predictions, benchmark results) goes
through ``atomic_path``: the data is written to a temporary file beside the destination, which is
renamed onto it (``os.replace``, atomic on POSIX within one directory) only when the write
succeeded, and deleted otherwise.
"""

from __future__ import annotations

import contextlib
import json
import os
import tempfile
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any

import numpy as np

PathLike = str | os.PathLike


@contextlib.contextmanager
def atomic_path(path: PathLike, suffix: str = "") -> Iterator[Path]:
    """Yields a temporary path beside ``path``; on success it is renamed onto ``path``.

    Creates the parent directories. ``suffix`` ends the temporary name, for writers that choose
    the container by the extension (OpenCV's video writer, ``np.save``'s ``.npy``).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp_name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=f".tmp{suffix}",
                                    dir=path.parent)
    os.close(fd)
    tmp = Path(tmp_name)
    try:
        yield tmp
        os.chmod(tmp, 0o644)  # mkstemp's 0600 would hide the file from other readers
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def write_bytes(path: PathLike, data: bytes) -> Path:
    """Writes ``data`` to ``path`` atomically; returns ``path`` as a Path."""
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)
    return Path(path)


def write_text(path: PathLike, text: str) -> Path:
    """Writes ``text`` (UTF-8, newlines as given) to ``path`` atomically."""
    return write_bytes(path, text.encode("utf-8"))


def write_lines(path: PathLike, lines: Iterable[str]) -> Path:
    """Writes each of ``lines`` followed by '\\n' to ``path`` atomically, streaming them."""
    with atomic_path(path) as tmp, open(tmp, "w", encoding="utf-8", newline="\n") as f:
        for line in lines:
            f.write(line)
            f.write("\n")
    return Path(path)


def write_json(path: PathLike, obj: Any, **dump_kwargs: Any) -> Path:
    """Writes ``obj`` as indented JSON with a final newline; NaN is refused (``allow_nan=False``)
    unless ``dump_kwargs`` says otherwise."""
    kwargs = {"indent": 2, "allow_nan": False} | dump_kwargs
    return write_text(path, json.dumps(obj, **kwargs) + "\n")


def write_npy(path: PathLike, array: np.ndarray) -> Path:
    """Writes ``array`` as a ``.npy`` file at ``path`` atomically."""
    with atomic_path(path, suffix=".npy") as tmp:
        np.save(tmp, np.asarray(array))
    return Path(path)


def write_npz(path: PathLike, **arrays: np.ndarray) -> Path:
    """Writes ``arrays`` as an uncompressed ``.npz`` archive at ``path`` atomically."""
    with atomic_path(path, suffix=".npz") as tmp:
        np.savez(tmp, **arrays)
    return Path(path)
