"""One stage's checkpoints behind one small class: resume from the latest, hand on the best.

A checkpoint holds the training state (parameters, optimiser state, step: any pytree of arrays).
The data position needs nothing more: the trainer's batch k is a function of the step
(tcjax.input.training_batches). Each checkpoint carries the validation MPJPE it was saved with;
the manager keeps the latest (to resume) and the best by that metric (for the next stage).

Saving is synchronous: the trainer donates the state to the next step right after saving, and a
finished save is what makes a killed run resumable.
"""

from __future__ import annotations

import math
import os
from typing import Any

import jax
import orbax.checkpoint as ocp
from orbax.checkpoint import checkpoint_managers as policies

METRIC = "val_mpjpe_mm"


def _metric(metrics: dict[str, float]) -> float:
    return float(metrics[METRIC])


class StageCheckpoints:
    """Checkpoints of one training stage in ``directory`` (created when missing; a relative path
    is taken from the current directory, as orbax wants absolute ones)."""

    def __init__(self, directory: str | os.PathLike):
        preservation = policies.AnyPreservationPolicy([
            policies.LatestN(n=1),
            policies.BestN(get_metric_fn=_metric, reverse=True, n=1,
                           keep_checkpoints_without_metrics=False),
        ])
        options = ocp.CheckpointManagerOptions(
            best_fn=_metric,
            best_mode="min",
            preservation_policy=preservation,
            enable_async_checkpointing=False,
        )
        self.manager = ocp.CheckpointManager(os.path.abspath(directory), options=options)

    def latest_step(self) -> int | None:
        return self.manager.latest_step()

    def best_step(self) -> int | None:
        return self.manager.best_step()

    def best_metric(self) -> float | None:
        """The best checkpoint's validation MPJPE (mm), or None without checkpoints."""
        step = self.best_step()
        metrics = None if step is None else self.manager.metrics(step)
        return None if metrics is None else _metric(metrics)

    def save(self, step: int, state: Any, val_mpjpe_mm: float) -> None:
        """Saves ``state`` at ``step`` with its validation MPJPE (mm)."""
        if not math.isfinite(val_mpjpe_mm):
            raise ValueError(f"val_mpjpe_mm: expected a finite value, got {val_mpjpe_mm}")
        self.manager.save(step, args=ocp.args.StandardSave(state),
                          metrics={METRIC: float(val_mpjpe_mm)}, force=True)

    def restore(self, step: int, state_like: Any) -> Any:
        """The state saved at ``step``, shaped and sharded like ``state_like`` (concrete arrays
        or ``jax.ShapeDtypeStruct``s with shardings)."""
        abstract = jax.tree.map(ocp.utils.to_shape_dtype_struct, state_like)
        return self.manager.restore(step, args=ocp.args.StandardRestore(abstract))

    def close(self) -> None:
        self.manager.close()
