"""tcjax.models.fusion: the paper's layer, and the per-joint gate under it."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import pytest
from flax import nnx

from tcjax.models.fusion import Fusion


def _streams(seed=0):
    rng = np.random.default_rng(seed)
    return (jnp.asarray(rng.normal(size=(4, 21, 3)), jnp.float32),
            jnp.asarray(rng.normal(size=(4, 21, 3)), jnp.float32))


@pytest.mark.parametrize("gate", ["none", "per_joint"])
def test_a_residual_fusion_starts_as_the_average(gate):
    vision, imu = _streams()
    model = Fusion(21, gate=gate, rngs=nnx.Rngs(0))
    np.testing.assert_allclose(model(vision, imu), (vision + imu) / 2, atol=1e-6)


def test_the_gate_mixes_each_joint_and_axis_by_its_own_weight():
    vision, imu = _streams(1)
    model = Fusion(21, gate="per_joint", rngs=nnx.Rngs(0))
    logits = np.zeros((21, 3), np.float32)
    logits[3, 1] = 40.0   # joint 3's y: vision alone
    logits[7] = -40.0     # joint 7: the IMUs alone
    model.gate_logits[...] = jnp.asarray(logits)
    out = np.asarray(model(vision, imu))
    np.testing.assert_allclose(out[:, 3, 1], vision[:, 3, 1], atol=1e-6)
    np.testing.assert_allclose(out[:, 7], imu[:, 7], atol=1e-6)
    np.testing.assert_allclose(out[:, 0], (vision[:, 0] + imu[:, 0]) / 2, atol=1e-6)


def test_bad_gates_are_refused():
    with pytest.raises(ValueError, match="gate: expected one of"):
        Fusion(21, gate="soft", rngs=nnx.Rngs(0))
    with pytest.raises(ValueError, match="residual=True"):
        Fusion(21, gate="per_joint", residual=False, rngs=nnx.Rngs(0))
