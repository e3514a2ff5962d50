"""The demo: the paper's three stages and Tri-CPM on the synthetic capture, in minutes on 2 CPU
cores (``make demo``).

    make dataset DATASET_CONFIGS=pvh,crops   # the capture's tfds configs → data/tfds/synth
    python -m tcjax.main --config=experiments/demo.py:tricpm --workdir=work/demo \
        --config.data.data_dir=data/tfds/synth --jobs=2

Measured (2-core VM, idle; the demo capture of 60 frames per take: 1440 training frames in 24
takes, 180 validation frames in 3 held-out takes): all 17 runs (the ConvNet, the CPM and the
three LSTMs cross-fitted over two folds, the fold runs at half the steps) in 5 min 15 s two at
a time (tcjax.training.concurrent_runs) in a fresh clone at commit 6ee9697, against 5 min 50 s at
c9c33c8 in the same hour (the steps' compile options, tcjax.training.trainer.STEP_COMPILE, and the
ConvNet's predict batch, below); validation MPJPE pvh 76.9 mm, lstm_pvh 77.9, lstm_imu 33.8,
fusion 36.0, cpm (Tri-CPM) 128.3, lstm_tricpm 163.4, fusion_tricpm 48.7. The
test table is in the README. Without ``:tricpm`` the paper's ten runs alone (the ``crops``
config is then not read). The ConvNet also uses ``pvh.canonical_heading`` (ours, below).

The architecture is the paper's with narrow layers (the synthetic capture is small and the
machine has two cores); the LSTMs and the fusion layer train with the paper's optimiser
(RMSprop) and rates, the ConvNet with the base config's Adam, He init, scale and shift
augmentations at a rate raised for the short run (see below).
``arg`` ``runlocal`` gives a setting that runs every stage for a couple of steps, for tests and
smoke checks:
``--config=experiments/demo.py:runlocal``.
"""

from __future__ import annotations

import ml_collections

from experiments import base_config, parse_arg, shrink_to_runlocal, use_demo_cpm


def get_config(arg: str | None = None) -> ml_collections.ConfigDict:
    """``arg``: ``tricpm`` (Tri-CPM's runs too, as ``make demo`` trains them), ``runlocal``
    (tiny nets, two steps per stage)."""
    args = parse_arg(arg, tricpm=False, runlocal=False)
    config = base_config()
    # Narrow layers: the machine has two cores. Winograd's 3³ convolutions are the fastest on
    # CPU (benchmarks/convnet_bench.py). 50 % dropout on 16 channels slows learning (400 steps:
    # 146 mm with 0.5, 136 mm with 0.1).
    config.pvh.model.update(conv_features=(8, 16, 16, 16), fc_features=(128, 128),
                            dropout_rate=0.1, conv_impl="winograd")
    # The ConvNet first learns the mean pose, then sits near it until it learns the performer's
    # heading, in a few hundred steps (Adam at 1e-3, He init: about 450; RMSprop, LeCun: 850;
    # a shift of 15 cm on every axis, the base config's before dataset 1.2.0, kept it there past
    # 1000 steps: docs/protocol.md). Batches of 8 cost half of 16 per step here, at the
    # same examples per second, so they buy twice the steps.
    # With its 24 short training takes, the ConvNet fails most where it must tell the heading
    # from the volume alone (median heading error of the test frames 38°). Turning each volume
    # onto its torso's axis first (pvh.canonical_heading, ours) leaves it front and back to
    # tell: the ConvNet alone on unseen subjects, 115.8 mm without, 91.0 with (80.6 under
    # seed 1; dataset 1.3.0, docs/protocol.md).
    config.pvh.canonical_heading = True
    config.lstm.model.update(hidden_size=128)
    # Predicting in batches of 8 costs 3.6 ms a volume on one core of the 2-core VM, 5.0 in 16,
    # 7.3 in the base config's 64; the ConvNet's three runs predict some 4,000 volumes.
    config.pvh.train.update(learning_rate=1e-3, batch_size=8, eval_batch_size=8,
                            num_steps=1000, eval_every_steps=250)
    # Cross-fitting trains each LSTM three times (the fold runs half the steps); their
    # validation error is flat after 400.
    config.lstm.train.update(batch_size=64, num_steps=400, eval_every_steps=200)
    # The paper's fusion rate (1e-4) moves a freshly initialised layer slowly; its steps are
    # cheap (well under a millisecond), so it gets many.
    config.fusion.train.update(batch_size=64, num_steps=2000, eval_every_steps=500)
    # Tri-CPM (make demo; config.stages' "tricpm") on the crops config.
    config.cpm.dataset = "total_capture/crops"
    use_demo_cpm(config)
    if args.tricpm:
        config.stages = (*config.stages, "tricpm")
    if args.runlocal:
        shrink_to_runlocal(config)
    return config


def sweep() -> list[dict[str, object]]:
    """The ConvNet's learning rate against its width."""
    return [
        {"pvh.train.learning_rate": lr, "pvh.model.conv_features": widths}
        for lr in (1e-3, 3e-4)
        for widths in ((8, 16, 16, 16), (16, 24, 24, 24))
    ]
