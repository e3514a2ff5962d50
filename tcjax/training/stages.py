"""The paper's stages as one table: what each training run reads, what it writes, how it learns.

Streams are per-frame joint estimates ``(N, J, 3)`` in world metres:

  imu      the FK solve of the frame's IMU readings, placed by the volume centre (no training).
  pvh      the 3-D ConvNet's estimate from the frame's volume.
  pvh_tsp  the TemporalLSTM's estimate from a look-back window of ``pvh``.
  imu_tsp  the TemporalLSTM's estimate from a look-back window of ``imu``.
  fused    the fusion layer's estimate from ``pvh_tsp`` and ``imu_tsp`` of the same frame.
  mean_pose  the training frames' mean of ``joints − centre``, placed at the frame's volume
           centre (no training: the floor any learned stream must beat).
  tri_cpm  Tri-CPM (§4.1): the CPM's 2-D joints in every view's crop, triangulated with the
           sigmoid rejection (tcjax.streams.triangulation).
  tri_cpm_tsp  the TemporalLSTM's estimate from a look-back window of ``tri_cpm``.
  fused_tricpm  the fusion layer's estimate from ``tri_cpm_tsp`` and ``imu_tsp`` (ours: the
           paper fuses PVH-TSP only).

:data:`STAGES` lists the training runs in training order; each reads streams (none: the
dataset's examples) and writes one. Its ``source`` (tcjax.training.records.Source) says what
one of its records is: a frame's ``volume``, the look-back ``windows`` of the streams it reads,
or the ``crops`` config's per-view crops of the frame. ``section`` names the run's config
section; ``selector`` the name that ``config.stages`` selects it by: ``pvh``, ``lstm`` (both of
the paper's LSTMs), ``fusion``, and ``tricpm`` (the CPM, its LSTM and its fusion). Networks
regress joints relative to the frame's volume centre (see tcjax.data.input).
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

from tcjax import models
from tcjax.geometry.rotations import vertical_rotation
from tcjax.streams import heatmaps, pvh
from tcjax.training import tricpm_views
from tcjax.training.records import Source
from tcjax.training.trainer import Batch, PredictFn, Task


class Stream(enum.StrEnum):
    """A per-frame estimate, by the key it has in the predictions file."""

    PVH = "pvh"
    IMU = "imu"
    PVH_TSP = "pvh_tsp"
    IMU_TSP = "imu_tsp"
    FUSED = "fused"
    MEAN_POSE = "mean_pose"
    TRI_CPM = "tri_cpm"
    TRI_CPM_TSP = "tri_cpm_tsp"
    FUSED_TRICPM = "fused_tricpm"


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

    Training augments each volume and its targets together, in one trilinear resampling
    (``tcjax.streams.pvh.rotate_about_vertical``):
    - a turn θ ∈ [0, 2π) about the vertical (``section.rotate``, the paper's);
    - a scale drawn uniformly from [1 − ``scale_jitter``, 1 + ``scale_jitter``] about the floor
      below the centre (``section.scale_jitter``, ours; 0 is off): a taller or shorter performer
      on the same floor, so that a few training bodies cover the heights of new ones;
    - a shift drawn uniformly from [−``shift_m``ᵢ, ``shift_m``ᵢ] metres along world x, y, z
      (``section.shift_m``, ours; zeros are off): robustness to the error of the centre.

    With ``section.canonical_heading`` (ours; off is the paper's) every prediction, in training
    and after, first turns the volume by its torso's principal heading
    (``tcjax.streams.pvh.principal_heading`` over ``section.heading_band_m``), so the ConvNet sees
    each performer facing ±z, and turns its joints back: it learns the pose and which way is front,
    not every heading. The turn augmentation then changes little but the resampling.
    """
    shift_m = tuple(float(v) for v in section.shift_m)
    canonical = bool(section.canonical_heading)
    band_m = tuple(float(v) for v in section.heading_band_m)
    key = _key("pvh", section, num_joints, rotate=bool(section.rotate),
               scale_jitter=float(section.scale_jitter), shift_m=shift_m,
               canonical_heading=canonical, heading_band_m=band_m if canonical else None)

    def predict(model, batch, dropout_key):
        volume = batch["volume"]
        if volume.dtype == jnp.uint8:
            volume = volume.astype(jnp.float32) / 255.0
        rngs = None if dropout_key is None else nnx.Rngs(dropout=dropout_key)
        if not canonical:
            return _joints(model(volume[..., None], rngs=rngs), num_joints)
        theta_B = pvh.principal_heading(volume, batch["voxel_m"], band_m)
        facing = jax.vmap(pvh.rotate_volume_about_vertical)(volume, theta_B)
        joints = _joints(model(facing[..., None], rngs=rngs), num_joints)
        # The net's joints are in the turned frame: X_turned = R X, so X = Rᵀ X_turned.
        R_Bx3x3 = vertical_rotation(theta_B).astype(joints.dtype)
        return jnp.einsum("bji,bkj->bki", R_Bx3x3, joints)

    def augment(batch, augment_key):
        turn_key, scale_key, shift_key = jax.random.split(augment_key, 3)
        b = batch["volume"].shape[0]
        theta_B = (jax.random.uniform(turn_key, (b,), maxval=2.0 * jnp.pi) if key.rotate
                   else jnp.zeros((b,)))
        scale_B = 1.0 + jax.random.uniform(scale_key, (b,), minval=-key.scale_jitter,
                                           maxval=key.scale_jitter)
        reach_3 = jnp.asarray(key.shift_m, jnp.float32)
        shift_Bx3_m = jax.random.uniform(shift_key, (b, 3), minval=-reach_3, maxval=reach_3)
        volume = batch["volume"].astype(jnp.float32) / 255.0
        volume, targets = pvh.rotate_about_vertical(
            volume, batch["targets"], theta_B, shift_Bx3_m=shift_Bx3_m,
            voxel_m_B=batch["voxel_m"], scale_B=scale_B, floor_y_m_B=batch["floor_y_m"])
        return {**batch, "volume": volume, "targets": targets}

    augmented = key.rotate or key.scale_jitter > 0 or any(v > 0 for v in key.shift_m)
    return _task(name, key, models.PVHNet, predict, augment if augmented else None)


LSTM_INPUTS = ("window", "motion")
"""What the temporal LSTM reads (``config.lstm.inputs``): "window", the paper's, the window's
estimates as the feed gives them (metres, relative to the last frame's volume centre); or
"motion", ours, each frame of the window minus its last frame, the LSTM's output then added to
the last frame. A look-back's job is to tell noise from motion, which the differences between
its frames show wherever the body stands and whatever pose it holds; read from the estimates
themselves, the same correction must be learnt at every position and pose, and a small capture
teaches it only for the poses it has (tests/test_positive_controls.py: on i.i.d. noise over
slow motion "window" learns nothing that transfers to new takes, "motion" removes a third)."""


def lstm_task(section: ml_collections.ConfigDict, num_joints: int, name: str = "lstm") -> Task:
    """A TemporalLSTM from one stream's window ``(B, T, 1, J, 3)`` to ``(B, J, 3)``;
    ``section`` is ``config.lstm``, whose ``inputs`` (``LSTM_INPUTS``) says what the LSTM
    reads."""
    inputs = section.get("inputs", "window")
    if inputs not in LSTM_INPUTS:
        raise ValueError(f"lstm.inputs: expected one of {LSTM_INPUTS}, got {inputs!r}")
    key = _key("lstm", section, num_joints, inputs=inputs)

    def predict(model, batch, dropout_key):
        del dropout_key  # the paper's TSP model has no dropout
        x_BxTxSxJx3 = batch["inputs"]
        if inputs == "window":
            return _joints(model(x_BxTxSxJx3.reshape(*x_BxTxSxJx3.shape[:2], -1)), num_joints)
        last_Bx1xSxJx3 = x_BxTxSxJx3[:, -1:]
        motion = (x_BxTxSxJx3 - last_Bx1xSxJx3).reshape(*x_BxTxSxJx3.shape[:2], -1)
        return _joints(model(motion), num_joints) + last_Bx1xSxJx3[:, 0, 0]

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


def cpm_task(section: ml_collections.ConfigDict, num_joints: int, name: str = "cpm") -> Task:
    """The CPM (Wei et al. 2016) on per-view crops, and Tri-CPM's 3-D joints from it;
    ``section`` is ``config.cpm``.

    Training records are single views (``tcjax.data.input.CropViewSource``): ``crop`` ``(B, S, S,
    3)`` uint8 and the ground truth's ``uv`` ``(B, J, 2)`` crop pixels and ``visible`` ``(B,
    J)``; the loss is every stage's squared error against Gaussian belief maps of
    ``sigma_px`` (intermediate supervision, tcjax.streams.heatmaps). Evaluation records are whole
    frames (``tcjax.data.input.CropFrameSource``): the C views' crops, their boxes and cameras and
    the volume centre. ``infer`` decodes each view's last-stage maps into joints (crop pixels,
    confidence), maps them into the full image and triangulates them with the sigmoid
    rejection (``a``, ``b``; tcjax.streams.triangulation), giving joints ``(B, J, 3)`` relative to
    the centre, as every other task's: so validation picks the checkpoint by 3-D MPJPE, and its
    estimates feed the pipeline as any stream's. A joint fewer than two views agree on is put
    at the volume centre (its error counts in full). The pass is
    ``tcjax.training.tricpm_views.triangulated_views``, whose views ``infer`` leaves out.
    """
    key = _key("cpm", section, num_joints, sigma_px=float(section.sigma_px),
               a=float(section.a), b=float(section.b))

    def predict(model, batch, dropout_key):
        del dropout_key  # the CPM has no dropout
        return model(batch["crop"].astype(jnp.float32) / 255.0)

    def loss(beliefs_BxTxHxWxK, batch):
        map_hw = tuple(beliefs_BxTxHxWxK.shape[2:4])
        stride = batch["crop"].shape[1] // map_hw[0]
        targets = heatmaps.gaussian_targets(batch["uv"], batch["visible"] > 0, map_hw, stride,
                                            key.sigma_px)
        return heatmaps.intermediate_loss(beliefs_BxTxHxWxK, targets)

    def infer(model, batch, dropout_key):
        del dropout_key
        return tricpm_views.triangulated_views(model, batch, key.a, key.b)["joints"]

    return dataclasses.replace(_task(name, key, models.CPM, predict), loss=loss, infer=infer)


def _one_frame(config: ml_collections.ConfigDict) -> int:
    """The ConvNet reads one frame's volume; the fusion layer the TSP streams of one frame."""
    del config
    return 1


def _lstm_look_back(config: ml_collections.ConfigDict) -> int:
    return config.lstm.look_back


@dataclasses.dataclass(frozen=True)
class Stage:
    """One training run: its directory ``name``, its config ``section``, the streams it
    ``reads`` (none: the dataset's examples), the stream it ``writes``, its task builder
    ``make_task(config[section], J, name)``, its window length ``look_back(config)``, what its
    records are (``source``: ``WINDOWS`` exactly when it reads streams) and the name
    ``config.stages`` selects it by (default: its section).
    """

    name: str
    section: str
    reads: tuple[Stream, ...]
    writes: Stream
    make_task: Callable[[ml_collections.ConfigDict, int, str], Task]
    look_back: Callable[[ml_collections.ConfigDict], int]
    source: Source
    selector: str = ""

    def __post_init__(self):
        if not self.selector:
            object.__setattr__(self, "selector", self.section)
        if (self.source is Source.WINDOWS) != bool(self.reads):
            raise ValueError(f"stage {self.name}: source {self.source!r} with reads "
                             f"{self.reads}: a stage reads streams exactly when its records "
                             f"are their windows ({Source.WINDOWS!r})")

    def task(self, config: ml_collections.ConfigDict, num_joints: int) -> Task:
        return self.make_task(config[self.section], num_joints, self.name)


STAGES: tuple[Stage, ...] = (
    Stage("pvh", "pvh", (), Stream.PVH, pvh_task, _one_frame, Source.VOLUME),
    Stage("lstm_pvh", "lstm", (Stream.PVH,), Stream.PVH_TSP, lstm_task, _lstm_look_back,
          Source.WINDOWS),
    Stage("lstm_imu", "lstm", (Stream.IMU,), Stream.IMU_TSP, lstm_task, _lstm_look_back,
          Source.WINDOWS),
    Stage("fusion", "fusion", (Stream.PVH_TSP, Stream.IMU_TSP), Stream.FUSED, fusion_task,
          _one_frame, Source.WINDOWS),
    Stage("cpm", "cpm", (), Stream.TRI_CPM, cpm_task, _one_frame, Source.CROPS,
          selector="tricpm"),
    Stage("lstm_tricpm", "lstm", (Stream.TRI_CPM,), Stream.TRI_CPM_TSP, lstm_task,
          _lstm_look_back, Source.WINDOWS, selector="tricpm"),
    Stage("fusion_tricpm", "fusion", (Stream.TRI_CPM_TSP, Stream.IMU_TSP), Stream.FUSED_TRICPM,
          fusion_task, _one_frame, Source.WINDOWS, selector="tricpm"),
)
"""The training runs in training order; a run's position is the number its keys fold in (the
Tri-CPM runs come last, so adding them changed no other run's keys)."""

SECTIONS: tuple[str, ...] = tuple(dict.fromkeys(stage.section for stage in STAGES))
"""The config sections of the runs: pvh, lstm, fusion, cpm."""

SELECTORS: tuple[str, ...] = tuple(dict.fromkeys(stage.selector for stage in STAGES))
"""The names ``config.stages`` selects runs by: pvh, lstm, fusion (the paper's), tricpm."""

WRITERS: dict[Stream, Stage] = {stage.writes: stage for stage in STAGES}
"""The run that makes each trained stream (``imu`` and ``mean_pose`` have none)."""

UNTRAINED: tuple[Stream, ...] = (Stream.IMU, Stream.MEAN_POSE)
"""The streams no run writes: the pipeline computes them, so they are always available."""


def needs_imu(stage: Stage) -> bool:
    """Whether ``stage`` reads the IMU stream, directly or through a stream it reads (the fusion
    layer reads ``imu_tsp``): it cannot train on a dataset without IMUs (Human3.6M)."""
    return any(read is Stream.IMU or (read in WRITERS and needs_imu(WRITERS[read]))
               for read in stage.reads)


def parse_stages(selectors: Sequence[str]) -> tuple[Stage, ...]:
    """The runs the names select (e.g. ``("fusion", "pvh")``, ``SELECTORS``), in training order.

    Raises ValueError for an empty selection or an unknown name.
    """
    names = set(selectors)
    if not names or names - set(SELECTORS):
        raise ValueError(
            f"stages: expected a subset of {SELECTORS}, got {tuple(selectors)!r}; on the "
            "command line --stages=pvh,lstm, or --config.stages=pvh --config.stages=lstm")
    return tuple(stage for stage in STAGES if stage.selector in names)
