"""Building many sequences: ``SequenceStore`` and the pool of worker processes behind it.

``SequenceStore`` builds the sequences a split needs (``sequence.build_sequence``), in a pool of
spawned worker processes with a progress bar, keeps those another split will need again (``test``
and ``test_seen`` share sequences) and deletes the rest as soon as they are written. A failure in
any worker stops the others at their next chunk and surfaces as ``SequenceBuildError`` naming the
sequence; so does a worker killed by a signal (out of memory, SIGBUS): each sequence being built
leaves a marker file naming it until its build returns. A parent killed outright takes its
workers with it (a watchdog thread in each). Before a split is built, the scratch filesystem's
free space is checked against the split's scratch files and stored examples.

What a worker runs (``_init_worker``, ``build_reporting``) is a module-level function here, so
that the spawned processes find it by importing ``data_pipelines.total_capture.pool``; the Beam
path (``beam_build``) runs ``build_reporting`` in its workers too.
"""

from __future__ import annotations

import collections
import concurrent.futures
import functools
import multiprocessing
import os
import queue
import shutil
import threading
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path
from typing import Any

import cv2
import tqdm

from data_pipelines.total_capture import scratch
from data_pipelines.total_capture.options import BuildOptions
from data_pipelines.total_capture.sequence import BuiltSequence, SharedCentres, build_sequence
from data_pipelines.total_capture.skeletons import SubjectSkeleton
from tcjax.data.protocol import sequence_label
from tcjax.formats import totalcapture as tc
from tcjax.streams.capture import read_rig
from tcjax.streams.volumes import matte_size
from tcjax.util.progress import bar_options

# ----------------------------------------------------------------------------- in a worker


class SequenceBuildError(RuntimeError):
    """A sequence failed to build; the message names the sequence and, for bad input, the file.

    A plain one-message exception, so it crosses the worker pool intact (``FormatError`` takes
    three arguments and would not unpickle).
    """


_PROGRESS: Any = None  # a worker's queue of finished frame counts (set by _init_worker)
_STOP: Any = None  # an event the parent sets to cancel the workers' sequences


def _exit_with_parent(parent: int) -> None:
    # A build killed outright (SIGKILL) cannot stop its workers, busy or idle; they stop here.
    while os.getppid() == parent:
        time.sleep(1.0)
    os._exit(1)


def _init_worker(progress: Any, stop: Any, parent: int) -> None:
    """Worker setup: report progress through ``progress``, give up a sequence once ``stop`` is
    set, exit when ``parent`` (the pid that started the pool; it may already be gone) dies; one
    thread for OpenCV, and no GPU memory preallocation (the workers share one device)."""
    global _PROGRESS, _STOP
    _PROGRESS, _STOP = progress, stop
    threading.Thread(target=_exit_with_parent, args=(parent,), daemon=True).start()
    os.environ.setdefault("XLA_PYTHON_CLIENT_PREALLOCATE", "false")
    cv2.setNumThreads(1)
    progress.put((_WORKER, os.getpid()))


_WORKER, _FRAMES = "worker", "frames"  # the kinds of message a worker puts on its queue


def _report_to_parent(n: int) -> None:
    if _STOP.is_set():
        raise SequenceBuildError("cancelled: another sequence failed or the build was stopped")
    _PROGRESS.put((_FRAMES, n))


def build_reporting(
    build: Callable[..., BuiltSequence],
    entry: tc.SequenceEntry,
    calibration: Path,
    skeleton: SubjectSkeleton,
    options: BuildOptions,
    out_dir: Path,
    progress: Callable[[int], None] | None = None,
) -> BuiltSequence:
    """``build`` (``build_sequence``'s signature) with errors turned into
    ``SequenceBuildError``; progress goes to ``progress``, else to the worker's queue. While it
    runs, ``building_marker(out_dir)`` holds the sequence's label, so that a worker that dies
    (a signal: no exception to carry the sequence's name) leaves the name behind."""
    if progress is None and _PROGRESS is not None:
        progress = _report_to_parent
    marker = building_marker(out_dir)
    try:
        marker.write_text(f"{sequence_label(entry)}\n")
        return build(entry, calibration, skeleton, options, out_dir, progress=progress)
    except Exception as e:  # any failure, so that it names the sequence wherever it was raised
        raise SequenceBuildError(f"{sequence_label(entry)}: {type(e).__name__}: {e}") from e
    finally:
        marker.unlink(missing_ok=True)


def building_marker(out_dir: Path) -> Path:
    """The file beside a sequence's scratch directory that exists while a process builds it."""
    return out_dir.with_name(f"{out_dir.name}.building")


# ----------------------------------------------------------------------------- in the parent


def expected_frames(entry: tc.SequenceEntry) -> int:
    """The aligned length a sequence will have (the shortest stream the index counted), for
    progress bars; 0 when a stream is missing (the build then stops on it)."""
    counts = [
        n for s, n in entry.frame_counts.items() if s in ("gt_pos", "gt_ori", "imu")
        or s.startswith("cam")
    ]  # fmt: skip
    return min(counts, default=0)


IN_FLIGHT_PER_WORKER = 2
"""Sequences submitted per worker at most, so finished-but-unwritten ones stay few on disk."""


def peak_scratch_bytes(kept: Sequence[int], released: Sequence[int], in_flight: int) -> int:
    """The most scratch bytes a split's builds hold at once: all sequences ``kept`` for another
    split, and the largest ``in_flight`` of those ``released`` once written (bytes each)."""
    return sum(kept) + sum(sorted(released, reverse=True)[:in_flight])


class SequenceStore:
    """Builds sequences on demand and hands them out, each until its last user is done.

    Args:
      calibration: the capture's ``calibration.cal``.
      skeletons: subject → its skeleton (``subject_skeletons``), for every subject built.
      options: how frames become examples.
      scratch_dir: where built sequences wait to be written (created; removed by ``close``).
      uses: sequence label → how many splits will ask for it; a sequence is deleted from scratch
        once handed out that many times, so only sequences shared by splits stay on disk.
      num_workers: processes building sequences in parallel; 1 builds in this process.
      build: what builds one sequence, ``build_sequence`` or a function of its signature
        (module-level, so that the spawned workers can import it).
      centres_dir: a ``SharedCentres`` directory the builds read and save performer centres in
        (``build`` must then take ``build_sequence``'s ``centres``); None: each build finds its
        own.
    """

    def __init__(
        self,
        calibration: Path,
        skeletons: Mapping[int, SubjectSkeleton],
        options: BuildOptions,
        scratch_dir: Path,
        uses: Mapping[str, int],
        num_workers: int = 1,
        build: Callable[..., BuiltSequence] = build_sequence,
        centres_dir: Path | None = None,
    ):
        if num_workers < 1:
            raise ValueError(f"num_workers: expected at least 1, got {num_workers}")
        self.calibration = Path(calibration)
        self.skeletons = dict(skeletons)
        self.options = options
        self.scratch_dir = Path(scratch_dir)
        self.num_workers = num_workers
        if centres_dir is not None:
            Path(centres_dir).mkdir(parents=True, exist_ok=True)
            build = functools.partial(build, centres=SharedCentres(centres_dir))
        self.build = build
        self.reports: dict[str, Mapping[str, Any]] = {}
        self._uses = collections.Counter(uses)
        self._built: dict[str, BuiltSequence] = {}
        self.scratch_dir.mkdir(parents=True, exist_ok=True)

    def iter_built(
        self, entries: Sequence[tc.SequenceEntry], desc: str = ""
    ) -> Iterator[BuiltSequence]:
        """Every entry built (in the order they finish), reusing those already built.

        Raises OSError naming the scratch directory, before building anything, when its
        filesystem cannot hold the scratch files and stored examples (``check_space``)."""
        todo = [e for e in entries if sequence_label(e) not in self._built]
        self.check_space(entries, todo)
        for entry in entries:
            label = sequence_label(entry)
            if label in self._built:
                yield self._built[label]
                self._release(label)
        for built in self._build(todo, desc):
            self._built[built.label] = built
            self.reports[built.label] = built.report
            yield built
            self._release(built.label)

    def check_space(
        self, entries: Sequence[tc.SequenceEntry], todo: Sequence[tc.SequenceEntry]
    ) -> None:
        """OSError (ENOSPC) naming the scratch directory unless its filesystem has room for the
        ``todo`` sequences' scratch files at their peak (``peak_scratch_bytes``) and the stored
        examples of all ``entries`` (a lower bound: ``scratch.frame_bytes``), the dataset being
        written beside the scratch space. Frames are ``expected_frames``."""
        if not entries:
            return
        numbers, cams = read_rig(self.calibration, self.options)
        hw = matte_size(int(cams[0].height), int(cams[0].width), self.options.matte_width)
        out, grid, C = self.options.output, self.options.grid_size, len(numbers)
        S = self.options.crop_px
        _, stored = scratch.frame_bytes(out, grid, hw, C, S)
        sizes = {sequence_label(e): scratch.scratch_bytes(expected_frames(e), out, grid, hw, C, S)
                 for e in todo}  # fmt: skip
        kept = [n for label, n in sizes.items() if self._uses[label] > 1]
        released = [n for label, n in sizes.items() if self._uses[label] <= 1]
        in_flight = 1 if min(self.num_workers, len(todo)) <= 1 else (
            IN_FLIGHT_PER_WORKER * self.num_workers)  # fmt: skip
        frames = sum(expected_frames(e) for e in entries)
        scratch.check_free_space(
            self.scratch_dir,
            peak_scratch_bytes(kept, released, in_flight) + frames * stored,
            f"{len(todo)} sequences' scratch files and {frames} stored examples",
        )

    def close(self) -> None:
        """Removes the scratch directory and everything still in it."""
        self._built.clear()
        shutil.rmtree(self.scratch_dir, ignore_errors=True)

    def _release(self, label: str) -> None:
        self._uses[label] -= 1
        if self._uses[label] <= 0:
            shutil.rmtree(self._built.pop(label).directory, ignore_errors=True)

    def _skeleton(self, entry: tc.SequenceEntry) -> SubjectSkeleton:
        if entry.subject not in self.skeletons:
            raise ValueError(
                f"skeletons: no skeleton for s{entry.subject} (have {sorted(self.skeletons)})"
            )
        return self.skeletons[entry.subject]

    def _out_dir(self, entry: tc.SequenceEntry) -> Path:
        return self.scratch_dir / f"s{entry.subject}_{entry.sequence}"

    def _build(self, todo: Sequence[tc.SequenceEntry], desc: str) -> Iterator[BuiltSequence]:
        if not todo:
            return
        bar = tqdm.tqdm(
            total=sum(expected_frames(e) for e in todo),
            desc=f"{desc}: building {len(todo)} sequences" if desc else "building sequences",
            unit=" frame sets",
            leave=False,
            **bar_options(),
        )
        with bar:
            workers = min(self.num_workers, len(todo))
            if workers <= 1:
                for entry in todo:
                    yield build_reporting(
                        self.build, entry, self.calibration, self._skeleton(entry), self.options,
                        self._out_dir(entry), bar.update,
                    )  # fmt: skip
            else:
                yield from self._build_in_pool(todo, workers, bar)

    def _build_in_pool(
        self, todo: Sequence[tc.SequenceEntry], workers: int, bar: tqdm.tqdm
    ) -> Iterator[BuiltSequence]:
        pool, progress, stop = _start_pool(workers)
        waiting = list(todo)
        pending: set[concurrent.futures.Future] = set()
        # The pool's own thread notices a dead worker only when something wakes it, and it can
        # miss one spawned after it last woke (CPython 3.11: the second of two workers); so the
        # workers report their pids and a worker gone from this process's children is caught
        # here, within a poll.
        worker_pids: set[int] = set()
        finished = False
        try:
            while waiting or pending:
                # Keep every worker busy while this process writes what is done, but no more
                # than that in flight, so finished-but-unwritten sequences stay few on disk.
                while waiting and len(pending) < IN_FLIGHT_PER_WORKER * workers:
                    entry = waiting.pop(0)
                    pending.add(
                        pool.submit(
                            build_reporting,
                            self.build,
                            entry,
                            self.calibration,
                            self._skeleton(entry),
                            self.options,
                            self._out_dir(entry),
                        )
                    )
                done, pending = concurrent.futures.wait(
                    pending, timeout=0.5, return_when=concurrent.futures.FIRST_COMPLETED
                )
                worker_pids |= _drain(progress, bar)
                for future in done:
                    yield self._result(future)
                if worker_pids - {p.pid for p in multiprocessing.active_children()}:
                    raise self._dead_worker_error()
            finished = True
        finally:
            # On failure or interruption, workers stop at their next chunk; wait for that, so
            # none writes into the scratch space after it is removed.
            if not finished:
                stop.set()
            pool.shutdown(wait=True, cancel_futures=True)
            _drain(progress, bar)

    def _result(self, future: concurrent.futures.Future) -> BuiltSequence:
        """The future's sequence; a dead worker (``BrokenProcessPool``) becomes a
        ``SequenceBuildError`` naming the sequences that were being built when it died."""
        try:
            return future.result()
        except BrokenProcessPool as e:
            raise self._dead_worker_error() from e

    def _dead_worker_error(self) -> SequenceBuildError:
        """The error for a worker that died: it names the sequences whose builds had begun and
        not returned (their ``building_marker`` files)."""
        labels = sorted(p.read_text().strip() for p in self.scratch_dir.glob("*.building"))
        return SequenceBuildError(
            f"{', '.join(labels) or 'a sequence'}: a worker process died while building "
            f"{'it' if len(labels) == 1 else 'one of them'} (killed by a signal: out of "
            "memory, SIGBUS, or killed from outside); rerun with TCJAX_DATASET_WORKERS=1 "
            "to build in one process and see the failure there"
        )


def _start_pool(workers: int) -> tuple[concurrent.futures.ProcessPoolExecutor, Any, Any]:
    """A pool of ``workers`` spawned processes set up by ``_init_worker``, with the queue they
    report finished frame counts to and the event that cancels their sequences."""
    # spawn, not fork: the parent may hold JAX/XLA threads, which fork does not survive.
    ctx = multiprocessing.get_context("spawn")
    progress, stop = ctx.Queue(), ctx.Event()
    pool = concurrent.futures.ProcessPoolExecutor(
        workers,
        mp_context=ctx,
        initializer=_init_worker,
        initargs=(progress, stop, os.getpid()),
    )
    return pool, progress, stop


def _drain(progress: Any, bar: tqdm.tqdm) -> set[int]:
    """Moves the workers' finished frame counts onto ``bar``; returns the pids of the workers
    that reported starting."""
    started = set()
    while True:
        try:
            kind, value = progress.get_nowait()
        except queue.Empty:
            return started
        if kind == _WORKER:
            started.add(value)
        else:
            bar.update(value)


def default_num_workers() -> int:
    """Worker processes for a build: ``TCJAX_DATASET_WORKERS`` if set, else the CPU count."""
    value = os.environ.get("TCJAX_DATASET_WORKERS")
    if value is None:
        return os.cpu_count() or 1
    if not value.isdigit() or int(value) < 1:
        raise ValueError(f"TCJAX_DATASET_WORKERS: expected a positive integer, got {value!r}")
    return int(value)
