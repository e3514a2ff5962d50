"""One generic trainer, and the paper's three stages built on it.

The trainer (:func:`fit`) knows nothing about poses: a :class:`Task` says how to build the model,
how a batch feeds it and which optimiser trains it. Every task regresses joints ``(B, J, 3)``
relative to the frame's volume centre (see tcjax.input) against ``batch["targets"]`` with the
paper's Eq. 5, an L2 loss: squared error summed over x, y, z, averaged over batch and joints.

Stages (:func:`train_and_evaluate`), each reading the one before's best checkpoint:
  pvh     the 3-D ConvNet on single frames, rotation-augmented about the vertical axis.
  lstm    one TemporalLSTM per stream on look-back windows of that stream's per-frame estimates:
          ``pvh`` (the ConvNet's predictions, computed once and cached) and ``imu`` (the FK solve
          of the frame's IMU readings with the root placed at the volume centre, since IMUs
          measure no position).
  fusion  the fusion layer on both LSTMs' outputs for the same frame.

Workdir layout (``<run>`` is one of pvh, lstm_pvh, lstm_imu, fusion)::

  <workdir>/cache/<split>/*.npy                 per frame: index, ground truth, volume centre,
                                                IMU readings and the IMU stream
                                                ``imu_at_<config.imu.placement>.npy``
  <workdir>/<run>/checkpoints/                  orbax: the latest and the best by val. MPJPE
  <workdir>/<run>/metrics.jsonl                 one line per log interval and per validation
  <workdir>/<run>/estimates/<split>.step<N>.npy the best checkpoint's (step N) estimates, world m
  <workdir>/predictions/<split>.npz             every stream on the evaluation splits, world m
  <workdir>/summary.json                        per run: best step and validation MPJPE (mm)

Validation frames are the last ``data.val_fraction`` of every training sequence (see
tcjax.input.holdout_mask); they pick the best checkpoint and are never trained on.

Randomness: the config's seed is split once into init, data and loop keys; each stage folds in its
own number, and each step folds in the step, so resuming replays exactly.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import logging
import math
import sys
import time
from collections.abc import Callable, Mapping, Sequence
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

from tcjax import input as tcinput
from tcjax import models
from tcjax.checkpoint import StageCheckpoints

Batch = Mapping[str, jax.Array]
# (model, batch, dropout key or None for evaluation) -> joints (B, J, 3) relative to the centre.
PredictFn = Callable[[nnx.Module, Batch, jax.Array | None], jax.Array]

STAGES = ("pvh", "lstm", "fusion")
logger = logging.getLogger(__name__)


# ---------------------------------------------------------------------------------------------
# The generic trainer.


@dataclasses.dataclass(frozen=True)
class Task:
    """What one training run needs besides data: model, forward pass, optimiser, augmentation.

    Attributes:
      name: the run's name; its directory under the workdir.
      make_model: builds the module from ``nnx.Rngs``.
      predict: ``(model, batch, key | None) -> (B, J, 3)`` metres relative to the centre; ``None``
        means evaluation (no dropout).
      optimizer: the optax transformation.
      augment: optional ``(batch, key) -> batch`` applied inside the jitted step.
    """

    name: str
    make_model: Callable[[nnx.Rngs], nnx.Module]
    predict: PredictFn
    optimizer: optax.GradientTransformation
    augment: Callable[[Batch, jax.Array], Batch] | None = None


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


def mpjpe_mm(pred_BxJx3: jax.Array | np.ndarray, target_BxJx3: jax.Array | np.ndarray
             ) -> jax.Array | np.ndarray:
    """Mean per-joint position error in millimetres (inputs in metres); NumPy in, NumPy out."""
    xp = np if isinstance(pred_BxJx3, np.ndarray) else jnp
    return 1000.0 * xp.mean(xp.linalg.norm(pred_BxJx3 - target_BxJx3, axis=-1))


_FAST_COMPILE = {"xla_backend_optimization_level": 0, "xla_llvm_disable_expensive_passes": True}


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
        self.train_step = jax.jit(self._train_step, donate_argnames="state")
        self.predict = jax.jit(self._predict)

    def init(self, key: jax.Array) -> TrainState:
        """The initial state from ``key``, replicated over the mesh."""
        # Initialisation runs once: on CPU, compiling it without XLA's optimisations is several
        # times faster (seconds saved per run) and changes nothing that matters.
        options = _FAST_COMPILE if jax.default_backend() == "cpu" else {}
        return self._jit_init.lower(key).compile(compiler_options=options)(key)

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
            return l2_loss(pred, batch["targets"]), pred

        # nnx's grad (not jax's) lets the model update its own non-parameter variables, such as
        # an RNN's carry RNG count, during the differentiated forward pass.
        model = nnx.merge(self.train_graph, state.params, state.rest)
        grad_fn = nnx.value_and_grad(loss_fn, argnums=nnx.DiffState(0, nnx.Param), has_aux=True)
        (loss, pred), grads = grad_fn(model)
        rest = nnx.split(model, nnx.Param, ...)[2]
        updates, opt_state = self.task.optimizer.update(grads, state.opt_state, state.params)
        params = optax.apply_updates(state.params, updates)
        metrics = {"loss": loss, "mpjpe_mm": mpjpe_mm(pred, batch["targets"])}
        return TrainState(state.step + 1, params, rest, opt_state), metrics

    def _predict(self, state: TrainState, batch: Batch) -> jax.Array:
        model = nnx.merge(self.eval_graph, state.params, state.rest)
        return self.task.predict(model, batch, None)

    def shard(self, batch: Mapping[str, np.ndarray]) -> dict[str, jax.Array]:
        """This process's share of a batch → global arrays split over the mesh's data axis."""
        return {
            k: jax.make_array_from_process_local_data(self.batch_sharding, np.asarray(v))
            for k, v in batch.items()
        }

    def predict_source(
        self, state: TrainState, source: Sequence[Any], operations: Sequence[Any], *,
        batch_size: int, worker_count: int = 0,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Predictions and targets ``(N, J, 3)``, relative to the centre, for all of ``source``.

        The last batch is padded to ``batch_size`` so one compiled shape serves the whole pass.
        """
        loader = tcinput.ordered_batches(source, operations, batch_size=batch_size,
                                         worker_count=worker_count)
        preds, targets = [], []
        for batch in loader:
            n = len(batch["targets"])
            padded = {k: tcinput.pad_rows(np.asarray(v), batch_size) for k, v in batch.items()}
            preds.append(np.asarray(self.predict(state, self.shard(padded)))[:n])
            targets.append(np.asarray(batch["targets"]))
        return np.concatenate(preds), np.concatenate(targets)


def make_mesh() -> Mesh:
    """All devices on one ``data`` axis: batches split across them, parameters replicated."""
    return Mesh(np.array(jax.devices()), ("data",))


class MetricsLog:
    """Appends metrics as JSON lines, and to TensorBoard when flax's writer can be imported."""

    def __init__(self, directory: Path):
        directory.mkdir(parents=True, exist_ok=True)
        self.path = directory / "metrics.jsonl"
        try:
            from flax.metrics import tensorboard  # needs tensorflow and tensorboard
        except ImportError:
            self.tensorboard = None
        else:
            self.tensorboard = tensorboard.SummaryWriter(str(directory / "tensorboard"))

    def write(self, step: int, metrics: Mapping[str, float]) -> None:
        with self.path.open("a") as f:
            f.write(json.dumps({"step": step, **metrics}) + "\n")
        if self.tensorboard is not None:
            for name, value in metrics.items():
                self.tensorboard.scalar(name, value, step)


def _check_finite(name: str, step: int, metrics: Mapping[str, float],
                  batch: Mapping[str, np.ndarray], directory: Path) -> None:
    """Raises FloatingPointError naming the step when the loss is not finite; the step's batch
    (as loaded, before augmentation) is kept beside the metrics for inspection."""
    if math.isfinite(metrics["loss"]):
        return
    path = directory / f"nonfinite_batch_step{step}.npz"
    np.savez(path, **batch)
    raise FloatingPointError(
        f"{name}: loss is {metrics['loss']} at step {step}; stopping. Its batch is in {path}; "
        "the checkpoints saved before it are kept. Lower the learning rate or check the inputs."
    )


class _Running:
    """Means of the step metrics since the last log line."""

    def __init__(self):
        self.sums: dict[str, float] = {}
        self.count = 0
        self.start = time.perf_counter()

    def add(self, metrics: Mapping[str, float]) -> None:
        for k, v in metrics.items():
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

    ``cfg`` holds ``batch_size``, ``num_steps``, ``eval_every_steps``, ``log_every_steps`` and
    ``eval_batch_size``; ``keys`` are the (init, data, loop) keys. Validation MPJPE is measured
    every ``eval_every_steps`` and at the end, and each measurement saves a checkpoint.
    Returns ``{"best_step", "val_mpjpe_mm"}`` of the best checkpoint; a finished run returns
    at once.
    Raises FloatingPointError, naming the step, when the loss stops being finite.
    """
    if len(data.val) == 0:
        raise ValueError(f"{task.name}: no validation records; raise data.val_fraction")
    ndev = mesh.devices.size
    for field in ("batch_size", "eval_batch_size"):
        if cfg[field] % ndev:
            raise ValueError(f"{task.name}: {field}={cfg[field]} is not a multiple of the "
                             f"{ndev} devices")
    checkpoints = StageCheckpoints(directory / "checkpoints")
    try:
        latest = checkpoints.latest_step()
        if latest is None or latest < cfg.num_steps:
            _train(task, data, cfg, directory, keys, mesh, checkpoints, latest)
        else:
            logger.info("%s: trained to step %d already; skipped", task.name, latest)
        return {"best_step": checkpoints.best_step(), "val_mpjpe_mm": checkpoints.best_metric()}
    finally:
        checkpoints.close()


def trainer_for(task: Task, mesh: Mesh) -> Trainer:
    """One Trainer (so one compilation) per task and mesh, shared by every run in a process.

    Tasks differing only in name (the two streams' LSTMs) share it too.
    """
    return _trainer(dataclasses.replace(task, name=""), mesh)


@functools.cache
def _trainer(task: Task, mesh: Mesh) -> Trainer:
    return Trainer(task, mesh)


def _train(task, data, cfg, directory, keys, mesh, checkpoints, latest) -> None:
    trainer = trainer_for(task, mesh)
    init_key, data_key, loop_key = keys
    if latest is None:
        state = trainer.init(init_key)
    else:
        logger.info("%s: resuming from step %d", task.name, latest)
        state = checkpoints.restore(latest, abstract_state(trainer))
    step = int(state.step)
    iterator = tcinput.training_batches(
        data.train, data.operations, batch_size=cfg.batch_size,
        seed=int(jax.random.randint(data_key, (), 0, 2**31 - 1)), start=step,
        worker_count=data.worker_count)
    log = MetricsLog(directory)

    def validate(state: TrainState) -> float:
        pred, target = trainer.predict_source(state, data.val, data.operations,
                                              batch_size=cfg.eval_batch_size,
                                              worker_count=data.worker_count)
        return float(mpjpe_mm(pred, target))

    running = _Running()
    bar = tqdm(total=cfg.num_steps, initial=step, desc=task.name, file=sys.stderr,
               mininterval=1.0, dynamic_ncols=True)

    def consume(step: int, metrics: Mapping[str, jax.Array], batch: Mapping[str, np.ndarray]
                ) -> None:
        values = {k: float(v) for k, v in jax.device_get(metrics).items()}
        _check_finite(task.name, step, values, batch, directory)
        running.add(values)
        bar.set_postfix(loss=f"{values['loss']:.4g}", mpjpe_mm=f"{running.means()['mpjpe_mm']:.1f}")
        if step % cfg.log_every_steps == 0:
            means, count = running.means(), running.count
            seconds = running.reset()
            log.write(step, {**means, "examples_per_s": count * cfg.batch_size / seconds})

    pending = None  # the previous step's metrics, read after the next step is dispatched
    with bar:
        while step < cfg.num_steps:
            host_batch = next(iterator)
            state, metrics = trainer.train_step(state, trainer.shard(host_batch), loop_key)
            if pending is not None:
                consume(*pending)
            step += 1
            pending = (step, metrics, host_batch)
            if step % cfg.eval_every_steps == 0 or step == cfg.num_steps:
                consume(*pending)
                pending = None
                val = validate(state)
                log.write(step, {"val_mpjpe_mm": val})
                checkpoints.save(step, state, val)
                bar.write(f"{task.name} step {step}: validation MPJPE {val:.1f} mm")
            bar.update(1)


def abstract_state(trainer: Trainer) -> TrainState:
    """The trainer's state as shape/dtype/sharding structs, the template to restore into."""
    return jax.tree.map(lambda s, sh: jax.ShapeDtypeStruct(s.shape, s.dtype, sharding=sh),
                        trainer.state_shape, trainer.state_sharding)


def best_step(directory: Path) -> int | None:
    """The step of the best checkpoint of the stage in ``directory``; None when there is none."""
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
        return trainer, checkpoints.restore(step, abstract_state(trainer)), step
    finally:
        checkpoints.close()


# ---------------------------------------------------------------------------------------------
# The three stages.


# A task is fixed by its model and optimiser settings. The builders below are cached on exactly
# those (as hashable tuples), so runs that share them share one Trainer and its compilations.
Settings = tuple[tuple[str, Any], ...]


def _settings(cfg: Mapping[str, Any]) -> Settings:
    """A flat config section as a sorted tuple of (key, value), lists made tuples."""
    return tuple(sorted((k, tuple(v) if isinstance(v, list | tuple) else v)
                        for k, v in cfg.items()))


def _rmsprop(train_cfg: ml_collections.ConfigDict) -> Settings:
    return (("decay", train_cfg.rmsprop_decay), ("eps", train_cfg.rmsprop_eps),
            ("learning_rate", train_cfg.learning_rate))


def _joints(y: jax.Array, num_joints: int) -> jax.Array:
    return y.reshape(y.shape[0], num_joints, 3)


def _dropout_rngs(key: jax.Array | None) -> nnx.Rngs | None:
    return None if key is None else nnx.Rngs(dropout=key)


def pvh_task(config: ml_collections.ConfigDict, num_joints: int) -> Task:
    """Stage 1: the ConvNet from a uint8 volume ``(B, D, D, D)`` to joints ``(B, J, 3)``."""
    return _pvh_task(_settings(config.pvh.model), _rmsprop(config.pvh.train),
                     bool(config.pvh.rotate), num_joints)


@functools.cache
def _pvh_task(model: Settings, optimizer: Settings, rotate: bool, num_joints: int) -> Task:
    def predict(model, batch, key):
        volume = batch["volume"]
        if volume.dtype == jnp.uint8:
            volume = volume.astype(jnp.float32) / 255.0
        return _joints(model(volume[..., None], rngs=_dropout_rngs(key)), num_joints)

    def augment(batch, key):
        theta_B = jax.random.uniform(key, batch["volume"].shape[:1], maxval=2.0 * jnp.pi)
        volume = batch["volume"].astype(jnp.float32) / 255.0
        volume, targets = tcinput.rotate_about_vertical(volume, batch["targets"], theta_B)
        return {**batch, "volume": volume, "targets": targets}

    return Task(
        name="pvh",
        make_model=lambda rngs: models.PVHNet(num_joints=num_joints, **dict(model), rngs=rngs),
        predict=predict,
        optimizer=optax.rmsprop(**dict(optimizer)),
        augment=augment if rotate else None,
    )


def lstm_task(config: ml_collections.ConfigDict, stream: str, num_joints: int) -> Task:
    """Stage 2: a TemporalLSTM from one stream's window ``(B, T, 1, J, 3)`` to ``(B, J, 3)``."""
    task = _lstm_task(_settings(config.lstm.model), _rmsprop(config.lstm.train), num_joints)
    return dataclasses.replace(task, name=f"lstm_{stream}")


@functools.cache
def _lstm_task(model: Settings, optimizer: Settings, num_joints: int) -> Task:
    def predict(model, batch, key):
        x_BxTxSxJx3 = batch["inputs"]
        x_BxTxF = x_BxTxSxJx3.reshape(*x_BxTxSxJx3.shape[:2], -1)
        return _joints(model(x_BxTxF, rngs=_dropout_rngs(key)), num_joints)

    return Task(
        name="lstm",
        make_model=lambda rngs: models.TemporalLSTM(num_joints=num_joints, **dict(model),
                                                    rngs=rngs),
        predict=predict,
        optimizer=optax.rmsprop(**dict(optimizer)),
    )


def fusion_task(config: ml_collections.ConfigDict, num_joints: int) -> Task:
    """Stage 3: the fusion layer from both TSP streams ``(B, 1, 2, J, 3)`` to ``(B, J, 3)``."""
    return _fusion_task(_settings(config.fusion.model), _rmsprop(config.fusion.train),
                        num_joints)


@functools.cache
def _fusion_task(model: Settings, optimizer: Settings, num_joints: int) -> Task:
    def predict(model, batch, key):
        x_BxSxJx3 = batch["inputs"][:, -1]
        return _joints(model(x_BxSxJx3[:, 0], x_BxSxJx3[:, 1]), num_joints)

    return Task(
        name="fusion",
        make_model=lambda rngs: models.Fusion(num_joints=num_joints, **dict(model), rngs=rngs),
        predict=predict,
        optimizer=optax.rmsprop(**dict(optimizer)),
    )


# ---------------------------------------------------------------------------------------------
# Running the stages.


def parse_stages(stages: str) -> tuple[str, ...]:
    """``"pvh,lstm"`` → the named stages in the paper's order; unknown names raise ValueError."""
    names = {s.strip() for s in stages.split(",") if s.strip()}
    if not names or names - set(STAGES):
        raise ValueError(f"stages: expected a comma-separated subset of {STAGES}, got {stages!r}")
    return tuple(s for s in STAGES if s in names)


def _estimates_path(workdir: Path, task_name: str, split: str, step: int) -> Path:
    """Where a stage's per-frame estimates of ``split`` from its checkpoint ``step`` live.

    Inside the stage's own directory, so deleting a stage to retrain it takes its outputs along;
    named by step, so a stage trained further never hands on stale estimates.
    """
    return workdir / task_name / "estimates" / f"{split}.step{step}.npy"


def stage_tasks(config: ml_collections.ConfigDict, num_joints: int) -> dict[str, Task]:
    """The four training runs of the three stages, by name, in training order."""
    return {
        "pvh": pvh_task(config, num_joints),
        "lstm_pvh": lstm_task(config, "pvh", num_joints),
        "lstm_imu": lstm_task(config, "imu", num_joints),
        "fusion": fusion_task(config, num_joints),
    }


class _Pipeline:
    """The splits of one workdir, their frame caches, the tasks, and every stream's estimates."""

    def __init__(self, config: ml_collections.ConfigDict, workdir: Path,
                 source_fn: Callable[[str], Sequence[Any]]):
        self.config = config
        self.workdir = workdir
        self.mesh = make_mesh()
        self.workers = config.data.worker_count
        self.train_split = config.data.train_split
        eval_splits = [s.strip() for s in config.data.eval_splits.split(",") if s.strip()]
        self.eval_splits = tuple(eval_splits)
        self.splits = tuple(dict.fromkeys([self.train_split, *eval_splits]))
        self.sources = {s: source_fn(s) for s in self.splits}
        volume_shape = np.shape(self.sources[self.train_split][0]["volume"])
        expected = (config.pvh.model.volume_size,) * 3
        if volume_shape != expected:
            raise ValueError(f"pvh.model.volume_size: the data's volumes are {volume_shape}, "
                             f"the config expects {expected}")
        self.frames = {s: tcinput.FrameArrays(workdir / "cache" / s) for s in self.splits}
        for split in self.splits:
            tcinput.cache_frames(self.sources[split], self.frames[split],
                                 batch_size=config.data.cache_batch_size, worker_count=self.workers)
        train = self.frames[self.train_split]
        self.held_out = tcinput.holdout_mask(train.index(), train["num_frames"][:],
                                             config.data.val_fraction)
        if not self.held_out.any() or self.held_out.all():
            raise ValueError(f"data.val_fraction={config.data.val_fraction} leaves no "
                             "training or no validation frames")
        self.train_rows = np.flatnonzero(~self.held_out)
        self.val_rows = np.flatnonzero(self.held_out)
        self.tasks = stage_tasks(config, train["joints"].shape[1])
        self._streams: dict[str, dict[str, tcinput.NpyArray]] = {}

    def windows(self, split: str, look_back: int) -> np.ndarray:
        """Look-back rows; in the training split held-out frames never look back into training."""
        segments = self.held_out if split == self.train_split else None
        return tcinput.window_rows(self.frames[split].index(), look_back, segments)

    def stream(self, name: str) -> dict[str, tcinput.NpyArray]:
        """Per-frame world estimates ``(N, J, 3)`` of stream ``name`` on every split, cached.

        ``imu`` is the FK solve; ``pvh``, ``pvh_tsp``, ``imu_tsp`` and ``fused`` come from the
        best checkpoint of the stage that makes them, which must have been trained.
        """
        if name not in self._streams:
            self._streams[name] = self._make_stream(name)
        return self._streams[name]

    def _make_stream(self, name: str) -> dict[str, tcinput.NpyArray]:
        frames = self.frames
        if name == "imu":
            placement = self.config.imu.placement
            key = f"imu_at_{placement}"  # cached per placement
            for split in self.splits:
                if not frames[split].has(key):
                    frames[split].put(key, tcinput.imu_estimates(frames[split],
                                                                 placement=placement))
            return {s: frames[s][key] for s in self.splits}
        if name == "pvh":
            return self._estimates("pvh", lambda s: (self.sources[s], (tcinput.VolumeRecord(),)))
        if name in ("pvh_tsp", "imu_tsp"):
            base = self.stream(name.removesuffix("_tsp"))
            look_back = self.config.lstm.look_back
            return self._estimates(f"lstm_{name.removesuffix('_tsp')}", lambda s: (
                tcinput.WindowSource(frames[s], [base[s]], self.windows(s, look_back)), ()))
        if name == "fused":
            pvh, imu = self.stream("pvh_tsp"), self.stream("imu_tsp")
            return self._estimates("fusion", lambda s: (tcinput.WindowSource(
                frames[s], [pvh[s], imu[s]], np.arange(len(frames[s]))[:, None]), ()))
        raise ValueError(f"name: unknown stream {name!r}")

    def _estimates(self, task_name: str, make_source: Callable[[str], tuple[Sequence[Any], tuple]],
                   ) -> dict[str, tcinput.NpyArray]:
        """A task's best checkpoint's predictions on every split, in world metres, cached."""
        directory = self.workdir / task_name
        step = best_step(directory)
        if step is None:
            raise FileNotFoundError(f"{task_name}: no checkpoint in {directory}; run that stage "
                                    "first (--stages)")
        paths = {s: _estimates_path(self.workdir, task_name, s, step) for s in self.splits}
        missing = [s for s, p in paths.items() if not p.exists()]
        if missing:
            trainer, state, _ = load_state(self.tasks[task_name], directory, self.mesh)
            batch_size = self.stage_config(task_name).train.eval_batch_size
            for split in missing:
                source, operations = make_source(split)
                pred, _ = trainer.predict_source(state, source, operations,
                                                 batch_size=batch_size, worker_count=self.workers)
                tcinput.save_npy(paths[split], pred + self.frames[split]["centre"][:, None, :])
                for stale in paths[split].parent.glob(f"{split}.step*.npy"):
                    if stale != paths[split]:
                        stale.unlink()
        return {s: tcinput.NpyArray(p) for s, p in paths.items()}

    def stage_config(self, task_name: str) -> ml_collections.ConfigDict:
        return self.config[task_name.split("_")[0]]

    def data(self, task_name: str) -> Data:
        """One task's training and validation records: rows of the training split whose window,
        streams and ground truth are all finite (a lost IMU frame is left out, never patched)."""
        split, frames = self.train_split, self.frames[self.train_split]
        if task_name == "pvh":
            keep = tcinput.finite_rows(np.arange(len(frames))[:, None], frames["joints"])
            source = self.sources[split]
            return Data(tcinput.SubsetSource(source, np.intersect1d(self.train_rows, keep)),
                        tcinput.SubsetSource(source, np.intersect1d(self.val_rows, keep)),
                        (tcinput.VolumeRecord(),), self.workers)
        if task_name == "fusion":
            streams, look_back = ["pvh_tsp", "imu_tsp"], 1
        else:
            streams, look_back = [task_name.removeprefix("lstm_")], self.config.lstm.look_back
        arrays = [self.stream(name)[split] for name in streams]
        windows = self.windows(split, look_back)
        keep = tcinput.finite_rows(windows, frames["joints"], *arrays)
        return Data(
            tcinput.WindowSource(frames, arrays, windows[np.intersect1d(self.train_rows, keep)]),
            tcinput.WindowSource(frames, arrays, windows[np.intersect1d(self.val_rows, keep)]),
            worker_count=self.workers)

    def write_predictions(self) -> list[Path]:
        """``predictions/<split>.npz`` for each evaluation split: index, ground truth and every
        stream whose stage has been trained (``average`` is the mean of the two TSP streams)."""
        available = ["imu"]
        for name, task_name in (("pvh", "pvh"), ("pvh_tsp", "lstm_pvh"),
                                ("imu_tsp", "lstm_imu"), ("fused", "fusion")):
            if best_step(self.workdir / task_name) is not None:
                available.append(name)
        written = []
        for split in self.eval_splits:
            frames = self.frames[split]
            arrays = {k: frames[k][:] for k in ("subject", "sequence", "frame", "joints", "centre")}
            arrays |= {name: self.stream(name)[split][:] for name in available}
            if "pvh_tsp" in arrays and "imu_tsp" in arrays:
                arrays["average"] = np.asarray(
                    models.average_fusion(arrays["pvh_tsp"], arrays["imu_tsp"]))
            path = self.workdir / "predictions" / f"{split}.npz"
            path.parent.mkdir(parents=True, exist_ok=True)
            np.savez(path.with_suffix(".tmp.npz"), **arrays)
            path.with_suffix(".tmp.npz").replace(path)
            written.append(path)
        return written


def train_and_evaluate(
    config: ml_collections.ConfigDict,
    workdir: str | Path,
    source_fn: Callable[[str], Sequence[Any]] | None = None,
) -> dict[str, Any]:
    """Runs the config's stages in order in ``workdir``; finished stages are skipped.

    ``source_fn(split)`` gives a split's random-access source of dataset examples; by default the
    tfds data source ``config.data.name`` in ``config.data.data_dir``. Returns (and writes to
    ``summary.json``) each stage's best step and validation MPJPE (mm), and ``val_mpjpe_mm`` of
    the last stage run; writes the evaluation splits' predictions under ``predictions/``.
    """
    workdir = Path(workdir)
    workdir.mkdir(parents=True, exist_ok=True)
    if source_fn is None:
        def source_fn(split: str) -> Sequence[Any]:
            return tcinput.open_source(config.data.name, split, config.data.data_dir)
    stages = parse_stages(config.stages)
    init_key, data_key, loop_key = jax.random.split(jax.random.key(config.seed), 3)
    pipe = _Pipeline(config, workdir, source_fn)
    summary_path = workdir / "summary.json"
    summary = json.loads(summary_path.read_text()) if summary_path.exists() else {"stages": {}}
    task_names = {"pvh": ["pvh"], "lstm": ["lstm_pvh", "lstm_imu"], "fusion": ["fusion"]}
    numbers = {"pvh": 0, "lstm_pvh": 1, "lstm_imu": 2, "fusion": 3}
    for stage in stages:
        for name in task_names[stage]:
            keys = tuple(jax.random.fold_in(k, numbers[name])
                         for k in (init_key, data_key, loop_key))
            result = fit(pipe.tasks[name], pipe.data(name), pipe.stage_config(name).train,
                         workdir / name, keys, pipe.mesh)
            summary["stages"][name] = result
            summary["val_mpjpe_mm"] = result["val_mpjpe_mm"]
            summary_path.write_text(json.dumps(summary, indent=2))
    pipe.write_predictions()
    return summary
