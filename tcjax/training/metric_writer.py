"""A training run's metrics, written twice: JSON lines for scripts, event files for TensorBoard.

``<run dir>/metrics.jsonl`` has one line per :meth:`MetricWriter.write`, ``{"step": k, name:
value, ...}``. ``<run dir>/tensorboard/`` gets the same values as TensorBoard scalars (tag =
name), through tensorboardX when it can be imported (``pip install -e '.[tensorboard]'``; it
needs no TensorFlow); without it only the JSON lines are written.

A resumed run opens its writer at the step of the restored checkpoint; the steps after it are
about to be redone, so their JSON lines are dropped (:func:`keep_until`). Event files are only
ever added: the resumed run writes a new one, named after the step it resumes from, so that it
sorts after the earlier ones (tensorboardX names a file by the second it was opened), and begins
it with tensorboardX's ``purge_step`` marker (a ``SessionLog.START`` event at the first redone
step). TensorBoard shows each step once: for a step written again it keeps the later file's
point (its loaders drop the points after a step that comes round again), and the marker hides
the earlier files' points from the redone steps on. A raw reader of the files
(``tf.compat.v1.train.summary_iterator``) sees every point; the test of this module applies the
same two rules.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from tcjax.util import files

logger = logging.getLogger(__name__)

JSONL_NAME = "metrics.jsonl"
TENSORBOARD_DIR = "tensorboard"


def keep_until(path: Path, step: int) -> None:
    """Drops the lines of ``path`` (JSON lines with a ``step``) after ``step``, and any line cut
    short or unreadable, rewriting the file atomically; leaves it untouched when all are kept."""
    if not path.exists():
        return
    lines = path.read_text().splitlines()
    kept = []
    for line in lines:
        try:
            entry = json.loads(line)
        except ValueError:
            continue
        if isinstance(entry, dict) and isinstance(entry.get("step"), int) and entry["step"] <= step:
            kept.append(line)
    if len(kept) < len(lines):
        logger.info("%s: %d lines after step %d (or unreadable) dropped; they are redone",
                    path, len(lines) - len(kept), step)
        files.write_lines(path, kept)


def tensorboard_writer(directory: Path, step: int) -> Any | None:
    """A tensorboardX ``SummaryWriter`` writing a new event file in ``directory``, which hides
    the points after ``step`` in the earlier ones (module docstring); None when tensorboardX
    cannot be imported."""
    try:
        from tensorboardX import SummaryWriter
    except ImportError:
        return None
    return SummaryWriter(str(directory), purge_step=step + 1,
                         filename_suffix=f".after_step{step:09d}")


class MetricWriter:
    """Appends a run's metrics to ``directory/metrics.jsonl`` and, with tensorboardX, to
    ``directory/tensorboard/``.

    Opened at ``step`` (the restored checkpoint's, 0 for a fresh run), it first drops what an
    interrupted run logged after that step (see the module docstring). Close it (or use it as a
    context manager) to flush the event file. ``enabled=False`` (every process of a
    multi-process run but process 0, tcjax.training.distributed) touches no file and writes nothing.
    """

    def __init__(self, directory: Path, step: int = 0, enabled: bool = True):
        self.path = directory / JSONL_NAME
        self.enabled = enabled
        self.tensorboard = None
        if enabled:
            directory.mkdir(parents=True, exist_ok=True)
            keep_until(self.path, step)
            self.tensorboard = tensorboard_writer(directory / TENSORBOARD_DIR, step)
        self.tensorboard_dir = None if self.tensorboard is None else directory / TENSORBOARD_DIR

    def write(self, step: int, values: Mapping[str, float]) -> None:
        """One JSON line ``{"step": step, **values}``, and one scalar per value at ``step``."""
        if not self.enabled:
            return
        with self.path.open("a") as f:
            f.write(json.dumps({"step": step, **values}) + "\n")
        if self.tensorboard is not None:
            for name, value in values.items():
                self.tensorboard.add_scalar(name, value, step)

    def close(self) -> None:
        """Flushes and closes the event file; the JSON lines are written as they come."""
        if self.tensorboard is not None:
            self.tensorboard.close()
            self.tensorboard = None

    def __enter__(self) -> MetricWriter:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()
