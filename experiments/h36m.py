"""The paper's Human3.6M protocol (Trumble et al., BMVC 2017, §4.1, Table 2): vision only.

The vision stream alone, as the paper runs it on Human3.6M (which has no IMUs): the ConvNet on
the ``human36m/pvh`` volumes (the PVH from the four cameras' given masks) and its temporal LSTM
(PVH-TSP), trained on S1, S5, S6, S7, S8 and tested on S9, S11 (the builder's splits), scored
per action on 17 joints (``tcjax.evaluation.table2``)::

    python -m data_pipelines.human36m --manual_dir <Human3.6M root> --data_dir data/tfds/h36m
    python -m tcjax.main --config=experiments/h36m.py --workdir=work/h36m \
        --config.data.data_dir=data/tfds/h36m
    python -m tcjax.evaluate --workdir=work/h36m --out=results/h36m

``make demo-h36m`` runs the same on a synthetic capture in the release's layout with ``arg``
``demo`` (narrow layers and short runs for 2 CPU cores; README, "The real data").

The architecture and optimisers are the paper's as in experiments/paper.py (Table 1's ConvNet
with the base config's Adam and He init, and a shift of up to 15 cm per axis; two LSTM layers
of 1024 cells, look-back 5, RMSprop at 1e-3). The paper does not say how it validated on
Human3.6M, so ours (the same
protocol as TotalCapture's, docs/protocol.md): whole validation takes of the training subjects,
never trained on: the second take (sub-action 2) of every action, each action in one subject,
the subjects taken in turn (``VALIDATION_TAKES``: 15 of the 150 training takes, 3 per
subject); the ConvNet cross-fitted over two folds of takes, so that the LSTM trains on its
out-of-fold estimates. The frame stride is the dataset's (the builder config's description
says it; the LSTM's look-back of 5 then spans 5 kept frames).

``arg``: ``demo`` (the synthetic demo's sizes), ``runlocal`` (tiny nets, two steps per stage,
for tests and smoke checks).
"""

from __future__ import annotations

import itertools

import ml_collections

from experiments import base_config, parse_arg, shrink_to_runlocal, use_demo_cpm

TRAIN_SUBJECTS = (1, 5, 6, 7, 8)
ACTIONS = (
    "Directions", "Discussion", "Eating", "Greeting", "Phoning", "Photo", "Posing", "Purchases",
    "Sitting", "SittingDown", "Smoking", "Waiting", "WalkDog", "Walking", "WalkTogether",
)  # fmt: skip
"""Human3.6M's actions, by the builder's canonical names (experiments import ml_collections
only, so this is a copy of tcjax.evaluation.table2.ACTIONS; tests/test_experiments.py checks they
agree)."""

VALIDATION_TAKES = tuple(f"s{subject}/{action} 2" for subject, action
                         in zip(itertools.cycle(TRAIN_SUBJECTS), ACTIONS))
"""Takes named ``s<subject>/<action> <subaction>`` (tcjax.data.input.take_name)."""


def get_config(arg: str | None = None) -> ml_collections.ConfigDict:
    """``arg``: ``demo`` (narrow nets, short runs: the synthetic demo), ``runlocal``."""
    args = parse_arg(arg, demo=False, runlocal=False)
    config = base_config()
    config.stages = ("pvh", "lstm")  # no IMU: lstm trains lstm_pvh alone
    config.data.update(name="human36m/pvh", val_takes=VALIDATION_TAKES)
    # Tri-CPM (config.stages' "tricpm": the CPM and its LSTM; no fusion without IMUs) on the
    # builder's crops config, Wei et al.'s CPM as the base config's.
    config.cpm.dataset = "human36m/crops"
    config.data.worker_count = 8
    # Its builder centres each volume on the masks' centroid in all three axes (no fixed height
    # above the floor, as TotalCapture's has), so the ConvNet keeps the shift of up to 15 cm on
    # every axis it was measured with, and no scale about the floor.
    config.pvh.update(shift_m=(0.15, 0.15, 0.15), scale_jitter=0.0)
    config.pvh.train.update(batch_size=32, eval_batch_size=256, num_steps=150_000,
                            eval_every_steps=5_000, log_every_steps=100)
    config.lstm.train.update(batch_size=256, eval_batch_size=1024, num_steps=50_000,
                             eval_every_steps=2_500, log_every_steps=100)
    if args.demo:
        # As experiments/demo.py, whose reasons hold here: narrow layers for two cores,
        # Winograd's convolutions, little dropout on few channels, batches of 8.
        config.data.worker_count = 0
        config.pvh.model.update(conv_features=(8, 16, 16, 16), fc_features=(128, 128),
                                dropout_rate=0.1, conv_impl="winograd")
        config.pvh.train.update(learning_rate=1e-3, batch_size=8, eval_batch_size=64,
                                num_steps=1000, eval_every_steps=250, log_every_steps=50)
        config.lstm.model.update(hidden_size=128)
        config.lstm.train.update(batch_size=64, eval_batch_size=256, num_steps=400,
                                 eval_every_steps=200, log_every_steps=50)
        use_demo_cpm(config)
    if args.runlocal:
        shrink_to_runlocal(config)
    return config


def sweep() -> list[dict[str, float]]:
    """The ConvNet's learning rate, which the paper does not give."""
    return [{"pvh.train.learning_rate": lr} for lr in (3e-4, 1e-4, 3e-5)]
