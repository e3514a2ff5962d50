"""Experiments as Python config files: each defines ``get_config(arg=None)`` and ``sweep()``.

``arg`` is the short string after the file's colon on the command line
(``--config=experiments/demo.py:runlocal``), parsed by :func:`parse_arg` into typed defaults.
:func:`base_config` is the shape every experiment shares; files change its values only.
:func:`shrink_to_runlocal` is every experiment's ``runlocal``.
"""

from __future__ import annotations

import ml_collections


def parse_arg(arg: str | None, **defaults: bool | int | float | str) -> ml_collections.ConfigDict:
    """``"subjects=2,runlocal"`` → ConfigDict of ``defaults`` updated, each value cast to its
    default's type; a bare name sets a bool to True. Unknown names raise ValueError."""
    out = ml_collections.ConfigDict(dict(defaults))
    for item in filter(None, (part.strip() for part in (arg or "").split(","))):
        name, sep, value = item.partition("=")
        if name not in defaults:
            raise ValueError(f"arg: unknown setting {name!r}; known: {sorted(defaults)}")
        kind = type(defaults[name])
        if kind is bool:
            if sep and value.lower() not in ("true", "false", "1", "0"):
                raise ValueError(f"arg: {name} takes true/false, got {value!r}")
            out[name] = not sep or value.lower() in ("true", "1")
        elif not sep:
            raise ValueError(f"arg: {name} needs a value ({name}=...)")
        else:
            out[name] = kind(value)
    return out


def train_config(**overrides) -> ml_collections.ConfigDict:
    """One stage's optimiser and loop settings (RMSprop unless ``optimizer`` says otherwise)."""
    cfg = ml_collections.ConfigDict(dict(
        optimizer="rmsprop",  # tcjax.training.stages.OPTIMIZERS: "rmsprop" (the paper's) or "adam"
        learning_rate=1e-3,
        rmsprop_decay=0.9,  # Keras/TF default; the paper does not say
        rmsprop_eps=1e-8,
        batch_size=32,
        eval_batch_size=64,
        num_steps=1000,
        eval_every_steps=500,
        log_every_steps=50,
        # On CPU, compile the initialiser without XLA's optimisations: it runs once, so its
        # compile time is what it costs (tcjax.training.trainer.init_compiler_options).
        fast_init_compile=True,
        # Validate and checkpoint the initial state as step 0 (tcjax.training.trainer.fit): on
        # for the residual stages, whose step 0 is their input passed through, so the trained
        # layer is kept only where validation says it beats that input. Ours: the paper ships
        # the trained layers.
        validate_at_start=False,
    ))
    cfg.update(overrides)
    return cfg


def base_config() -> ml_collections.ConfigDict:
    """The paper's architecture and optimisers; data and run length set by each experiment."""
    config = ml_collections.ConfigDict()
    config.seed = 0
    config.stages = ("pvh", "lstm", "fusion")  # tcjax.training.stages.SECTIONS; see tcjax.main
    config.data = ml_collections.ConfigDict(dict(
        name="total_capture/pvh",
        data_dir="data/tfds",
        train_split="train",
        eval_splits=("test",),       # predictions are written for each
        # Validation (tcjax.training.folds): whole takes of the training subjects, never trained on;
        # one per subject, of three kinds of motion. The paper does not say how it validated.
        val_rule="takes",
        val_takes=("s1/acting2", "s2/freestyle2", "s3/walking3"),
        val_fraction=0.2,            # val_rule="tail" only: the last 20 % of each training take
        # Cross-fitting: the stages whose streams later stages read are trained on K-1 of K
        # folds of takes, K times, so that later stages train on out-of-fold estimates. 0: off.
        folds=2,
        # A fold run trains (K-1)/K of its stage's steps: the same passes over its smaller share.
        fold_steps="same_epochs",    # tcjax.training.folds.FOLD_STEPS
        worker_count=0,              # grain worker processes (0: read in the main process)
        cache_batch_size=256,
    ))
    config.pvh = ml_collections.ConfigDict(dict(
        # Table 1: Conv1 5³/64 s2, Conv2 3³/96, Conv3 3³/96, MP1, Conv4 3³/96, MP2, FC 1024, 1024.
        # Not in the paper, so ours: He-normal kernels for the ReLU layers, and Adam.
        model=dict(volume_size=30, conv_features=(64, 96, 96, 96), fc_features=(1024, 1024),
                   dropout_rate=0.5, kernel_init="he_normal",
                   conv_impl="xla"),  # "winograd": CPU's fast path
        rotate=True,                 # random rotation θ ∈ [0, 2π) about the vertical axis
        # Ours: a random scale in [1 - scale_jitter, 1 + scale_jitter] about the floor below the
        # centre, so that three training bodies cover the heights of new ones (adult statures
        # span about ±10 %: 1.6-1.95 m). 0: off.
        scale_jitter=0.1,
        # Ours: a random shift of up to this many metres along world x, y, z, for the error of
        # the performer centre. Its height is fixed above the floor (docs/totalcapture.md), so
        # vertically there is none; horizontally the mattes' centroid strays 1-2.5 cm (std) from
        # the skeleton's. A larger shift costs the short demo dearly: it must then learn to find
        # the body anywhere in the volume (docs/protocol.md). Zeros: off.
        shift_m=(0.05, 0.0, 0.05),
        # Ours, off in the paper's: turn each volume by its torso's principal horizontal axis
        # before the ConvNet and its joints back after (tcjax.training.stages.pvh_task), so that a
        # small capture need not teach it every heading. heading_band_m: the heights, metres above
        # the volume centre, whose occupancy gives the axis (0.85-1.5 m above the floor).
        canonical_heading=False,
        heading_band_m=(-0.25, 0.4),
        train=train_config(optimizer="adam", learning_rate=1e-4),
    ))
    config.imu = ml_collections.ConfigDict(dict(
        # tcjax.streams.imu.IMU_PLACEMENTS; the paper does not say. "vision": the translation that
        # best fits the ConvNet's estimate of the frame, so no body-specific offset is learnt.
        placement="vision",
        # tcjax.streams.imu.SPINE_MODES: "fixed", the paper's ("unmeasured bones kept fixed"), or
        # ours, "spread": the Hips→sternum rotation spread over Spine..Spine2 by bone length
        # (docs/conventions.md).
        spine="fixed",
    ))
    config.lstm = ml_collections.ConfigDict(dict(
        look_back=5,
        # tcjax.training.stages.LSTM_INPUTS: "motion" (ours), the window minus its last frame,
        # a correction to the last frame; "window" (the paper's), the estimates themselves.
        inputs="motion",
        model=dict(hidden_size=1024, num_layers=2, residual=True),
        train=train_config(learning_rate=1e-3, validate_at_start=True),
    ))
    config.fusion = ml_collections.ConfigDict(dict(
        # Ours: gate="per_joint", a learned weight per joint between the streams under the
        # 64-unit layer (tcjax.models.fusion); "none" is the paper's layer alone.
        model=dict(hidden_size=64, residual=True, gate="per_joint"),
        train=train_config(learning_rate=1e-4, validate_at_start=True),
    ))
    # Tri-CPM (§4.1; selected by config.stages' "tricpm"): Wei et al.'s CPM at their size
    # (tcjax.models.cpm.PAPER_SIZE, 368-px crops of the builder's crops config), its beliefs'
    # Gaussians of 7 px, and the paper's rejection E = 1 / (1 + exp(a·x + b)) on re-projection
    # errors x in full-image pixels. The paper gives neither a nor b, nor the CPM's optimiser:
    # ours are half weight at 40 px of a 1920-px frame, falling off over about 40 px, and Adam.
    config.cpm = ml_collections.ConfigDict(dict(
        dataset="total_capture/crops",
        model=dict(num_stages=6, trunk_features=(128, 128, 128), trunk_kernels=(9, 9, 9),
                   image_features=32, image_kernel=5, stage1_features=(512, 512),
                   stage1_kernels=(9, 1), stage_features=(128, 128, 128, 128),
                   stage_kernels=(11, 11, 11, 1), pool_window=3, centre_sigma_px=21.0),
        sigma_px=7.0,
        a=0.1,
        b=-4.0,
        train=train_config(optimizer="adam", learning_rate=1e-4),
    ))
    return config


def use_demo_cpm(config: ml_collections.ConfigDict) -> None:
    """Sets ``config.cpm`` in place to the CPU demos' Tri-CPM: a CPM of 2 stages, 16 channels
    wide, on the crops configs' 64-px crops (stride 4: 16² belief maps; a sixth of
    tcjax.models.cpm.DEMO_SIZE's work per crop),
    Gaussians of 3 px, and a rejection whose weight is ½ at 6 px of the demos' 240-px frames,
    falling off over about 5 px (the paper gives neither a nor b)."""
    config.cpm.update(sigma_px=3.0, a=0.75, b=-4.5)
    config.cpm.model.update(num_stages=2, trunk_features=(16, 16), trunk_kernels=(5, 5),
                            image_features=16, image_kernel=5, stage1_features=(32, 32),
                            stage1_kernels=(5, 1), stage_features=(16, 16, 16),
                            stage_kernels=(7, 7, 1), pool_window=2, centre_sigma_px=None)
    config.cpm.train.update(learning_rate=1e-3, batch_size=16, eval_batch_size=16,
                            num_steps=600, eval_every_steps=200)


def shrink_to_runlocal(config: ml_collections.ConfigDict) -> None:
    """Shrinks ``config`` in place to the ``runlocal`` setting, for tests and smoke checks: tiny
    layers, two steps per stage, read in the main process; the structure (stages, layer
    counts, look-back, dropout, augmentation, optimisers) stays the experiment's."""
    # XLA's own convolution compiles fastest; the tiny run is all compilation.
    config.pvh.model.update(conv_features=(2, 2, 2, 2), fc_features=(8, 8), conv_impl="xla")
    config.lstm.model.update(hidden_size=4)
    config.fusion.model.update(hidden_size=4)
    config.cpm.model.update(num_stages=2, trunk_features=(2, 2, 2), trunk_kernels=(3, 3, 3),
                            image_features=2, image_kernel=3, stage1_features=(2,),
                            stage1_kernels=(1,), stage_features=(2,), stage_kernels=(3,),
                            pool_window=2, centre_sigma_px=None)
    config.data.worker_count = 0
    for stage in ("pvh", "lstm", "fusion", "cpm"):
        config[stage].train.update(batch_size=2, eval_batch_size=4, num_steps=2,
                                   eval_every_steps=2, log_every_steps=1)
