"""Training runs that do not read each other, trained at once in worker processes (``--jobs``).

    python -m tcjax.main --config=experiments/demo.py --workdir=work/demo --jobs=2

A stage's runs (its fold runs and its run on all takes) never read each other's estimates, and
a stage reads only the streams of the stages before it (tcjax.training.stages). So the runs of
:func:`tcjax.training.pipeline.train_and_evaluate` form a graph: with ``jobs`` = N, N worker
processes each take the next run whose prerequisites are trained (:func:`prerequisites`), stages
that read only the data first and a stage's run on all takes before its fold runs
(:func:`start_order`). Each worker is pinned to its own share of the
CPU cores (:func:`core_slots`) and keeps its Python, JAX and compiled steps from one run to the
next; a share of one core also tells XLA to use one thread (:data:`ONE_THREAD_XLA_FLAGS`): its
thread pool costs a small model more than it gives (the demo's ConvNet trains about 15 %
faster on one thread than on two, on a 2-core VM). A worker also writes its run's estimates,
so the parent only prepares inputs, records ``summary.json`` as runs finish, and stops every
worker when one run fails.

This is for CPU machines, where one small model does not keep the cores busy: the demo's 17
runs train in 4 min 58 s two at a time against 8 min 30 s to 9 min one after another (2-core
VM, warm compilation cache). A GPU is one device that two processes would share: there
``jobs`` must be 1.

**What it changes in the results.** A run depends only on its config, keys and data, not on
what trains beside it, and a run with the same ``jobs`` on the same machine is repeated to the
bit. But XLA's CPU code depends on how many cores the process may use: the demo's ConvNet
pinned to one core validates at 141.6 mm where the same run on two cores gives 139.4 (the
difference of the last bits, grown over 1000 steps of Adam). So ``--jobs=2`` and ``--jobs=1``
train to different, equally valid, results, as two machines do; compare runs made with the
same ``jobs``. Over a few steps they agree to float precision (tests/test_concurrent_runs.py).
"""

from __future__ import annotations

import collections
import contextlib
import logging
import multiprocessing
import multiprocessing.context
import os
import traceback
from collections.abc import Callable, Iterator, Mapping, Sequence
from multiprocessing.connection import Connection, wait
from typing import Any

from tcjax.util import progress

logger = logging.getLogger(__name__)

ONE_THREAD_XLA_FLAGS = "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1"
"""XLA's CPU backend on one thread (Eigen's pool off), for a process pinned to one core."""


def core_slots(jobs: int, cores: Sequence[int] | None = None) -> list[tuple[int, ...]]:
    """The CPU cores split into ``jobs`` disjoint shares, as even as they divide (the first
    shares get the remainder); ``cores`` defaults to those this process may run on.

    Raises ValueError when ``jobs`` is below 1 or above the number of cores.
    """
    cores = sorted(os.sched_getaffinity(0) if cores is None else cores)
    if not 1 <= jobs <= len(cores):
        raise ValueError(f"jobs: expected 1 to {len(cores)} (the CPU cores this process may "
                         f"use), got {jobs}")
    size, extra = divmod(len(cores), jobs)
    slots, start = [], 0
    for k in range(jobs):
        stop = start + size + (k < extra)
        slots.append(tuple(cores[start:stop]))
        start = stop
    return slots


def prerequisites(reads: Mapping[str, Sequence[str]], writers: Mapping[str, str]
                  ) -> dict[str, set[str]]:
    """Per stage, the stages whose runs must all be trained before any of its runs starts.

    ``reads`` maps each stage to the streams it reads; ``writers`` maps a stream to the stage
    that writes it (a stream without a writer among them, e.g. ``imu`` or the stream of a stage
    not selected this time, is assumed there already: its estimates are read from the workdir).
    """
    return {stage: {writers[s] for s in streams if s in writers and writers[s] != stage}
            for stage, streams in reads.items()}


@contextlib.contextmanager
def _environment(changes: Mapping[str, str]) -> Iterator[None]:
    """``os.environ`` with ``changes`` while the block runs (a worker process starts with it)."""
    saved = {k: os.environ.get(k) for k in changes}
    os.environ.update(changes)
    try:
        yield
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def _worker_environment(slot: tuple[int, ...]) -> dict[str, str]:
    """What a worker's environment changes: its progress bars drawn as in a log (they share the
    terminal) and, on one core, XLA's one-thread flags added to any the user set."""
    env = {progress.AS_LOG_ENV: "1"}
    if len(slot) == 1:
        env["XLA_FLAGS"] = " ".join(filter(None, (os.environ.get("XLA_FLAGS"),
                                                  ONE_THREAD_XLA_FLAGS)))
    return env


class RunFailed(RuntimeError):
    """A run failed in its worker process (its traceback is printed above)."""


def depths(needs: Mapping[str, set[str]]) -> dict[str, int]:
    """Per stage, the longest chain of prerequisites below it (0: it reads only the data)."""
    out: dict[str, int] = {}

    def depth(stage: str, seen: tuple[str, ...] = ()) -> int:
        if stage in seen:
            raise ValueError(f"stages: a cycle in what they read: {' → '.join(seen + (stage,))}")
        if stage not in out:
            out[stage] = max((depth(n, seen + (stage,)) + 1 for n in needs.get(stage, ())
                              if n in needs), default=0)
        return out[stage]

    for stage in needs:
        depth(stage)
    return out


def start_order(runs: Sequence[Any], stage_of: Callable[[Any], str],
                needs: Mapping[str, set[str]], steps_of: Callable[[Any], int]) -> list[Any]:
    """``runs`` by the depth of their stage (:func:`depths`), then the most steps first, then in
    training order. Every stage that reads only the data (the ConvNet, the CPM) starts before
    any that waits, so the long roots run beside each other instead of one after the last LSTM;
    and a stage's run on all takes starts before its fold runs, which then share the other
    cores while it trains (two folds of half the steps beside it: no core waits)."""
    depth = depths(needs)
    return sorted(runs, key=lambda run: (depth.get(stage_of(run), 0), -steps_of(run)))


def _serve(conn: Connection, cores: tuple[int, ...]) -> None:
    """A worker process: pinned to ``cores`` before anything of JAX runs (so that XLA's
    thread pool sees only them), it trains each payload it receives
    (tcjax.training.pipeline.fit_run_in_process) and answers ``("ok", None)`` or ``("error",
    text)``;
    ``None`` ends it."""
    os.sched_setaffinity(0, cores)
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    logging.getLogger("tcjax").setLevel(logging.INFO)
    from tcjax.training import pipeline  # here, after the pinning
    while (payload := conn.recv()) is not None:
        try:
            pipeline.fit_run_in_process(payload)
        except Exception as e:  # reported to the parent, which stops the others
            traceback.print_exc()
            conn.send(("error", f"{type(e).__name__}: {e}"))
        else:
            conn.send(("ok", None))
    conn.close()


class _Worker:
    """One worker process on one share of the cores, and the run it is training."""

    def __init__(self, context: multiprocessing.context.SpawnContext, slot: tuple[int, ...]):
        self.slot = slot
        self.conn, child = context.Pipe()
        with _environment(_worker_environment(slot)):
            self.process = context.Process(target=_serve, args=(child, slot), daemon=True)
            self.process.start()
        child.close()
        self.run: Any = None

    def stop(self, force: bool) -> None:
        if force:
            self.process.terminate()
        else:
            with contextlib.suppress(BrokenPipeError, OSError):
                self.conn.send(None)
        self.process.join()
        self.conn.close()


def train_concurrently(
    runs: Sequence[Any],
    stage_of: Callable[[Any], str],
    needs: Mapping[str, set[str]],
    steps_of: Callable[[Any], int],
    prepare: Callable[[Any], None],
    payload: Callable[[Any], Any],
    finished: Callable[[Any], None],
    jobs: int,
) -> None:
    """Trains ``runs`` (in training order) ``jobs`` at a time, in ``jobs`` worker processes.

    A run starts when every run of the stages ``needs[stage_of(run)]`` names has finished (runs of
    stages not among ``runs`` count as finished), in :func:`start_order` (``steps_of(run)``: its
    training steps). ``prepare(run)`` runs
    in this process first (the run's input estimates); ``payload(run)`` is sent to a worker,
    which passes it to :func:`tcjax.training.pipeline.fit_run_in_process`; ``finished(run)`` is
    called here when it succeeded. A worker keeps its Python, JAX and compiled steps from one run to
    the next (a stage's fold runs and its full run share their compiled step). The first
    failure stops every worker and raises :class:`RunFailed` naming the run.
    """
    slots = core_slots(jobs)
    pending = start_order(runs, stage_of, needs, steps_of)
    remaining = collections.Counter(stage_of(run) for run in runs)

    def ready(run: Any) -> bool:
        return not any(remaining[stage] for stage in needs.get(stage_of(run), ()))

    context = multiprocessing.get_context("spawn")
    workers = [_Worker(context, slot) for slot in slots[:max(1, min(jobs, len(runs)))]]
    failed = True
    try:
        while pending or any(w.run is not None for w in workers):
            for worker in workers:
                startable = [run for run in pending if ready(run)]
                if worker.run is None and startable:
                    run = startable[0]
                    pending.remove(run)
                    prepare(run)
                    worker.conn.send(payload(run))
                    worker.run = run
                    logger.info("%s: started on core(s) %s", _name(run),
                                ",".join(map(str, worker.slot)))
            busy = [w for w in workers if w.run is not None]
            if not busy:
                raise ValueError(f"runs {[_name(r) for r in pending]}: their prerequisites "
                                 "never finish")
            signalled = wait([w.conn for w in busy] + [w.process.sentinel for w in busy])
            for worker in busy:
                if worker.conn not in signalled:
                    if worker.process.sentinel in signalled:
                        raise RunFailed(f"{_name(worker.run)}: its worker process died (exit "
                                        f"status {worker.process.exitcode}); the other runs "
                                        "were stopped")
                    continue
                status, text = worker.conn.recv()
                run, worker.run = worker.run, None
                if status != "ok":
                    raise RunFailed(f"{_name(run)}: {text} (its traceback is printed above); "
                                    "the other runs were stopped")
                remaining[stage_of(run)] -= 1
                finished(run)
        failed = False
    finally:
        for worker in workers:
            worker.stop(force=failed)


def _name(run: Any) -> str:
    return getattr(run, "name", str(run))
