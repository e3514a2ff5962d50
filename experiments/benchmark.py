"""The benchmark: the demo's protocol on a larger synthetic capture, wider layers, more steps.

    make benchmark           # capture → data/synth_benchmark, dataset, training, results/benchmark

``make benchmark`` writes the capture with ``BENCHMARK_SYNTH_ARGS`` (5 subjects × 12 takes of
150 frames, 2.5 s at 60 Hz, 8 cameras at 240×136) and runs this config on it, unattended. The
protocol is the base config's (whole validation takes, two-fold cross-fitting by take, the IMU
skeleton placed on the ConvNet's estimate). The layers are between the demo's and Table 1's,
sized so that the whole run fits 90 minutes on 2 CPU cores; on a GPU it takes minutes.
``arg`` ``runlocal`` gives a setting that runs every stage for a couple of steps:
``--config=experiments/benchmark.py:runlocal``.
"""

from __future__ import annotations

import ml_collections

from experiments import base_config, parse_arg, shrink_to_runlocal


def get_config(arg: str | None = None) -> ml_collections.ConfigDict:
    """``arg``: ``runlocal`` (tiny nets, two steps per stage)."""
    args = parse_arg(arg, runlocal=False)
    config = base_config()
    # Table 1 is (64, 96, 96, 96) and FC 1024; a fifth of its convolution widths and a quarter of
    # its FC width keep a step at a few per second on 2 cores. The demo's reasons for the
    # ConvNet's rate (1e-3) and dropout (0.1) hold here too (see experiments/demo.py).
    config.pvh.model.update(conv_features=(12, 24, 24, 24), fc_features=(256, 256),
                            dropout_rate=0.1, conv_impl="winograd")
    config.pvh.canonical_heading = True  # as the demo's (experiments/demo.py)
    config.lstm.model.update(hidden_size=256)
    # The ConvNet sits near the mean pose for several hundred steps before it learns the
    # performer's heading (experiments/demo.py). Its two fold runs train half the steps
    # (data.fold_steps), so its three runs take 6000 steps in all.
    config.pvh.train.update(learning_rate=1e-3, batch_size=16, num_steps=3000,
                            eval_every_steps=250)
    config.lstm.train.update(batch_size=64, num_steps=1500, eval_every_steps=250)
    config.fusion.train.update(batch_size=64, num_steps=4000, eval_every_steps=500)
    if args.runlocal:
        shrink_to_runlocal(config)
    return config


def sweep() -> list[dict[str, object]]:
    """The ConvNet's learning rate."""
    return [{"pvh.train.learning_rate": lr} for lr in (1e-3, 3e-4)]
