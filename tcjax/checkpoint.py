"""One stage's checkpoints behind one small class: resume from the latest, hand on the best.

A checkpoint holds the training state (parameters, optimiser state, step: any pytree of arrays)
under ``state`` and the grain data iterator's position under ``data``, so a resumed run sees the
same batches an uninterrupted one would. Each carries the validation MPJPE it was saved with;
the manager keeps the latest (to resume) and the best by that metric (for the next stage).

Saving is synchronous: the trainer donates the state to the next step right after saving, and a
finished save is what makes a killed run resumable.
"""

from __future__ import annotations

import math
import os
from typing import Any

import grain
import jax
import orbax.checkpoint as ocp
from orbax.checkpoint import checkpoint_managers as policies

METRIC = "val_mpjpe_mm"


def _metric(metrics: dict[str, float]) -> float:
    return float(metrics[METRIC])


class StageCheckpoints:
    """Checkpoints of one training stage in ``directory`` (created when missing)."""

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
        self.manager = ocp.CheckpointManager(os.fspath(directory), options=options)

    def latest_step(self) -> int | None:
        return self.manager.latest_step()

    def best_step(self) -> int | None:
        return self.manager.best_step()

    def best_metric(self) -> float | None:
        """The best checkpoint's validation MPJPE (mm), or None without checkpoints."""
        step = self.best_step()
        metrics = None if step is None else self.manager.metrics(step)
        return None if metrics is None else _metric(metrics)

    def save(self, step: int, state: Any, data_iterator: Any, val_mpjpe_mm: float) -> None:
        """Saves ``state`` and the iterator's position at ``step`` with its validation MPJPE."""
        if not math.isfinite(val_mpjpe_mm):
            raise ValueError(f"val_mpjpe_mm: expected a finite value, got {val_mpjpe_mm}")
        args = ocp.args.Composite(
            state=ocp.args.StandardSave(state),
            data=grain.checkpoint.CheckpointSave(data_iterator),
        )
        self.manager.save(step, args=args, metrics={METRIC: float(val_mpjpe_mm)}, force=True)

    def restore(self, step: int, state_like: Any, data_iterator: Any | None = None) -> Any:
        """The state saved at ``step``, shaped and sharded like ``state_like``.

        ``state_like`` may be concrete arrays or ``jax.ShapeDtypeStruct``s with shardings.
        When ``data_iterator`` is given, its position is restored in place too.
        """
        abstract = jax.tree.map(ocp.utils.to_shape_dtype_struct, state_like)
        items: dict[str, Any] = {"state": ocp.args.StandardRestore(abstract)}
        if data_iterator is not None:
            items["data"] = grain.checkpoint.CheckpointRestore(data_iterator)
        return self.manager.restore(step, args=ocp.args.Composite(**items))["state"]

    def close(self) -> None:
        self.manager.close()
