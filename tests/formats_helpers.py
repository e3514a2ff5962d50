"""Helpers shared by the tests of tcjax.formats.totalcapture: sizes, error messages, cameras."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
from hypothesis import settings

from tcjax.formats import totalcapture as tc
from tcjax.geometry.cameras import Camera

J, S = len(tc.VICON_JOINTS), len(tc.XSENS_SITES)
FAST = settings(max_examples=20, deadline=None)


def where(path: Path, line: int | None) -> str:
    """The start of a FormatError's message for ``path`` at ``line``."""
    return "^" + re.escape(f"{path}:{line}:" if line is not None else f"{path}:")


def random_camera(rng: np.random.Generator, k: tuple[float, ...]) -> Camera:
    R, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    dist = np.zeros(5, np.float32)
    dist[[0, 1, 4][: len(k)]] = k
    return Camera(
        fx=np.float32(rng.uniform(500, 2000)),
        fy=np.float32(rng.uniform(500, 2000)),
        cx=np.float32(rng.uniform(200, 900)),
        cy=np.float32(rng.uniform(100, 500)),
        dist=dist,
        R=(R * np.sign(np.linalg.det(R))).astype(np.float32),
        t=rng.normal(size=3).astype(np.float32) * 4,
        width=int(rng.integers(100, 2000)),
        height=int(rng.integers(100, 2000)),
    )


def unit_quats(x: np.ndarray) -> np.ndarray:
    """``x`` (..., 4) as float32 unit quaternions (normalised in float64, zero rows → identity)."""
    q = np.array(x, np.float64)
    q[np.linalg.norm(q, axis=-1) == 0] = [1.0, 0.0, 0.0, 0.0]
    return (q / np.linalg.norm(q, axis=-1, keepdims=True)).astype(np.float32)


def edit_line(path: Path, lineno: int, fn) -> None:
    lines = path.read_text().splitlines()
    lines[lineno - 1] = fn(lines[lineno - 1])
    path.write_text("\n".join(lines) + "\n")
