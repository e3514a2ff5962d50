"""Training on many JAX processes (multi-controller JAX): start-up, who writes, who reads what.

Every process runs the same program on its own devices; :func:`tcjax.training.trainer.make_mesh`
lays all processes' devices on one ``data`` axis, and the jitted step is the one-process step. What
changes is around it:

* **Start-up.** :func:`initialize` calls ``jax.distributed.initialize`` when the launcher says
  so (:func:`wanted`): flags, ``JAX_COORDINATOR_ADDRESS``, a SLURM step of several tasks, or
  ``--distributed=on`` to let JAX detect the rest (Cloud TPU, SLURM, Open MPI).
* **Reading.** Process ``p`` reads only the rows of each global batch that its devices hold
  (:func:`local_rows`), so the global batch, its order and the step keys are those of one
  process with the same number of devices.
* **Writing.** Files (caches, estimates, predictions, ``summary.json``, ``fingerprint.json``,
  metrics) are written by process 0 alone (:func:`on_primary`), and the others wait for them;
  orbax's checkpoint manager is called by every process with the same arguments and
  coordinates itself (process 0 writes the metadata; each array's shards are written by a
  process that holds them, a replicated array once).
* **Gathering.** Predictions sharded over the mesh are gathered into every process
  (:func:`gather`) before they are scored or written.

A process that dies (``kill -9``, a lost host) stops the others: the coordination service
misses its heartbeats for ``heartbeat_timeout_s`` and terminates every process, which then
exits; relaunching all of them resumes from the latest checkpoint (docs/failures.md).
"""

from __future__ import annotations

import logging
import os
from collections.abc import Callable, Mapping

import jax
import numpy as np
from jax.experimental import multihost_utils

logger = logging.getLogger(__name__)

MODES = ("auto", "on", "off")
"""``--distributed``: ``auto`` starts when the launcher says so (:func:`wanted`), ``on`` always
(JAX detects what the flags leave out), ``off`` never."""

DEFAULT_HEARTBEAT_TIMEOUT_S = 100
"""JAX's own default: how long a silent process counts as alive."""


def _slurm_tasks(environ: Mapping[str, str]) -> int:
    """The number of tasks of the ``srun`` step this process is one of (1 outside one).

    Not ``SLURM_NTASKS``: a batch script run without ``srun`` has the allocation's count there
    but is one process, which would wait for the others for ever."""
    return int(environ.get("SLURM_STEP_NUM_TASKS", "1"))


def wanted(mode: str, coordinator_address: str | None, num_processes: int | None,
           process_id: int | None, environ: Mapping[str, str] = os.environ) -> bool:
    """Whether to call ``jax.distributed.initialize``; ValueError naming the flag for flags that
    contradict each other.

    ``auto`` starts when any of ``--coordinator_address``, ``--num_processes``,
    ``--process_id`` is given, when ``JAX_COORDINATOR_ADDRESS`` is set, or inside a SLURM step
    of more than one task (``srun --ntasks=N``); ``on`` always; ``off`` never, and refuses those
    flags.
    """
    if mode not in MODES:
        raise ValueError(f"--distributed: expected one of {MODES}, got {mode!r}")
    given = [name for name, value in (("--coordinator_address", coordinator_address),
                                      ("--num_processes", num_processes),
                                      ("--process_id", process_id)) if value is not None]
    if mode == "off":
        if given:
            raise ValueError(f"--distributed=off contradicts {', '.join(given)}: drop them, or "
                             "use --distributed=auto")
        return False
    if num_processes is not None and num_processes < 1:
        raise ValueError(f"--num_processes: expected a positive integer, got {num_processes}")
    if process_id is not None and process_id < 0:
        raise ValueError(f"--process_id: expected an integer >= 0, got {process_id}")
    if num_processes is not None and process_id is not None and process_id >= num_processes:
        raise ValueError(f"--process_id={process_id} must be below --num_processes="
                         f"{num_processes} (processes count from 0)")
    if coordinator_address is not None and not coordinator_address.rpartition(":")[2].isdigit():
        raise ValueError(f"--coordinator_address: expected host:port (process 0's host), got "
                         f"{coordinator_address!r}")
    detected = "JAX_COORDINATOR_ADDRESS" in environ or _slurm_tasks(environ) > 1
    if (num_processes is not None or process_id is not None) and not (
            coordinator_address is not None or detected or mode == "on"):
        raise ValueError(f"{', '.join(given)} given without --coordinator_address (or "
                         "JAX_COORDINATOR_ADDRESS, or a SLURM step): every process must be "
                         "told where process 0 listens, e.g. --coordinator_address=host:1234")
    return mode == "on" or bool(given) or detected


def initialize(mode: str = "auto", coordinator_address: str | None = None,
               num_processes: int | None = None, process_id: int | None = None,
               heartbeat_timeout_s: int = DEFAULT_HEARTBEAT_TIMEOUT_S) -> bool:
    """Starts multi-controller JAX when :func:`wanted` says so; returns whether it did.

    Call it before anything touches a JAX device. The flags left None are JAX's to detect
    (SLURM, Cloud TPU, Open MPI); JAX waits up to 5 minutes for all processes to join.
    """
    if not wanted(mode, coordinator_address, num_processes, process_id):
        return False
    if heartbeat_timeout_s < 1:
        raise ValueError(f"--heartbeat_timeout_s: expected >= 1 second, got {heartbeat_timeout_s}")
    jax.distributed.initialize(coordinator_address, num_processes, process_id,
                               heartbeat_timeout_seconds=heartbeat_timeout_s)
    logger.info("process %d of %d: %d local of %d devices", jax.process_index(),
                jax.process_count(), jax.local_device_count(), jax.device_count())
    return True


def is_primary() -> bool:
    """Whether this process writes the run's files (process 0; the only one of a plain run)."""
    return jax.process_index() == 0


def on_primary(name: str, write: Callable[[], object]) -> None:
    """Runs ``write`` (which writes files) on process 0 alone; every process returns once it has
    finished, so the files can then be read anywhere.

    One process: just ``write()``. Several: process 0's error is raised there, and every other
    process raises RuntimeError naming ``name`` instead of waiting forever.
    """
    if jax.process_count() == 1:
        write()
        return
    error = None
    if is_primary():
        try:
            write()
        except Exception as e:  # handed on below, after the others have heard of it
            error = e
    # A collective that every process joins: both the barrier and the news of a failure.
    failed = int(multihost_utils.broadcast_one_to_all(np.int32(error is not None)))
    if error is not None:
        raise error
    if failed:
        raise RuntimeError(f"{name}: process 0 failed (its log says why); process "
                           f"{jax.process_index()} stops too")


def local_rows(sharding: jax.sharding.Sharding, rows: int) -> tuple[int, int]:
    """``(start, stop)``: the rows of a ``rows``-row batch that this process's devices hold
    under ``sharding`` (split on axis 0).

    Raises ValueError when they are not one contiguous block (a mesh whose ``data`` axis
    interleaves the processes' devices), which the loaders cannot read as one slice.
    """
    spans = sorted({(index[0].indices(rows)[:2])
                    for index in sharding.addressable_devices_indices_map((rows,)).values()})
    start, stop = spans[0][0], spans[-1][1]
    if sum(b - a for a, b in spans) != stop - start or any(
            b1 != a2 for (_, b1), (a2, _) in zip(spans, spans[1:], strict=False)):
        raise ValueError(f"process {jax.process_index()}: its devices hold the rows {spans} of "
                         "a batch, not one block; lay the mesh's devices out process by process")
    return start, stop


def gather(x: jax.Array) -> np.ndarray:
    """The whole of a global array (e.g. predictions sharded over the ``data`` axis) in every
    process, as NumPy."""
    if x.is_fully_addressable:
        return np.asarray(x)
    return np.asarray(multihost_utils.process_allgather(x, tiled=True))


def primary_says(flags: np.ndarray) -> np.ndarray:
    """Process 0's ``flags`` (a small bool array) in every process: for decisions read off the
    files (is an output there yet?) that every process must take alike, since a shared file
    system may show one process a file later than another."""
    if jax.process_count() == 1:
        return np.asarray(flags, bool)
    return np.asarray(multihost_utils.broadcast_one_to_all(np.asarray(flags, bool)), bool)
