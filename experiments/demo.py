"""The demo: the paper's three stages and Tri-CPM on the synthetic capture, in minutes on 2 CPU
cores (``make demo``).

    make dataset DATASET_CONFIGS=pvh,crops   # the capture's tfds configs → data/tfds/synth
    python -m tcjax.main --config=experiments/demo.py:tricpm --workdir=work/demo \
        --config.data.data_dir=data/tfds/synth --jobs=2

On the demo capture (60 frames per take: 1440 training frames in 24 takes, 180 validation
frames in 3 held-out takes) ``make demo`` trains 17 runs, two at a time on 2 cores
(tcjax.training.concurrent_runs): the ConvNet, the CPM and the three LSTMs, cross-fitted over two
folds whose runs take half the steps, and the two fusion layers. Each run's validation MPJPE is in
``<workdir>/summary.json``, the test table in ``results/demo/`` (and the README). Without
``:tricpm`` the paper's ten runs alone (the ``crops`` config is then not read). The ConvNet also
uses ``pvh.canonical_heading`` (ours, below).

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
    # a shift augmentation of 15 cm on every axis kept it there past 1000 steps:
    # docs/protocol.md). Batches of 8 cost half of 16 per step here, at the
    # same examples per second, so they buy twice the steps.
    # With its 24 short training takes, the ConvNet fails most where it must tell the heading
    # from the volume alone (median heading error of the test frames 38°). Turning each volume
    # onto its torso's axis first (pvh.canonical_heading, ours) leaves it front and back to
    # tell: the ConvNet alone on unseen subjects, 115.8 mm without, 91.0 with (80.6 under
    # seed 1; dataset 1.3.0, docs/protocol.md).
    config.pvh.canonical_heading = True
    config.lstm.model.update(hidden_size=128)
    # It predicts in batches of 8 too: on a CPU core a volume costs less in small batches than
    # in the base config's 64, and the ConvNet's three runs predict some 4,000 volumes.
    config.pvh.train.update(learning_rate=1e-3, batch_size=8, eval_batch_size=8,
                            num_steps=1000, eval_every_steps=250)
    # Cross-fitting trains each LSTM three times (the fold runs half the steps); their
    # validation error is flat after 400.
    config.lstm.train.update(batch_size=64, num_steps=400, eval_every_steps=200)
    # The paper's fusion rate (1e-4) moves a freshly initialised layer slowly; its steps are
    # cheap (one hidden layer of 64 units), so it gets many.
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
