"""The paper's stages as one table: what each training run reads, what it writes, how it learns.

Streams are per-frame joint estimates ``(N, J, 3)`` in world metres:

  imu      the FK solve of the frame's IMU readings, placed by the volume centre (no training).
  pvh      the 3-D ConvNet's estimate from the frame's volume.
  pvh_tsp  the TemporalLSTM's estimate from a look-back window of ``pvh``.
  imu_tsp  the TemporalLSTM's estimate from a look-back window of ``imu``.
  fused    the fusion layer's estimate from ``pvh_tsp`` and ``imu_tsp`` of the same frame.
  mean_pose  the training frames' mean of ``joints − centre``, placed at the frame's volume
           centre (no training: the floor any learned stream must beat).

:data:`STAGES` lists the four training runs in training order; each reads streams (none: the
dataset's volumes) and writes one. ``section`` names the run's config section, and the name that
``config.stages`` selects it by (``lstm`` selects both LSTMs). Networks regress joints relative
to the frame's volume centre (see tcjax.input).
"""

from __future__ import annotations

import dataclasses
import enum
from collections.abc import Callable, Sequence

import jax
import jax.numpy as jnp
import ml_collections
import optax
from flax import nnx

from tcjax import models, pvh
from tcjax.trainer import Batch, PredictFn, Task


class Stream(enum.StrEnum):
    """A per-frame estimate, by the key it has in the predictions file."""

    PVH = "pvh"
    IMU = "imu"
    PVH_TSP = "pvh_tsp"
    IMU_TSP = "imu_tsp"
    FUSED = "fused"
    MEAN_POSE = "mean_pose"


OPTIMIZERS = ("rmsprop", "adam")
"""``train.optimizer``: RMSprop (the paper's, for the LSTMs and the fusion layer) or Adam."""


def _optimizer_settings(train_cfg: ml_collections.ConfigDict) -> dict[str, object]:
    """The optimiser's name and settings: RMSprop with ``rmsprop_decay`` and ``rmsprop_eps``,
    or Adam with optax's defaults (b1 0.9, b2 0.999, eps 1e-8); both at ``learning_rate``."""
    if train_cfg.optimizer == "adam":
        return dict(name="adam", learning_rate=train_cfg.learning_rate)
    return dict(name="rmsprop", decay=train_cfg.rmsprop_decay, eps=train_cfg.rmsprop_eps,
                learning_rate=train_cfg.learning_rate)


def _make_optimizer(settings: ml_collections.FrozenConfigDict) -> optax.GradientTransformation:
    """The optimiser of :func:`_optimizer_settings`, its learning rate kept in its state
    (``optax.inject_hyperparams``), where the trainer reads it for the logs.

    Only the learning rate is injected: the other settings stay Python floats, as optax takes
    them, so every update is the same, bit for bit, as the optimiser's without injection.
    """
    factory = {"rmsprop": optax.rmsprop, "adam": optax.adam}[settings.name]
    fixed = {k: v for k, v in settings.items() if k not in ("name", "learning_rate")}

    def with_learning_rate(learning_rate: float) -> optax.GradientTransformation:
        return factory(learning_rate=learning_rate, **fixed)

    return optax.inject_hyperparams(with_learning_rate)(learning_rate=settings.learning_rate)


def _key(stage: str, section: ml_collections.ConfigDict, num_joints: int, **more: object
         ) -> ml_collections.FrozenConfigDict:
    """Everything a stage's task depends on: its model and optimiser settings, J, and ``more``."""
    return ml_collections.FrozenConfigDict(dict(
        stage=stage, model=section.model, optimizer=_optimizer_settings(section.train),
        num_joints=num_joints, **more))


def _task(name: str, key: ml_collections.FrozenConfigDict, model_class: type[nnx.Module],
          predict: PredictFn, augment: Callable[[Batch, jax.Array], Batch] | None = None
          ) -> Task:
    """A stage's task: ``model_class(num_joints=J, **key.model)`` trained by the optimiser of
    ``key.optimizer``."""
    return Task(
        name=name,
        key=key,
        make_model=lambda rngs: model_class(num_joints=key.num_joints, **key.model, rngs=rngs),
        predict=predict,
        optimizer=_make_optimizer(key.optimizer),
        augment=augment,
    )


def _joints(y: jax.Array, num_joints: int) -> jax.Array:
    return y.reshape(y.shape[0], num_joints, 3)


def pvh_task(section: ml_collections.ConfigDict, num_joints: int, name: str = "pvh") -> Task:
    """The ConvNet from a uint8 volume ``(B, D, D, D)`` to joints ``(B, J, 3)``; ``section`` is
    ``config.pvh``.

    Training augments each volume and its targets together: a turn θ ∈ [0, 2π) about the
    vertical (``section.rotate``, the paper's) and a shift drawn uniformly from
    [−``shift_m``, ``shift_m``]³ metres (``section.shift_m``, ours; 0 is off), in one trilinear
    resampling.
    """
    key = _key("pvh", section, num_joints, rotate=bool(section.rotate),
               shift_m=float(section.shift_m))

    def predict(model, batch, dropout_key):
        volume = batch["volume"]
        if volume.dtype == jnp.uint8:
            volume = volume.astype(jnp.float32) / 255.0
        rngs = None if dropout_key is None else nnx.Rngs(dropout=dropout_key)
        return _joints(model(volume[..., None], rngs=rngs), num_joints)

    def augment(batch, augment_key):
        turn_key, shift_key = jax.random.split(augment_key)
        b = batch["volume"].shape[0]
        theta_B = (jax.random.uniform(turn_key, (b,), maxval=2.0 * jnp.pi) if key.rotate
                   else jnp.zeros((b,)))
        shift_Bx3_m = jax.random.uniform(shift_key, (b, 3), minval=-key.shift_m,
                                         maxval=key.shift_m)
        volume = batch["volume"].astype(jnp.float32) / 255.0
        volume, targets = pvh.rotate_about_vertical(volume, batch["targets"], theta_B,
                                                    shift_Bx3_m=shift_Bx3_m,
                                                    voxel_m_B=batch["voxel_m"])
        return {**batch, "volume": volume, "targets": targets}

    augmented = key.rotate or key.shift_m > 0
    return _task(name, key, models.PVHNet, predict, augment if augmented else None)


def lstm_task(section: ml_collections.ConfigDict, num_joints: int, name: str = "lstm") -> Task:
    """A TemporalLSTM from one stream's window ``(B, T, 1, J, 3)`` to ``(B, J, 3)``;
    ``section`` is ``config.lstm``."""
    key = _key("lstm", section, num_joints)

    def predict(model, batch, dropout_key):
        del dropout_key  # the paper's TSP model has no dropout
        x_BxTxSxJx3 = batch["inputs"]
        return _joints(model(x_BxTxSxJx3.reshape(*x_BxTxSxJx3.shape[:2], -1)), num_joints)

    return _task(name, key, models.TemporalLSTM, predict)


def fusion_task(section: ml_collections.ConfigDict, num_joints: int,
                name: str = "fusion") -> Task:
    """The fusion layer from both TSP streams' one-frame window ``(B, 1, 2, J, 3)`` to
    ``(B, J, 3)``; ``section`` is ``config.fusion``."""
    key = _key("fusion", section, num_joints)

    def predict(model, batch, dropout_key):
        del dropout_key  # the fusion layer has no dropout
        x_BxSxJx3 = batch["inputs"][:, -1]
        return _joints(model(x_BxSxJx3[:, 0], x_BxSxJx3[:, 1]), num_joints)

    return _task(name, key, models.Fusion, predict)


def _one_frame(config: ml_collections.ConfigDict) -> int:
    """The ConvNet reads one frame's volume; the fusion layer the TSP streams of one frame."""
    del config
    return 1


def _lstm_look_back(config: ml_collections.ConfigDict) -> int:
    return config.lstm.look_back


@dataclasses.dataclass(frozen=True)
class Stage:
    """One training run: its directory ``name``, its config ``section``, the streams it
    ``reads`` (none: the dataset's volumes), the stream it ``writes``, its task builder
    ``make_task(config[section], J, name)`` and its window length ``look_back(config)``."""

    name: str
    section: str
    reads: tuple[Stream, ...]
    writes: Stream
    make_task: Callable[[ml_collections.ConfigDict, int, str], Task]
    look_back: Callable[[ml_collections.ConfigDict], int]

    def task(self, config: ml_collections.ConfigDict, num_joints: int) -> Task:
        return self.make_task(config[self.section], num_joints, self.name)


STAGES: tuple[Stage, ...] = (
    Stage("pvh", "pvh", (), Stream.PVH, pvh_task, _one_frame),
    Stage("lstm_pvh", "lstm", (Stream.PVH,), Stream.PVH_TSP, lstm_task, _lstm_look_back),
    Stage("lstm_imu", "lstm", (Stream.IMU,), Stream.IMU_TSP, lstm_task, _lstm_look_back),
    Stage("fusion", "fusion", (Stream.PVH_TSP, Stream.IMU_TSP), Stream.FUSED, fusion_task,
          _one_frame),
)
"""The training runs in training order; a run's position is the number its keys fold in."""

SECTIONS: tuple[str, ...] = tuple(dict.fromkeys(stage.section for stage in STAGES))
"""The names ``config.stages`` selects runs by, in the paper's order: pvh, lstm, fusion."""

WRITERS: dict[Stream, Stage] = {stage.writes: stage for stage in STAGES}
"""The run that makes each trained stream (``imu`` and ``mean_pose`` have none)."""

UNTRAINED: tuple[Stream, ...] = (Stream.IMU, Stream.MEAN_POSE)
"""The streams no run writes: the pipeline computes them, so they are always available."""


def needs_imu(stage: Stage) -> bool:
    """Whether ``stage`` reads the IMU stream, directly or through a stream it reads (the fusion
    layer reads ``imu_tsp``): it cannot train on a dataset without IMUs (Human3.6M)."""
    return any(read is Stream.IMU or (read in WRITERS and needs_imu(WRITERS[read]))
               for read in stage.reads)


def parse_stages(sections: Sequence[str]) -> tuple[Stage, ...]:
    """The runs of the named sections (e.g. ``("fusion", "pvh")``), in training order.

    Raises ValueError for an empty selection or an unknown name.
    """
    names = set(sections)
    if not names or names - set(SECTIONS):
        raise ValueError(
            f"stages: expected a subset of {SECTIONS}, got {tuple(sections)!r}; on the command "
            "line --stages=pvh,lstm, or --config.stages=pvh --config.stages=lstm")
    return tuple(stage for stage in STAGES if stage.section in names)
