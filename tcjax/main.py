"""Train the paper's stages from an experiment config.

    python -m tcjax.main --config=experiments/demo.py --workdir=work/demo \
        [--config.pvh.train.learning_rate=3e-4 ...] [--stages=pvh,lstm,fusion] [--jobs=2]

``--stages=pvh,lstm`` is short for ``--config.stages=pvh --config.stages=lstm`` (a tuple field
takes one value per repeated flag, or a Python literal: ``--config.stages="('pvh', 'lstm')"``).
The config is locked: an override of a key that does not exist, or of the wrong type, fails
before anything runs. Rerunning the same command resumes where it stopped. ``--jobs=N`` trains
up to N runs whose inputs are ready at once on a CPU machine (tcjax.training.concurrent_runs).

Many JAX processes (tcjax.training.distributed; docs/scale.md, "Training on many JAX processes"):
every process runs this same command, told its place by ``--coordinator_address``,
``--num_processes`` and ``--process_id``, by ``JAX_COORDINATOR_ADDRESS``, or by ``srun``
(SLURM); ``--distributed=on`` lets JAX detect them (Cloud TPU). ``python -m tcjax.launch
--nproc=2 -- <these flags>`` starts several on one machine.
"""

from __future__ import annotations

import logging

from absl import app, flags
from absl import logging as absl_logging
from ml_collections import config_flags

from tcjax.training import distributed, pipeline

_CONFIG = config_flags.DEFINE_config_file(
    "config", None, "Experiment config file, e.g. experiments/demo.py[:arg].", lock_config=True)
_WORKDIR = flags.DEFINE_string("workdir", None, "Directory for checkpoints, caches and metrics.")
_STAGES = flags.DEFINE_list(
    "stages", None, "Comma-separated subset of pvh,lstm,fusion; overrides config.stages.")
_JOBS = flags.DEFINE_integer(
    "jobs", 1, "Train up to this many runs whose inputs are ready at once, each in its own "
    "process on its share of the CPU cores (tcjax.training.concurrent_runs): the same "
    "results, sooner on a CPU machine. 1: one after another, in this process.")
_DISTRIBUTED = flags.DEFINE_enum(
    "distributed", "auto", distributed.MODES,
    "Start multi-controller JAX: auto (when the flags below, JAX_COORDINATOR_ADDRESS or a SLURM "
    "step of several tasks say so), on (always; JAX detects what is not given: Cloud TPU, "
    "SLURM, Open MPI), off.")
_COORDINATOR = flags.DEFINE_string(
    "coordinator_address", None, "host:port where process 0 serves the coordination service.")
_NUM_PROCESSES = flags.DEFINE_integer("num_processes", None, "How many processes take part.")
_PROCESS_ID = flags.DEFINE_integer("process_id", None, "This process's number, 0 first.")
_HEARTBEAT = flags.DEFINE_integer(
    "heartbeat_timeout_s", distributed.DEFAULT_HEARTBEAT_TIMEOUT_S,
    "Seconds without a heartbeat after which a process counts as dead and every process stops.")
flags.mark_flags_as_required(["config", "workdir"])


def main(argv: list[str]) -> None:
    if len(argv) > 1:
        raise app.UsageError(f"unexpected arguments: {argv[1:]}")
    # Orbax and grain log every save and read at INFO; keep ours, quieten theirs.
    absl_logging.set_verbosity(absl_logging.WARNING)
    try:
        distributed.initialize(_DISTRIBUTED.value, _COORDINATOR.value, _NUM_PROCESSES.value,
                               _PROCESS_ID.value, _HEARTBEAT.value)
    except ValueError as e:
        raise app.UsageError(str(e)) from e
    # One process's log says it all; the others report only warnings and errors.
    logging.getLogger("tcjax").setLevel(logging.INFO if distributed.is_primary()
                                        else logging.WARNING)
    config = _CONFIG.value
    if _STAGES.value is not None:
        config.stages = tuple(s for s in _STAGES.value if s)
    summary = pipeline.train_and_evaluate(config, _WORKDIR.value, jobs=_JOBS.value)
    logging.getLogger("tcjax.main").info(
        "validation MPJPE per run (mm): %s; the runs' checkpoints and metrics, predictions/ and "
        "summary.json in %s", {name: s["val_mpjpe_mm"] for name, s in summary["stages"].items()},
        _WORKDIR.value)


if __name__ == "__main__":
    app.run(main)
