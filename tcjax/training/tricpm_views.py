"""Tri-CPM's views: per frame, each view's detections and their triangulation, made by the same
pass that makes the ``tri_cpm`` stream, for the evaluation's pictures.

:func:`triangulated_views` is the CPM's evaluation pass on a batch of frames (the CPM task's
``infer`` in tcjax.training.stages keeps its joints alone): every view's last-stage belief maps
decoded into joints in the full image, then triangulated with the sigmoid rejection
(tcjax.streams.tricpm). :func:`predict_views` runs it over whole-frame crop records
(tcjax.data.input.CropFrameSource) in batches as the trainer predicts (the last batch padded to
one compiled shape, each process loading its rows, the results gathered into all), and returns
the joints ``(F, J, 3)`` relative to the volume centre and, per frame, :data:`VIEW_ARRAYS`:

  detections       (F, C, J, 3) float32  u, v in full-image pixels (pixel centres at
                                         integers), confidence
  inliers          (F, J, C) bool        the views each joint was triangulated from
  reprojection_px  (F, J, C) float32     each view's re-projection error at the joint, pixels
  weights          (F, J, C) float32     confidence · E(reprojection_px), in [0, 1]

Made in one pass with the stream because the CPM's forward pass is the cost: a CPM of Wei et
al.'s size does about a TFLOP per frame of eight 368-px views.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import jax
import numpy as np
from flax import nnx

from tcjax.data import input as tcinput
from tcjax.streams import tricpm
from tcjax.training import distributed
from tcjax.training.trainer import Trainer, TrainState, step_compiler_options

VIEW_ARRAYS: tuple[str, ...] = ("detections", "inliers", "reprojection_px", "weights")
"""The per-frame arrays of the views, besides the joints (module docstring)."""


def triangulated_views(model: Callable[[jax.Array], jax.Array], batch: Mapping[str, jax.Array],
                       a: float, b: float) -> dict[str, jax.Array]:
    """Tri-CPM on a batch of B frames of C views: ``joints`` ``(B, J, 3)`` metres relative to
    ``batch["centre"]`` (a joint fewer than two views agree on at the centre) and the
    :data:`VIEW_ARRAYS` of the module docstring; ``a``, ``b``: the sigmoid rejection's."""
    found = tricpm.detect(model, batch["crops"], batch["boxes"])
    result = tricpm.triangulate_frames(tricpm.cameras_of_batch(batch), found, a, b)
    return {"joints": tricpm.joints_from_views(result.points, batch["centre"]),
            "detections": found, "inliers": result.inliers,
            "reprojection_px": result.reprojection_px, "weights": result.weights}


@functools.cache
def _views_step(trainer: Trainer, a: float, b: float) -> Callable[..., dict[str, jax.Array]]:
    """:func:`triangulated_views` of the trainer's model in evaluation mode, jitted (once per
    trainer and sigmoid) with the trainer's compiler options."""
    def step(state: TrainState, batch: Mapping[str, jax.Array]) -> dict[str, jax.Array]:
        model = nnx.merge(trainer.eval_graph, state.params, state.rest)
        return triangulated_views(model, batch, a, b)

    return jax.jit(step, compiler_options=step_compiler_options(trainer.mesh))


def predict_views(trainer: Trainer, state: TrainState, records: Sequence[Any], *, a: float,
                  b: float, batch_size: int, worker_count: int = 0
                  ) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """The joints ``(F, J, 3)`` (relative to each frame's centre, metres) and the views (module
    docstring) of the ``F`` whole-frame ``records``, in every process."""
    if not len(records):
        raise ValueError("records: no frame to predict (the crops dataset holds none of them)")
    rows = trainer.local_rows(batch_size)
    mine = tcinput.SubsetSource(records, tcinput.batch_rows(len(records), batch_size, rows))
    loader = tcinput.ordered_batches(mine, (), batch_size=rows[1] - rows[0],
                                     worker_count=worker_count)
    step = _views_step(trainer, float(a), float(b))
    parts = [jax.tree.map(distributed.gather, step(state, trainer.shard(batch)))
             for batch in loader]
    out = {k: np.concatenate([p[k] for p in parts])[:len(records)] for k in parts[0]}
    return out.pop("joints"), out
