"""Random streams of the synthetic capture: one seed, one independent stream per purpose.

Every random draw of ``tcjax.synth`` comes from ``stream(seed, purpose, *ids)``, so a sequence's
content depends only on (seed, subject, sequence), not on how many others are generated, in which
order, or in which worker process.
"""

from __future__ import annotations

import numpy as np

RIG = 0
SUBJECT = 1
MOTION = 2
IMU_RIG = 3
IMU_READINGS = 4
IMU_CALIBRATION_ERROR = 5
SCENE = 6
LIGHTING = 7


def stream(seed: int, purpose: int, *ids: int) -> np.random.Generator:
    """The generator for ``purpose`` (a constant of this module) and the ids that name the item,
    e.g. ``stream(seed, MOTION, subject, sequence_index)``."""
    if seed < 0:
        raise ValueError(f"seed: expected a non-negative integer, got {seed}")
    return np.random.default_rng([int(seed), int(purpose), *map(int, ids)])
