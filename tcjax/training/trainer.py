"""One generic trainer: a task's model trained, validated and checkpointed on one device mesh.

The trainer (:func:`fit`) knows nothing about poses or stages: a :class:`Task` says how to build
the model, how a batch feeds it and which optimiser trains it. Every task is scored on joints
``(B, J, 3)`` in metres against ``batch["targets"]``, and by default trains on them with the
paper's Eq. 5, an L2 loss: squared error summed over x, y, z, averaged over batch and joints. A
task whose network is trained on something else (the CPM's belief maps) gives its own ``loss``
and an ``infer`` pass that turns its output into joints for validation and prediction. The
paper's stages are tasks built in tcjax.training.stages.

A run's directory holds ``checkpoints/`` (orbax: the latest and the best by validation MPJPE),
``metrics.jsonl`` and, with tensorboardX installed, ``tensorboard/`` (tcjax.training.metric_writer:
one record per log interval, the interval's mean ``loss`` (m²), ``mpjpe_mm``, ``learning_rate``
(when the optimiser keeps it in its state) and ``examples_per_s``, and one per validation,
``val_mpjpe_mm``; a resumed run first drops the records of the steps it redoes).

Randomness: a run gets (init, data, loop) keys; each step folds the step into the loop key, and
batch k is a function of the data key and k, so resuming replays exactly.

Many processes (tcjax.training.distributed): the mesh spans every process's devices and the step is
unchanged. Each process loads only the rows of global batch k that its devices hold, so batch k,
and with it every step, is the same whatever the number of processes for one number of devices;
predictions are gathered into every process; metrics are written by process 0, checkpoints by
orbax on all processes together.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import logging
import math
import time
from collections.abc import Callable, Hashable, Mapping, Sequence
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import ml_collections
import numpy as np
import optax
from flax import nnx
from jax.sharding import Mesh, NamedSharding, PartitionSpec
from tqdm import tqdm

from tcjax.data import input as tcinput
from tcjax.geometry import metrics
from tcjax.training import distributed
from tcjax.training.checkpoint import LayoutMismatchError, StageCheckpoints
from tcjax.training.metric_writer import JSONL_NAME, MetricWriter
from tcjax.util import files, progress

Batch = Mapping[str, jax.Array]
# (model, batch, dropout key or None for evaluation) -> joints (B, J, 3), or, for a task with
# its own loss, whatever that loss reads.
PredictFn = Callable[[nnx.Module, Batch, jax.Array | None], jax.Array]
# (the predict fn's output, batch) -> scalar loss.
LossFn = Callable[[jax.Array, Batch], jax.Array]

logger = logging.getLogger(__name__)

FAST_COMPILE = {"xla_backend_optimization_level": 0, "xla_llvm_disable_expensive_passes": True}
"""XLA compiler options without the backend's optimisations, for a function that runs once."""

STEP_COMPILE = {"xla_backend_optimization_level": 1}
"""XLA compiler options for the train and predict steps on CPU: LLVM's O1 in place of XLA's
default level. The steps compile faster (most of all the demo ConvNet's, whose Winograd
transforms are some 8000 HLO ops) and run as fast. The arithmetic is XLA's either way, up to the
last bits: the demo's ConvNet, LSTM and fusion runs train to the same bits as at the default
level, its CPM runs to within 1e-8 of their validation errors (tests/test_models.py checks a few
steps to float rounding)."""


@dataclasses.dataclass(frozen=True)
class Task:
    """What one training run needs besides data: model, forward pass, optimiser, augmentation.

    Tasks compare and hash by ``key`` alone, so tasks with equal keys share one :class:`Trainer`
    (see :func:`trainer_for`) and its compilations.

    Attributes:
      name: the run's name; its directory under the workdir.
      key: hashable; everything the callables below depend on (e.g. the model and optimiser
        settings as a ``FrozenConfigDict``).
      make_model: builds the module from ``nnx.Rngs``.
      predict: ``(model, batch, key | None) -> (B, J, 3)`` metres; ``None`` means evaluation
        (no dropout).
      optimizer: the optax transformation.
      augment: optional ``(batch, key) -> batch`` applied inside the jitted step.
      loss: optional ``(predict's output, batch) -> scalar``, the training loss in place of
        Eq. 5 on ``batch["targets"]``; the step then logs ``loss`` alone (no ``mpjpe_mm``).
      infer: optional ``(model, batch, None) -> (B, J, 3)`` metres, the evaluation pass
        (validation, prediction) when it differs from training's ``predict``; its batches
        come from the validation source, which may hold other records than the training one.
    """

    name: str = dataclasses.field(compare=False)
    key: Hashable
    make_model: Callable[[nnx.Rngs], nnx.Module] = dataclasses.field(compare=False)
    predict: PredictFn = dataclasses.field(compare=False)
    optimizer: optax.GradientTransformation = dataclasses.field(compare=False)
    augment: Callable[[Batch, jax.Array], Batch] | None = dataclasses.field(
        default=None, compare=False)
    loss: LossFn | None = dataclasses.field(default=None, compare=False)
    infer: PredictFn | None = dataclasses.field(default=None, compare=False)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class TrainState:
    """Everything a step changes: ``step`` (int32 scalar), the model's parameters, its other
    variables (e.g. an RNN's carry RNG stream), and the optimiser state."""

    step: jax.Array
    params: nnx.State
    rest: nnx.State
    opt_state: optax.OptState


def l2_loss(pred_BxJx3: jax.Array, target_BxJx3: jax.Array) -> jax.Array:
    """Eq. 5: squared error summed over coordinates, averaged over batch and joints (m²)."""
    return jnp.mean(jnp.sum(jnp.square(pred_BxJx3 - target_BxJx3), axis=-1))


def batch_mpjpe_mm(pred_BxJx3: jax.Array, target_BxJx3: jax.Array) -> jax.Array:
    """Mean per-joint position error (mm; inputs in metres) in jax, for the jitted step.

    Outside jit the NumPy one, tcjax.geometry.metrics.mpjpe, scores (it computes in float64)."""
    return 1000.0 * jnp.mean(jnp.linalg.norm(pred_BxJx3 - target_BxJx3, axis=-1))


class Trainer:
    """Compiled init, train and predict functions of one task on one device mesh."""

    def __init__(self, task: Task, mesh: Mesh):
        self.task = task
        self.mesh = mesh
        abstract = nnx.eval_shape(lambda: task.make_model(nnx.Rngs(0)))
        abstract.train()
        self.train_graph = nnx.split(abstract, nnx.Param, ...)[0]
        abstract.eval()
        self.eval_graph = nnx.split(abstract, nnx.Param, ...)[0]
        self.replicated = NamedSharding(mesh, PartitionSpec())
        self.batch_sharding = NamedSharding(mesh, PartitionSpec("data"))
        self.state_shape = jax.eval_shape(self._init, jax.random.key(0))
        self.state_sharding = jax.tree.map(lambda _: self.replicated, self.state_shape)
        self._jit_init = jax.jit(self._init, out_shardings=self.state_sharding)
        options = step_compiler_options(mesh)
        self.train_step = jax.jit(self._train_step, donate_argnames="state",
                                  compiler_options=options)
        self.predict = jax.jit(self._predict, compiler_options=options)

    def init(self, key: jax.Array,
             compiler_options: Mapping[str, Any] | None = None) -> TrainState:
        """The initial state from ``key``, replicated over the mesh; the initialiser is compiled
        with ``compiler_options`` (XLA's, e.g. :data:`FAST_COMPILE`)."""
        return self._jit_init.lower(key).compile(compiler_options=compiler_options)(key)

    def _init(self, key: jax.Array) -> TrainState:
        model = self.task.make_model(nnx.Rngs(key))
        _, params, rest = nnx.split(model, nnx.Param, ...)
        return TrainState(jnp.zeros((), jnp.int32), params, rest,
                          self.task.optimizer.init(params))

    def _train_step(
        self, state: TrainState, batch: Batch, key: jax.Array
    ) -> tuple[TrainState, dict[str, jax.Array]]:
        key = jax.random.fold_in(key, state.step)
        augment_key, dropout_key = jax.random.split(key)
        if self.task.augment is not None:
            batch = self.task.augment(batch, augment_key)

        def loss_fn(model):
            pred = self.task.predict(model, batch, dropout_key)
            if self.task.loss is not None:
                return self.task.loss(pred, batch), pred
            return l2_loss(pred, batch["targets"]), pred

        # nnx's grad (not jax's) lets the model update its own non-parameter variables, such as
        # an RNN's carry RNG count, during the differentiated forward pass.
        model = nnx.merge(self.train_graph, state.params, state.rest)
        grad_fn = nnx.value_and_grad(loss_fn, argnums=nnx.DiffState(0, nnx.Param), has_aux=True)
        (loss, pred), grads = grad_fn(model)
        rest = nnx.split(model, nnx.Param, ...)[2]
        updates, opt_state = self.task.optimizer.update(grads, state.opt_state, state.params)
        params = optax.apply_updates(state.params, updates)
        step_metrics = {"loss": loss}
        if self.task.loss is None:
            step_metrics["mpjpe_mm"] = batch_mpjpe_mm(pred, batch["targets"])
        # The rate this update used, where the optimiser keeps it in its state
        # (optax.inject_hyperparams, as tcjax.training.stages builds them).
        learning_rate = optax.tree_utils.tree_get(opt_state, "learning_rate")
        if learning_rate is not None:
            step_metrics["learning_rate"] = learning_rate
        return TrainState(state.step + 1, params, rest, opt_state), step_metrics

    def _predict(self, state: TrainState, batch: Batch) -> jax.Array:
        model = nnx.merge(self.eval_graph, state.params, state.rest)
        return (self.task.infer or self.task.predict)(model, batch, None)

    def shard(self, batch: Mapping[str, np.ndarray]) -> dict[str, jax.Array]:
        """This process's share of a batch (the rows :meth:`local_rows` names) → global arrays
        split over the mesh's data axis."""
        return {
            k: jax.make_array_from_process_local_data(self.batch_sharding, np.asarray(v))
            for k, v in batch.items()
        }

    def local_rows(self, batch_size: int) -> tuple[int, int]:
        """``(start, stop)``: the rows of a global batch of ``batch_size`` that this process
        loads (all of them in a one-process run)."""
        return distributed.local_rows(self.batch_sharding, batch_size)

    def predict_source(
        self, state: TrainState, source: Sequence[Any], operations: Sequence[Any], *,
        batch_size: int, worker_count: int = 0,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Predictions and targets ``(N, J, 3)`` for all of ``source``, in every process.

        The last batch is padded (its last record repeated) to ``batch_size`` so one compiled
        shape serves the whole pass. Each process reads its rows of every batch; predictions
        and targets are gathered from all.
        """
        rows = self.local_rows(batch_size)
        mine = tcinput.SubsetSource(source, tcinput.batch_rows(len(source), batch_size, rows))
        loader = tcinput.ordered_batches(mine, operations, batch_size=rows[1] - rows[0],
                                         worker_count=worker_count)
        preds, targets = [], []
        for batch in loader:
            batch = self.shard(batch)
            preds.append(distributed.gather(self.predict(state, batch)))
            targets.append(distributed.gather(batch["targets"]))
        return np.concatenate(preds)[:len(source)], np.concatenate(targets)[:len(source)]


@functools.cache
def trainer_for(task: Task, mesh: Mesh) -> Trainer:
    """One Trainer (so one compilation) per task key and mesh, shared by every run in a process.

    Tasks differing only in name (the two streams' LSTMs) share it.
    """
    return Trainer(task, mesh)


def make_mesh() -> Mesh:
    """All devices of all processes on one ``data`` axis, process by process (so each process
    holds one block of a batch's rows): batches split across them, parameters replicated."""
    return Mesh(np.array(jax.devices()), ("data",))


def step_compiler_options(mesh: Mesh) -> dict[str, Any]:
    """XLA options for compiling the train and predict steps on ``mesh``: :data:`STEP_COMPILE`
    when its devices are CPUs, else XLA's defaults."""
    return dict(STEP_COMPILE) if mesh.devices.flat[0].platform == "cpu" else {}


def init_compiler_options(fast_init_compile: bool) -> dict[str, Any]:
    """XLA options for compiling the initialiser: :data:`FAST_COMPILE` on CPU when asked for
    (it runs once per run: compiling it fast matters more than running it fast), else XLA's
    defaults."""
    return FAST_COMPILE if fast_init_compile and jax.default_backend() == "cpu" else {}


def _check_finite(name: str, step: int, values: Mapping[str, float],
                  batch: Mapping[str, np.ndarray], directory: Path) -> None:
    """Raises FloatingPointError naming the step when the loss is not finite; the step's batch
    (as loaded, before augmentation) is kept beside the metrics for inspection (with several
    processes, each keeps its rows: ``….process<p>.npz``)."""
    if math.isfinite(values["loss"]):
        return
    part = f".process{jax.process_index()}" if jax.process_count() > 1 else ""
    path = directory / f"nonfinite_batch_step{step}{part}.npz"
    files.write_npz(path, **batch)
    raise FloatingPointError(
        f"{name}: loss is {values['loss']} at step {step}; stopping. Its batch is in {path}; "
        "the checkpoints saved before it are kept. Lower the learning rate or check the inputs."
    )


class _Running:
    """Means of the step metrics since the last log line."""

    def __init__(self):
        self.sums: dict[str, float] = {}
        self.count = 0
        self.start = time.perf_counter()

    def add(self, values: Mapping[str, float]) -> None:
        for k, v in values.items():
            self.sums[k] = self.sums.get(k, 0.0) + v
        self.count += 1

    def means(self) -> dict[str, float]:
        return {k: v / self.count for k, v in self.sums.items()}

    def reset(self) -> float:
        """Clears the sums; returns the seconds since the previous reset."""
        now = time.perf_counter()
        seconds, self.start, self.sums, self.count = now - self.start, now, {}, 0
        return seconds


@dataclasses.dataclass(frozen=True)
class Data:
    """A task's data: training and validation sources and the grain operations on their records."""

    train: Sequence[Any]
    val: Sequence[Any]
    operations: tuple[Any, ...] = ()
    worker_count: int = 0


def fit(
    task: Task,
    data: Data,
    cfg: ml_collections.ConfigDict,
    directory: Path,
    keys: tuple[jax.Array, jax.Array, jax.Array],
    mesh: Mesh,
) -> dict[str, float | int | None]:
    """Trains ``task`` to ``cfg.num_steps``, resuming from ``directory`` when it holds a checkpoint.

    ``cfg`` holds ``batch_size``, ``num_steps``, ``eval_every_steps``, ``log_every_steps``,
    ``eval_batch_size``, ``fast_init_compile`` (see :func:`init_compiler_options`) and,
    optionally, ``validate_at_start``; ``keys`` are the (init, data, loop) keys. Validation
    MPJPE is measured every ``eval_every_steps`` and at the end, and each measurement saves a
    checkpoint. With ``validate_at_start`` the initial state is measured and saved too, as step
    0: for a residual stage (an LSTM or a fusion layer whose read-out starts at zero) step 0 is
    its input passed through, so the best checkpoint is the trained layer only where validation
    says it beats that input.
    Returns ``{"best_step", "val_mpjpe_mm"}`` of the best checkpoint, and ``val_mpjpe_mm_at_start``
    (step 0's, None when it was not measured); a finished run returns at once.
    Raises FloatingPointError, naming the step, when the loss stops being finite.
    """
    if len(data.val) == 0:
        raise ValueError(f"{task.name}: no validation records (see data.val_rule)")
    ndev = mesh.devices.size
    for field in ("batch_size", "eval_batch_size"):
        if cfg[field] % ndev:
            raise ValueError(f"{task.name}: {field}={cfg[field]} is not a multiple of the "
                             f"{ndev} devices (of all processes: it is the global batch)")
    checkpoints = StageCheckpoints(directory / "checkpoints")
    try:
        latest = checkpoints.latest_step()
        if latest is None or latest < cfg.num_steps:
            _train(task, data, cfg, directory, keys, mesh, checkpoints, latest)
        else:
            logger.info("%s: trained to step %d already; skipped", task.name, latest)
        return _result(checkpoints)
    finally:
        checkpoints.close()


def _result(checkpoints: StageCheckpoints) -> dict[str, float | int | None]:
    return {"best_step": checkpoints.best_step(), "val_mpjpe_mm": checkpoints.best_metric(),
            "val_mpjpe_mm_at_start": _start_validation(checkpoints.directory.parent)}


def _start_validation(run_dir: Path) -> float | None:
    """The validation MPJPE the run logged at step 0 (``validate_at_start``), else None."""
    path = run_dir / JSONL_NAME
    if not path.exists():
        return None
    for line in path.read_text().splitlines():
        entry = json.loads(line)
        if entry.get("step") == 0 and "val_mpjpe_mm" in entry:
            return float(entry["val_mpjpe_mm"])
    return None


def run_result(directory: Path) -> dict[str, float | int | None]:
    """``{"best_step", "val_mpjpe_mm"}`` of the run trained in ``directory``, as :func:`fit`
    returns them."""
    checkpoints = StageCheckpoints(directory / "checkpoints")
    try:
        return _result(checkpoints)
    finally:
        checkpoints.close()


def _train(task, data, cfg, directory, keys, mesh, checkpoints, latest) -> None:
    trainer = trainer_for(task, mesh)
    init_key, data_key, loop_key = keys
    if latest is None:
        state = trainer.init(init_key, init_compiler_options(cfg.fast_init_compile))
    else:
        logger.info("%s: resuming from step %d", task.name, latest)
        state = restore_state(task.name, trainer, checkpoints, latest)
    step = int(state.step)
    iterator = tcinput.training_batches(
        data.train, data.operations, batch_size=cfg.batch_size,
        seed=int(jax.random.randint(data_key, (), 0, 2**31 - 1)), start=step,
        worker_count=data.worker_count, rows=trainer.local_rows(cfg.batch_size))

    def validate(state: TrainState) -> float:
        pred, target = trainer.predict_source(state, data.val, data.operations,
                                              batch_size=cfg.eval_batch_size,
                                              worker_count=data.worker_count)
        return metrics.mpjpe(pred, target)

    running = _Running()
    primary = distributed.is_primary()  # the one process that writes metrics and prints
    log = MetricWriter(directory, step, enabled=primary)
    bar = tqdm(total=cfg.num_steps, initial=step, desc=task.name, dynamic_ncols=True,
               disable=not primary, **progress.bar_options(terminal_interval_s=1.0))

    def consume(step: int, step_metrics: Mapping[str, jax.Array],
                batch: Mapping[str, np.ndarray]) -> None:
        values = {k: float(v) for k, v in jax.device_get(step_metrics).items()}
        _check_finite(task.name, step, values, batch, directory)
        running.add(values)
        # Shown at the bar's next redraw: a redraw per step would flood a log file.
        shown = {"loss": f"{values['loss']:.4g}"}
        if "mpjpe_mm" in values:
            shown["mpjpe_mm"] = f"{running.means()['mpjpe_mm']:.1f}"
        bar.set_postfix(**shown, refresh=False)
        if step % cfg.log_every_steps == 0:
            means, count = running.means(), running.count
            seconds = running.reset()
            log.write(step, {**means, "examples_per_s": count * cfg.batch_size / seconds})

    pending = None  # the previous step's metrics, read after the next step is dispatched
    with log, bar:  # closed (the event file flushed) on an error too
        if latest is None and cfg.get("validate_at_start", False):
            val = validate(state)
            log.write(0, {"val_mpjpe_mm": val})
            checkpoints.save(0, state, val)
            if primary:
                bar.write(f"{task.name} step 0: validation MPJPE {val:.1f} mm")
        while step < cfg.num_steps:
            host_batch = next(iterator)
            state, step_metrics = trainer.train_step(state, trainer.shard(host_batch), loop_key)
            if pending is not None:
                consume(*pending)
            step += 1
            pending = (step, step_metrics, host_batch)
            if step % cfg.eval_every_steps == 0 or step == cfg.num_steps:
                consume(*pending)
                pending = None
                val = validate(state)
                log.write(step, {"val_mpjpe_mm": val})
                checkpoints.save(step, state, val)
                if primary:
                    bar.write(f"{task.name} step {step}: validation MPJPE {val:.1f} mm")
            bar.update(1)
    logger.info("%s: trained to step %d; checkpoints in %s, metrics in %s%s", task.name, step,
                checkpoints.directory, log.path,
                "" if log.tensorboard_dir is None else f" and {log.tensorboard_dir}")


def abstract_state(trainer: Trainer) -> TrainState:
    """The trainer's state as shape/dtype/sharding structs, the template to restore into."""
    return jax.tree.map(lambda s, sh: jax.ShapeDtypeStruct(s.shape, s.dtype, sharding=sh),
                        trainer.state_shape, trainer.state_sharding)


_STATE_PARTS = {"step": "step", "params": "parameters", "rest": "other model variables",
                "opt_state": "optimiser state"}
"""What each field of :class:`TrainState` holds, as an error message names it."""


def restore_state(name: str, trainer: Trainer, checkpoints: StageCheckpoints,
                  step: int) -> TrainState:
    """The state the run ``name`` saved at ``step``, restored for ``trainer``.

    Raises ValueError naming the run's directory when the checkpoint's state is laid out
    otherwise than this code's (one of another version of tcjax): which part changed, and the way
    out, a fresh run of that stage.
    """
    try:
        return checkpoints.restore(step, abstract_state(trainer))
    except LayoutMismatchError as e:
        fields = sorted({path.split(".")[0] for path in e.only_saved + e.only_expected})
        changed = " and ".join(_STATE_PARTS.get(field, field) for field in fields)
        run = checkpoints.directory.parent
        raise ValueError(
            f"{name}: the checkpoint {e.directory} was saved by another version of tcjax: its "
            f"{changed} changed layout (as when the optimisers began to keep their learning "
            f"rate in their state), so the run cannot resume or predict from it. Rerun that "
            f"stage fresh: delete {run} (rm -r {run}), or choose another --workdir. ({e})"
        ) from e


def best_step(directory: Path) -> int | None:
    """The step of the best checkpoint of the run in ``directory``; None when there is none."""
    if not (directory / "checkpoints").is_dir():
        return None
    checkpoints = StageCheckpoints(directory / "checkpoints")
    try:
        return checkpoints.best_step()
    finally:
        checkpoints.close()


def load_state(task: Task, directory: Path, mesh: Mesh) -> tuple[Trainer, TrainState, int]:
    """The trainer of ``task`` and its best checkpoint's state (and step) in ``directory``."""
    step = best_step(directory)
    if step is None:
        raise FileNotFoundError(f"{task.name}: no checkpoint in {directory}; run that stage "
                                "first (--stages)")
    trainer = trainer_for(task, mesh)
    checkpoints = StageCheckpoints(directory / "checkpoints")
    try:
        return trainer, restore_state(task.name, trainer, checkpoints, step), step
    finally:
        checkpoints.close()
