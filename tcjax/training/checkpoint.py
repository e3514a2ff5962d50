"""One stage's checkpoints behind one small class: resume from the latest, hand on the best.

A checkpoint holds the training state (parameters, optimiser state, step: any pytree of arrays).
The data position needs nothing more: the trainer's batch k is a function of the step
(tcjax.data.input.training_batches). Each checkpoint carries the validation MPJPE it was saved with;
the manager keeps the latest (to resume) and the best by that metric (for the next stage).

Saving is synchronous: the trainer donates the state to the next step right after saving, and a
finished save is what makes a killed run resumable.

A checkpoint restores only into a state of its own layout (the same arrays under the same
paths): one saved by code whose state was laid out otherwise is refused with
:class:`LayoutMismatchError`, naming the paths that differ, before orbax reads any array.
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Any

import jax
import orbax.checkpoint as ocp
from orbax.checkpoint import checkpoint_managers as policies

METRIC = "val_mpjpe_mm"


class LayoutMismatchError(ValueError):
    """A checkpoint's arrays lie under other paths than those of the state to restore into.

    Attributes:
      directory: the step's checkpoint directory.
      only_saved, only_expected: the array paths (dotted, e.g. ``opt_state.0.nu.w``) found
        only in the checkpoint, and only in the state to restore into; sorted.
    """

    def __init__(self, directory: Path, only_saved: list[str], only_expected: list[str]):
        self.directory, self.only_saved, self.only_expected = (
            directory, only_saved, only_expected)
        super().__init__(
            f"{directory}: the checkpoint's arrays lie under other paths than this code's state "
            f"({_listed(only_saved)} only in the checkpoint; {_listed(only_expected)} only in "
            "this code's)")


def _listed(paths: list[str], shown: int = 3) -> str:
    """At most ``shown`` of ``paths``, and how many more; 'none' for none."""
    if not paths:
        return "none"
    more = f" and {len(paths) - shown} more" if len(paths) > shown else ""
    return ", ".join(paths[:shown]) + more


def array_paths(tree: Any) -> set[str]:
    """The dotted paths of a pytree's arrays (or their metadata) as orbax stores them: a
    dataclass or named tuple by field name, a tuple by index; empty nodes have none."""
    flat = ocp.tree.to_flat_dict(ocp.tree.serialize_tree(tree, keep_empty_nodes=True), sep=".")
    return {path for path, leaf in flat.items() if leaf is not None}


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
        self.directory = Path(os.path.abspath(directory))
        self.manager = ocp.CheckpointManager(self.directory, options=options,
                                             item_handlers=ocp.StandardCheckpointHandler())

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
        or ``jax.ShapeDtypeStruct``s with shardings).

        Raises LayoutMismatchError when the checkpoint's arrays lie under other paths.
        """
        abstract = jax.tree.map(ocp.utils.to_shape_dtype_struct, state_like)
        saved, expected = array_paths(self.manager.item_metadata(step).tree), array_paths(abstract)
        if saved != expected:
            raise LayoutMismatchError(self.directory / str(step), sorted(saved - expected),
                                      sorted(expected - saved))
        return self.manager.restore(step, args=ocp.args.StandardRestore(abstract))

    def close(self) -> None:
        self.manager.close()
