"""Training runs that do not read each other, trained at once in worker processes (``--jobs``).

    python -m tcjax.main --config=experiments/demo.py --workdir=work/demo --jobs=2

:func:`train_concurrently` knows runs only through the callables it is given: the stage each
run belongs to, the stages a stage waits for (``needs``: every run of those must have finished
before any of its runs starts; tcjax.training.run_plan works them out from the streams the
stages read), and the function that trains one run in a worker, a module-level ``target`` that
is sent a picklable ``payload(run)`` (tcjax.training.pipeline gives ``fit_run_in_process`` and
its ``RunPayload``). It imports nothing of the pipeline.

**Order.** The stages and what they wait for form a graph (``graphlib.TopologicalSorter``): a
stage becomes ready when the stages it needs are done, and a stage is done when its last run
has finished. With ``jobs`` = N, N worker processes each take the first ready run in
:func:`start_order`: the stages that need nothing (the ConvNet, the CPM) first, so the long
roots train beside each other instead of one after the last LSTM, and within a depth the runs
with the most steps first, so a stage's run on all takes trains while its shorter fold runs
share the other cores.

**Workers.** Each worker is pinned to its own share of the CPU cores (:func:`core_slots`,
``os.sched_setaffinity``) before JAX makes its CPU client, so that XLA's thread pool sees only
those cores; on a share of one core XLA also runs on one thread (:data:`ONE_THREAD_XLA_FLAGS`),
since threads on one core can only take turns. A worker keeps its Python, JAX and compiled
steps from one run to the next (a stage's fold runs and its full run share their compiled
step) and writes its run's estimates, so the parent only prepares inputs (``prepare``), records
results as runs finish (``finished``) and stops every worker when one run fails.

**Why the workers are made by hand.** ``concurrent.futures.ProcessPoolExecutor`` with a spawn
context and an initializer would keep its workers between calls, and an initializer that takes
a distinct share of the cores from a queue could pin each. But on Python 3.11 to 3.13 it cannot
stop a call that is running: after a failure ``shutdown(cancel_futures=True)`` drops the runs
not started and waits for the running ones, each a whole training run; and a worker that dies
(killed for memory) breaks the pool for every call at once, without saying which run it was
training. So each worker is a ``multiprocessing`` process with a pipe of its own, which the
parent can terminate and whose death names its run.

This is for CPU machines, where one small model does not keep all the cores busy. A GPU is one
device that two processes would share: there ``jobs`` must be 1.

**What it changes in the results.** A run depends only on its config, keys and data, not on
what trains beside it, and a run with the same ``jobs`` on the same machine is repeated to the
bit. But XLA's CPU code depends on how many cores the process may use (how its reductions are
split between threads), so a run pinned to one core and the same run on two differ in their
last bits, and training grows that difference over its steps. So ``--jobs=2`` and ``--jobs=1``
train to different, equally valid, results, as two machines do; compare runs made with the
same ``jobs``. Over a few steps they agree to float precision (tests/test_concurrent_runs.py).
"""

from __future__ import annotations

import collections
import contextlib
import graphlib
import logging
import multiprocessing
import multiprocessing.context
import os
import pickle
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


def _sorter(needs: Mapping[str, set[str]]) -> graphlib.TopologicalSorter:
    """The stages of ``needs`` and, of what each needs, the stages among them; ValueError
    naming a cycle."""
    sorter = graphlib.TopologicalSorter(
        {stage: {n for n in wanted if n in needs} for stage, wanted in needs.items()})
    try:
        sorter.prepare()
    except graphlib.CycleError as e:
        raise ValueError(f"stages: a cycle in what they read: {' → '.join(e.args[1])}") from e
    return sorter


def depths(needs: Mapping[str, set[str]]) -> dict[str, int]:
    """Per stage, the longest chain of prerequisites below it (0: it reads only the data).
    Prerequisites that are not keys of ``needs`` are taken as done. ValueError naming a
    cycle."""
    sorter, out = _sorter(needs), {}
    while sorter.is_active():
        for stage in sorter.get_ready():
            out[stage] = max((out[n] + 1 for n in needs[stage] if n in needs), default=0)
            sorter.done(stage)
    return {stage: out[stage] for stage in needs}


def start_order(runs: Sequence[Any], stage_of: Callable[[Any], str],
                needs: Mapping[str, set[str]], steps_of: Callable[[Any], int]) -> list[Any]:
    """``runs`` by the depth of their stage (:func:`depths`), then the most steps first, then in
    the order given (module docstring, "Order")."""
    depth = depths(needs)
    return sorted(runs, key=lambda run: (depth.get(stage_of(run), 0), -steps_of(run)))


def _serve(conn: Connection, cores: tuple[int, ...]) -> None:
    """A worker process: pinned to ``cores`` before anything of JAX runs (so that XLA's thread
    pool sees only them), it receives the function that trains a run (unpickling it imports its
    module, after the pinning), calls it on each payload it receives and answers ``("ok",
    None)`` or ``("error", text)``; ``None`` ends it."""
    os.sched_setaffinity(0, cores)
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    logging.getLogger("tcjax").setLevel(logging.INFO)
    target = conn.recv()
    while (payload := conn.recv()) is not None:
        try:
            target(payload)
        except Exception as e:  # reported to the parent, which stops the others
            traceback.print_exc()
            conn.send(("error", f"{type(e).__name__}: {e}"))
        else:
            conn.send(("ok", None))
    conn.close()


class _Worker:
    """One worker process on one share of the cores, and the run it is training."""

    def __init__(self, context: multiprocessing.context.SpawnContext, slot: tuple[int, ...],
                 target: Callable[[Any], None]):
        self.slot = slot
        self.conn, child = context.Pipe()
        with _environment(_worker_environment(slot)):
            self.process = context.Process(target=_serve, args=(child, slot), daemon=True)
            self.process.start()
        child.close()
        self.conn.send(target)
        self.run: Any = None

    def stop(self, force: bool) -> None:
        if force:
            self.process.terminate()
        else:
            with contextlib.suppress(BrokenPipeError, OSError):
                self.conn.send(None)
        self.process.join()
        self.conn.close()


def _check_target(target: Callable[[Any], None]) -> None:
    """``target`` must pickle (by reference: a module-level function) to reach a worker."""
    try:
        pickle.dumps(target)
    except (pickle.PicklingError, AttributeError, TypeError) as e:
        raise ValueError(f"target: {target!r} cannot be sent to a worker process ({e}); give a "
                         "module-level function") from e


def train_concurrently(
    runs: Sequence[Any],
    stage_of: Callable[[Any], str],
    needs: Mapping[str, set[str]],
    steps_of: Callable[[Any], int],
    prepare: Callable[[Any], None],
    target: Callable[[Any], None],
    payload: Callable[[Any], Any],
    finished: Callable[[Any], None],
    jobs: int,
) -> None:
    """Trains ``runs`` (in training order) ``jobs`` at a time, in ``jobs`` worker processes.

    A run starts when every run of the stages ``needs[stage_of(run)]`` names has finished (runs
    of stages not among ``runs`` count as finished), in :func:`start_order` (``steps_of(run)``:
    its training steps). ``prepare(run)`` runs in this process first (the run's input
    estimates); then a worker calls ``target(payload(run))``: ``target`` a module-level
    function, ``payload(run)`` picklable. ``finished(run)`` is called here when it succeeded.
    The first failure stops every worker and raises :class:`RunFailed` naming the run; a
    ``target`` that does not pickle, or a cycle in ``needs``, raises ValueError before any
    worker starts.
    """
    _check_target(target)
    slots = core_slots(jobs)
    stages = {stage_of(run): needs.get(stage_of(run), set()) for run in runs}
    sorter = _sorter(stages)
    ready = set(sorter.get_ready())
    pending = start_order(runs, stage_of, needs, steps_of)
    remaining = collections.Counter(stage_of(run) for run in runs)
    context = multiprocessing.get_context("spawn")
    workers = [_Worker(context, slot, target) for slot in slots[:max(1, min(jobs, len(runs)))]]
    failed = True
    try:
        while pending or any(w.run is not None for w in workers):
            for worker in workers:
                startable = [run for run in pending if stage_of(run) in ready]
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
                stage = stage_of(run)
                remaining[stage] -= 1
                if not remaining[stage]:
                    sorter.done(stage)
                    ready |= set(sorter.get_ready())
                finished(run)
        failed = False
    finally:
        for worker in workers:
            worker.stop(force=failed)


def _name(run: Any) -> str:
    return getattr(run, "name", str(run))
