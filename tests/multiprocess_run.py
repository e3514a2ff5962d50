"""One process of a test training run, alone or as one of several JAX processes.

    python -m tests.multiprocess_run WORKDIR LAYOUT.json [--coordinator_address=localhost:PORT
        --num_processes=2 --process_id=I] [--linger_after=<run>:<step>]

``LAYOUT.json`` says what trains:

* ``{"what": "fusion", "train": {...}}``: tcjax.training.trainer.fit of the fusion layer on
  tests.helpers.fusion_data (random streams; compiles in a second), with ``train``'s changes
  to its loop settings; the run's directory is ``WORKDIR/fusion``.
* ``{"what": "pipeline", "stages": [...], "folds": K, "train": {section: {...}}}``:
  tcjax.training.pipeline.train_and_evaluate of tests.helpers.tiny_config so changed, on the fake
  capture.

``--linger_after=<run>:<step>``: once the run ``<run>`` (its directory under WORKDIR) has saved
that step's checkpoint, write ``WORKDIR/.lingering.process<I>`` and sleep, so that a test can
kill a process at a known point after a committed checkpoint. Prints the summary as JSON.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import jax

from tcjax.training import distributed


def _linger_after(workdir: Path, run: str, step: int) -> None:
    """Makes every process sleep once ``run`` has saved ``step`` (see the module docstring)."""
    from tcjax.training import checkpoint

    save = checkpoint.StageCheckpoints.save
    target = Path(os.path.abspath(workdir / run / "checkpoints"))

    def saving_then_lingering(self, at, state, val):
        save(self, at, state, val)
        if self.directory == target and at == step:
            (workdir / f".lingering.process{jax.process_index()}").write_text("saved\n")
            time.sleep(3600)

    checkpoint.StageCheckpoints.save = saving_then_lingering


def train_fusion(workdir: Path, layout: dict) -> dict:
    """The fusion layer trained by tcjax.training.trainer.fit in ``workdir/fusion``."""
    from tcjax.training import stages, trainer
    from tests.helpers import fusion_data, tiny_config

    # Process 0 writes the random streams and the frame cache; then every process reads them.
    distributed.on_primary("fusion data", lambda: fusion_data(workdir))
    config = tiny_config()
    config.fusion.train.update(layout["train"])
    keys = tuple(jax.random.split(jax.random.key(3), 3))
    return trainer.fit(stages.fusion_task(config.fusion, 21), fusion_data(workdir),
                       config.fusion.train, workdir / "fusion", keys, trainer.make_mesh())


def pipeline_config(layout: dict):
    """tests.helpers.tiny_config with ``layout``'s stages, folds and train settings."""
    from tests.helpers import tiny_config

    config = tiny_config()
    config.stages = tuple(layout["stages"])
    config.data.folds = layout["folds"]
    for section, values in layout.get("train", {}).items():
        config[section].train.update(values)
    return config


def train_pipeline(workdir: Path, layout: dict) -> dict:
    from tcjax.training import pipeline
    from tests.helpers import fake_sources

    return pipeline.train_and_evaluate(pipeline_config(layout), workdir,
                                       fake_sources().__getitem__)


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("workdir", type=Path)
    parser.add_argument("layout", type=Path)
    parser.add_argument("--coordinator_address")
    parser.add_argument("--num_processes", type=int)
    parser.add_argument("--process_id", type=int)
    parser.add_argument("--heartbeat_timeout_s", type=int, default=5)
    parser.add_argument("--linger_after")
    args = parser.parse_args()
    distributed.initialize("auto", args.coordinator_address, args.num_processes,
                           args.process_id, args.heartbeat_timeout_s)
    if args.linger_after:
        run, _, step = args.linger_after.rpartition(":")
        _linger_after(args.workdir, run, int(step))
    layout = json.loads(args.layout.read_text())
    train = {"fusion": train_fusion, "pipeline": train_pipeline}[layout["what"]]
    print(json.dumps(train(args.workdir, layout)))


if __name__ == "__main__":
    main()
