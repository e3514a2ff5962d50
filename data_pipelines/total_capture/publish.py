"""Putting a rebuilt dataset in place of the finished one, and clearing what killed builds left.

tfds rebuilds a finished version by deleting it first, so a rebuild that fails (bad input, a
full disk, ``kill -9``) would leave no dataset at all. The builder instead builds a rebuild into
``staging_path`` beside the finished version, in the same config directory, and ``swap_in``
exchanges the two directories in one ``renameat2(RENAME_EXCHANGE)`` call: at every instant the
version's path holds a finished dataset, the old one until the exchange and the new one after
it, and the old one is deleted only then. Where the file system cannot exchange (not Linux, or a
file system without that call), the old version is renamed aside as ``superseded.<version>``
first; a build killed between the two renames leaves it there, and the next build's
``clear_leftovers`` renames it back.

Everything a killed build leaves in the config directory starts with ``incomplete.`` (tfds's own
temporary directories, with the build's scratch space inside, and ``staging_path``);
``clear_leftovers`` removes them, logging each, under ``build_lock``, which keeps two builds of
one config from clearing each other's work.
"""

from __future__ import annotations

import contextlib
import ctypes
import errno
import fcntl
import logging
import os
import shutil
from collections.abc import Iterator
from pathlib import Path

logger = logging.getLogger(__name__)

LEFTOVER_PREFIX = "incomplete."
"""Names a killed build leaves in the config directory start with this (tfds's prefix too)."""
SUPERSEDED_PREFIX = "superseded."
_AT_FDCWD = -100
_RENAME_EXCHANGE = 2
_NO_EXCHANGE = (errno.ENOSYS, errno.EINVAL, errno.ENOTSUP, errno.EOPNOTSUPP, errno.EXDEV)


class NotLocalPathError(ValueError):
    """A data_dir or manual_dir given as a URL (``gs://…``), where the builder needs a path."""


def require_local(path: str | os.PathLike, argument: str) -> None:
    """NotLocalPathError naming ``argument`` when ``path`` is a URL (``gs://…``, ``s3://…``):
    the lock, the swap and the scratch space need a POSIX directory, and OpenCV reads local
    videos only. A bucket can be given as a FUSE mount at the same path everywhere."""
    text = os.fspath(path)
    if "://" in text:
        raise NotLocalPathError(
            f"{argument}: {text} is a URL; this builder needs a POSIX path there (its build lock "
            "and swap into place, the workers' video reads). Mount the bucket (Cloud Storage "
            "FUSE, an NFS share) at the same path on the launcher and every worker and give "
            "that path; see docs/scale.md, 'Building the dataset on Apache Beam'"
        )


def remove_tree(path: Path) -> None:
    """Removes the directory ``path`` and everything in it, if it exists."""
    shutil.rmtree(path, ignore_errors=True)


class BuildLockedError(RuntimeError):
    """Another build of the same config holds the config directory's lock."""


@contextlib.contextmanager
def build_lock(config_dir: Path) -> Iterator[None]:
    """Holds an exclusive ``flock`` on ``config_dir`` (created) for the block; raises
    ``BuildLockedError`` at once when another process holds it. The kernel releases the lock when
    its holder dies, however it dies, and the lock leaves no file behind."""
    config_dir = Path(config_dir)
    config_dir.mkdir(parents=True, exist_ok=True)
    fd = os.open(config_dir, os.O_RDONLY)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise BuildLockedError(
                f"{config_dir}: another build of this dataset config is running (it holds the "
                "directory's lock); wait for it to finish, or stop it, and build again"
            ) from None
        yield
    finally:
        os.close(fd)  # releases the lock


def staging_path(version_dir: Path) -> Path:
    """Where a rebuild of ``version_dir`` (``<data_dir>/<name>/<config>/<version>``) is built: a
    sibling, so that the exchange stays within one directory and one file system, named so that
    tfds does not read it as a version and ``clear_leftovers`` removes it."""
    version_dir = Path(version_dir)
    return version_dir.with_name(f"{LEFTOVER_PREFIX}rebuild_{version_dir.name}")


def _superseded_path(version_dir: Path) -> Path:
    return version_dir.with_name(f"{SUPERSEDED_PREFIX}{version_dir.name}")


def _remove(path: Path, why: str) -> None:
    logger.info("removing %s (%s)", path, why)
    try:
        if path.is_dir() and not path.is_symlink():
            shutil.rmtree(path)
        else:
            path.unlink()
    except OSError as e:  # e.g. a dying worker of the killed build still writing into it
        logger.warning("could not remove %s (%s); the next build tries again", path, e)


def clear_leftovers(version_dir: Path) -> list[Path]:
    """Removes what killed builds left beside ``version_dir``: every ``incomplete.*`` entry of its
    config directory, and a ``superseded.*`` old version whose replacement is in place. A
    superseded version whose path is empty (a build killed between the two renames of the
    fallback swap) is renamed back instead. Returns the paths removed. Call under
    ``build_lock``: without it a running build's directories would look like leftovers."""
    version_dir = Path(version_dir)
    config_dir = version_dir.parent
    if not config_dir.is_dir():
        return []
    removed = []
    for child in sorted(config_dir.iterdir()):
        if child.name.startswith(SUPERSEDED_PREFIX):
            finished = child.with_name(child.name[len(SUPERSEDED_PREFIX) :])
            if not finished.exists():
                logger.warning("restoring %s from %s (a swap was interrupted)", finished, child)
                os.rename(child, finished)
                continue
            _remove(child, "the version that replaced it is in place")
            removed.append(child)
        elif child.name.startswith(LEFTOVER_PREFIX):
            _remove(child, "left by a build that did not finish")
            removed.append(child)
    return removed


def _exchange(a: Path, b: Path) -> bool:
    """Swaps the directories ``a`` and ``b`` atomically; False where the system cannot."""
    libc = ctypes.CDLL(None, use_errno=True)
    renameat2 = getattr(libc, "renameat2", None)
    if renameat2 is None:
        return False
    if renameat2(_AT_FDCWD, os.fsencode(a), _AT_FDCWD, os.fsencode(b), _RENAME_EXCHANGE) == 0:
        return True
    err = ctypes.get_errno()
    if err in _NO_EXCHANGE:
        return False
    raise OSError(err, f"exchanging {a} and {b}: {os.strerror(err)}")


def swap_in(staging: Path, version_dir: Path) -> None:
    """Puts the finished build at ``staging`` at ``version_dir`` and deletes what was there.

    ``version_dir`` holds a finished dataset at every instant where ``renameat2`` can exchange
    the two (module docstring); elsewhere the old one is renamed aside first, and a build killed
    in between is repaired by the next ``clear_leftovers``.
    """
    staging, version_dir = Path(staging), Path(version_dir)
    if not version_dir.exists():
        os.rename(staging, version_dir)
        return
    if _exchange(staging, version_dir):
        logger.info("%s now holds the new build", version_dir)
        _remove(staging, "the previous build, replaced")
        return
    aside = _superseded_path(version_dir)
    os.rename(version_dir, aside)
    os.rename(staging, version_dir)
    logger.info("%s now holds the new build", version_dir)
    _remove(aside, "the previous build, replaced")
