"""The paper's hyperparameters on the full TotalCapture (Trumble et al., BMVC 2017, §3.2).

Build the dataset first (``make dataset DATA=<TotalCapture root> CONFIG=experiments/paper.py``,
the builder configs ``pvh_paper`` and ``crops_paper`` into ``data/tfds/<root's folder name>``),
then on a GPU machine
``make train CONFIG=experiments/paper.py``, or::

    python -m data_pipelines.total_capture --manual_dir <root> --data_dir data/tfds/TotalCapture \
        --config pvh_paper,crops_paper
    python -m tcjax.main --config=experiments/paper.py --workdir=work/paper \
        --config.data.data_dir=data/tfds/TotalCapture

The volumes are sampled as §3.1 says, 1 cm voxels from full-resolution mattes (``pvh_paper``),
not the ``pvh`` config's shortcut (2 cm voxels from mattes 240 pixels wide, for the synthetic
captures): on 1920×1080 synthetic frames the shortcut leaves 4.5 % of the ground-truth joints
outside the occupied voxels, the paper's sampling none, at a higher build cost (``python -m
benchmarks.pvh_sampling`` measures both; docs/rigs.md, "The paper's PVH sampling").

From the paper: the ConvNet of Table 1 with 50 % dropout after both max-pools and rotation
augmentation about the vertical axis; two LSTM layers of 1024 cells, look-back 5, RMSprop at 1e-3;
a 64-unit fusion layer, RMSprop at 1e-4. Not in the paper, so ours: the ConvNet's optimiser and
learning rate (Adam at 1e-4), its He-normal initialisation, a random scale of ±10 % about the
floor and a horizontal shift of up to 5 cm with the turn (docs/protocol.md),
batch sizes, step counts, and the protocol (base_config, tcjax.training.folds): whole validation
takes of the training subjects (s1/acting2, s2/freestyle2, s3/walking3), used only to pick the best
checkpoint; residual LSTMs and fusion layer, whose step 0 (their input passed through) is one of
the checkpoints validation picks from (``train.validate_at_start``); two-fold cross-fitting by
take, so the LSTMs and the fusion layer train on out-of-fold estimates (fold runs train half the
steps); the IMU skeleton placed on the ConvNet's estimate (docs/protocol.md). The convolutions
are XLA's (cuDNN on the GPU). ``arg`` ``runlocal`` shrinks the layers and runs every stage for two
steps, for tests and smoke checks: ``--config=experiments/paper.py:runlocal``.
"""

from __future__ import annotations

import ml_collections

from experiments import base_config, parse_arg, shrink_to_runlocal


def get_config(arg: str | None = None) -> ml_collections.ConfigDict:
    """``arg``: ``convnet_lr=<float>`` (default 1e-4), ``runlocal`` (tiny nets, two steps per
    stage)."""
    args = parse_arg(arg, convnet_lr=1e-4, runlocal=False)
    config = base_config()
    config.data.name = "total_capture/pvh_paper"
    # Tri-CPM, the paper's other vision system (Table 3's Tri-CPM rows): Wei et al.'s CPM (the
    # base config's) on 368-px crops.
    config.stages = (*config.stages, "tricpm")
    config.cpm.dataset = "total_capture/crops_paper"
    config.cpm.train.update(batch_size=16, eval_batch_size=32, num_steps=100_000,
                            eval_every_steps=5_000, log_every_steps=100)
    config.data.worker_count = 8
    config.pvh.train.update(learning_rate=args.convnet_lr, batch_size=32, eval_batch_size=256,
                            num_steps=150_000, eval_every_steps=5_000, log_every_steps=100)
    config.lstm.train.update(batch_size=256, eval_batch_size=1024, num_steps=50_000,
                             eval_every_steps=2_500, log_every_steps=100)
    config.lstm.inputs = "window"      # the paper's LSTMs read the estimates themselves
    config.fusion.model.gate = "none"  # the paper's 64-unit layer alone
    config.fusion.train.update(batch_size=256, eval_batch_size=1024, num_steps=30_000,
                               eval_every_steps=2_500, log_every_steps=100)
    if args.runlocal:
        shrink_to_runlocal(config)
    return config


def sweep() -> list[dict[str, float]]:
    """The one rate the paper leaves open: the ConvNet's."""
    return [{"pvh.train.learning_rate": lr} for lr in (3e-4, 1e-4, 3e-5)]
