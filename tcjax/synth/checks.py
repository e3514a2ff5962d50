"""Argument checks shared by the synth modules: one message format naming the argument."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np


def check_shape(name: str, x: np.ndarray, shape: Sequence[int | None]) -> np.ndarray:
    """``x`` as an array whose shape matches ``shape`` (None: any size on that axis); ValueError
    naming ``name`` with the expected and the actual shape otherwise."""
    x = np.asarray(x)
    ok = x.ndim == len(shape) and all(
        w is None or w == g for g, w in zip(x.shape, shape, strict=True)
    )
    if not ok:
        want = "(" + ", ".join("N" if w is None else str(w) for w in shape) + ")"
        raise ValueError(f"{name}: expected shape {want}, got {x.shape}")
    return x
