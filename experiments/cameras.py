"""Seen and unseen cameras (Remelli et al., CVPR 2020): train on cameras 1, 3, 5, 7, test on
those and on cameras 2, 4, 6, 8, at the demo's sizes.

    make cameras             # the synthetic capture → both view configs → training → two tables

or by hand::

    python -m data_pipelines.total_capture --manual_dir data/synth --data_dir data/tfds/synth \
        --config pvh_cams1357,pvh_cams2468
    python -m tcjax.main --config=experiments/cameras.py --workdir=work/cameras \
        --config.data.data_dir=data/tfds/synth
    python -m tcjax.evaluate --workdir=work/cameras --out=results/cameras/seen_cameras \
        --config=experiments/cameras.py --data_dir=data/tfds/synth
    python -m tcjax.evaluate --workdir=work/cameras --out=results/cameras/unseen_cameras \
        --config=experiments/cameras.py --data_dir=data/tfds/synth --split=pvh_cams2468/test

Every stage trains on the ``pvh_cams1357`` dataset (four views), and is tested on its ``test``
split and on ``pvh_cams2468/test``: the same frames, IMUs and ground truth, the volumes carved
from the other four cameras (``tcjax.data.input.dataset_split``). Nothing is retrained for the
unseen cameras. Each table names the cameras its columns' vision stream saw.

``arg`` ``runlocal``: every stage for a couple of steps, for tests and smoke checks.
"""

from __future__ import annotations

import ml_collections

from experiments import demo, parse_arg, shrink_to_runlocal

SEEN_CAMERAS_CONFIG = "pvh_cams1357"
UNSEEN_CAMERAS_CONFIG = "pvh_cams2468"


def get_config(arg: str | None = None) -> ml_collections.ConfigDict:
    """``arg``: ``runlocal`` (tiny nets, two steps per stage)."""
    args = parse_arg(arg, runlocal=False)
    config = demo.get_config()
    config.data.name = f"total_capture/{SEEN_CAMERAS_CONFIG}"
    config.data.eval_splits = ("test", f"{UNSEEN_CAMERAS_CONFIG}/test")
    if args.runlocal:
        shrink_to_runlocal(config)
    return config


def sweep() -> list[dict[str, object]]:
    """The demo's: the ConvNet's learning rate against its width."""
    return demo.sweep()
